"""MavsdkUavLink against ``safeland sim`` on loopback: the same VehicleState and ACKs as the pymavlink link.

One UAV at world ENU (3, -2, 0) (so a swapped east/north or a relative altitude would show):
its heartbeat and position arrive through MAVSDK in the world frame, the mode reads
AUTO.LOITER; OFFBOARD and arming are ACCEPTED and an upward setpoint makes it climb, in OFFBOARD
still after a 0.8 s stall of the loop (MAVSDK's own 20 Hz resend covers it); a plain
disarm in the air is refused (DENIED: MAVSDK folds PX4's TEMPORARILY_REJECTED into it); once
setpoints stop, the link ends MAVSDK's own resend and PX4 holds; the forced disarm goes out as
a real COMMAND_LONG and is ACCEPTED; close() is idempotent and stops the discovery thread.
The simulator runs at 2x; every wait is on the event, with a generous timeout.
"""
from __future__ import annotations

import socket
import time

import numpy as np
import pytest
import yaml

from gcs.config import load_config
from gcs.links.base import CMD_ARM_DISARM, CMD_DO_SET_MODE, FORCE_DISARM
from gcs.links.mavsdk import MavsdkUavLink
from support.sim import free_port, start_sim, stop_sim
from support.waiting import GENEROUS_S

SPEED = 2.0
START_ENU = [3.0, -2.0, 0.0]


def _wait(link: MavsdkUavLink, clock, predicate, timeout_s: float, setpoint: np.ndarray | None = None) -> bool:
    """Poll the link at 50 Hz (streaming ``setpoint`` if given) until ``predicate()``; False after ``timeout_s``."""
    deadline = clock() + timeout_s
    while clock() < deadline:
        now = clock()
        link.poll(now)
        if setpoint is not None:
            link.send_velocity(1, setpoint, 0.0, now)
        if predicate():
            return True
        time.sleep(0.02)
    return False


@pytest.mark.slow
def test_mavsdk_link_reads_state_commands_offboard_arm_and_climbs(tmp_path):
    port = free_port()
    data = {"name": "mavsdk-link", "zenoh": {"listen": [f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"]},
            "ugvs": [{"id": 1, "start": [0.0, 10.0, 0.1]}],
            "uavs": [{"id": 1, "target_ugv": 1, "start": START_ENU, "mavlink": {"url": f"udpin:127.0.0.1:{port}"}}]}
    path = tmp_path / "scenario.yaml"
    path.write_text(yaml.safe_dump(data))
    proc = start_sim(path, "--only", "uavs", "--speed", str(SPEED))
    origin = time.monotonic()
    clock = lambda: time.monotonic() - origin
    link = MavsdkUavLink(load_config(path))
    state = link.state(1)
    zero, up = np.zeros(3), np.array([0.0, 0.0, 1.0])
    try:
        assert _wait(link, clock, lambda: state.position is not None and clock() - state.heartbeat_time < 1.0, GENEROUS_S)
        assert state.mode == "AUTO.LOITER" and not state.armed and state.landed_state == 1
        assert state.system_status == 3
        np.testing.assert_allclose(state.position, START_ENU, atol=0.05)
        assert state.position_age(clock()) < 0.2

        _wait(link, clock, lambda: False, 0.5, zero)
        sent = clock()
        link.send_command(1, CMD_DO_SET_MODE, (1.0, 6.0, 0.0), sent)
        assert _wait(link, clock, lambda: state.mode == "OFFBOARD", GENEROUS_S, zero)
        assert _wait(link, clock, lambda: state.ack_since(CMD_DO_SET_MODE, sent) is not None, GENEROUS_S, zero)
        assert state.ack_since(CMD_DO_SET_MODE, sent).result == 0
        sent = clock()
        link.send_command(1, CMD_ARM_DISARM, (1.0,), sent)
        assert _wait(link, clock, lambda: state.armed, GENEROUS_S, zero)
        assert _wait(link, clock, lambda: state.ack_since(CMD_ARM_DISARM, sent) is not None, GENEROUS_S, zero)
        assert state.ack_since(CMD_ARM_DISARM, sent).result == 0

        time.sleep(0.8)  # one stall of the loop: MAVSDK's own resend covers it, the link must not stop that
        assert _wait(link, clock, lambda: state.position[2] > START_ENU[2] + 1.0, GENEROUS_S, up), state.position
        assert state.velocity[2] > 0.3 and np.hypot(*(state.position[:2] - START_ENU[:2])) < 0.3
        assert state.mode == "OFFBOARD"

        sent = clock()
        link.send_command(1, CMD_ARM_DISARM, (0.0,), sent)
        assert _wait(link, clock, lambda: state.ack_since(CMD_ARM_DISARM, sent) is not None, GENEROUS_S, zero)
        assert state.ack_since(CMD_ARM_DISARM, sent).result == 2 and state.armed

        assert _wait(link, clock, lambda: state.mode == "AUTO.LOITER", GENEROUS_S)
        sent = clock()
        link.send_command(1, CMD_ARM_DISARM, (0.0, FORCE_DISARM), sent)
        assert _wait(link, clock, lambda: not state.armed, GENEROUS_S)
        assert state.ack_since(CMD_ARM_DISARM, sent).result == 0
    finally:
        link.close()
        link.close()
        assert stop_sim(proc) == 0
    assert not link._discovery.is_alive()
