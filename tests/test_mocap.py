"""Motion capture: the key space (payload validation), the ODOMETRY the supervisor relays to PX4
(decoded with pymavlink), the relay's staleness rules, and the supervisor wiring."""
import json
import logging
import math
import socket

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs.config import ConfigError, load_config, parse_config
from gcs.frames import quaternion_enu_flu_to_ned_frd, quaternion_ned_frd_to_enu_flu, quaternion_to_matrix
from gcs.links.mavlink import MavlinkUavLink
from gcs.links.mock import MockFleet
from gcs.links.odometry import odometry_fields
from gcs.links.zenoh_mocap import SENDER_RESTART_S, MocapPoses
from gcs.mocap import MocapPose, RejectedPose, body_of_key, decode_pose, encode_pose, pose_key
from gcs.supervisor.loop import Supervisor
from gcs.supervisor.mocap_relay import MocapRelay
from gcs.loopback import distinct_free_ports
from support.paths import config_file
from support.waiting import GENEROUS_S, wait_until

IDENTITY = [1.0, 0.0, 0.0, 0.0]
#: facing north: body x (forward) along ENU y, a +90 deg turn about z
FACING_NORTH = [math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)]


def _payload(**changes) -> bytes:
    data = {"schema": "safeland/mocap_pose", "version": 1, "body": "uav1", "t": 3.5,
            "position_enu_m": [1.0, 2.0, 0.5], "q_enu_flu": IDENTITY, "velocity_enu_mps": [0.1, 0.0, 0.0]}
    data.update(changes)
    return json.dumps({k: v for k, v in data.items() if v is not None}).encode()


# ------------------------------------------------------------------ key space
def test_pose_keys_name_their_body_and_nothing_else_is_a_pose_key():
    assert pose_key("uav1") == "safeland/@v1/mocap/uav1/pose"
    assert body_of_key("safeland/@v1/mocap/uav1/pose") == "uav1"
    for key in ("safeland/@v1/mocap/uav1/twist", "safeland/@v1/ugv/1/state", "safeland/@v1/mocap/a/b/pose",
                "x/safeland/@v1/mocap/uav1/pose", "safeland/@v1/mocap/uav$1/pose"):
        assert body_of_key(key) is None, key


def test_a_pose_round_trips_through_its_payload():
    q = np.array(FACING_NORTH)
    pose = decode_pose(encode_pose("uav2", 7.25, [1.0, -2.0, 0.3], q, [0.5, 0.0, -0.1]), "uav2", arrived=9.0)
    assert pose.body == "uav2" and pose.t == 7.25 and pose.arrived == 9.0
    np.testing.assert_allclose(pose.position, [1.0, -2.0, 0.3])
    np.testing.assert_allclose(pose.q_enu_flu, q, atol=1e-8)
    np.testing.assert_allclose(pose.velocity, [0.5, 0.0, -0.1])
    assert decode_pose(encode_pose("uav2", 1.0, [0, 0, 0], IDENTITY)).velocity is None


@pytest.mark.parametrize("payload, reason", [
    (b"\xff{not json", "not JSON"),
    (b"[1, 2]", "unknown schema"),
    (_payload(schema="safeland/ugv_state"), "unknown schema"),
    (_payload(version=2), "unknown schema"),
    (_payload(body="uav2"), "on the key of"),
    (_payload(body="uav/1"), "bad body name"),
    (_payload(position_enu_m=[1.0, 2.0]), "bad field"),
    (_payload(position_enu_m=[1.0, "2", 0.0]), "bad field"),
    (_payload(position_enu_m=[1.0, True, 0.0]), "bad field"),
    (_payload(t="soon"), "bad field"),
    (_payload(t=None), "bad field"),
    (_payload(q_enu_flu=[1.0, 0.0, 0.0]), "bad field"),
    (_payload(q_enu_flu=[0.5, 0.0, 0.0, 0.0]), "quaternion norm"),
    (_payload(velocity_enu_mps=[0.0, 0.0]), "bad field"),
    (b'{"schema": "safeland/mocap_pose", "version": 1, "body": "uav1", "t": 1, "position_enu_m": [NaN, 0, 0],'
     b' "q_enu_flu": [1, 0, 0, 0]}', "non-finite"),
    (b'{"schema": "safeland/mocap_pose", "version": 1, "body": "uav1", "t": Infinity, "position_enu_m": [0, 0, 0],'
     b' "q_enu_flu": [1, 0, 0, 0]}', "non-finite"),
])
def test_malformed_payloads_are_rejected_with_their_reason(payload, reason):
    with pytest.raises(RejectedPose, match=reason):
        decode_pose(payload, "uav1")


def test_the_source_counts_what_it_drops_by_reason_and_keeps_the_newest_valid_pose():
    poses = MocapPoses(["uav1"])
    key = pose_key("uav1")
    assert poses.take(key, _payload(t=2.0), arrived=0.1) is not None
    assert poses.take(key, b"garbage", arrived=0.2) is None
    assert poses.take(pose_key("uav9"), _payload(body="uav9"), arrived=0.3) is None
    assert poses.take(key, _payload(t=1.0), arrived=0.4) is None  # older than the one taken
    assert poses.take(key, _payload(q_enu_flu=[2.0, 0.0, 0.0, 0.0], t=5.0), arrived=0.5) is None
    assert poses.received == 1 and poses.rejected == 4
    assert poses.rejections == {"not JSON": 1, "not a configured body": 1, "not newer than the last pose": 1,
                                "quaternion norm 2.0000, not 1": 1}
    assert poses.latest("uav1").t == 2.0 and poses.latest("uav1").arrived == 0.1


def test_a_restarted_sender_is_heard_again_once_its_old_stream_has_been_silent_for_a_second():
    """A motion-capture bridge (or the simulator) that restarts sends from a clock started over."""
    poses = MocapPoses(["uav1"])
    key = pose_key("uav1")
    assert poses.take(key, _payload(t=100.0), arrived=10.0) is not None
    assert poses.take(key, _payload(t=0.5), arrived=10.5) is None  # half a second later: a stray old pose
    assert poses.take(key, _payload(t=0.9), arrived=10.0 + SENDER_RESTART_S + 0.1) is not None
    assert poses.latest("uav1").t == 0.9


# ------------------------------------------------------------------ frames and ODOMETRY
def test_attitude_conversions_are_inverse_and_match_mavlinks_yaw():
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = rng.standard_normal(4)
        q /= np.linalg.norm(q)
        q = q if q[0] >= 0 else -q
        np.testing.assert_allclose(quaternion_ned_frd_to_enu_flu(quaternion_enu_flu_to_ned_frd(q)), q, atol=1e-12)
    # facing east in ENU (identity) is a yaw of +90 deg in NED; facing north is yaw 0
    yaw = lambda q: math.degrees(math.atan2(2 * (q[0] * q[3] + q[1] * q[2]), 1 - 2 * (q[2] ** 2 + q[3] ** 2)))
    assert yaw(quaternion_enu_flu_to_ned_frd(IDENTITY)) == pytest.approx(90.0)
    assert yaw(quaternion_enu_flu_to_ned_frd(FACING_NORTH)) == pytest.approx(0.0, abs=1e-9)


def _decoded_odometry(pose: MocapPose):
    sender = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
    frame = sender.odometry_encode(*odometry_fields(pose)).pack(sender)
    receiver = mavlink.MAVLink(None)
    msg = receiver.parse_char(frame)
    assert msg is not None and msg.get_type() == "ODOMETRY"
    return msg


def test_odometry_carries_the_pose_as_px4s_external_vision_recipe_says():
    pose = MocapPose("uav1", np.array([1.0, 2.0, 0.5]), np.array(FACING_NORTH), np.array([0.0, 1.0, 0.2]), 3.0)
    msg = _decoded_odometry(pose)
    assert msg.time_usec == 0  # PX4 stamps it on receipt
    assert msg.frame_id == mavlink.MAV_FRAME_LOCAL_NED and msg.child_frame_id == mavlink.MAV_FRAME_BODY_FRD
    assert (msg.x, msg.y, msg.z) == pytest.approx((2.0, 1.0, -0.5))  # world ENU -> NED, no origin shift
    np.testing.assert_allclose(msg.q, [1.0, 0.0, 0.0, 0.0], atol=1e-6)  # facing north: NED yaw 0
    # flying forward (north) at 1 m/s and climbing 0.2 m/s: body FRD (1, 0, -0.2)
    assert (msg.vx, msg.vy, msg.vz) == pytest.approx((1.0, 0.0, -0.2), abs=1e-6)
    assert all(math.isnan(v) for v in (msg.rollspeed, msg.pitchspeed, msg.yawspeed))
    diagonal = [msg.pose_covariance[k] for k in (0, 6, 11, 15, 18, 20)]
    assert diagonal == pytest.approx([1e-4] * 6) and sum(msg.pose_covariance) == pytest.approx(6e-4)
    assert [msg.velocity_covariance[k] for k in (0, 6, 11)] == pytest.approx([1e-4] * 3)
    assert msg.estimator_type == mavlink.MAV_ESTIMATOR_TYPE_VISION and msg.quality == 100


def test_odometry_body_velocity_follows_the_heading():
    # facing east (identity), moving north: to the body's left, FRD y negative
    msg = _decoded_odometry(MocapPose("uav1", np.zeros(3), np.array(IDENTITY), np.array([0.0, 1.0, 0.0]), 1.0))
    assert (msg.vx, msg.vy, msg.vz) == pytest.approx((0.0, -1.0, 0.0), abs=1e-6)
    r = quaternion_to_matrix(msg.q)
    np.testing.assert_allclose(r @ [msg.vx, msg.vy, msg.vz], [1.0, 0.0, 0.0], atol=1e-6)  # back in NED: north


def test_odometry_without_a_velocity_says_unknown():
    msg = _decoded_odometry(MocapPose("uav1", np.zeros(3), np.array(IDENTITY), None, 1.0))
    assert all(math.isnan(v) for v in (msg.vx, msg.vy, msg.vz)) and math.isnan(msg.velocity_covariance[0])


def test_the_mavlink_link_reads_local_position_in_the_world_frame_and_sends_odometry_over_udp():
    ports = distinct_free_ports(3)
    port = ports[0]
    config = load_config(config_file("scenario2"), [f"uavs.{k}.mavlink.url=udpin:127.0.0.1:{p}"
                                                    for k, p in enumerate(ports)])
    link = MavlinkUavLink(config)
    vehicle_socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle_socket.bind(("127.0.0.1", 0))
    vehicle_socket.settimeout(GENEROUS_S)
    try:
        vehicle = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        vehicle_socket.sendto(vehicle.local_position_ned_encode(10, 4.0, 3.0, -1.0, 0.5, 0.0, 0.0).pack(vehicle),
                              ("127.0.0.1", port))
        assert wait_until(lambda: link.poll(0.1) or link.state(1).position is not None)
        # an external_vision UAV's LOCAL_POSITION_NED is world NED: origin zero
        np.testing.assert_allclose(link.state(1).position, [3.0, 4.0, 1.0])
        np.testing.assert_allclose(link.state(1).velocity, [0.0, 0.5, 0.0])
        link.send_odometry(1, MocapPose("uav1", np.array([3.0, 4.0, 1.0]), np.array(IDENTITY), None, 1.0), 0.2)
        messages = mavlink.MAVLink(None).parse_buffer(vehicle_socket.recv(4096))
        assert [m.get_type() for m in messages] == ["ODOMETRY"]
        assert (messages[0].x, messages[0].y, messages[0].z) == pytest.approx((4.0, 3.0, -1.0))
        assert messages[0].get_srcSystem() == config.mavlink.system_id
    finally:
        link.close()
        vehicle_socket.close()


# ------------------------------------------------------------------ config
def test_bodies_default_to_uav_id_and_must_be_distinct():
    config = load_config(config_file("scenario2"), ["uavs.1.mocap_body=drone_b"])
    assert [u.body for u in config.uavs] == ["uav1", "drone_b", "uav3"]
    with pytest.raises(ConfigError, match="already UAV 1"):
        load_config(config_file("scenario2"), ["uavs.1.mocap_body=uav1"])
    with pytest.raises(ConfigError, match="mocap_body"):
        load_config(config_file("scenario2"), ["uavs.1.mocap_body=a/b"])
    with pytest.raises(ConfigError, match="local_origin_enu"):
        load_config(config_file("scenario2"), ["uavs.1.mavlink.local_origin_enu=[0,0,0]"])


# ------------------------------------------------------------------ the relay
class _Source(MocapPoses):
    """Poses handed in by the test (no Zenoh)."""

    def __init__(self, bodies):
        super().__init__(bodies)
        self.inbox = []

    def poll(self, now):
        for key, payload, arrived in self.inbox:
            self.take(key, payload, arrived)
        self.inbox.clear()


def _relay(*overrides):
    config = load_config(config_file("scenario2"), list(overrides))
    fleet = MockFleet(config)
    source = _Source([u.body for u in config.external_vision_uavs()])
    return config, fleet, source, MocapRelay(config, source, fleet)


def _put(source, body, t, arrived):
    source.inbox.append((pose_key(body), _payload(body=body, t=t), arrived))


def test_each_fresh_pose_is_relayed_once_to_its_uav():
    _, fleet, source, relay = _relay()
    _put(source, "uav1", t=1.0, arrived=0.00)
    _put(source, "uav2", t=1.0, arrived=0.00)
    relay.relay(0.01)
    relay.relay(0.05)  # nothing new
    assert [(uav, pose.body) for _, uav, pose in fleet.odometry] == [(1, "uav1"), (2, "uav2")]
    _put(source, "uav1", t=1.02, arrived=0.06)
    relay.relay(0.07)
    assert [uav for _, uav, _ in fleet.odometry] == [1, 2, 1] and relay.relayed == {1: 2, 2: 1, 3: 0}


def test_the_relay_rate_is_capped_at_relay_hz():
    _, fleet, source, relay = _relay("mocap.relay_hz=10")
    for k in range(20):  # 200 Hz of poses for 0.1 s
        _put(source, "uav1", t=k * 0.005, arrived=k * 0.005)
        relay.relay(k * 0.005)
    assert relay.relayed[1] == 2  # at 0.0 and at 0.08 (0.8 of the 0.1 s period)


def test_a_stale_pose_is_never_relayed_and_the_episode_is_counted_and_logged(caplog):
    _, fleet, source, relay = _relay("mocap.timeout_s=0.1")
    _put(source, "uav1", t=1.0, arrived=0.0)
    relay.relay(0.0)
    _put(source, "uav1", t=1.05, arrived=0.02)  # arrives, but is taken in too late to be fresh
    with caplog.at_level(logging.INFO, logger="gcs.supervisor.mocap_relay"):
        relay.relay(0.5)
        relay.relay(0.6)
        assert [uav for _, uav, _ in fleet.odometry] == [1]
        assert relay.stale_episodes[1] == 1 and relay.stale_seconds(1) == pytest.approx(0.58)
        stale = [r for r in caplog.records if "stale" in r.getMessage()]
        assert len(stale) == 1 and stale[0].levelno == logging.WARNING and "'uav1'" in stale[0].getMessage()
        _put(source, "uav1", t=1.7, arrived=0.7)
        relay.relay(0.71)
        assert [uav for _, uav, _ in fleet.odometry] == [1, 1]
        assert any("back after" in r.getMessage() for r in caplog.records)
    assert relay.stale_episodes[1] == 1 and relay.stale_s[1] == pytest.approx(0.69)
    counts = relay.counts()
    assert counts["stale_episodes"]["1"] == 1 and counts["never_seen"] == [2, 3]


def test_the_supervisor_relays_motion_capture_to_external_vision_uavs_only():
    config = parse_config({
        "ugvs": [{"id": 1, "start": [0.0, 0.0, 0.1]}, {"id": 2, "start": [3.0, 0.0, 0.1]}],
        "uavs": [{"id": 1, "target_ugv": 1, "start": [0.0, 2.0, 0.0], "positioning": "external_vision"},
                 {"id": 2, "target_ugv": 2, "start": [3.0, 2.0, 0.0], "positioning": "gps"}]}, "<test>")
    fleet = MockFleet(config)
    source = _Source(["uav1"])
    supervisor = Supervisor(config, fleet, fleet, mocap=MocapRelay(config, source, fleet))
    for k in range(10):
        _put(source, "uav1", t=k * 0.02, arrived=k * 0.02)
        supervisor.tick(k * 0.02)
    assert {uav for _, uav, _ in fleet.odometry} == {1} and len(fleet.odometry) == 10
    assert supervisor.input_counts()["mocap"]["relayed"] == {"1": 10}


def test_an_estimate_far_from_motion_capture_is_that_uncertain_and_refused_at_preflight(caplog):
    config = load_config(config_file("scenario2"))
    fleet = MockFleet(config)
    fleet.estimate_offset[0] = [0.0, 0.0, 488.0]  # an origin reset moved UAV 1's local frame
    source = _Source([u.body for u in config.external_vision_uavs()])
    supervisor = Supervisor(config, fleet, fleet, mocap=MocapRelay(config, source, fleet))
    with caplog.at_level(logging.WARNING, logger="gcs.supervisor.mocap_relay"):
        for step in range(int(40.0 / 0.02)):
            now = step * 0.02
            supervisor.tick(now)
            for k, uav in enumerate(config.uavs):  # motion capture sees the mock's true positions
                source.inbox.append((pose_key(uav.body), encode_pose(uav.body, now, fleet.position[k], IDENTITY), now))
            if supervisor.missions[0].phase.value == "failed":
                break
    assert supervisor.uncertainty[0] == pytest.approx(488.0, abs=0.1)
    assert supervisor.uncertainty[1] < 0.2
    assert supervisor.missions[0].phase.value == "failed" and "uncertainty" in supervisor.missions[0].reason
    assert any("488" in r.getMessage() and "UAV 1" in r.getMessage() for r in caplog.records)


def test_the_mavsdk_link_is_refused_for_external_vision_uavs():
    from gcs.supervisor.main import mocap_link_problem

    config = load_config(config_file("scenario2"), ["supervisor.link=mavsdk"])
    assert "external_vision UAVs [1, 2, 3]" in mocap_link_problem(config)
    gps = load_config(config_file("scenario2"), ["supervisor.link=mavsdk"] + [f"uavs.{k}.positioning=gps" for k in range(3)])
    assert mocap_link_problem(gps) is None
    assert mocap_link_problem(load_config(config_file("scenario2"))) is None
