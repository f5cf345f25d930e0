"""UGV motions: closed forms against numerical integration, waypoints, fleet layout."""
from pathlib import Path

import numpy as np
import pytest

from gcs.config import UgvConfig, load_config
from sim_bridge.ugv import UgvFleet

CONFIGS = Path(__file__).resolve().parent.parent / "configs"


def _ugv(ugv_id: int, start, motion: dict, **extra) -> UgvConfig:
    return UgvConfig.model_validate({"id": ugv_id, "start": start, "motion": motion, **extra})


def _integrate_velocity(fleet: UgvFleet, t0: float, t1: float, steps: int = 2000) -> np.ndarray:
    """Start positions plus the trapezoidal integral of the fleet's own velocity from t0 to t1."""
    times = np.linspace(t0, t1, steps + 1)
    velocities = np.array([fleet.velocity(t) for t in times])
    return fleet.position(t0) + np.trapezoid(velocities, times, axis=0)


def test_constant_velocity_closed_form():
    fleet = UgvFleet([_ugv(1, [1.0, 2.0, 0.1], {"kind": "constant", "velocity": [0.3, -0.2, 0.0]})], start_time_s=-2.0)
    state = fleet.state(3.0)
    np.testing.assert_allclose(state.position, [[1.0 + 0.3 * 5.0, 2.0 - 0.2 * 5.0, 0.1]])
    np.testing.assert_allclose(state.velocity, [[0.3, -0.2, 0.0]])
    np.testing.assert_allclose(state.acceleration, 0.0)


def test_sinusoid_position_matches_integrated_velocity_including_zero_frequency_axis():
    motion = {"kind": "sinusoid", "c": [0.2, 0.0, 0.05], "a": [0.3, 0.2, 0.1], "w": [0.0, 0.5, 2.0], "phi": [0.4, 0.3, -1.0]}
    fleet = UgvFleet([_ugv(1, [0.0, 1.0, 0.1], motion)], start_time_s=-3.0)
    np.testing.assert_allclose(fleet.position(-3.0), [[0.0, 1.0, 0.1]])
    for t in (-1.0, 0.0, 4.7):
        np.testing.assert_allclose(fleet.position(t), _integrate_velocity(fleet, -3.0, t), atol=1e-6)
    # w = 0 axis: constant speed c + a cos(phi)
    np.testing.assert_allclose(fleet.velocity(2.0)[0, 0], 0.2 + 0.3 * np.cos(0.4))


def test_sinusoid_acceleration_is_the_derivative_of_velocity():
    motion = {"kind": "sinusoid", "c": [0.1, 0.0, 0.0], "a": [0.3, 0.2, 0.0], "w": [1.5, 0.5, 0.0], "phi": [0.2, 0.0, 0.0]}
    fleet = UgvFleet([_ugv(1, [0.0, 0.0, 0.1], motion)])
    h = 1e-5
    for t in (0.3, 2.0):
        numeric = (fleet.velocity(t + h) - fleet.velocity(t - h)) / (2 * h)
        np.testing.assert_allclose(fleet.acceleration(t), numeric, atol=1e-8)


def test_scenario2_pads_move_as_the_paper_says():
    config = load_config(CONFIGS / "scenario2.yaml")
    fleet = UgvFleet(config.ugvs, config.sim.start_time_s)
    for t in (-3.0, 0.0, 2.5):
        v = fleet.velocity(t)
        np.testing.assert_allclose(v[0], [0.2, 0.2 * np.cos(0.5 * t), 0.0], atol=1e-12)
        np.testing.assert_allclose(v[1], [0.2, -0.2 * np.cos(0.5 * t), 0.0], atol=1e-12)
        np.testing.assert_allclose(v[2], v[1])
    p0 = fleet.position(0.0)
    expected_y = 2.0 + 0.2 / 0.5 * (np.sin(0.0) - np.sin(-1.5))
    np.testing.assert_allclose(p0[0], [0.6, expected_y, 0.1], atol=1e-12)


def test_waypoints_drive_segments_at_speed_and_stop_at_the_last_point():
    motion = {"kind": "waypoints", "points": [[3.0, 0.0, 0.1], [3.0, 4.0, 0.1]], "speed_mps": 1.0}
    fleet = UgvFleet([_ugv(1, [0.0, 0.0, 0.1], motion)], start_time_s=0.0)
    np.testing.assert_allclose(fleet.position(1.5), [[1.5, 0.0, 0.1]])
    np.testing.assert_allclose(fleet.velocity(1.5), [[1.0, 0.0, 0.0]])
    np.testing.assert_allclose(fleet.position(5.0), [[3.0, 2.0, 0.1]])
    np.testing.assert_allclose(fleet.velocity(5.0), [[0.0, 1.0, 0.0]])
    np.testing.assert_allclose(fleet.position(7.0), [[3.0, 4.0, 0.1]])
    np.testing.assert_allclose(fleet.position(100.0), [[3.0, 4.0, 0.1]])
    np.testing.assert_allclose(fleet.velocity(100.0), 0.0)
    np.testing.assert_allclose(fleet.position(6.3), _integrate_velocity(fleet, 0.0, 6.3, steps=3150), atol=2e-3)


def test_looping_waypoints_go_round_after_the_lead_in():
    square = [[1.0, 0.0, 0.1], [1.0, 1.0, 0.1], [0.0, 1.0, 0.1], [0.0, 0.0, 0.1]]
    motion = {"kind": "waypoints", "points": square, "speed_mps": 0.5, "loop": True}
    fleet = UgvFleet([_ugv(1, [-1.0, 0.0, 0.1], motion)], start_time_s=-2.0)
    # lead-in: 2 m at 0.5 m/s, arriving at the first point at t = 2 s; the cycle is 4 m (8 s)
    np.testing.assert_allclose(fleet.position(2.0), [[1.0, 0.0, 0.1]], atol=1e-12)
    np.testing.assert_allclose(fleet.position(3.0), [[1.0, 0.5, 0.1]], atol=1e-12)
    for t in (3.0, 7.7):
        np.testing.assert_allclose(fleet.position(t + 8.0), fleet.position(t), atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(fleet.velocity(40.3)), 0.5)


def test_mixed_motion_kinds_land_in_config_order_with_pad_attributes():
    configs = [
        _ugv(1, [0.0, 0.0, 0.1], {"kind": "sinusoid", "a": [0.1, 0.0, 0.0], "w": [1.0, 0.0, 0.0]}, pad_radius_m=0.4),
        _ugv(2, [5.0, 0.0, 0.2], {"kind": "constant", "velocity": [0.0, 1.0, 0.0]}, max_speed_mps=2.0),
        _ugv(3, [9.0, 0.0, 0.3], {"kind": "sinusoid", "c": [0.0, 0.0, 0.0]}),
    ]
    fleet = UgvFleet(configs)
    p = fleet.position(2.0)
    np.testing.assert_allclose(p[1], [5.0, 2.0, 0.2])
    np.testing.assert_allclose(p[2], [9.0, 0.0, 0.3])
    np.testing.assert_allclose(p[0, 0], 0.1 * np.sin(2.0))
    np.testing.assert_allclose(fleet.pad_radius, [0.4, 0.3, 0.3])
    np.testing.assert_allclose(fleet.max_speed, [1.5, 2.0, 1.5])


@pytest.mark.parametrize("refresh", [True, False])
def test_evaluate_into_caller_arrays(refresh):
    fleet = UgvFleet([_ugv(1, [0.0, 0.0, 0.1], {"kind": "constant", "velocity": [1.0, 0.0, 0.0]})])
    p, v, a = np.zeros((1, 3)), np.full((1, 3), 7.0), np.zeros((1, 3))
    fleet.evaluate_into(0.0, p, v, a)
    fleet.evaluate_into(2.0, p, v, a, refresh_constant=refresh)
    np.testing.assert_allclose(p, [[2.0, 0.0, 0.1]])
    np.testing.assert_allclose(v, [[1.0, 0.0, 0.0]])
