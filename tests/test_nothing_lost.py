"""Nothing lost: ``kill -9`` of the supervisor mid-flight, PX4's offboard-loss action, a restart that takes over."""
from __future__ import annotations

import json
import signal
import subprocess
import time

import pytest

from gcs.logs.tlog import read_tlog
from test_supervisor_live import CLI, _start_sim, _stop, _tail, loopback_scenario2



def _wait_for_event(events, to, timeout_s):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if events.exists() and any(json.loads(line)["to"] == to for line in events.read_text().splitlines()):
            return True
        time.sleep(0.1)
    return False


@pytest.mark.slow
def test_kill_9_leaves_a_readable_tlog_and_a_restarted_supervisor_lands_everyone(tmp_path):
    config_path = loopback_scenario2(tmp_path)
    sim = _start_sim(config_path, tmp_path / "sim.out", tmp_path / "sim.err")
    first = second = None
    try:
        first_dir, second_dir = tmp_path / "first", tmp_path / "second"
        first = subprocess.Popen(CLI + ["supervise", str(config_path), "--run-dir", str(first_dir), "--speed", "2"],
                                 stdout=subprocess.DEVNULL, stderr=open(tmp_path / "first.err", "w"))
        assert _wait_for_event(first_dir / "events.jsonl", "landing", 40), _tail(tmp_path / "first.err")
        time.sleep(1.0)
        first.send_signal(signal.SIGKILL)
        first.wait(10)
        with open(first_dir / "flight.tlog", "ab") as tlog:
            tlog.write(b"\x00\x00\x01")  # a torn record, as a kill mid-write leaves it
        records = list(read_tlog(first_dir / "flight.tlog"))
        assert len(records) > 100
        assert any(m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" for _, m in records)
        time.sleep(1.5)  # more than COM_OF_LOSS_T at 2x: PX4's offboard-loss failsafe has taken the UAVs
        second = subprocess.run(CLI + ["supervise", str(config_path), "--run-dir", str(second_dir), "--speed", "2",
                                       "--duration", "120"], capture_output=True, text=True, timeout=90)
        assert second.returncode == 0, second.stderr[-2000:]
        summary = json.loads((second_dir / "summary.json").read_text())
        assert all(summary["landed"].values())
        events = [json.loads(line) for line in (second_dir / "events.jsonl").read_text().splitlines()]
        assert all(any(e["uav"] == u and e["to"] == "landed" for e in events) for u in (1, 2, 3))
    finally:
        if first is not None and first.poll() is None:
            first.kill()
        _stop(sim)


@pytest.mark.slow
def test_supervisor_survives_the_simulators_death_and_lands_everyone_after_its_restart(tmp_path):
    """``kill -9`` of the simulator while the UAVs land: the supervisor keeps running (every UAV and
    UGV goes stale: no command goes out, UAVs hold), and once a new simulator is up (vehicles
    restarted, disarmed on their start UGVs; UGVs with new liveliness tokens and sequence
    numbers) it starts each mission over and lands everyone."""
    config_path = loopback_scenario2(tmp_path)
    sim = _start_sim(config_path, tmp_path / "sim.out", tmp_path / "sim.err")
    supervisor = restarted = None
    run_dir = tmp_path / "run"
    try:
        supervisor = subprocess.Popen(CLI + ["supervise", str(config_path), "--run-dir", str(run_dir), "--speed", "2",
                                             "--duration", "120"],
                                      stdout=subprocess.DEVNULL, stderr=open(tmp_path / "supervise.err", "w"))
        assert _wait_for_event(run_dir / "events.jsonl", "landing", 40), _tail(tmp_path / "supervise.err")
        time.sleep(1.0)
        sim.send_signal(signal.SIGKILL)
        sim.wait(10)
        time.sleep(2.0)
        assert supervisor.poll() is None, "the supervisor is still running without its vehicles"
        restarted = _start_sim(config_path, tmp_path / "sim2.out", tmp_path / "sim2.err")
        assert supervisor.wait(90) == 0, _tail(tmp_path / "supervise.err")
        events = [json.loads(line) for line in (run_dir / "events.jsonl").read_text().splitlines()]
        assert all(any(e["uav"] == u and e["reason"] == "back disarmed on the ground: starting over" for e in events)
                   for u in (1, 2, 3))
        assert json.loads((run_dir / "summary.json").read_text())["landed"] == {"1": True, "2": True, "3": True}
    finally:
        if supervisor is not None and supervisor.poll() is None:
            supervisor.kill()
        _stop(sim)
        if restarted is not None:
            _stop(restarted)
