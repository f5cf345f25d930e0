"""MAVLink 2 signing on the supervisor's link: strangers are dropped and counted, timestamps persist."""
import os
import socket
import time

os.environ.setdefault("MAVLINK20", "1")

import pytest
from pymavlink import mavutil

from gcs.config import load_config
from gcs.links.mavlink import MavlinkUavLink
from gcs.config import SigningKey, SigningKeyError
from gcs.loopback import distinct_free_ports
from support.paths import config_file
from support.waiting import wait_until

SECRET = bytes(range(32))


def _link(tmp_path):
    key_file = tmp_path / "key.hex"
    key_file.write_text(SECRET.hex())
    ports = distinct_free_ports(3)
    config = load_config(config_file("scenario1"),
                         [f"uavs.{k}.mavlink.url=udpin:127.0.0.1:{p}" for k, p in enumerate(ports)])
    return MavlinkUavLink(config, signing=SigningKey.load(key_file)), ports[0], key_file


def _vehicle(port, secret=None):
    vehicle = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
    if secret is not None:
        vehicle.setup_signing(secret, sign_outgoing=True)
    return vehicle


def _poll_until(link, predicate) -> bool:
    """Poll the link until ``predicate()``; False after a generous timeout."""
    return wait_until(lambda: link.poll(time.monotonic()) or predicate(), period_s=0.01)


def test_unsigned_and_wrongly_signed_frames_are_dropped_and_counted(tmp_path):
    link, port, _ = _link(tmp_path)
    try:
        for stranger in (_vehicle(port), _vehicle(port, bytes(32))):
            for _ in range(5):
                stranger.mav.heartbeat_send(2, 12, 29 | 128, 0x00060000, 4)
        state = link.state(1)
        assert _poll_until(link, lambda: state.dropped >= 10), state.dropped
        assert state.heartbeat_time == float("-inf") and not state.armed
        friend = _vehicle(port, SECRET)
        friend.mav.heartbeat_send(2, 12, 29, 0x03040000, 3)
        assert _poll_until(link, lambda: state.heartbeat_time > 0)
        assert state.mode == "AUTO.LOITER" and state.dropped == 10
    finally:
        link.close()


def test_signing_timestamps_persist_across_restarts(tmp_path):
    link, _, key_file = _link(tmp_path)
    link.send_velocity(1, [0.0, 0.0, 0.0], 0.0, 0.0)
    used = max(c.mav.signing.timestamp for c in link._connections.values())
    link.close()
    key = SigningKey.load(key_file)
    assert int(key.timestamp_file.read_text()) >= used
    key.timestamp_file.write_text(str(used + 10**12))  # as if a clock had run far ahead before
    assert key.initial_timestamp() == used + 10**12 + 1


def test_bad_key_files_are_refused_with_the_file_name(tmp_path):
    bad = tmp_path / "short.key"
    bad.write_bytes(b"123")
    with pytest.raises(SigningKeyError, match="short.key"):
        SigningKey.load(bad)


@pytest.mark.slow
def test_a_rogue_sender_without_the_key_cannot_command_a_signed_simulator(tmp_path):
    from support.live import loopback_config, start_sim, stop

    key_file = tmp_path / "key.hex"
    key_file.write_text(SECRET.hex())
    config_path = loopback_config(tmp_path)
    config = load_config(config_path)
    config_path.write_text(config_path.read_text() + f"mavlink:\n  signing:\n    key_file: {key_file}\n")
    port = int(config.uavs[0].mavlink.url.rsplit(":", 1)[1])
    sim = start_sim(config_path, tmp_path / "sim.out", tmp_path / "sim.err", 2.0)
    try:
        rogue = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=66, source_component=1)
        rogue.wait_heartbeat(timeout=5)  # it hears the vehicle (signed frames still parse without a key)
        for _ in range(10):
            rogue.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)  # arm
            rogue.mav.command_long_send(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0)  # OFFBOARD
            rogue.mav.set_position_target_local_ned_send(0, 1, 1, 1, 3527, 0, 0, 0, 0, 0, -1.0, 0, 0, 0, 0, 0)
            time.sleep(0.05)
        deadline, acks = time.monotonic() + 1.0, []
        while time.monotonic() < deadline:
            msg = rogue.recv_match(type=["COMMAND_ACK"], blocking=True, timeout=0.2)
            if msg is not None:
                acks.append(msg)
        assert not acks, "the simulator answered a stranger"
        heartbeat = rogue.recv_match(type="HEARTBEAT", blocking=True, timeout=3)
        assert heartbeat is not None and not heartbeat.base_mode & 128
        assert heartbeat.custom_mode == 0x03040000, "mode changed by a stranger"
        rogue.close()
    finally:
        stop(sim)
    out = (tmp_path / "sim.out").read_text()
    dropped = [int(line.split("dropped ")[1].split()[0]) for line in out.splitlines() if line.startswith("UAV sysid 1:")
               and "dropped" in line]
    assert dropped and dropped[0] >= 30
