"""MAVProxy, as a non-interactive subprocess, sees a simulated UAV and names its PX4 mode."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from test_sim_support import free_port, scenario, start_sim, stop_sim, write_config

MAVPROXY = str(Path(sys.executable).with_name("mavproxy.py"))


@pytest.mark.slow
def test_mavproxy_detects_the_vehicle_and_its_px4_mode(tmp_path):
    port = free_port()
    proc = start_sim(write_config(tmp_path, scenario(1, [port])), "--only", "uavs")
    try:
        try:
            out = subprocess.run([MAVPROXY, f"--master=udpin:127.0.0.1:{port}", "--non-interactive", "--daemon",
                                  f"--state-basedir={tmp_path}"], stdin=subprocess.DEVNULL, capture_output=True,
                                 text=True, timeout=8).stdout
        except subprocess.TimeoutExpired as expired:  # MAVProxy runs until stopped: 8 s is the test
            out = expired.stdout.decode() if isinstance(expired.stdout, bytes) else (expired.stdout or "")
    finally:
        assert stop_sim(proc) == 0
    assert "Detected vehicle 1:1 on link 0" in out, out
    assert "Mode LOITER" in out, out  # MAVProxy's name for PX4's AUTO.LOITER
