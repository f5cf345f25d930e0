"""Raw pymavlink against the simulator's MAVLink endpoint, ticked by hand in this process.

Malformed bytes, wrong target ids, unsupported frames and commands are dropped or NACKed and
counted, and the simulator keeps running; the small protocols (parameters, REQUEST_MESSAGE,
SET_MESSAGE_INTERVAL, TIMESYNC, DO_SET_MODE's double ACK) answer as PX4 does.
"""
from __future__ import annotations

import math
import os
import struct

import numpy as np
import pytest

from gcs.config import parse_config
from sim_bridge.server import SimServer, bench_sim
from support.sim import RawGcs, free_port, held_consecutive_ports, scenario

from pymavlink.dialects.v20 import development as mavlink



def tick(server, gcs, seconds: float) -> list:
    """Run ``seconds`` of simulated time, collecting everything the vehicle sent."""
    got = []
    for _ in range(max(1, round(seconds / 0.01))):
        server.tick()
        got.extend(gcs.drain())
    return got


def of(messages, name):
    return [m for m in messages if m.get_type() == name]


def command(gcs, cmd, *params, target=1):
    p = list(params) + [0.0] * (7 - len(params))
    gcs.send(gcs.mav.command_long_encode(target, 1, cmd, 0, *p))


def test_heartbeat_and_streams_use_px4_ids_and_sim_time(sim):
    server, gcs = sim
    got = tick(server, gcs, 1.95)
    hb = of(got, "HEARTBEAT")
    assert len(hb) == 2 and all(m.get_srcSystem() == 1 and m.get_srcComponent() == 1 for m in hb)
    assert (hb[0].type, hb[0].autopilot, hb[0].base_mode, hb[0].custom_mode, hb[0].system_status) == (2, 12, 29, 0x03040000, 3)
    att = of(got, "ATTITUDE")
    assert 190 <= len(att) <= 196
    assert att[-1].time_boot_ms == pytest.approx(1950, abs=10)
    assert of(got, "HOME_POSITION") and of(got, "SYS_STATUS")[0].onboard_control_sensors_health & 0x10000000


def test_malformed_bytes_are_dropped_counted_and_survived(sim):
    server, gcs = sim
    tick(server, gcs, 0.1)
    rng = np.random.default_rng(0)
    for n in (1, 7, 100, 300):
        gcs.send_raw(rng.integers(0, 256, n, dtype=np.uint8).tobytes())
    good = gcs.mav.command_long_encode(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0).pack(gcs.mav)
    gcs.send_raw(good[:-3])  # truncated
    gcs.send_raw(good[:-2] + bytes([good[-2] ^ 0xFF, good[-1]]))  # bad checksum
    gcs.send_raw(b"\xfd" + bytes(300))  # a MAVLink 2 magic followed by zeros
    got = tick(server, gcs, 0.5)
    stats = server.vehicles[0].stats
    assert stats.rx_malformed >= 3
    assert not of(got, "AUTOPILOT_VERSION")  # the damaged request was not executed
    command(gcs, 512, 148)
    got = tick(server, gcs, 0.1)
    assert of(got, "AUTOPILOT_VERSION") and of(got, "HEARTBEAT") is not None


def test_wrong_target_gets_no_answer_and_is_counted(sim):
    server, gcs = sim
    tick(server, gcs, 0.1)
    command(gcs, 512, 148, target=42)
    gcs.send(gcs.mav.set_position_target_local_ned_encode(0, 42, 1, 1, 3527, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0))
    got = tick(server, gcs, 0.3)
    assert not of(got, "COMMAND_ACK") and not of(got, "AUTOPILOT_VERSION")
    assert server.vehicles[0].stats.rx_foreign_target == 2
    assert server.vehicles[0].commander.setpoint is None


def test_unsupported_command_is_nacked_and_counted(sim):
    server, gcs = sim
    tick(server, gcs, 0.1)
    command(gcs, 31100)
    gcs.send(gcs.mav.command_int_encode(1, 1, 0, 31100, 0, 0, 0, 0, 0, 0, 0, 0, 0))
    acks = of(tick(server, gcs, 0.1), "COMMAND_ACK")
    assert [(a.command, a.result) for a in acks] == [(31100, 3), (31100, 3)]
    assert acks[0].target_system == 255 and server.vehicles[0].stats.rx_unsupported == 2


def test_unsupported_frame_is_ignored_with_a_critical_statustext_each(sim):
    server, gcs = sim
    tick(server, gcs, 0.1)
    for _ in range(3):
        gcs.send(gcs.mav.set_position_target_local_ned_encode(0, 1, 1, 5, 1479, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0))
    got = tick(server, gcs, 0.1)
    texts = of(got, "STATUSTEXT")
    joined = {}
    for m in texts:
        joined.setdefault(m.id, []).append(m.text)
    assert [("".join(v)).rstrip("\t") for v in joined.values()] == ["SET_POSITION_TARGET_LOCAL_NED coordinate frame 5 unsupported"] * 3
    assert all(m.severity == 2 for m in texts)
    assert server.vehicles[0].commander.setpoint is None and server.vehicles[0].stats.rx_unsupported == 3


def test_do_set_mode_is_acked_twice_and_set_mode_once(sim):
    server, gcs = sim
    tick(server, gcs, 0.1)
    command(gcs, 176, 1, 6, 0)
    acks = of(tick(server, gcs, 0.1), "COMMAND_ACK")
    assert [(a.command, a.result) for a in acks] == [(176, 0), (176, 0)]
    gcs.send(gcs.mav.set_mode_encode(1, 1, 0x03040000))
    got = tick(server, gcs, 1.1)
    assert [(a.command, a.result) for a in of(got, "COMMAND_ACK")] == [(176, 0)]
    assert of(got, "HEARTBEAT")[-1].custom_mode == 0x03040000


def test_parameters_read_set_list_and_missing(sim):
    server, gcs = sim
    tick(server, gcs, 0.1)
    gcs.send(gcs.mav.param_request_read_encode(1, 1, b"COM_OF_LOSS_T", -1))
    gcs.send(gcs.mav.param_request_read_encode(1, 1, b"NO_SUCH_PARAM", -1))
    gcs.send(gcs.mav.param_set_encode(1, 1, b"MPC_XY_VEL_MAX", 5.0, 9))
    got = tick(server, gcs, 0.05)
    values = {m.param_id: m for m in of(got, "PARAM_VALUE")}
    assert values["COM_OF_LOSS_T"].param_value == 1.0 and values["MPC_XY_VEL_MAX"].param_value == 5.0
    assert [(e.param_id, e.error) for e in of(got, "PARAM_ERROR")] == [("NO_SUCH_PARAM", 1)]
    assert server.vehicles[0].commander.p("MPC_XY_VEL_MAX") == 5.0
    gcs.send(gcs.mav.param_request_list_encode(1, 1))
    listed = {m.param_id: m for m in of(tick(server, gcs, 0.05), "PARAM_VALUE")}
    count = listed["COM_OF_LOSS_T"].param_count
    assert len(listed) == count + 1 and "_HASH_CHECK" in listed
    raw = listed["NAV_RCL_ACT"]
    assert raw.param_type == 6 and struct.unpack("<i", struct.pack("<f", raw.param_value))[0] == 2  # PX4's byte-wise ints


def test_request_message_and_set_message_interval(sim):
    server, gcs = sim
    tick(server, gcs, 0.1)
    command(gcs, 512, 148)
    got = tick(server, gcs, 0.02)
    names = [m.get_type() for m in got if m.get_type() in ("AUTOPILOT_VERSION", "COMMAND_ACK")]
    assert names == ["AUTOPILOT_VERSION", "COMMAND_ACK"]
    assert of(got, "AUTOPILOT_VERSION")[0].capabilities == 0xE8FF
    command(gcs, 511, 32, 100000)
    got = tick(server, gcs, 3.0)
    assert len(of(got, "LOCAL_POSITION_NED")) in (30, 31)
    command(gcs, 511, 32, 0)
    got = tick(server, gcs, 1.0)
    assert len(of(got, "LOCAL_POSITION_NED")) in (30, 31)
    command(gcs, 511, 32, -1)
    got = tick(server, gcs, 1.0)
    assert len(of(got, "LOCAL_POSITION_NED")) <= 1


def test_timesync_is_answered_in_simulated_nanoseconds(sim):
    server, gcs = sim
    tick(server, gcs, 1.0)
    gcs.drain()
    gcs.send(gcs.mav.timesync_encode(0, 123456789))
    replies = [m for m in of(tick(server, gcs, 0.02), "TIMESYNC") if m.ts1 == 123456789]
    assert len(replies) == 1 and replies[0].tc1 == pytest.approx(1.01e9, abs=2e7)


def test_offboard_flight_never_sends_nan(sim):
    server, gcs = sim
    tick(server, gcs, 0.1)
    got = []
    setpoint = gcs.mav.set_position_target_local_ned_encode(0, 1, 1, 1, 3527, 0, 0, 0, 0.5, 0.5, -1.0, 0, 0, 0, 0, 0)
    for k in range(600):
        if k % 5 == 0:
            gcs.send(setpoint)
        if k == 150:
            command(gcs, 176, 1, 6, 0)
            command(gcs, 400, 1)
        server.tick()
        got.extend(gcs.drain())
    assert server.vehicles[0].commander.armed and not server.vehicles[0].commander.landed
    for m in got:
        for name in m.get_fieldnames():
            value = getattr(m, name)
            values = value if isinstance(value, (list, tuple)) else [value]
            assert all(not (isinstance(v, float) and not math.isfinite(v)) for v in values), (m.get_type(), name)
    assert server.world.uav_position[0, 2] > 0.1  # it left the ground (by truth: the estimate is GPS-like)


def test_bench_sim_reports_a_real_time_factor():
    with held_consecutive_ports(2) as receivers:
        result = bench_sim((2,), sim_seconds=0.5, port_base=receivers[0].getsockname()[1])
        run = result["runs"]["2"]
        assert run["rtf"] > 0 and run["messages_per_wall_s"] > 0 and 0 < run["physics_share"] < 1
        assert all(r.recv(65536) for r in receivers), "each UAV streams to its own port from the base"


def test_mavlink20_is_on():
    assert os.environ.get("MAVLINK20") == "1" and mavlink.WIRE_PROTOCOL_VERSION == "2.0"


def test_framer_bytes_equal_pymavlink_and_sequence_counts():
    from sim_bridge.mavlink_vehicle import Framer

    framer = Framer(7, 1)
    mav = mavlink.MAVLink(None, srcSystem=7, srcComponent=1)
    cases = [
        ("ATTITUDE", (1234, 0.1, -0.2, 3.0, 0.0, 0.01, -0.02)),
        ("ATTITUDE_QUATERNION", (5, 1.0, 0.0, 0.0, 0.0, 0.1, 0.2, 0.3, [0.0] * 4)),
        ("ODOMETRY", (99, 1, 12, 1.0, 2.0, -3.0, [1.0, 0.0, 0.0, 0.0], 0.1, 0.2, 0.3, 0.0, 0.0, 0.0, [0.0] * 21, [0.0] * 21, 0, 1, 100)),
        ("STATUSTEXT", (2, b"hello".ljust(50, b"\0"))),
        ("PARAM_VALUE", (b"COM_OF_LOSS_T", 1.0, 9, 38, 3)),
        ("HEARTBEAT", (2, 12, 29, 0x03040000, 3, 3)),
        ("SYSTEM_TIME", (0, 0)),  # all zero: MAVLink 2 keeps one payload byte
    ]
    for seq, (name, fields) in enumerate(cases):
        mav.seq = seq
        expected = getattr(mav, f"{name.lower()}_encode")(*fields).pack(mav)
        assert framer.encode(name, *fields) == expected, name
    assert framer.seq == len(cases)


def test_every_stream_frame_is_what_pymavlink_packs(sim):
    """Each stream's frame, built in flight, decodes with pymavlink and equals pymavlink's own
    packing of the decoded message (same sequence number, system and component)."""
    server, gcs = sim
    vehicle = server.vehicles[0]
    vehicle.commander.takeoff(server.t)
    vehicle.commander.arm(server.t)
    tick(server, gcs, 1.5)
    mav = mavlink.MAVLink(None, srcSystem=vehicle.sysid, srcComponent=1)
    t = server.t
    for stream in vehicle._streams:
        frame = stream.build(t, vehicle.index)
        parser = mavlink.MAVLink(None)
        msg = parser.parse_char(frame)
        assert msg is not None and msg.get_type() == stream.name, stream.name
        mav.seq = msg.get_seq()
        assert msg.pack(mav, force_mavlink1=False) == frame, stream.name


def test_link_faults_drop_delay_and_black_out_mavlink():
    from sim_bridge.faults import FaultPlan

    port = free_port()
    gcs = RawGcs(port)
    plan = FaultPlan.from_spec("uav1.loss=0.5,latency=0.2,blackout=2-3,noise=0.5")
    server = SimServer(parse_config(scenario(1, [port])), speed=math.inf, only="uavs", gcs_port=None, faults=plan)
    try:
        got = tick(server, gcs, 0.1)
        assert not got  # nothing has come through the 0.2 s delay line yet (both directions)
        got = tick(server, gcs, 1.9)
        attitude = of(got, "ATTITUDE")
        assert 60 <= len(attitude) <= 120  # about half of 180 at 100 Hz
        lpn = [m.x for m in of(got, "LOCAL_POSITION_NED")]
        assert np.std(lpn) > 0.2  # position noise on what is reported
        got = tick(server, gcs, 1.0)  # 2.0 .. 3.0: blackout (what was in flight before 2.0 still lands)
        assert all(m.time_boot_ms < 2000 for m in of(got, "ATTITUDE"))
        stats = server.vehicles[0].stats
        assert stats.tx_fault_dropped > 0
    finally:
        server.close()
        gcs.close()


def test_geodetic_frame_matches_pymap3d():
    import pymap3d

    from sim_bridge.mavlink_vehicle import GeodeticFrame

    origin = (47.397742, 8.545594, 488.0)
    enu = np.random.default_rng(0).uniform([-5000, -5000, -50], [5000, 5000, 500], (200, 3))
    lat, lon, alt = GeodeticFrame(origin).to_geodetic(enu)
    ref = pymap3d.enu2geodetic(enu[:, 0], enu[:, 1], enu[:, 2], *origin)
    assert np.abs(lat - ref[0]).max() < 1e-9 and np.abs(lon - ref[1]).max() < 1e-9 and np.abs(alt - ref[2]).max() < 1e-3


def test_telemetry_quaternions_match_the_rotation_matrices():
    from scipy.spatial.transform import Rotation

    from sim_bridge.mavlink_vehicle import _quaternions

    rotations = Rotation.random(500, random_state=3)
    expected = rotations.as_quat()[:, [3, 0, 1, 2]]  # scipy: x, y, z, w
    expected *= np.where(expected[:, :1] < 0.0, -1.0, 1.0)
    np.testing.assert_allclose(_quaternions(rotations.as_matrix()), expected, atol=1e-9)
