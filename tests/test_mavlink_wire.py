"""The supervisor's own MAVLink framing agrees with pymavlink byte for byte."""
import os

os.environ.setdefault("MAVLINK20", "1")

from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from gcs.links.mavlink_wire import FrameEncoder, split_datagram, unpack, x25_crc

SECRET = bytes(range(32))
SETPOINT = FrameEncoder(mavlink.MAVLink_set_position_target_local_ned_message)


def _mav(system=255, component=190, secret=None):
    mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
    if secret is not None:
        mav.signing.secret_key = secret
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = 123456789
        mav.signing.link_id = 2
    return mav


def _vehicle_frames():
    uav = _mav(1, 1)
    return [uav.heartbeat_encode(2, 12, 29, 0x03040000, 3).pack(uav),
            uav.global_position_int_encode(1000, 473977420, 85455940, 488100, 100, 10, -20, 30, 0).pack(uav),
            uav.timesync_encode(5, 6).pack(uav), uav.command_ack_encode(176, 0).pack(uav),
            uav.statustext_encode(4, b"hello").pack(uav)]


@given(st.binary(max_size=300))
def test_crc_is_pymavlinks(data):
    assert x25_crc(data) == mavlink.x25crc(data).crc


@settings(max_examples=50)
@given(st.integers(0, 2**32 - 1), st.lists(st.floats(-10, 10, width=32), min_size=5, max_size=5), st.booleans())
def test_setpoint_frames_are_pymavlinks_signed_or_not(boot_ms, values, signed):
    ours, theirs = _mav(secret=SECRET if signed else None), _mav(secret=SECRET if signed else None)
    vn, ve, vd, yaw, yaw_rate = values
    for _ in range(3):
        frame = SETPOINT.encode(ours, boot_ms, 0.0, 0.0, 0.0, vn, ve, vd, 0.0, 0.0, 0.0, yaw, yaw_rate, 2503, 1, 1, 1)
        reference = theirs.set_position_target_local_ned_encode(boot_ms, 1, 1, 1, 2503, 0.0, 0.0, 0.0, vn, ve, vd,
                                                                0.0, 0.0, 0.0, yaw, yaw_rate).pack(theirs)
        theirs.seq = (theirs.seq + 1) % 256  # what mav.send does after packing
        assert frame == bytes(reference)
    assert (ours.seq, ours.signing.timestamp) == (theirs.seq, theirs.signing.timestamp)


def test_a_datagram_splits_into_checked_frames_with_messages_only_where_asked():
    frames = _vehicle_frames()
    packets, bad = split_datagram(b"".join(frames), _mav(), frozenset((0, 77)))
    assert bad == 0
    assert [p.raw for p in packets] == frames
    assert [(p.msgid, p.system, p.component) for p in packets] == [(0, 1, 1), (33, 1, 1), (111, 1, 1), (77, 1, 1),
                                                                 (253, 1, 1)]
    assert [p.message.get_type() if p.message else None for p in packets] == [
        "HEARTBEAT", None, None, "COMMAND_ACK", None]
    fields = unpack(packets[1], mavlink.MAVLink_global_position_int_message.unpacker)
    assert fields == (1000, 473977420, 85455940, 488100, 100, 10, -20, 30, 0)


def test_garbage_bad_crcs_and_truncated_frames_are_counted_and_skipped():
    heartbeat, position = _vehicle_frames()[:2]
    corrupted = bytearray(position)
    corrupted[12] ^= 0x01
    packets, bad = split_datagram(b"junk" + bytes(corrupted) + heartbeat + position[:-3], _mav(), frozenset())
    assert [p.raw for p in packets] == [heartbeat]
    assert bad == 3


def test_with_signing_only_signed_frames_of_the_key_pass():
    signed = _mav(1, 1, SECRET)
    good = signed.heartbeat_encode(2, 12, 29, 0, 3).pack(signed)
    unsigned = _vehicle_frames()[0]
    stranger = _mav(1, 1, bytes(32))
    stranger.signing.timestamp += 10  # newer than the good frame's: only its signature is wrong
    forged = stranger.heartbeat_encode(2, 12, 29, 0, 3).pack(stranger)
    receiver = _mav(secret=SECRET)
    packets, bad = split_datagram(good + unsigned + forged, receiver, frozenset())
    assert [p.raw for p in packets] == [good] and bad == 2
    assert packets[0].message.get_type() == "HEARTBEAT"
