"""Whether a run did its job (every UAV landed, no pair closer than the sum of its radii), and the model warning."""
from gcs.config import parse_config
from gcs.report.verdict import landing_failures, model_mismatch, run_failures, separation_failures


def _config(order: int = 2):
    return parse_config({
        "name": "verdict",
        "control": {"barrier": {"order": order}},
        "ugvs": [{"id": 1, "start": [0.0, 0.0, 0.1]}, {"id": 2, "start": [10.0, 0.0, 0.1]},
                 {"id": 3, "start": [20.0, 0.0, 0.1]}],
        "uavs": [{"id": 1, "target_ugv": 1, "start_on_ugv": 2, "radius_m": 0.2},
                 {"id": 2, "target_ugv": 2, "start_on_ugv": 3, "radius_m": 0.35},
                 {"id": 3, "target_ugv": 3, "start_on_ugv": 1, "radius_m": 0.25}],
    })


def test_a_pair_fails_below_the_sum_of_its_own_two_radii_not_below_a_common_2r():
    # 1-2 must keep 0.55 m, 1-3 0.45 m, 2-3 0.60 m
    summary = {"landed": {"1": True, "2": True, "3": True},
               "min_distance_m": {"1-2": 0.549, "1-3": 0.451, "2-3": 0.60}}
    assert separation_failures(summary, _config()) == [
        "UAVs 1 and 2 came 0.549 m apart, closer than 0.550 m (the sum of their radius_m)"]
    assert run_failures(summary, _config()) == separation_failures(summary, _config())


def test_a_pair_never_measured_is_no_failure_and_a_run_that_did_its_job_has_none():
    summary = {"landed": {"1": True, "2": True, "3": True}, "min_distance_m": {"1-2": None, "1-3": 3.0, "2-3": 0.6}}
    assert run_failures(summary, _config()) == []


def test_every_uav_that_did_not_land_is_a_line_of_its_own_before_the_separations():
    summary = {"landed": {"1": False, "2": True, "3": False}, "min_distance_m": {"1-2": 0.1}}
    assert landing_failures(summary) == ["UAV 1 did not land", "UAV 3 did not land"]
    assert run_failures(summary, _config())[:2] == ["UAV 1 did not land", "UAV 3 did not land"]
    assert len(run_failures(summary, _config())) == 3


def test_the_model_warning_names_the_mismatch_of_barrier_order_and_dynamics():
    assert model_mismatch(_config(order=2), "quadrotor") is None
    assert model_mismatch(_config(order=1), "kinematic") is None
    assert "lags" in model_mismatch(_config(order=1), "quadrotor")
    assert "over-commands" in model_mismatch(_config(order=2), "kinematic")
