"""What a client of the simulator sees of PX4's estimate, over MAVLink: estimated positions that
are not the truth (GPS), SIH's ground truth on request, PX4's reported accuracies, and the
take-off that fools a client judging the climb by the estimated altitude."""
from __future__ import annotations

import math

import pytest

from gcs.config import parse_config
from sim_bridge.server import SimServer
from support.sim import RawGcs, free_port, scenario
from test_sim_flight import VEL_YAW, fly, sp

MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_DO_SET_MODE, MAV_CMD_COMPONENT_ARM_DISARM = 176, 400
HIL_STATE_QUATERNION = 115
MAV_LANDED_STATE_IN_AIR = 2


@pytest.fixture
def vehicle(request):
    positioning, seed = request.param
    port = free_port()
    data = scenario(1, [port])
    data["uavs"][0]["positioning"] = positioning
    data["sim"] = {"estimator": {"seed": seed}}
    server = SimServer(parse_config(data, "<test>"), speed=math.inf, gcs_port=None)
    gcs = RawGcs(port)
    fly(server, gcs, 0.1)
    yield server, gcs
    gcs.close()
    server.close()


def _arm_climbing(server, gcs, climb_mps):
    climb = sp(gcs, 1, VEL_YAW, vel=(0.0, 0.0, -climb_mps))
    fly(server, gcs, 1.0, climb)
    gcs.send(gcs.mav.command_long_encode(1, 1, MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0))
    gcs.send(gcs.mav.command_long_encode(1, 1, MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    return climb


def _of(got, name):
    return [m for m in got if m.get_type() == name]


@pytest.mark.parametrize("vehicle", [("gps", 0), ("gps", 1), ("gps", 2)], indirect=True)
def test_gps_takeoff_estimate_climbs_while_the_vehicle_stands_and_px4_says_in_air(vehicle):
    server, gcs = vehicle
    climb = _arm_climbing(server, gcs, 0.6)
    got = fly(server, gcs, 0.1, climb)
    at_arming = -_of(got, "LOCAL_POSITION_NED")[-1].z
    got = fly(server, gcs, 5.0, climb)
    estimate = -_of(got, "LOCAL_POSITION_NED")[-1].z
    assert server.world.uav_position[0, 2] < 0.05  # truly still on (or just above) the ground
    assert estimate - at_arming >= 0.4  # what a client judging the climb by altitude takes for a take-off
    assert _of(got, "EXTENDED_SYS_STATE")[-1].landed_state == MAV_LANDED_STATE_IN_AIR
    got = fly(server, gcs, 6.0, climb)
    assert server.world.uav_position[0, 2] > 1.0  # it does leave the ground at 0.6 m/s, late


@pytest.mark.parametrize("vehicle", [("external_vision", 0)], indirect=True)
def test_external_vision_estimate_follows_the_truth_within_centimetres(vehicle):
    server, gcs = vehicle
    climb = _arm_climbing(server, gcs, 1.0)
    for _ in range(8):
        got = fly(server, gcs, 1.0, climb)
        p = _of(got, "LOCAL_POSITION_NED")[-1]
        true_up = server.world.uav_position[0, 2]  # boot at ground level: local z is minus the height
        assert abs(-p.z - true_up) <= 0.12
    assert true_up > 3.0


@pytest.mark.parametrize("vehicle, accuracy", [(("gps", 0), (0.29, 0.07, 0.034)),
                                               (("external_vision", 0), (0.03, 0.035, 0.035))],
                         indirect=["vehicle"])
def test_estimator_status_reports_the_positioning_accuracy_as_px4_does(vehicle, accuracy):
    server, gcs = vehicle
    horizontal, vertical_rest, vertical_armed = accuracy
    got = fly(server, gcs, 1.5)
    status = _of(got, "ESTIMATOR_STATUS")[-1]
    assert status.pos_horiz_accuracy == pytest.approx(horizontal, abs=1e-6)
    assert status.pos_vert_accuracy == pytest.approx(vertical_rest, abs=1e-6)
    climb = _arm_climbing(server, gcs, 1.0)
    got = fly(server, gcs, 2.0, climb)
    assert _of(got, "ESTIMATOR_STATUS")[-1].pos_vert_accuracy == pytest.approx(vertical_armed, abs=1e-6)
    assert _of(got, "GPS_RAW_INT")[-1].fix_type == 3
    assert all(m.onboard_control_sensors_health & 0x10000000 for m in _of(got, "SYS_STATUS"))  # pre-arm checks pass


@pytest.mark.parametrize("vehicle", [("gps", 4)], indirect=True)
def test_ground_truth_streams_on_request_beside_the_estimate(vehicle):
    server, gcs = vehicle
    assert not _of(fly(server, gcs, 1.0), "HIL_STATE_QUATERNION")  # PX4 sends it only when asked
    gcs.send(gcs.mav.command_long_encode(1, 1, MAV_CMD_SET_MESSAGE_INTERVAL, 0, HIL_STATE_QUATERNION, 20000,
                                         0, 0, 0, 0, 0))
    climb = _arm_climbing(server, gcs, 1.0)
    got = fly(server, gcs, 8.0, climb)
    truth = _of(got, "HIL_STATE_QUATERNION")
    assert len(truth) >= 8.0 * 50 * 0.9
    w = server.world
    lat, lon, alt = server.telemetry.frame.to_geodetic(w.uav_position[:1])
    last = truth[-1]  # sent at most a 20 ms stream period ago, climbing at about 1 m/s
    assert last.lat == pytest.approx(lat[0] * 1e7, abs=3) and last.lon == pytest.approx(lon[0] * 1e7, abs=3)
    assert last.alt == pytest.approx(alt[0] * 1000, abs=30)
    assert last.vz == pytest.approx(-w.uav_velocity[0, 2] * 100, abs=5)
    estimate = _of(got, "GLOBAL_POSITION_INT")[-1]
    assert (estimate.lat, estimate.lon, estimate.alt) != (last.lat, last.lon, last.alt)
