"""Nothing lost: ``kill -9`` of the supervisor mid-flight, PX4's offboard-loss action, a restart that takes over."""
from __future__ import annotations

import json
import signal
import subprocess
import time

import numpy as np
import pytest

from gcs.logs.snapshots import read_snapshots
from gcs.logs.tlog import read_tlog
from support.live import (CLI, events, loopback_config, sent_setpoints, start_sim, stop, tail, uav_ports,
                          wait_for_exit, wait_for_law_ticks, wait_for_modes, wait_for_phase)
from support.waiting import wait_until

SPEED = 2.0
OFFBOARD = 0x00060000  # PX4 custom_mode


@pytest.mark.slow
def test_kill_9_leaves_a_readable_tlog_and_a_restarted_supervisor_lands_everyone(tmp_path):
    config_path = loopback_config(tmp_path)
    sim = start_sim(config_path, tmp_path / "sim.out", tmp_path / "sim.err", SPEED)
    first = None
    try:
        first_dir, second_dir = tmp_path / "first", tmp_path / "second"
        first = subprocess.Popen(CLI + ["supervise", str(config_path), "--run-dir", str(first_dir), "--speed",
                                        str(SPEED)], stdout=subprocess.DEVNULL, stderr=open(tmp_path / "first.err", "w"))
        assert wait_for_phase(first_dir, "landing", 120), tail(tmp_path / "first.err")
        assert wait_for_law_ticks(first_dir, 20), tail(tmp_path / "first.err")
        first.send_signal(signal.SIGKILL)
        first.wait(10)
        with open(first_dir / "flight.tlog", "ab") as tlog:
            tlog.write(b"\x00\x00\x01")  # a torn record, as a kill mid-write leaves it
        records = list(read_tlog(first_dir / "flight.tlog"))
        assert len(records) > 100
        assert any(m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" for _, m in records)
        # PX4's offboard-loss failsafe (COM_OF_LOSS_T) takes every UAV out of OFFBOARD
        wait_for_modes(uav_ports(config_path), lambda mode: mode != OFFBOARD)
        second = subprocess.run(CLI + ["supervise", str(config_path), "--run-dir", str(second_dir), "--speed",
                                       str(SPEED), "--duration", "240"], capture_output=True, text=True, timeout=180)
        assert second.returncode == 0, second.stderr[-2000:]
        summary = json.loads((second_dir / "summary.json").read_text())
        assert all(summary["landed"].values())
        assert all(any(e["uav"] == u and e["to"] == "landed" for e in events(second_dir)) for u in (1, 2, 3))
    finally:
        if first is not None and first.poll() is None:
            first.kill()
            first.wait(10)
        stop(sim)


def _all_stale_since(run_dir) -> float | None:
    """The law time (s) of the first logged tick from which no UAV was controlled any more, if the last is such."""
    ticks = [(snap.t, bool(snap.controlled.any())) for snap, _, _ in read_snapshots(run_dir / "snapshots.jsonl")]
    since = None
    for t, controlled in ticks:
        since = None if controlled else (t if since is None else since)
    return since


@pytest.mark.slow
def test_supervisor_survives_the_simulators_death_and_lands_everyone_after_its_restart(tmp_path):
    """``kill -9`` of the simulator while the UAVs land: the supervisor keeps running (every UAV and
    UGV goes stale: the law commands nobody and every setpoint that goes out is zero), and once a
    new simulator is up (vehicles restarted, disarmed on their start UGVs; UGVs with new liveliness
    tokens and sequence numbers) it starts each mission over and lands everyone."""
    config_path = loopback_config(tmp_path)
    sim = start_sim(config_path, tmp_path / "sim.out", tmp_path / "sim.err", SPEED)
    supervisor = restarted = None
    run_dir = tmp_path / "run"
    try:
        supervisor = subprocess.Popen(CLI + ["supervise", str(config_path), "--run-dir", str(run_dir), "--speed",
                                             str(SPEED), "--duration", "400"],
                                      stdout=subprocess.DEVNULL, stderr=open(tmp_path / "supervise.err", "w"))
        assert wait_for_phase(run_dir, "landing", 120), tail(tmp_path / "supervise.err")
        assert wait_for_law_ticks(run_dir, 20), tail(tmp_path / "supervise.err")
        sim.send_signal(signal.SIGKILL)
        sim.wait(10)
        assert wait_until(lambda: _all_stale_since(run_dir) is not None), "every UAV goes stale"
        stale_seen = time.time()
        assert wait_for_law_ticks(run_dir, len(list(read_snapshots(run_dir / "snapshots.jsonl"))) + 20)
        assert supervisor.poll() is None, "the supervisor is still running without its vehicles"
        restarting = time.time()
        restarted = start_sim(config_path, tmp_path / "sim2.out", tmp_path / "sim2.err", SPEED)
        assert wait_for_exit(supervisor, 240) == 0, tail(tmp_path / "supervise.err")
        reasons = [(e["uav"], e["reason"]) for e in events(run_dir)]
        assert all((u, "back disarmed on the ground: starting over") in reasons for u in (1, 2, 3)), reasons
        assert json.loads((run_dir / "summary.json").read_text())["landed"] == {"1": True, "2": True, "3": True}
        blind = [v for t, _, v in sent_setpoints(run_dir / "flight.tlog") if stale_seen <= t < restarting]
        assert blind, "setpoints keep streaming while the vehicles are silent"
        assert np.all(np.array(blind) == 0.0), "no command but zero goes out to a UAV the supervisor cannot see"
    finally:
        if supervisor is not None and supervisor.poll() is None:
            supervisor.kill()
            supervisor.wait(10)
        stop(sim)
        stop(restarted)
