"""The whole system on loopback: ``safeland sim`` and ``safeland supervise`` as two processes (UAVs
over MAVLink/UDP, UGVs over Zenoh) on the paper's scenario 2 (configs/scenario2-px4.yaml) at 2x, with either UAV link
(pymavlink, MAVSDK).

Requirement: the supervisor exits 0 with every UAV landed and disarmed (summary.json ``landed``
all true), and no two UAVs ever came closer than the sum of their radii (0.5 m, 0.49 allowing
for rounding); ``safeland replay`` of the run folder gives the setpoints it sent exactly. The config is scenario 2 moved onto ports free at the time
(:func:`support.live.loopback_config`). Both processes log to files in the test's folder, whose
tails are in every failure message.
"""
from __future__ import annotations

import json
import subprocess

import pytest

from support.live import CLI, loopback_config, start_sim, stop, tail

SPEED = 2.0
SUPERVISOR_TIMEOUT_S = 120.0  # wall seconds; an idle machine needs about 20


@pytest.mark.slow
@pytest.mark.parametrize("link", ["pymavlink", "mavsdk"])
def test_supervisor_lands_every_uav_of_scenario2_against_the_simulator(tmp_path, link):
    # the MAVSDK link does not relay motion capture: it flies the scenario under GPS positioning, whose
    # radii grow by about 1.3 m each, on UGVs 4 m apart instead of 2 m (docs/px4.md)
    positioning = ([f"uavs.{k}.positioning=gps" for k in range(3)]
                   + ["ugvs.0.start=[0.0, 4.0, 0.1]", "ugvs.2.start=[0.0, -4.0, 0.1]"]) if link == "mavsdk" else []
    config_path = loopback_config(tmp_path, "scenario2-px4", f"supervisor.link={link}", *positioning)
    run_dir = tmp_path / "run"
    sim = start_sim(config_path, tmp_path / "sim.out", tmp_path / "sim.err", SPEED)
    try:
        with open(tmp_path / "supervise.out", "w") as stdout, open(tmp_path / "supervise.err", "w") as stderr:
            done = subprocess.run(CLI + ["-v", "supervise", str(config_path), "--run-dir", str(run_dir), "--speed",
                                         str(SPEED), "--duration", str(SUPERVISOR_TIMEOUT_S * SPEED)],
                                  stdout=stdout, stderr=stderr, timeout=SUPERVISOR_TIMEOUT_S + 30.0)
    finally:
        stop(sim)
    report = (f"supervise exit {done.returncode}\n{tail(tmp_path / 'supervise.out')}\n"
              f"{tail(tmp_path / 'supervise.err')}\nsim:\n{tail(tmp_path / 'sim.err', 1000)}")
    summary_path = run_dir / "summary.json"
    assert summary_path.exists(), report
    summary = json.loads(summary_path.read_text())
    report += f"\nmin_separation_m {summary['min_separation_m']}, landed {summary['landed']}"
    assert done.returncode == 0, report
    assert summary["landed"] == {"1": True, "2": True, "3": True}, report
    assert summary["min_separation_m"] >= 0.49, report
    replay = subprocess.run(CLI + ["replay", str(run_dir), "--no-plots"], capture_output=True, text=True, timeout=300)
    assert replay.returncode == 0, replay.stderr[-2000:]
    replayed = json.loads((run_dir / "replay.json").read_text())
    assert replayed["ticks"] > 100 and replayed["max_setpoint_diff"] == 0.0, replayed
    assert replayed["status_mismatches"] == 0 and replayed["non_finite_sent"] == 0, replayed
