"""The law for a vehicle class (one lag in [0, tau_max] on every axis): the rows' invariance argument and the
closed loop on vehicles faster and slower than ``tau_max`` (docs/lag-class.md)."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.config import ControlConfig, load_config, with_overrides
from gcs.control.rows import LawGains, landing_rows, pair_rows, recovery, recovery_slope
from gcs.harness import run_closed_loop
from gcs.scenarios import circle_swap_scenario

TAU_MAX = 0.8
SIGMA = 2.0
coord = st.floats(-2.0, 2.0)
vec = st.tuples(coord, coord, coord)


def _gains(tau_max=TAU_MAX):
    control = ControlConfig()
    if tau_max is not None:
        control = control.model_copy(update={"vehicle_class": control.vehicle_class.model_copy(
            update={"tau_max_s": tau_max})})
    return LawGains.of(control, np.full((2, 3), 0.5))


def _pair_psi_rate(gains, p, v, u, tau):
    """``(psi, psi')`` of the pair barrier ``h = |r|^2 - S^2`` (S = 0.5 m), ``psi = h' + k1 h``, for a vehicle
    with lag ``tau`` on every axis (``tau = 0``: ``v = u``, and ``psi'`` is not needed)."""
    r, dv, du = p[0] - p[1], v[0] - v[1], u[0] - u[1]
    h = r @ r - 0.25
    psi = 2 * r @ dv + gains.k1 * h
    if tau == 0.0:
        return 2 * r @ du + gains.k1 * h, None
    dv_dot = (du - dv) / tau
    return psi, 2 * dv @ dv + 2 * r @ dv_dot + gains.k1 * 2 * r @ dv


@settings(max_examples=400, deadline=None)
@given(pi=vec, pj=vec, vi=vec, vj=vec, ui=vec, uj=vec, tau_fraction=st.one_of(st.just(0.0), st.floats(1e-3, 1.0)))
def test_a_command_that_meets_the_class_pair_row_keeps_psi_for_every_lag_in_the_class(pi, pj, vi, vj, ui, uj,
                                                                                     tau_fraction):
    """Where ``h >= 0`` and ``psi >= 0``, a command meeting the row gives ``psi' >= -(1/tau + k2) psi`` for
    every lag ``tau`` in ``(0, tau_max]``, and ``psi(u) >= 0`` for ``tau = 0``: ``psi`` cannot cross zero."""
    gains = _gains()
    p, v, u = np.array([pi, pj]), np.array([vi, vj]), np.array([ui, uj])
    rows = pair_rows(gains, p, v, np.full(2, 0.25), np.ones(2, dtype=bool), np.array([0]), np.array([1]))
    h, psi_now = rows.h[0], _pair_psi_rate(gains, p, v, u, TAU_MAX)[0]
    if h < 0.0 or psi_now < 0.0 or rows.ci[0] @ u[0] + rows.cj[0] @ u[1] < rows.lb[0]:
        return
    tau = tau_fraction * TAU_MAX
    psi, rate = _pair_psi_rate(gains, p, v, u, tau)
    if tau == 0.0:
        assert psi >= -1e-9
    else:
        assert rate >= -(1.0 / tau + gains.k2) * psi - 1e-6 * (1.0 + abs(rate))


def test_the_order_2_row_alone_does_not_keep_psi_for_a_faster_vehicle():
    """The negative control of the test above: the order-2 row built for 0.8 s (no order-1 part) lets a
    command through that drives ``psi`` below zero at once on a vehicle with a 0.05 s lag."""
    gains = _gains(tau_max=None)
    gains = LawGains(**{**gains.__dict__, "tau": np.full((2, 3), TAU_MAX)})
    p = np.array([[0.0, 0.0, 1.0], [2.0, 0.0, 1.0]])
    v = np.zeros((2, 3))  # 2 m apart at rest: psi = k1 h > 0
    rows = pair_rows(gains, p, v, np.full(2, 0.25), np.ones(2, dtype=bool), np.array([0]), np.array([1]))
    u = np.array([[2.0, 0.0, 0.0], [-2.0, 0.0, 0.0]])  # full speed at each other
    assert rows.ci[0] @ u[0] + rows.cj[0] @ u[1] >= rows.lb[0], "the order-2 row alone lets it through"
    psi, rate = _pair_psi_rate(gains, p, v, u, 0.05)
    assert psi > 0.0 and rate < -(1.0 / 0.05 + gains.k2) * psi
    class_rows = pair_rows(_gains(), p, v, np.full(2, 0.25), np.ones(2, dtype=bool), np.array([0]), np.array([1]))
    assert class_rows.ci[0] @ u[0] + class_rows.cj[0] @ u[1] < class_rows.lb[0], "the class row stops it"


@settings(max_examples=400, deadline=None)
@given(e=vec, w=vec, u=vec, pad_v=vec, tau_fraction=st.one_of(st.just(0.0), st.floats(1e-3, 1.0)), depth=st.floats(-1.0, 1.0))
def test_a_command_that_meets_the_class_landing_row_keeps_psi_for_every_lag_in_the_class(e, w, u, pad_v,
                                                                                        tau_fraction, depth):
    """The landing row's ``psi = h' + a_1(h)`` (recovery branch below the boundary included) over a pad moving at
    constant velocity: the same bound for every lag in ``(0, tau_max]``, ``psi(u) >= 0`` for ``tau = 0``."""
    gains = _gains()
    e = np.array(e)
    e[2] = gains.shape.boundary(np.hypot(e[0], e[1])) + depth
    pad_v = np.array(pad_v) * 0.5
    v, u = pad_v + np.array(w), np.array(u)
    pad = np.zeros((1, 3))
    rows = landing_rows(gains, pad + e, v[None], pad, pad_v[None], np.zeros((1, 3)))
    cap = gains.order2_recovery_speed[0]
    h = rows.h[0]
    grad = rows.a[0] * TAU_MAX
    h_dot = grad @ (v - pad_v)
    psi = h_dot + recovery(h, gains.k1, cap)
    if psi < 0.0 or rows.a[0] @ u < rows.lb[0]:
        return
    tau = tau_fraction * TAU_MAX
    if tau == 0.0:
        assert grad @ (u - pad_v) + recovery(h, gains.k1, cap) >= -1e-9
        return
    step = 1e-6  # h'' from the shape's own derivatives: finite differences of h' along the motion
    v_dot = (u - v) / tau
    e_next = e + step * (v - pad_v)
    v_next = v + step * v_dot
    later = landing_rows(gains, (pad + e_next), v_next[None], pad, pad_v[None], np.zeros((1, 3)))
    h_dot_next = (later.a[0] * TAU_MAX) @ (v_next - pad_v)
    rate = (h_dot_next - h_dot) / step + recovery_slope(h, gains.k1, cap) * h_dot
    assert rate >= -(1.0 / tau + gains.k2) * psi - 1e-3 * (1.0 + abs(rate))


@pytest.mark.parametrize("dynamics, kv", [("kinematic", None), ("quadrotor", 4.0), ("quadrotor", 2.0)])
def test_one_law_keeps_the_safe_distance_for_vehicles_across_the_class(tmp_path, dynamics, kv):
    """Six UAVs swapping across a circle of 4 m, one law (class 0.8 s): a kinematic vehicle, the paper's loop at
    Kv 4 (about 0.25 s) and Kv 2 (about 0.5 s) keep 0.5 m and land."""
    overrides = ["control.vehicle_class.tau_max_s=0.8"] + ([f"sim.kv={kv}"] if kv else [])
    config = with_overrides(circle_swap_scenario(6), overrides)
    summary = run_closed_loop(config, tmp_path, dynamics=dynamics, plots=False).summary
    assert summary["min_separation_m"] >= 0.5
    assert all(summary["landed"].values()), summary["landing_time_s"]


def test_the_shipped_class_config_keeps_the_safe_distance_on_a_kinematic_vehicle(tmp_path):
    """``safeland simulate configs/circle-swap-10.yaml --dynamics kinematic``: 0.5 m kept, every UAV lands,
    every transit at the clearance."""
    config = load_config("configs/circle-swap-10.yaml")
    summary = run_closed_loop(config, tmp_path, dynamics="kinematic", plots=False).summary
    assert summary["min_separation_m"] >= 0.5 and all(summary["landed"].values())
    assert min(summary["min_transit_height_m"].values()) >= config.control.barrier.clearance_m - 0.05
