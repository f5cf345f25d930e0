"""``safeland sim`` as a process: quick start, clean stop on SIGTERM and Ctrl-C, options, errors."""
from __future__ import annotations

import signal
import socket
import subprocess
import time

import pytest

from test_sim_support import SAFELAND, RawGcs, free_port, scenario, start_sim, stop_sim, write_config


def test_starts_within_3_s_streams_and_stops_on_sigterm(tmp_path):
    port = free_port()
    gcs = RawGcs(port)
    started = time.monotonic()
    proc = start_sim(write_config(tmp_path, scenario(1, [port], zenoh_port=free_port(socket.SOCK_STREAM))))
    try:
        deadline = time.monotonic() + 3.0
        got = []
        while time.monotonic() < deadline and not any(m.get_type() == "HEARTBEAT" for m in got):
            got.extend(gcs.drain())
            time.sleep(0.02)
        assert any(m.get_type() == "HEARTBEAT" for m in got)
        assert time.monotonic() - started < 3.0
    finally:
        gcs.close()
        status = stop_sim(proc)
    assert status == 0 and "stopped at" in proc.stdout.read()


def test_ctrl_c_stops_cleanly(tmp_path):
    proc = start_sim(write_config(tmp_path, scenario(1, [free_port()])), "--only", "uavs")
    proc.send_signal(signal.SIGINT)
    assert proc.wait(5.0) == 0


def test_duration_at_max_speed_is_not_paced_to_the_wall_clock(tmp_path):
    """``--speed max`` never sleeps: 20 simulated seconds end before 20 wall seconds (start-up included),
    which a run paced to real time cannot do, however loaded the machine."""
    config = write_config(tmp_path, scenario(2, [free_port(), free_port()]))
    started = time.monotonic()
    out = subprocess.run([SAFELAND, "sim", str(config), "--only", "uavs", "--speed", "max", "--duration", "20",
                          "--gcs-port", "0"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "stopped at t=20.00 s" in out.stdout and time.monotonic() - started < 20.0


@pytest.mark.parametrize("args, message", [(["--faults", "loss=3"], "--faults"), (["--speed", "-1"], "speed")])
def test_bad_options_are_refused(tmp_path, args, message):
    config = write_config(tmp_path, scenario(1, [free_port()]))
    out = subprocess.run([SAFELAND, "sim", str(config), *args], capture_output=True, text=True, timeout=20)
    assert out.returncode == 2 and message in out.stderr


def test_physics_off_the_tick_grid_is_refused(tmp_path):
    """250 Hz would end ticks at 8, 20, 28 ms...: the 100 Hz streams would go out at 50 Hz."""
    data = scenario(1, [free_port()])
    data["sim"] = {"physics_hz": 250.0}
    out = subprocess.run([SAFELAND, "sim", str(write_config(tmp_path, data))], capture_output=True, text=True, timeout=20)
    assert out.returncode == 2 and "sim.physics_hz" in out.stderr and "250" in out.stderr


def test_zenoh_port_in_use_is_a_clean_error(tmp_path):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        config = write_config(tmp_path, scenario(1, [free_port()], zenoh_port=taken.getsockname()[1]))
        out = subprocess.run([SAFELAND, "sim", str(config), "--gcs-port", "0"], capture_output=True, text=True, timeout=20)
    assert out.returncode == 1 and "zenoh" in out.stderr and "Traceback" not in out.stderr


def test_only_ugvs_serves_no_uav(tmp_path):
    port = free_port()
    gcs = RawGcs(port)
    proc = start_sim(write_config(tmp_path, scenario(1, [port], zenoh_port=free_port(socket.SOCK_STREAM))), "--only", "ugvs")
    try:
        time.sleep(1.5)
        assert not gcs.drain()
    finally:
        gcs.close()
        assert stop_sim(proc) == 0
