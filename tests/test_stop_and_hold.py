"""Stopping ``safeland supervise`` mid-flight: every airborne UAV is commanded to hold, its logs are closed.

Ctrl-C (SIGINT) ends the run with exit status 130, ``--duration`` elapsed with 3; on both paths
the supervisor sends DO_SET_MODE AUTO.LOITER to every UAV that was airborne (its last phase in
``events.jsonl``), which its tlog shows and, for Ctrl-C, the vehicles' own heartbeats afterwards
(the simulator keeps running: the test listens where the vehicles send). The same for
``safeland demo`` on SIGTERM is in ``test_campaign.py``.
"""
from __future__ import annotations

import json
import signal
import subprocess
import time

import pytest

from gcs.config import load_config
from support.live import (CLI, airborne_at_end, holds_sent, last_phases, loopback_config, sent_setpoints, start_sim,
                          stop, tail, uav_ports, wait_for_exit, wait_for_law_ticks, wait_for_modes, wait_for_phase)

SPEED = 2.0
AUTO_LOITER = 0x03040000  # PX4 custom_mode


def _systems(config_path) -> dict[int, int]:
    """UAV id -> MAVLink system id."""
    return {u.id: u.mavlink.system_id or u.id for u in load_config(config_path).uavs}


def _summary(run_dir) -> dict:
    return json.loads((run_dir / "summary.json").read_text())


@pytest.mark.slow
def test_ctrl_c_exits_130_and_every_airborne_uav_is_commanded_to_hold_and_holds(tmp_path):
    config_path = loopback_config(tmp_path)
    run_dir = tmp_path / "run"
    sim = start_sim(config_path, tmp_path / "sim.out", tmp_path / "sim.err", SPEED)
    supervisor = None
    try:
        supervisor = subprocess.Popen(CLI + ["supervise", str(config_path), "--run-dir", str(run_dir), "--speed",
                                             str(SPEED), "--duration", "600"],
                                      stdout=subprocess.DEVNULL, stderr=open(tmp_path / "supervise.err", "w"))
        assert wait_for_phase(run_dir, "landing", 120), tail(tmp_path / "supervise.err")
        assert wait_for_law_ticks(run_dir, 20), tail(tmp_path / "supervise.err")
        stopped_at = time.time()
        supervisor.send_signal(signal.SIGINT)
        assert wait_for_exit(supervisor, 60) == 130, tail(tmp_path / "supervise.err")
        airborne = airborne_at_end(run_dir)
        assert airborne, f"some UAV was still flying when stopped: {last_phases(run_dir)}"
        systems = _systems(config_path)
        assert holds_sent(run_dir, stopped_at) == {systems[u] for u in airborne}, last_phases(run_dir)
        ports = uav_ports(config_path)
        held_ports = [ports[k] for k, uav in enumerate(systems) if uav in airborne]
        wait_for_modes(held_ports, lambda mode: mode == AUTO_LOITER)  # the vehicles obeyed
        assert not all(_summary(run_dir)["landed"].values()), "its logs were closed on the way out"
    finally:
        if supervisor is not None and supervisor.poll() is None:
            supervisor.kill()
            supervisor.wait(10)
        stop(sim)


@pytest.mark.slow
def test_duration_elapsed_exits_3_and_every_airborne_uav_is_commanded_to_hold(tmp_path):
    """``--duration 10`` (supervisor clock): past take-off, short of touchdown. At real-time pace,
    which a simulator on busy cores keeps up with better than 2x."""
    config_path = loopback_config(tmp_path)
    run_dir = tmp_path / "run"
    sim = start_sim(config_path, tmp_path / "sim.out", tmp_path / "sim.err", 1.0)
    try:
        done = subprocess.run(CLI + ["supervise", str(config_path), "--run-dir", str(run_dir), "--speed", "1.0",
                                     "--duration", "10"], capture_output=True, text=True, timeout=120)
    finally:
        stop(sim)
    assert done.returncode == 3, done.stderr[-2000:]
    airborne = airborne_at_end(run_dir)
    assert airborne, f"some UAV was still flying at the end: {last_phases(run_dir)}"
    systems = _systems(config_path)
    last_setpoint = max(s.unix_time_s for s in sent_setpoints(run_dir / "flight.tlog"))
    assert holds_sent(run_dir, last_setpoint) == {systems[u] for u in airborne}, last_phases(run_dir)
    assert f"run folder: {run_dir}" in done.stdout
    for uav, phase in last_phases(run_dir).items():
        assert f"UAV {uav}: {phase}" in done.stdout + done.stderr
