"""``safeland demo``: the simulator and the supervisor as two processes, and an exit status that says whether they landed."""
from __future__ import annotations

import json
import subprocess

import pytest

from support.live import CLI, loopback_config

DEMO_TIMEOUT_S = 240


def _demo(config, out) -> subprocess.CompletedProcess:
    return subprocess.run(CLI + ["demo", str(config), "--no-live", "--out", str(out)],
                          capture_output=True, text=True, timeout=DEMO_TIMEOUT_S)


@pytest.mark.slow
def test_demo_lands_every_uav_and_exits_0_with_a_complete_run_folder(tmp_path):
    out = tmp_path / "run"
    done = _demo(loopback_config(tmp_path), out)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["landed"] == {"1": True, "2": True, "3": True}
    assert summary["min_separation_m"] >= 0.5
    assert f"all UAVs landed and disarmed. run folder: {out}" in done.stdout
    assert "landing times (s) UAV 1 " in done.stdout and "{" not in done.stdout
    for name in ("config.yaml", "flight.tlog", "snapshots.jsonl", "ticks.csv", "events.jsonl",
                 "separation.png", "status.png", "trajectories.png"):
        assert (out / name).stat().st_size > 0, name


@pytest.mark.slow
def test_demo_whose_uavs_do_not_land_exits_1_and_names_each_one_and_why(tmp_path):
    out = tmp_path / "run"
    done = _demo(loopback_config(tmp_path, "scenario2-px4", "supervisor.landing_timeout_s=1.0"), out)
    assert done.returncode == 1, done.stdout[-2000:] + done.stderr[-2000:]
    failure = [line for line in done.stderr.splitlines() if "FAILED" in line]
    assert len(failure) == 1, done.stderr
    for uav in (1, 2, 3):
        assert f"UAV {uav} failed: no touchdown within landing_timeout_s = 1 s" in failure[0]
    assert "Traceback" not in done.stderr
    assert not any(json.loads((out / "summary.json").read_text())["landed"].values())
