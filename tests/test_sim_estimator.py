"""The simulator's model of PX4's estimate (sim_bridge.estimator): sizes of the errors per
positioning, the take-off drift, and a velocity error that is the position error's rate."""
from __future__ import annotations

import numpy as np
import pytest

from gcs.config import GPS_ERRORS, EstimatorConfig, ErrorProcess
from sim_bridge.estimator import EstimatorErrors

DT = 0.01


def _fly(errors: EstimatorErrors, seconds: float, *, armed=True, taking_off=False, resting=False, clearance=2.0):
    """Step ``seconds``; returns the position errors (steps, N, 3) and velocity errors."""
    n = errors.count
    flags = [np.full(n, armed), np.full(n, taking_off), np.full(n, resting), np.full(n, clearance, dtype=float)]
    positions, velocities = [], []
    for _ in range(round(seconds / DT)):
        errors.step(DT, *flags, np.zeros((n, 3)))
        positions.append(errors.position_error.copy())
        velocities.append(errors.velocity_error.copy())
    return np.array(positions), np.array(velocities)


def test_gps_errors_have_the_size_measured_on_genuine_px4():
    errors = EstimatorErrors(EstimatorConfig(seed=3), ["gps"] * 30)
    position, _ = _fly(errors, 60.0)
    horizontal = np.hypot(position[..., 0], position[..., 1]).ravel()
    vertical = np.abs(position[..., 2]).ravel()
    # genuine PX4 v1.17 SIH on GPS over whole flights: horizontal p50 0.24-0.29 m, p95 0.60-0.65 m,
    # altitude p95 up to 0.8 m; hovering, without the lag behind the motion, somewhat less
    assert 0.12 <= np.percentile(horizontal, 50) <= 0.35
    assert 0.3 <= np.percentile(horizontal, 95) <= 0.75
    assert 0.2 <= np.percentile(vertical, 95) <= 0.9


def test_external_vision_errors_are_centimetres():
    errors = EstimatorErrors(EstimatorConfig(seed=3), ["external_vision"] * 30)
    position, _ = _fly(errors, 60.0, taking_off=True, resting=True, clearance=0.0)
    assert np.percentile(np.hypot(position[..., 0], position[..., 1]), 95) <= 0.08
    assert np.percentile(np.abs(position[..., 2]), 95) <= 0.1  # no take-off drift under vision


def _drift_only() -> EstimatorConfig:
    still = ErrorProcess(sigma=0.0, tau_s=1.0)
    gps = GPS_ERRORS.model_copy(update={"east": still, "north": still, "up": still, "up_bias": still,
                                        "drift_spread_mps": 0.0})
    return EstimatorConfig(gps=gps)


def test_takeoff_drift_lifts_the_estimate_of_a_vehicle_standing_still_until_it_is_up():
    errors = EstimatorErrors(_drift_only(), ["gps"])
    position, velocity = _fly(errors, 4.0, taking_off=True, resting=True, clearance=0.0)
    # EKF2 ignores the barometer in ground effect: 0.5 m and more within 4 s while nothing moved
    assert position[-1, 0, 2] >= 0.5
    assert velocity[-1, 0, 2] == pytest.approx(GPS_ERRORS.drift_mps, rel=0.1)
    position, _ = _fly(errors, 1.5, taking_off=False, resting=False, clearance=0.5)
    assert abs(position[-1, 0, 2]) <= 0.05  # the range finder's height resets it once up


def test_takeoff_drift_ends_after_the_ground_effect_window_and_the_barometer_pulls_it_back():
    errors = EstimatorErrors(_drift_only(), ["gps"])
    position, _ = _fly(errors, GPS_ERRORS.drift_window_s + 0.5, taking_off=True, resting=True, clearance=0.0)
    peak = position[:, 0, 2].max()
    assert peak >= 1.5 * GPS_ERRORS.drift_mps * GPS_ERRORS.drift_window_s / 2
    position, _ = _fly(errors, 3 * GPS_ERRORS.restore_tau_s, taking_off=True, resting=True, clearance=0.0)
    assert position[-1, 0, 2] <= 0.1 * peak


def test_velocity_error_is_the_rate_of_change_of_the_position_error():
    errors = EstimatorErrors(EstimatorConfig(seed=5), ["gps"] * 4)
    position, velocity = _fly(errors, 20.0)
    rate = np.diff(position, axis=0) / DT
    assert np.allclose(rate, velocity[1:], atol=0.02)
    assert np.percentile(np.abs(velocity), 95) >= 0.05  # and it is there


def test_disabled_estimator_reports_the_truth():
    errors = EstimatorErrors(EstimatorConfig(enabled=False), ["gps", "external_vision"])
    position, velocity = _fly(errors, 2.0, taking_off=True, resting=True, clearance=0.0)
    assert not position.any() and not velocity.any()
