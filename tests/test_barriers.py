"""Barrier values and derivatives against finite differences."""
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from gcs.control.barriers import (landing_barrier, landing_hessian, landing_quadratic_form, landing_time_derivative,
                                  pair_barrier, row_dot, row_l1)
from gcs.control.filter import per_axis_tau
from gcs.control.rows import LawGains, landing_rows, pair_rows

ALPHA, BETA = 2.0, 1.0
coord = st.floats(-3.0, 3.0)
vec = st.tuples(coord, coord, coord)


def _h(e):
    return landing_barrier(np.atleast_2d(e), ALPHA, BETA)[0][0]


def _off_axis(e):
    return np.hypot(e[0], e[1]) > 0.05


@settings(max_examples=60, deadline=None)
@given(vec)
def test_landing_gradient_matches_finite_differences(e):
    e = np.array(e)
    assume(_off_axis(e))
    _, grad, _ = landing_barrier(e[None], ALPHA, BETA)
    step = 1e-6
    numeric = np.array([(_h(e + step * unit) - _h(e - step * unit)) / (2 * step) for unit in np.eye(3)])
    np.testing.assert_allclose(grad[0], numeric, atol=1e-6)


@settings(max_examples=60, deadline=None)
@given(vec)
def test_landing_hessian_matches_finite_differences_of_gradient(e):
    e = np.array(e)
    assume(_off_axis(e))
    step = 1e-6
    grad = lambda x: landing_barrier(x[None], ALPHA, BETA)[1][0]
    numeric = np.stack([(grad(e + step * unit) - grad(e - step * unit)) / (2 * step) for unit in np.eye(3)], axis=1)
    analytic = landing_hessian(e[None], ALPHA, BETA)[0]
    np.testing.assert_allclose(analytic, numeric, atol=2e-5)
    np.testing.assert_allclose(analytic, analytic.T, atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(vec, vec)
def test_quadratic_form_equals_hessian_product(e, w):
    e, w = np.array(e)[None], np.array(w)[None]
    assume(_off_axis(e[0]))
    expected = w[0] @ landing_hessian(e, ALPHA, BETA)[0] @ w[0]
    assert landing_quadratic_form(e, w, ALPHA, BETA)[0] == pytest.approx(expected, abs=1e-9)


@settings(max_examples=40, deadline=None)
@given(vec, vec, vec)
def test_landing_time_derivative_along_a_moving_pad(p, pad0, pad_velocity):
    """dh_l/dt = -grad . p_d' (the paper's printed sign is wrong): compare with h(p - p_d(t))."""
    p, pad0, vd = map(np.array, (p, pad0, vd := pad_velocity))
    assume(_off_axis(p - pad0))
    dt = 1e-6
    numeric = (_h(p - (pad0 + vd * dt)) - _h(p - (pad0 - vd * dt))) / (2 * dt)
    _, grad, _ = landing_barrier((p - pad0)[None], ALPHA, BETA)
    assert landing_time_derivative(grad, vd[None])[0] == pytest.approx(numeric, abs=1e-6)


def test_landing_boundary_peak_is_beta_over_e_at_one_over_alpha():
    d = np.linspace(0.0, 3.0, 30001)
    e = np.stack((d, np.zeros_like(d), np.zeros_like(d)), axis=1)
    boundary = -landing_barrier(e, ALPHA, BETA)[0]
    assert d[np.argmax(boundary)] == pytest.approx(1 / ALPHA, abs=1e-3)
    assert boundary.max() == pytest.approx(BETA / np.e, rel=1e-6)


def test_on_axis_values_are_finite():
    h, grad, d = landing_barrier(np.array([[0.0, 0.0, 0.3]]), ALPHA, BETA)
    assert np.isfinite(grad).all() and h[0] == pytest.approx(0.3) and d[0] == 0.0
    assert np.isfinite(landing_hessian(np.zeros((1, 3)), ALPHA, BETA)).all()


@settings(max_examples=40, deadline=None)
@given(vec, vec, st.floats(0.1, 0.4), st.floats(0.1, 0.4))
def test_pair_barrier_value_and_gradient(pi, pj, si, sj):
    p = np.array([pi, pj])
    h, r = pair_barrier(p, np.array([si, sj]), np.array([0]), np.array([1]))
    assert h[0] == pytest.approx(np.sum((p[0] - p[1]) ** 2) - (si + sj) ** 2)
    step = 1e-6
    f = lambda x: pair_barrier(np.array([x, p[1]]), np.array([si, sj]), np.array([0]), np.array([1]))[0][0]
    numeric = np.array([(f(p[0] + step * u) - f(p[0] - step * u)) / (2 * step) for u in np.eye(3)])
    np.testing.assert_allclose(2 * r[0], numeric, atol=1e-5)


def _gains(order, tau=0.5, tau_fast_ratio=1.0):
    return LawGains(order=order, alpha=ALPHA, beta=BETA, rho_l=10.0, rho_s=10.0, k1=3.0, k2=3.0, sigma=2.0,
                    tau=per_axis_tau(np.array([tau, tau])), tau_fast_ratio=tau_fast_ratio)


def _second_derivative(h_of_state, state, dt=1e-4):
    """Central second difference of h along a trajectory given as a function of time."""
    return (h_of_state(state(dt)) - 2 * h_of_state(state(0.0)) + h_of_state(state(-dt))) / dt**2


@settings(max_examples=30, deadline=None)
@given(vec, vec, vec, vec, vec)
def test_order2_landing_row_is_the_second_derivative_of_h_under_the_lag_model(p0, v0, u, pad0, pad_v0):
    """Along p'' = (u - v)/tau with a pad moving at constant acceleration, the row's pieces are h''."""
    p0, v0, u, pad0, pad_v0 = map(np.array, (p0, v0, u, pad0, pad_v0))
    assume(_off_axis(p0 - pad0))
    tau, pad_a = 0.5, np.array([0.1, -0.2, 0.0])
    acc = (u - v0) / tau  # constant over the tiny window: p(t) = p0 + v0 t + acc t^2/2
    traj = lambda t: (p0 + v0 * t + 0.5 * acc * t * t, pad0 + pad_v0 * t + 0.5 * pad_a * t * t)
    numeric = _second_derivative(lambda s: _h(s[0] - s[1]), traj)
    gains = _gains(2, tau)
    rows = landing_rows(gains, p0[None], v0[None], pad0[None], pad_v0[None], pad_a[None])
    # h'' + (k1+k2) h' + k1 k2 h = a.u - lb  =>  h'' = a.u - lb - (k1+k2) h' - k1 k2 h
    _, grad, _ = landing_barrier((p0 - pad0)[None], ALPHA, BETA)
    h_dot = grad[0] @ (v0 - pad_v0)
    analytic = rows.a[0] @ u - rows.lb[0] - 6.0 * h_dot - 9.0 * rows.h[0]
    assert analytic == pytest.approx(numeric, rel=1e-3, abs=2e-3)


@settings(max_examples=30, deadline=None)
@given(vec, vec, vec, vec, vec, vec)
def test_order2_pair_row_is_the_second_derivative_of_h_under_the_lag_model(pi, pj, vi, vj, ui, uj):
    p = np.array([pi, pj], dtype=float)
    v = np.array([vi, vj], dtype=float)
    u = np.array([ui, uj], dtype=float)
    tau = np.array([0.5, 0.25])
    gains = LawGains(order=2, alpha=ALPHA, beta=BETA, rho_l=10, rho_s=10, k1=3.0, k2=3.0, sigma=2.0, tau=per_axis_tau(tau))
    radius = np.array([0.25, 0.25])
    acc = (u - v) / tau[:, None]
    traj = lambda t: p + v * t + 0.5 * acc * t * t
    hfun = lambda q: pair_barrier(q, radius, np.array([0]), np.array([1]))[0][0]
    numeric = _second_derivative(hfun, traj)
    rows = pair_rows(gains, p, v, radius, np.array([True, True]), np.array([0]), np.array([1]))
    h_dot = 2 * (p[0] - p[1]) @ (v[0] - v[1])
    analytic = rows.ci[0] @ u[0] + rows.cj[0] @ u[1] - rows.lb[0] - 6.0 * h_dot - 9.0 * rows.h[0]
    assert analytic == pytest.approx(numeric, rel=1e-3, abs=2e-3)


@pytest.mark.parametrize("rows", [3, 500])
def test_row_dot_and_row_l1_match_their_definitions(rows):
    """Both code paths of the row-wise helpers (few rows, many rows) compute the plain formulas."""
    rng = np.random.default_rng(rows)
    a, b = rng.standard_normal((rows, 3)), rng.standard_normal((rows, 3))
    np.testing.assert_allclose(row_dot(a, b), np.einsum("ij,ij->i", a, b), rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(row_dot(a[:, :2], b[:, :2]), np.einsum("ij,ij->i", a[:, :2], b[:, :2]),
                               rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(row_l1(a), np.abs(a).sum(axis=1), rtol=1e-14)


def _lag_range_cases(count=3000, seed=7):
    """Random pairs of UAVs and their pads, with commands in the box (sigma = 2), world ENU."""
    rng = np.random.default_rng(seed)
    position = rng.uniform(-1.5, 1.5, (count, 2, 3)) + [0.0, 0.0, 1.5]
    velocity = rng.uniform(-1.5, 1.5, (count, 2, 3))
    command = rng.uniform(-2.0, 2.0, (count, 2, 3))
    pad = rng.uniform(-1.5, 1.5, (count, 2, 3)) * [1.0, 1.0, 0.0]
    pad_velocity = rng.uniform(-0.3, 0.3, (count, 2, 3))
    return position, velocity, command, pad, pad_velocity


def _row_margins(gains, position, velocity, command, pad, pad_velocity):
    """``a . u - lb`` of UAV 0's landing row and of the pair row, per case (positive: the row holds)."""
    radius, controlled, i, j = np.array([0.25, 0.25]), np.array([True, True]), np.array([0]), np.array([1])
    landing, pair = [], []
    for p, v, u, pad_p, pad_v in zip(position, velocity, command, pad, pad_velocity):
        rows = landing_rows(gains, p, v, pad_p, pad_v, np.zeros((2, 3)))
        landing.append(rows.a[0] @ u[0] - rows.lb[0])
        rows = pair_rows(gains, p, v, radius, controlled, i, j)
        pair.append(rows.ci[0] @ u[0] + rows.cj[0] @ u[1] - rows.lb[0])
    return np.array(landing), np.array(pair)


def test_order2_rows_with_a_lag_range_hold_for_every_lag_in_it():
    """A row built for lags in ``[0.3, 1] tau`` holds exactly when the single-lag row holds for every such lag.

    The single-lag row for the lag ``s tau`` is ``h'' + (k1 + k2) h' + k1 k2 h >= 0`` under that lag
    (checked against finite differences above); its value is affine in ``1 / s``, so sampling ``s``
    with both ends included finds its least value.
    """
    cases = _lag_range_cases()
    robust_landing, robust_pair = _row_margins(_gains(2, 0.8, tau_fast_ratio=0.3), *cases)
    per_lag = [_row_margins(_gains(2, 0.8 * s), *cases) for s in np.linspace(0.3, 1.0, 8)]
    worst_landing = np.min([m[0] for m in per_lag], axis=0)
    worst_pair = np.min([m[1] for m in per_lag], axis=0)
    np.testing.assert_array_equal(robust_landing >= -1e-9, worst_landing >= -1e-9)
    np.testing.assert_array_equal(robust_pair >= -1e-9, worst_pair >= -1e-9)
    # the range matters: many commands the slow model allows fail under the fast lag
    slow_landing, slow_pair = per_lag[-1]
    assert np.count_nonzero((slow_landing >= 0) & (worst_landing < 0)) > 50
    assert np.count_nonzero((slow_pair >= 0) & (worst_pair < 0)) > 50
