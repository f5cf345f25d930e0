"""MAVProxy, as a non-interactive subprocess, sees a simulated UAV and names its PX4 mode."""
from __future__ import annotations

import selectors
import subprocess
import sys
import time
from pathlib import Path

import pytest

from support.sim import free_port, scenario, start_sim, stop_sim, write_config
from support.waiting import GENEROUS_S

MAVPROXY = str(Path(sys.executable).with_name("mavproxy.py"))
EXPECTED = ("Detected vehicle 1:1 on link 0", "Mode LOITER")  # MAVProxy's name for PX4's AUTO.LOITER


def _read_until_seen(proc: subprocess.Popen, wanted: tuple[str, ...], timeout_s: float) -> str:
    """What ``proc`` printed until every line of ``wanted`` showed up, or ``timeout_s`` passed."""
    out, deadline = "", time.monotonic() + timeout_s
    with selectors.DefaultSelector() as watch:
        watch.register(proc.stdout, selectors.EVENT_READ)
        while not all(w in out for w in wanted) and time.monotonic() < deadline:
            if watch.select(deadline - time.monotonic()):
                chunk = proc.stdout.read1(4096).decode(errors="replace")
                if not chunk:
                    break
                out += chunk
    return out


@pytest.mark.slow
def test_mavproxy_detects_the_vehicle_and_its_px4_mode(tmp_path):
    port = free_port()
    proc = start_sim(write_config(tmp_path, scenario(1, [port])), "--only", "uavs")
    try:
        mavproxy = subprocess.Popen([MAVPROXY, f"--master=udpin:127.0.0.1:{port}", "--non-interactive", "--daemon",
                                     f"--state-basedir={tmp_path}"], stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                    stderr=subprocess.STDOUT)
        try:
            out = _read_until_seen(mavproxy, EXPECTED, GENEROUS_S)
        finally:  # MAVProxy runs until stopped
            mavproxy.terminate()
            try:
                mavproxy.wait(10)
            except subprocess.TimeoutExpired:
                mavproxy.kill()
                mavproxy.wait(10)
    finally:
        assert stop_sim(proc) == 0
    assert EXPECTED[0] in out, out
    assert EXPECTED[1] in out, out
