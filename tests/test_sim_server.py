"""``safeland sim`` as a process: it streams, stops cleanly on SIGTERM and Ctrl-C, options, errors."""
from __future__ import annotations

import signal
import socket
import subprocess
import time

import pytest

from support.sim import SAFELAND, RawGcs, free_port, free_ports, scenario, start_sim, stop_sim, write_config
from support.waiting import wait_until


def test_streams_once_ready_and_stops_on_sigterm(tmp_path):
    """Start-up time is measured by ``safeland bench``, not here: this is what a started simulator does."""
    port = free_port()
    gcs = RawGcs(port)
    proc = start_sim(write_config(tmp_path, scenario(1, [port])))
    try:
        got = []
        assert wait_until(lambda: got.extend(gcs.drain()) or any(m.get_type() == "HEARTBEAT" for m in got))
    finally:
        gcs.close()
        status = stop_sim(proc)
    assert status == 0 and "stopped at" in proc.stdout.read()


def test_ctrl_c_stops_cleanly(tmp_path):
    proc = start_sim(write_config(tmp_path, scenario(1, [free_port()])), "--only", "uavs")
    proc.send_signal(signal.SIGINT)
    assert proc.wait(5.0) == 0


def test_duration_at_max_speed_is_not_paced_to_the_wall_clock(tmp_path):
    """``--speed max`` never waits for the wall clock: 60 simulated seconds end before 60 wall seconds
    (start-up included), which a run paced to real time cannot do. On an idle machine the run
    takes about 5 s: the bound is more than ten times that, so a busy machine does not reach it."""
    config = write_config(tmp_path, scenario(2, free_ports(2)))
    started = time.monotonic()
    out = subprocess.run([SAFELAND, "sim", str(config), "--only", "uavs", "--speed", "max", "--duration", "60",
                          "--gcs-port", "0"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "stopped at t=60.00 s" in out.stdout and time.monotonic() - started < 60.0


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
    assert out.returncode == 2 and "zenoh" in out.stderr and "Address already in use" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1 and "Traceback" not in out.stderr


def test_only_ugvs_serves_no_uav(tmp_path):
    """While the UGV rover streams (a second of its positions: the UAV would have sent 50 of its own
    in that time), nothing arrives on the UAV's port."""
    uav_port, rover_port = free_ports(2)
    uav, rover = RawGcs(uav_port), RawGcs(rover_port)
    proc = start_sim(write_config(tmp_path, scenario(1, [uav_port], ugv_ports=[rover_port])), "--only", "ugvs")
    try:
        from_rover, from_uav = [], []
        assert wait_until(lambda: from_rover.extend(m for m in rover.drain() if m.get_type() == "GLOBAL_POSITION_INT")
                          or len(from_rover) >= 20), "the rover streams"
        from_uav.extend(uav.drain())
        assert not from_uav, from_uav[:3]
    finally:
        uav.close()
        rover.close()
        assert stop_sim(proc) == 0
