"""The MAVLink link reads telemetry between ticks (``wait``) and stamps it at the next poll; heartbeats are spread."""
import os
import selectors
import socket
import time

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from gcs.config import load_config
from gcs.links.mavlink import HEARTBEAT_PERIOD_S, MavlinkUavLink
from gcs.logs.tlog import TlogWriter, read_tlog
from gcs.loopback import distinct_free_ports
from support.paths import config_file
from support.waiting import GENEROUS_S


def _config(urls):
    """Scenario 1 with GPS positioning (positions from GLOBAL_POSITION_INT) on the given links."""
    return load_config(config_file("scenario1"), [f"uavs.{k}.mavlink.url={url}" for k, url in enumerate(urls)]
                       + [f"uavs.{k}.positioning=gps" for k in range(3)])


def _wait_for(link, predicate, seconds=GENEROUS_S):
    deadline = time.monotonic() + seconds
    while not predicate() and time.monotonic() < deadline:
        link.wait(0.01)


def test_telemetry_read_between_ticks_is_logged_at_once_and_stamped_by_the_next_poll(tmp_path):
    ports = distinct_free_ports(3)
    port = ports[0]
    tlog = TlogWriter(tmp_path / "flight.tlog")
    link = MavlinkUavLink(_config([f"udpin:127.0.0.1:{p}" for p in ports]), tlog=tlog)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    frames = [mav.heartbeat_encode(2, 12, 29 | 128, 0x00060000, 4).pack(mav),
              mav.global_position_int_encode(1000, 473977420, 85455940, 488100, 100, 10, -20, 30, 0).pack(mav),
              mav.timesync_encode(1, int(4.0e9)).pack(mav)]
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for frame in frames:
            sender.sendto(frame, ("127.0.0.1", port))
        _wait_for(link, lambda: link.received == len(frames))
        state = link.state(1)
        assert link.received == len(frames)
        assert state.position is None and not state.armed and not state.round_trips, "nothing stamped before a poll"
        tlog.flush()
        assert len(list(read_tlog(tmp_path / "flight.tlog"))) == len(frames), "received frames are logged when read"
        link.poll(4.25)
        assert state.position_time == 4.25 and state.heartbeat_time == 4.25
        assert np.isfinite(state.position).all() and state.armed and state.mode == "OFFBOARD"
        assert list(state.round_trips) == [0.25], "the round trip ends at the poll that takes the answer in"
    finally:
        sender.close()
        link.close()
        tlog.close()


def test_each_vehicle_gets_one_heartbeat_a_period_on_its_own_phase():
    receivers = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(3)]
    watch = selectors.DefaultSelector()
    for k, receiver in enumerate(receivers):
        receiver.bind(("127.0.0.1", 0))
        receiver.setblocking(False)
        watch.register(receiver, selectors.EVENT_READ, k)
    link = MavlinkUavLink(_config([f"udpout:127.0.0.1:{r.getsockname()[1]}" for r in receivers]))
    parser = mavlink.MAVLink(None)
    try:
        per_poll, per_vehicle = [], [0, 0, 0]
        for tick in range(100):  # two periods at 50 Hz
            sent_before = link.sent
            link.poll(tick * 0.02)
            link.after_setpoints(tick * 0.02)
            vehicles, expected, deadline = set(), link.sent - sent_before, time.monotonic() + GENEROUS_S
            while expected and time.monotonic() < deadline:  # every datagram this tick sent, however long they take
                for key, _ in watch.select(deadline - time.monotonic()):
                    datagram = receivers[key.data].recv(2048)
                    expected -= 1
                    if parser.decode(bytearray(datagram)).get_type() == "HEARTBEAT":
                        per_vehicle[key.data] += 1
                        vehicles.add(key.data)
            assert expected == 0, f"tick {tick}: {expected} datagrams never arrived"
            per_poll.append(len(vehicles))
        assert per_vehicle == [round(2.0 / HEARTBEAT_PERIOD_S)] * 3
        assert max(per_poll) == 1, "no poll sends more than one vehicle's heartbeat"
    finally:
        link.close()
        watch.close()
        for receiver in receivers:
            receiver.close()


def test_polls_send_nothing_and_setpoints_are_logged_after_the_tick_in_time_order(tmp_path):
    """The latency path (poll, setpoints) sends only the setpoints; heartbeats, TIMESYNC requests
    and the setpoints' tlog records come with ``after_setpoints``, the records stamped when sent."""
    receiver = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    receiver.bind(("127.0.0.1", 0))
    receiver.settimeout(GENEROUS_S)
    tlog = TlogWriter(tmp_path / "flight.tlog")
    link = MavlinkUavLink(_config([f"udpout:127.0.0.1:{receiver.getsockname()[1]}"] +
                                  [f"udpin:127.0.0.1:{p}" for p in distinct_free_ports(2)]), tlog=tlog)
    parser = mavlink.MAVLink(None)
    try:
        link.poll(0.0)
        before = time.time()
        link.send_velocity(1, np.array([1.0, 0.0, 0.0]), 0.0, 0.0)
        link.send_velocity(1, np.array([2.0, 0.0, 0.0]), 0.0, 0.0)
        tlog.flush()
        assert not list(read_tlog(tmp_path / "flight.tlog")), "setpoint records wait for after_setpoints"
        on_wire = [parser.decode(bytearray(receiver.recv(2048))).get_type() for _ in range(2)]
        assert on_wire == ["SET_POSITION_TARGET_LOCAL_NED"] * 2, "the poll sent nothing before the setpoints"
        link.after_setpoints(0.0)
        tlog.flush()
        records = list(read_tlog(tmp_path / "flight.tlog"))
        assert [msg.get_type() for _, msg in records] == ["SET_POSITION_TARGET_LOCAL_NED"] * 2 + ["HEARTBEAT", "TIMESYNC"]
        stamps = [stamp for stamp, _ in records]
        assert stamps == sorted(stamps) and stamps[0] >= before - 1e-6
        assert [(msg.vx, msg.vy) for _, msg in records[:2]] == [(0.0, 1.0), (0.0, 2.0)], "east is NED y"
    finally:
        link.close()
        tlog.close()
        receiver.close()
