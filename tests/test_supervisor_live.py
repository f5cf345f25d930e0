"""The whole system on loopback: ``safeland sim`` and ``safeland supervise`` as two processes (UAVs
over MAVLink/UDP, UGVs over Zenoh) on the paper's scenario 2 (configs/scenario2-px4.yaml) at 2x, with either UAV link
(pymavlink, MAVSDK).

Requirement: the supervisor exits 0 with every UAV landed and disarmed (summary.json ``landed``
all true), and no two UAVs ever came closer than the sum of their radii (0.5 m, 0.49 allowing
for rounding). The config is scenario 2 moved onto ports free at the time (UAV MAVLink, UGV
rovers, Zenoh) and both processes read that one file; the simulator runs with ``--gcs-port 0``
(what ``safeland demo`` does not do) so that nothing else on the machine listening on the shared
GCS port 14550 can talk to these vehicles. Both processes log to files in the test's folder,
whose tails are in every failure message.
"""
from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gcs.config import dump_config, load_config
from gcs.loopback import on_free_ports

SCENARIO2 = Path(__file__).resolve().parent.parent / "configs" / "scenario2-px4.yaml"
SPEED = 2.0
SIM_READY_TIMEOUT_S = 15.0
SUPERVISOR_TIMEOUT_S = 70.0  # wall seconds
CLI = [sys.executable, "-m", "gcs.cli"]


def loopback_scenario2(folder: Path, link: str = "pymavlink") -> Path:
    """configs/scenario2-px4.yaml (PX4-like lag) on ports free right now, with ``supervisor.link``; the file."""
    path = folder / "scenario2-loopback.yaml"
    path.write_text(dump_config(on_free_ports(load_config(SCENARIO2, [f"supervisor.link={link}"]))))
    load_config(path)  # what both processes will read must validate
    return path


def _tail(path: Path, chars: int = 3000) -> str:
    return path.read_text(errors="replace")[-chars:] if path.exists() else "(none)"


def _start_sim(config_path: Path, out: Path, err: Path) -> subprocess.Popen:
    """``safeland sim`` at SPEED with no GCS port, its output in files; returned once it is ready."""
    with open(out, "w") as stdout, open(err, "w") as stderr:
        proc = subprocess.Popen(CLI + ["sim", str(config_path), "--speed", str(SPEED), "--gcs-port", "0"],
                                stdout=stdout, stderr=stderr)
    deadline = time.monotonic() + SIM_READY_TIMEOUT_S
    while time.monotonic() < deadline and proc.poll() is None:
        if any(line.startswith("ready") for line in out.read_text().splitlines()):
            return proc
        time.sleep(0.1)
    _stop(proc)
    raise RuntimeError(f"safeland sim not ready (exit {proc.returncode}):\n{_tail(out)}\n{_tail(err)}")


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5.0)


@pytest.mark.slow
@pytest.mark.parametrize("link", ["pymavlink", "mavsdk"])
def test_supervisor_lands_every_uav_of_scenario2_against_the_simulator(tmp_path, link):
    config_path = loopback_scenario2(tmp_path, link)
    run_dir = tmp_path / "run"
    sim = _start_sim(config_path, tmp_path / "sim.out", tmp_path / "sim.err")
    try:
        with open(tmp_path / "supervise.out", "w") as stdout, open(tmp_path / "supervise.err", "w") as stderr:
            done = subprocess.run(CLI + ["-v", "supervise", str(config_path), "--run-dir", str(run_dir), "--speed",
                                         str(SPEED), "--duration", str(SUPERVISOR_TIMEOUT_S * SPEED)],
                                  stdout=stdout, stderr=stderr, timeout=SUPERVISOR_TIMEOUT_S + 10.0)
    finally:
        _stop(sim)
    report = (f"supervise exit {done.returncode}\n{_tail(tmp_path / 'supervise.out')}\n"
              f"{_tail(tmp_path / 'supervise.err')}\nsim:\n{_tail(tmp_path / 'sim.err', 1000)}")
    summary_path = run_dir / "summary.json"
    assert summary_path.exists(), report
    summary = json.loads(summary_path.read_text())
    report += f"\nmin_separation_m {summary['min_separation_m']}, landed {summary['landed']}"
    assert done.returncode == 0, report
    assert summary["landed"] == {"1": True, "2": True, "3": True}, report
    assert summary["min_separation_m"] >= 0.49, report
