"""``safeland bench filter``: the options reach the filters it times (timings themselves are not tested)."""
import subprocess
import sys

import pytest

import gcs.bench


def _recorded_controls(monkeypatch) -> list:
    """The control configs of every filter ``gcs.bench`` makes from now on, in order."""
    made = []

    class Recording(gcs.bench.SafetyFilter):
        def __init__(self, control, *args, **kwargs):
            made.append(control)
            super().__init__(control, *args, **kwargs)

    monkeypatch.setattr(gcs.bench, "SafetyFilter", Recording)
    return made


def test_bench_filter_times_the_law_with_the_given_tau_fast_ratio(monkeypatch):
    controls = _recorded_controls(monkeypatch)
    results = gcs.bench.bench_filter([3], [1, 2], ["daqp"], ticks=25, cvxpy_up_to=0, tau_fast_ratio=0.28)
    made = [(c.barrier.order, c.barrier.tau_fast_ratio) for c in controls]
    assert made and all(ratio == 0.28 for _, ratio in made) and {order for order, _ in made} == {1, 2}
    assert results["tau_fast_ratio"] == 0.28
    assert all(entry["pruned"]["not_ok"] == 0 for entry in results["sizes"]["3"].values())


@pytest.mark.parametrize("ratio", ["0", "1.5", "-0.2"])
def test_bench_filter_rejects_a_tau_fast_ratio_outside_zero_one(ratio):
    run = subprocess.run([sys.executable, "-m", "gcs.cli", "bench", "filter", "--uavs", "3", "--tau-fast-ratio", ratio],
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 2 and "tau_fast_ratio must be in (0, 1]" in run.stderr


def test_bench_filter_times_the_order_2_law_for_a_vehicle_class(monkeypatch):
    controls = _recorded_controls(monkeypatch)
    results = gcs.bench.bench_filter([3], [1, 2], ["daqp"], ticks=25, cvxpy_up_to=0, tau_max=1.0)
    made = {(c.barrier.order, c.vehicle_class.tau_max_s) for c in controls}
    assert made == {(1, None), (2, 1.0)} and results["tau_max_s"] == 1.0


@pytest.mark.parametrize("args, message", [(["--tau-max", "-1"], "-1 is not above 0"),
                                           (["--tau-max", "1", "--tau-fast-ratio", "0.5"], "needs --tau-fast-ratio 1")])
def test_bench_filter_rejects_a_bad_vehicle_class(args, message):
    run = subprocess.run([sys.executable, "-m", "gcs.cli", "bench", "filter", "--uavs", "3", *args],
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 2 and message in run.stdout + run.stderr and "Traceback" not in run.stderr
