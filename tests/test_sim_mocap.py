"""The simulator's motion capture: its truth on the mocap key space, LOCAL_POSITION_NED in the world
frame for ``external_vision`` UAVs (boot-relative for ``gps`` ones), ODOMETRY counted; over real
Zenoh and UDP on loopback, the simulator in this process."""
import socket

import numpy as np
import pytest
from pymavlink.dialects.v20 import development as mavlink

from gcs.config import parse_config
from gcs.frames import quaternion_to_matrix
from gcs.links.zenoh_mocap import ZenohMocapSource
from gcs.mocap import MocapPose
from gcs.links.odometry import odometry_fields
from sim_bridge.server import SimServer
from support.sim import free_port, free_ports
from support.waiting import wait_until


@pytest.fixture
def sim():
    uav_ports = free_ports(2)
    config = parse_config({
        "zenoh": {"listen": [f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"]},
        "sim": {"gcs_port": None, "estimator": {"enabled": False}},  # frames only: estimates are the truth
        "ugvs": [{"id": 1, "start": [1.0, 2.0, 0.1]}, {"id": 2, "start": [4.0, 2.0, 0.1]}],
        "uavs": [{"id": 1, "target_ugv": 2, "start": [-1.5, 3.0, 0.0], "positioning": "external_vision",
                  "mocap_body": "alpha", "mavlink": {"sim_port": uav_ports[0]}},
                 {"id": 2, "target_ugv": 1, "start": [5.0, -2.0, 0.0], "positioning": "gps",
                  "mavlink": {"sim_port": uav_ports[1]}}]}, "<sim mocap test>")
    sockets = []
    for port in uav_ports:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", port))
        s.settimeout(0.5)
        sockets.append(s)
    server = SimServer(config, speed=float("inf"), gcs_port=None)
    source = ZenohMocapSource(config, clock=lambda: server.t)
    yield config, server, source, sockets
    source.close()
    server.close()
    for s in sockets:
        s.close()


def _local_position(sock) -> tuple[float, float, float]:
    parser = mavlink.MAVLink(None)
    for _ in range(200):
        for msg in parser.parse_buffer(sock.recv(65536)) or []:
            if msg.get_type() == "LOCAL_POSITION_NED":
                return msg.x, msg.y, msg.z
    raise AssertionError("no LOCAL_POSITION_NED")


def test_the_simulator_publishes_its_truth_as_motion_capture_and_reports_world_local_positions(sim):
    config, server, source, sockets = sim
    assert server.mocap is not None and server.mocap.bodies == ["alpha"]  # gps UAVs are not published
    for _ in range(50):
        server.tick()
    assert wait_until(lambda: source.poll(server.t) or source.latest("alpha") is not None)
    pose = source.latest("alpha")
    np.testing.assert_allclose(pose.position, server.world.uav_position[0], atol=1e-5)  # resting: unchanged
    np.testing.assert_allclose(quaternion_to_matrix(pose.q_enu_flu), server.world.uav_rotation[0], atol=1e-6)
    assert pose.velocity is not None and source.rejected == 0
    # the external_vision UAV's local frame is the world frame; the gps one's starts at its boot position
    true = server.world.uav_position
    assert _local_position(sockets[0]) == pytest.approx((true[0, 1], true[0, 0], -true[0, 2]), abs=1e-4)
    assert _local_position(sockets[1]) == pytest.approx((0.0, 0.0, 0.0), abs=1e-4)


def test_the_simulated_vehicle_counts_the_odometry_it_receives(sim):
    _, server, _, sockets = sim
    vehicle = server.vehicles[0]
    sender = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
    frame = sender.odometry_encode(*odometry_fields(
        MocapPose("alpha", np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), None, 0.0))).pack(sender)
    for _ in range(3):
        sockets[0].sendto(frame, vehicle.address)
    assert wait_until(lambda: server.tick() or vehicle.stats.rx_odometry == 3)
