"""Random fleet scenarios: the paper's assumptions hold, and a 100-UAV fleet lands safely."""
import subprocess
import sys

import numpy as np
import pytest

from gcs.config import load_config
from gcs.harness import run_closed_loop
from gcs.scenarios import block_derangement, random_scenario
from sim_bridge.ugv import UgvFleet


@pytest.mark.parametrize("n", [2, 3, 4, 5, 7, 10, 31])
def test_no_uav_starts_on_its_own_target(n):
    start = block_derangement(n)
    assert sorted(start.tolist()) == list(range(n))
    assert np.all(start != np.arange(n))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ugvs_stay_apart_and_slower_than_sigma(seed):
    config = random_scenario(30, seed)
    fleet = UgvFleet(config.ugvs, config.sim.start_time_s)
    sigma = config.control.sigma_mps
    reach = 2 * max(u.radius_m for u in config.uavs)
    i, j = np.triu_indices(30, 1)
    for t in np.linspace(0.0, 60.0, 601):
        state = fleet.state(float(t))
        assert np.min(np.linalg.norm(state.position[i] - state.position[j], axis=1)) > reach
        assert np.max(np.linalg.norm(state.velocity, axis=1)) < sigma


def test_scenario_command_writes_a_valid_config(tmp_path):
    out = tmp_path / "fleet.yaml"
    done = subprocess.run([sys.executable, "-m", "gcs.cli", "scenario", "random", "--uavs", "12", "--seed", "4",
                           "--out", str(out)], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    config = load_config(out)
    assert len(config.uavs) == 12 and len(config.ugvs) == 12
    assert all(u.start_on_ugv != u.target_ugv for u in config.uavs)


def test_a_hundred_uavs_land_with_no_pair_under_the_safe_distance(tmp_path):
    config = random_scenario(100, seed=1, duration_s=8.0)
    summary = run_closed_loop(config, tmp_path, dynamics="kinematic", plots=False).summary
    assert all(summary["landed"].values())
    assert summary["min_separation_m"] >= 0.499
    assert summary["qp"]["not_ok"] == 0
