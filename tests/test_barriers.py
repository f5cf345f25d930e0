"""Barrier values and derivatives against finite differences."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.control.barriers import (LandingShape, landing_barrier, landing_hessian, landing_quadratic_form,
                                  landing_time_derivative, pair_barrier, row_dot, row_l1)
from gcs.control.filter import per_axis_tau
from gcs.control.rows import LawGains, landing_rows, pair_rows

PAPER = LandingShape("paper", alpha=2.0, beta=1.0)
BOWL = LandingShape("bowl", clearance=1.0, cone_radius=1.5, axis_epsilon=0.0)
STEEP_BOWL = LandingShape("bowl", clearance=1.5, cone_radius=1.0, axis_epsilon=0.0)
SHAPES = pytest.mark.parametrize("shape", [PAPER, BOWL, STEEP_BOWL], ids=["paper", "bowl", "steep-bowl"])
coord = st.floats(-3.0, 3.0)
vec = st.tuples(coord, coord, coord)


def _h(e, shape=PAPER):
    return landing_barrier(np.atleast_2d(e), shape)[0][0]


def _off_axis(e, shape=PAPER):
    """Away from the paper shape's cone point (the bowl is smooth everywhere)."""
    return shape.kind == "bowl" or np.hypot(e[0], e[1]) > 0.05


@SHAPES
@settings(max_examples=60, deadline=None)
@given(e=vec)
def test_landing_gradient_matches_finite_differences(shape, e):
    e = np.array(e)
    if not _off_axis(e, shape):
        return
    _, grad, _ = landing_barrier(e[None], shape)
    step = 1e-6
    numeric = np.array([(_h(e + step * unit, shape) - _h(e - step * unit, shape)) / (2 * step) for unit in np.eye(3)])
    np.testing.assert_allclose(grad[0], numeric, atol=1e-6)


@SHAPES
@settings(max_examples=60, deadline=None)
@given(e=vec)
def test_landing_hessian_matches_finite_differences_of_gradient(shape, e):
    e = np.array(e)
    if not _off_axis(e, shape):
        return
    step = 1e-6
    grad = lambda x: landing_barrier(x[None], shape)[1][0]
    numeric = np.stack([(grad(e + step * unit) - grad(e - step * unit)) / (2 * step) for unit in np.eye(3)], axis=1)
    analytic = landing_hessian(e[None], shape)[0]
    np.testing.assert_allclose(analytic, numeric, atol=2e-5)
    np.testing.assert_allclose(analytic, analytic.T, atol=1e-12)


@SHAPES
@settings(max_examples=40, deadline=None)
@given(e=vec, w=vec)
def test_quadratic_form_equals_hessian_product(shape, e, w):
    e, w = np.array(e)[None], np.array(w)[None]
    if not _off_axis(e[0], shape):
        return
    expected = w[0] @ landing_hessian(e, shape)[0] @ w[0]
    assert landing_quadratic_form(e, w, shape)[0] == pytest.approx(expected, abs=1e-9)


@SHAPES
@settings(max_examples=40, deadline=None)
@given(p=vec, pad0=vec, pad_velocity=vec)
def test_landing_time_derivative_along_a_moving_pad(shape, p, pad0, pad_velocity):
    """dh_l/dt = -grad . p_d' (the paper's printed sign is wrong): compare with h(p - p_d(t))."""
    p, pad0, vd = map(np.array, (p, pad0, vd := pad_velocity))
    if not _off_axis(p - pad0, shape):
        return
    dt = 1e-6
    numeric = (_h(p - (pad0 + vd * dt), shape) - _h(p - (pad0 - vd * dt), shape)) / (2 * dt)
    _, grad, _ = landing_barrier((p - pad0)[None], shape)
    assert landing_time_derivative(grad, vd[None])[0] == pytest.approx(numeric, abs=1e-6)


def test_landing_boundary_peak_is_beta_over_e_at_one_over_alpha():
    d = np.linspace(0.0, 3.0, 30001)
    e = np.stack((d, np.zeros_like(d), np.zeros_like(d)), axis=1)
    boundary = -landing_barrier(e, PAPER)[0]
    assert d[np.argmax(boundary)] == pytest.approx(1 / PAPER.alpha, abs=1e-3)
    assert boundary.max() == pytest.approx(PAPER.beta / np.e, rel=1e-6)
    np.testing.assert_allclose(PAPER.boundary(d), boundary, rtol=1e-12, atol=1e-15)


def test_bowl_is_zero_on_the_axis_and_the_clearance_beyond_the_cone_radius():
    d = np.linspace(0.0, 4.0, 40001)
    e = np.stack((d / np.sqrt(2), d / np.sqrt(2), np.zeros_like(d)), axis=1)
    h, grad, _ = landing_barrier(e, BOWL)
    boundary = -h
    assert boundary[0] == 0.0
    assert np.all(np.diff(boundary) >= 0.0)  # rises monotonically
    beyond = d > BOWL.cone_radius + 1e-12
    np.testing.assert_array_equal(boundary[beyond], BOWL.clearance)
    np.testing.assert_array_equal(grad[beyond, :2], 0.0)
    np.testing.assert_array_equal(landing_hessian(e[beyond], BOWL), 0.0)
    assert boundary[d < BOWL.cone_radius].max() < BOWL.clearance
    np.testing.assert_allclose(BOWL.boundary(d), boundary, rtol=1e-12, atol=1e-15)
    slope = np.hypot(grad[:, 0], grad[:, 1])  # steepest at R / sqrt(5), 1.72 H / R
    assert d[np.argmax(slope)] == pytest.approx(BOWL.cone_radius / np.sqrt(5), abs=1e-3)
    assert slope.max() == pytest.approx(6 / np.sqrt(5) * 0.8**2 * BOWL.clearance / BOWL.cone_radius, rel=1e-6)


@pytest.mark.parametrize("side", [-1.0, 1.0])
def test_bowl_is_twice_continuously_differentiable_across_the_cone_radius(side):
    """At d = R the boundary's first and second derivatives vanish from inside: value, gradient and Hessian
    are continuous there (the Hessian of the order-2 rows has no jump)."""
    radius = BOWL.cone_radius
    for offset in (1e-4, 1e-6):
        inside = np.array([[side * (radius - offset), 0.0, 0.3]])
        outside = np.array([[side * (radius + offset), 0.0, 0.3]])
        assert landing_barrier(inside, BOWL)[0][0] == pytest.approx(landing_barrier(outside, BOWL)[0][0], abs=offset**2)
        np.testing.assert_allclose(landing_barrier(inside, BOWL)[1], landing_barrier(outside, BOWL)[1], atol=offset)
        np.testing.assert_allclose(landing_hessian(inside, BOWL), landing_hessian(outside, BOWL), atol=50 * offset)


def test_on_axis_values_are_finite():
    h, grad, d = landing_barrier(np.array([[0.0, 0.0, 0.3]]), PAPER)
    assert np.isfinite(grad).all() and h[0] == pytest.approx(0.3) and d[0] == 0.0
    assert np.isfinite(landing_hessian(np.zeros((1, 3)), PAPER)).all()


def test_bowl_on_axis_is_the_smooth_limit():
    """On the axis the bowl's gradient is vertical and its Hessian the limit of the nearby ones (no cone point)."""
    h, grad, _ = landing_barrier(np.array([[0.0, 0.0, 0.3], [1e-7, 0.0, 0.3]]), BOWL)
    np.testing.assert_allclose(grad[0], [0.0, 0.0, 1.0])
    np.testing.assert_allclose(grad[1], [0.0, 0.0, 1.0], atol=1e-6)
    hessian = landing_hessian(np.array([[0.0, 0.0, 0.3], [1e-4, -1e-4, 0.3]]), BOWL)
    np.testing.assert_allclose(hessian[0], hessian[1], atol=1e-6)
    np.testing.assert_allclose(hessian[0][:2, :2], -6 * BOWL.clearance / BOWL.cone_radius**2 * np.eye(2))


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


def _gains(order, tau=0.5, tau_fast_ratio=1.0, shape=PAPER):
    return LawGains(order=order, shape=shape, rho_l=10.0, rho_s=10.0, k1=3.0, k2=3.0, sigma=2.0,
                    tau=per_axis_tau(np.array([tau, tau])), tau_fast_ratio=tau_fast_ratio)


def _second_derivative(h_of_state, state, dt=1e-4):
    """Central second difference of h along a trajectory given as a function of time."""
    return (h_of_state(state(dt)) - 2 * h_of_state(state(0.0)) + h_of_state(state(-dt))) / dt**2


@SHAPES
@settings(max_examples=30, deadline=None)
@given(p0=vec, v0=vec, u=vec, pad0=vec, pad_v0=vec)
def test_order2_landing_row_is_the_second_derivative_of_h_under_the_lag_model(shape, p0, v0, u, pad0, pad_v0):
    """Along p'' = (u - v)/tau with a pad moving at constant acceleration, the row's pieces are h''
    (where the row is the linear one: h >= 0 and psi = h' + k1 h >= 0, module docstring of rows)."""
    p0, v0, u, pad0, pad_v0 = map(np.array, (p0, v0, u, pad0, pad_v0))
    if not _off_axis(p0 - pad0, shape):
        return
    tau, pad_a = 0.5, np.array([0.1, -0.2, 0.0])
    acc = (u - v0) / tau  # constant over the tiny window: p(t) = p0 + v0 t + acc t^2/2
    traj = lambda t: (p0 + v0 * t + 0.5 * acc * t * t, pad0 + pad_v0 * t + 0.5 * pad_a * t * t)
    numeric = _second_derivative(lambda s: _h(s[0] - s[1], shape), traj)
    gains = _gains(2, tau, shape=shape)
    rows = landing_rows(gains, p0[None], v0[None], pad0[None], pad_v0[None], pad_a[None])
    _, grad, _ = landing_barrier((p0 - pad0)[None], shape)
    h_dot = grad[0] @ (v0 - pad_v0)
    if rows.h[0] < 0.0 or h_dot + 3.0 * rows.h[0] < 0.0:
        return
    # h'' + (k1+k2) h' + k1 k2 h = a.u - lb  =>  h'' = a.u - lb - (k1+k2) h' - k1 k2 h
    analytic = rows.a[0] @ u - rows.lb[0] - 6.0 * h_dot - 9.0 * rows.h[0]
    assert analytic == pytest.approx(numeric, rel=1e-3, abs=2e-3)


@settings(max_examples=30, deadline=None)
@given(vec, vec, vec, vec, vec, vec)
def test_order2_pair_row_is_the_second_derivative_of_h_under_the_lag_model(pi, pj, vi, vj, ui, uj):
    p = np.array([pi, pj], dtype=float)
    v = np.array([vi, vj], dtype=float)
    u = np.array([ui, uj], dtype=float)
    tau = np.array([0.5, 0.25])
    gains = LawGains(order=2, shape=PAPER, rho_l=10, rho_s=10, k1=3.0, k2=3.0, sigma=2.0, tau=per_axis_tau(tau))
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
    """Random pairs of UAVs and their pads, with commands in the box (sigma = 2), world ENU; every UAV above its
    landing boundary (below it the recovery cap, a design constant of the model lag, enters the rows)."""
    rng = np.random.default_rng(seed)
    position = rng.uniform(-1.5, 1.5, (count, 2, 3)) + [0.0, 0.0, 1.5]
    position[:, :, 2] = rng.uniform(0.4, 3.0, (count, 2))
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
