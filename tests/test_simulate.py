"""``safeland simulate`` end to end: the paper's scenarios reproduced, and the lag-aware law on a quadrotor."""
import json
import subprocess
import sys

import numpy as np
import pytest

from gcs.config import load_config
from gcs.harness import run_closed_loop
from gcs.logs.ticks import HEADER, read_ticks

SAFE = 0.499


def _run(tmp_path, scenario, dynamics, *overrides):
    config = load_config(f"configs/{scenario}.yaml", list(overrides))
    out = tmp_path / f"{scenario}-{dynamics}"
    result = run_closed_loop(config, out, dynamics=dynamics, plots=False)
    return result.summary, read_ticks(out / "ticks.csv").per_uav()


def _altitude_peak_time(ticks, uav_index):
    return float(ticks.t[np.argmax(ticks.position[:, uav_index, 2])])


def _distance_to_pads_at(ticks, t):
    k = int(np.searchsorted(ticks.t, t))
    return np.linalg.norm(ticks.position[k] - ticks.pad_position[k], axis=1)


#: where a kinematic UAV rests on its pad (m): the touchdown zone's 0.7 m/s final descent (PX4's land
#: detector needs it) from up to 0.2 m off the axis, centred at kp = 2 on the way down, leaves about 4 cm
RESTING_M = 0.05


def test_kinematic_scenario1_reproduces_the_paper(tmp_path):
    summary, ticks = _run(tmp_path, "scenario1", "kinematic", "control.barrier.order=1")
    assert 0.6 <= _altitude_peak_time(ticks, 2) <= 0.85, "UAV 3 climbs at about 0.7 s in the paper"
    assert 1.15 <= _altitude_peak_time(ticks, 1) <= 1.45, "UAV 2 climbs at about 1.3 s in the paper"
    assert summary["min_separation_m"] >= SAFE
    assert np.all(_distance_to_pads_at(ticks, 10.0) <= RESTING_M)
    assert all(summary["landed"].values())
    assert summary["qp"]["not_ok"] == 0 and summary["qp"]["max_violation"] <= 1e-6


def test_kinematic_scenario2_lands_on_the_moving_pads(tmp_path):
    summary, ticks = _run(tmp_path, "scenario2", "kinematic", "control.barrier.order=1")
    assert summary["min_separation_m"] >= SAFE
    assert np.all(_distance_to_pads_at(ticks, 10.0) <= RESTING_M)
    assert all(summary["landed"].values())
    assert np.any(np.abs(ticks.pad_velocity[:, :, 0]) > 0.1), "the pads move"


@pytest.mark.parametrize("scenario", ["scenario1", "scenario2"])
def test_lag_aware_law_keeps_the_safe_distance_on_the_quadrotor(tmp_path, scenario):
    summary, _ = _run(tmp_path, scenario, "quadrotor")
    assert summary["min_separation_m"] >= SAFE
    for uav, landed in summary["landed"].items():
        assert landed, f"UAV {uav} did not land"
        assert summary["landing_time_s"][uav] <= 20.0
        assert summary["touchdown_error_m"][uav] <= 0.10
        assert summary["max_landing_dip_m"][uav] <= 0.02


@pytest.mark.parametrize("scenario", ["scenario1", "scenario2"])
def test_lag_aware_law_keeps_the_safe_distance_with_command_latency(tmp_path, scenario):
    summary, _ = _run(tmp_path, scenario, "quadrotor", "sim.command_latency_s=0.1")
    assert summary["min_separation_m"] >= SAFE


def _simulate(*argv):
    return subprocess.run([sys.executable, "-m", "gcs.cli", "simulate", *argv], capture_output=True, text=True,
                          timeout=120)


def test_simulate_command_writes_a_run_folder_that_replays(tmp_path):
    out = tmp_path / "run"
    done = _simulate("scenario1", "--dynamics", "kinematic", "--set", "control.barrier.order=1", "--duration", "6",
                     "--out", str(out))
    assert done.returncode == 0, done.stderr
    assert done.stderr == "", "no warning: order 1 fits kinematic dynamics"
    assert (out / "ticks.csv").read_text().splitlines()[0] == HEADER
    summary = json.loads((out / "summary.json").read_text())
    for field in ("min_separation_m", "min_distance_m", "landed", "landing_time_s", "touchdown_error_m", "qp"):
        assert field in summary
    for field in ("ticks", "not_ok", "median_solve_us", "max_violation"):
        assert field in summary["qp"]
    for name in ("positions", "separation", "landing_barrier", "commands", "status", "trajectories",
                 "landing_barrier_error_frame"):
        assert (out / f"{name}.png").stat().st_size > 10_000
    assert load_config(out / "config.yaml").control.barrier.order == 1
    replayed = subprocess.run([sys.executable, "-m", "gcs.cli", "replay", str(out), "--no-plots"],
                              capture_output=True, text=True, timeout=120)
    assert replayed.returncode == 0, replayed.stderr
    report = json.loads((out / "replay.json").read_text())
    assert report["ticks"] == 300 and report["max_setpoint_diff"] <= 1e-12 and report["status_mismatches"] == 0


def test_simulate_exits_1_naming_every_failure_and_warns_of_the_model_mismatch(tmp_path):
    """The lag-aware law on a kinematic vehicle: nobody lands in scenario 1, UAVs 1 and 3 come to 0.149 m."""
    done = _simulate("scenario1", "--dynamics", "kinematic", "--no-plots", "--out", str(tmp_path / "run"))
    assert done.returncode == 1
    lines = done.stderr.splitlines()
    assert "warning: control.barrier.order 2 models a velocity-loop lag" in lines[0]
    assert [line for line in lines if "did not land" in line] == [
        f"safeland simulate: FAILED: UAV {k} did not land" for k in (1, 2, 3)]
    assert any("UAVs 1 and 3 came 0.149 m apart, closer than 0.500 m" in line for line in lines)


def test_bad_config_exits_2_naming_file_and_field(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text((open("configs/scenario1.yaml").read()).replace("radius_m: 0.25", "radius_m: -0.25", 1))
    done = subprocess.run([sys.executable, "-m", "gcs.cli", "simulate", str(bad), "--out", str(tmp_path / "x")],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert "bad.yaml" in done.stderr and "uavs.0.radius_m" in done.stderr
    assert not (tmp_path / "x").exists(), "nothing runs on a bad config"
