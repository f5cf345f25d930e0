"""The safety filter against independent checks: KKT certificates, a dense SLSQP solve, pruning."""
import dataclasses

import daqp
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize, nnls

from gcs.config import ControlConfig, TouchdownConfig
from gcs.control.filter import (LANDING_SLACK_WEIGHT_BESIDE_COLLISIONS, ONE_QP_UP_TO, SLACK_WEIGHT, SafetyFilter,
                                per_axis_tau)
from gcs.control.nominal import touchdown_zone
from gcs.control.kept_pairs import kept_pair_rows, within_pair_candidate_radius
from gcs.control.rows import (LawGains, candidate_points, candidate_radius, landing_rows, pair_candidate_radius,
                              pair_rows, rows_that_can_bind)
from gcs.control.snapshot import (STATUS_BRAKING, STATUS_COLLISIONS_RELAXED, STATUS_IDLE, STATUS_LANDING_RELAXED,
                                  STATUS_OK, Snapshot)
from gcs.control.split import project_one_halfspace_box
from gcs.control.split import connected_labels

SIGMA = 2.0
LAG_CLASS = "lag class"
"""In place of a ``tau_fast_ratio``: the order-2 law for a vehicle class (every lag in [0, 0.8 s])."""
LAWS = [(1, 1.0), (2, 1.0), (2, 0.28), (2, LAG_CLASS)]


def _control(order=1, solver="daqp", pruning=True, nominal_turn_deg=None, **barrier):
    control = ControlConfig()
    update = {"solver": solver, "pruning": pruning}
    if barrier.get("tau_fast_ratio") == LAG_CLASS:
        barrier["tau_fast_ratio"] = 1.0
        update["vehicle_class"] = control.vehicle_class.model_copy(update={"tau_max_s": 0.8})
    update["barrier"] = control.barrier.model_copy(update={"order": order, **barrier})
    if nominal_turn_deg is not None:
        update["nominal_turn_deg"] = nominal_turn_deg
    return control.model_copy(update=update)


def _seed(tau_fast_ratio):
    """A number from a ``tau_fast_ratio`` parameter, for the tests' random seeds."""
    return 7 if tau_fast_ratio == LAG_CLASS else int(10 * tau_fast_ratio)


def _random_snapshot(rng, n, spread=2.0, controlled=None):
    position = rng.uniform(-spread, spread, (n, 3))
    position[:, 2] = rng.uniform(0.1, 2.0, n)
    for k in range(1, n):  # keep the fleet separated (h_s > 0), as the filter's invariant has it
        for _ in range(100):
            if np.min(np.linalg.norm(position[:k] - position[k], axis=1)) > 0.55:
                break
            position[k] = rng.uniform(-spread, spread, 3) + [0.0, 0.0, 1.0]
    pad = rng.uniform(-spread, spread, (n, 3))
    pad[:, 2] = 0.1
    return Snapshot.landing_fleet(
        t=0.0, position=position, velocity=rng.uniform(-1.5, 1.5, (n, 3)), pad_position=pad,
        pad_velocity=rng.uniform(-0.3, 0.3, (n, 3)), radius=np.full(n, 0.25),
        pad_acceleration=rng.uniform(-0.2, 0.2, (n, 3)), controlled=controlled)


def _all_rows(control, snap, tau):
    """Every row of the full QP (independent of the filter's pruning), as dense A u >= lb."""
    gains = LawGains.of(control, per_axis_tau(tau))
    n = snap.n_uavs
    landing = landing_rows(gains, snap.position, snap.velocity, snap.pad_position, snap.pad_velocity,
                           snap.pad_acceleration)
    i, j = np.triu_indices(n, 1)
    pairs = pair_rows(gains, snap.position, snap.velocity, snap.radius, snap.controlled, i, j)
    rows, lbs = [], []
    for k in range(n):
        if landing.axis_distance[k] >= gains.shape.axis_epsilon:
            row = np.zeros(3 * n)
            row[3 * k:3 * k + 3] = landing.a[k]
            rows.append(row)
            lbs.append(landing.lb[k])
    for k in range(i.size):
        row = np.zeros(3 * n)
        row[3 * i[k]:3 * i[k] + 3] = pairs.ci[k]
        row[3 * j[k]:3 * j[k] + 3] += pairs.cj[k]
        rows.append(row)
        lbs.append(pairs.lb[k])
    return np.array(rows), np.array(lbs)


def _kkt_residual(u, target, A, lb, sigma):
    """Residual of the KKT stationarity with nonnegative multipliers on the active rows and bounds."""
    active = np.flatnonzero(A @ u - lb < 1e-6)
    hi = np.flatnonzero(u > sigma - 1e-9)
    lo = np.flatnonzero(u < -sigma + 1e-9)
    columns = [A[active].T, -np.eye(u.size)[:, hi], np.eye(u.size)[:, lo]]
    M = np.hstack([c for c in columns if c.size] or [np.zeros((u.size, 1))])
    _, residual = nnls(M, u - target)
    return residual


def _dense_reference(target, A, lb, sigma):
    constraints = [{"type": "ineq", "fun": lambda x: A @ x - lb, "jac": lambda x: A}]
    result = minimize(lambda x: 0.5 * np.sum((x - target) ** 2), np.clip(target, -sigma, sigma),
                      jac=lambda x: x - target, bounds=[(-sigma, sigma)] * target.size, constraints=constraints,
                      method="SLSQP", options={"ftol": 1e-14, "maxiter": 500})
    return result


def _no_touchdown(snap):
    """Keep UAVs out of the touchdown zone so the reference rows match the filter's."""
    return snap.position[:, 2] - snap.pad_position[:, 2] >= 0.2


OPTIMUM_EXAMPLES = 25
#: of those, at least this many reach the optimality checks (every UAV ok) and the dense reference (it converged)
OPTIMUM_LEAST = {"optimum": 15, "reference": 10}


@pytest.mark.parametrize("order", [1, 2])
@pytest.mark.parametrize("solver", ["daqp", "osqp"])
def test_filter_solution_is_the_qp_optimum(order, solver):
    """Up to five UAVs: an all-ok command satisfies every row, is a KKT point of the QP and equals a
    dense SLSQP solve to 1e-4; a command with a fallback is never given on a QP SLSQP finds feasible."""
    reached = dict.fromkeys(OPTIMUM_LEAST, 0)

    @settings(max_examples=OPTIMUM_EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow],
              database=None)
    @given(seed=st.integers(0, 2**31 - 1), n=st.integers(2, 5))
    def optimum(seed, n):
        rng = np.random.default_rng(seed)
        snap = _random_snapshot(rng, n, spread=1.2)
        assume(_no_touchdown(snap).all())
        control = _control(order=order, solver=solver)
        tau = np.full(n, 0.5)
        command = SafetyFilter(control, tau).step(snap)
        A, lb = _all_rows(control, snap, tau)
        u = command.velocity.ravel()
        assert np.isfinite(u).all() and np.abs(u).max() <= SIGMA + 1e-9
        reference = _dense_reference(command.nominal.ravel(), A, lb, SIGMA)
        if not (command.status == STATUS_OK).all():
            assert not (reference.success and np.min(A @ reference.x - lb) > 1e-6), "filter gave up on a feasible QP"
            return
        assert np.min(A @ u - lb) >= -1e-6, "a row is violated"
        assert _kkt_residual(u, command.nominal.ravel(), A, lb, SIGMA) < 1e-6, "not a KKT point"
        reached["optimum"] += 1
        if reference.success:
            np.testing.assert_allclose(u, reference.x, atol=1e-4)
            reached["reference"] += 1

    optimum()
    assert all(reached[k] >= least for k, least in OPTIMUM_LEAST.items()), reached


def _reference_rows(control, snap, tau):
    """The rows the filter promises, built here from the snapshot: (landing a (N, 3), lb (N,), used (N,))
    and every pair (i, j, ci, cj, lb). Landing rows are used for controlled UAVs with a fresh pad,
    off the pad's axis and outside their touchdown zone; pair radii grow by ``radius_margin_m``."""
    b = control.barrier
    gains = LawGains.of(control, per_axis_tau(tau))
    landing = landing_rows(gains, snap.position, snap.velocity, snap.pad_position, snap.pad_velocity,
                           snap.pad_acceleration)
    zone = touchdown_zone(control.touchdown, snap.position - snap.pad_position, landing.axis_distance,
                          snap.velocity - snap.pad_velocity, snap.touchdown)
    used = snap.controlled & snap.landing & (landing.axis_distance >= b.axis_epsilon_m) & ~zone
    i, j = np.triu_indices(snap.n_uavs, 1)
    pairs = pair_rows(gains, snap.position, snap.velocity, snap.radius + b.radius_margin_m, snap.controlled, i, j)
    return landing, used, pairs


def _gaps(landing, pairs, u):
    """Landing and pair row gaps ``left - lb`` at the commands ``u`` (N, 3)."""
    return (np.einsum("ij,ij->i", landing.a, u) - landing.lb,
            np.einsum("ij,ij->i", pairs.ci, u[pairs.i]) + np.einsum("ij,ij->i", pairs.cj, u[pairs.j]) - pairs.lb)


def _violation_weights(used, pairs, among):
    """Weights of the landing and pair rows in the collisions_relaxed fallback over the UAVs ``among``:
    the collision rows they are in count fully, their landing rows as the filter weighs them beside."""
    landing = np.where(used & among, LANDING_SLACK_WEIGHT_BESIDE_COLLISIONS / SLACK_WEIGHT, 0.0)
    return landing, (among[pairs.i] | among[pairs.j]).astype(float)


def _fallback_objective(landing, used, pairs, nominal, x, among):
    """The collisions_relaxed fallback's objective, divided by its collision slack weight, over the UAVs
    ``among`` (the others held at ``x``) with its gradient in their commands: each row's violation
    squared, weighted (:func:`_violation_weights`), plus the distance to the nominal command squared."""
    landing_weight, pair_weight = _violation_weights(used, pairs, among)
    landing_gap, pair_gap = _gaps(landing, pairs, x)
    landing_short, pair_short = np.minimum(landing_gap, 0.0), np.minimum(pair_gap, 0.0)
    away = np.where(among[:, None], x - nominal, 0.0)
    value = (np.sum(landing_weight * landing_short ** 2) + np.sum(pair_weight * pair_short ** 2)
             + np.sum(away ** 2) / SLACK_WEIGHT)
    gradient = (2.0 * landing_weight * landing_short)[:, None] * landing.a + 2.0 * away / SLACK_WEIGHT
    np.add.at(gradient, pairs.i, (2.0 * pair_weight * pair_short)[:, None] * pairs.ci)
    np.add.at(gradient, pairs.j, (2.0 * pair_weight * pair_short)[:, None] * pairs.cj)
    return value, gradient


def _lower_bound_over_box(value, gradient, x, sigma):
    """A lower bound of a convex function's minimum over the box ``|y| <= sigma`` from its ``value``
    and ``gradient`` at ``x`` (both over the free coordinates): ``f(y) >= f(x) + g . (y - x)``, least
    at ``y = -sigma sign(g)``. It equals the minimum at the minimiser."""
    return value - float(np.sum(gradient * x + sigma * np.abs(gradient)))


def _fallback_certificates(landing, used, pairs, nominal, x, among, sigma):
    """For the collisions_relaxed command ``x`` of the UAVs ``among``: (the fallback's objective at
    ``x``, a lower bound of its minimum over the box, a lower bound of the least violation part
    alone over the box). Both bounds are exact for convex functions (:func:`_lower_bound_over_box`):
    the objective is squared hinges of affine gaps plus a squared distance."""
    free = np.flatnonzero(among)
    value, gradient = _fallback_objective(landing, used, pairs, nominal, x, among)
    distance = np.sum((x[free] - nominal[free]) ** 2) / SLACK_WEIGHT
    distance_gradient = 2.0 * (x[free] - nominal[free]) / SLACK_WEIGHT
    least = _lower_bound_over_box(value, gradient[free], x[free], sigma)
    least_violation = _lower_bound_over_box(value - distance, gradient[free] - distance_gradient, x[free], sigma)
    return value, least, least_violation


def _crowded_fleet(rng, n):
    """``(snapshot, tau (N, 2))``: a random fleet (:func:`_fleet_near_touchdown` or
    :func:`_random_snapshot`), in a third of the cases as it comes, in a third with some UAVs just
    above their landing boundary and descending fast (landing rows that cannot hold: their pads
    moved under them), in a third with a pair, away from the others, closing fast at less than a
    metre with a slow lag, mostly one of them an obstacle (collision rows that cannot hold): every
    status the filter has."""
    snap = _fleet_near_touchdown(rng, n, 2) if rng.random() < 0.3 else _random_snapshot(
        rng, n, spread=float(rng.uniform(0.6, 1.0) * np.sqrt(n)), controlled=rng.random(n) > 0.1)
    position, velocity, pad = snap.position.copy(), snap.velocity.copy(), snap.pad_position.copy()
    tau = rng.uniform(0.3, 0.9, (n, 2))
    case = rng.integers(3)
    if case == 1:
        sinking = rng.random(n) < 0.2
        pad[sinking] = position[sinking] - np.column_stack((rng.uniform(0.3, 0.8, (sinking.sum(), 2)),
                                                            rng.uniform(0.05, 0.3, sinking.sum())))
        velocity[sinking] = [0.0, 0.0, -2.0]
    controlled = snap.controlled.copy()
    if case == 2:
        away = np.abs(position).max() + 3.0
        gap, closing = rng.uniform(0.55, 0.8), rng.uniform(0.6, 1.2)
        position[:2] = [[away, 0.0, 2.0], [away + gap, 0.0, 2.0]]
        velocity[:2] = [[closing, 0.0, 0.0], [-closing, 0.0, 0.0]]
        tau[:2] = rng.uniform(1.0, 1.6, (2, 2))
        controlled[:2] = [True, rng.random() < 0.3]  # the second one, mostly, an obstacle
    return dataclasses.replace(snap, position=position, velocity=velocity, pad_position=pad,
                               controlled=controlled), tau


EVERY_ROW_EXAMPLES = 60
#: examples of the every-row property that reach its assertions, at least, and among them those with
#: each status (order 1 never relaxes a collision row: moving apart at the box's limit satisfies it)
#: each status must be reached this often; the order-1 landing row recovers within the box from any
#: depth below its boundary (its saturating class-K function), so it is never relaxed
EVERY_ROW_LEAST = {1: {"checked": EVERY_ROW_EXAMPLES, "ok": 15, "landing_relaxed": 0, "collisions_relaxed": 0},
                   2: {"checked": EVERY_ROW_EXAMPLES, "ok": 4, "landing_relaxed": 10, "collisions_relaxed": 5}}


@pytest.mark.parametrize("order, tau_fast_ratio", [(1, 1.0), (2, 1.0), (2, 0.28)])
def test_every_row_its_status_promises_holds_at_fleet_scale(order, tau_fast_ratio):
    """Up to 40 UAVs, against rows built here from the snapshot (every pair, no pruning): an ``ok``
    UAV's landing row and every collision row of an ``ok`` or ``landing_relaxed`` UAV hold to 1e-6;
    a ``collisions_relaxed`` UAV's rows cannot all hold in the box, and its command comes as near to
    its collision rows as the box allows (the fallback's objective, collision violations first,
    within 1e-3 of its minimum: convexity bounds both from below); ``braking`` and ``idle`` UAVs get zero; every
    command is finite, inside the box."""
    least = EVERY_ROW_LEAST[order]
    reached = dict.fromkeys(least, 0)

    # derandomized: the same examples every run, so that each status is reached as often every time
    @settings(max_examples=EVERY_ROW_EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow],
              database=None, derandomize=True)
    @given(seed=st.integers(0, 2**31 - 1), n=st.integers(2, 40))
    def every_row_holds(seed, n):
        rng = np.random.default_rng(seed)
        snap, tau = _crowded_fleet(rng, n)
        assume(np.min(np.linalg.norm(snap.position[:, None] - snap.position[None], axis=2)
                      + 10.0 * np.eye(n)) > 0.5)  # h_s > 0 for every pair: the filter's invariant
        control = _control(order=order, tau_fast_ratio=tau_fast_ratio, landing_shape="paper")
        command = SafetyFilter(control, tau).step(snap)
        u, status = command.velocity, command.status
        assert np.isfinite(u).all() and np.abs(u).max() <= SIGMA + 1e-9
        landing, used, pairs = _reference_rows(control, snap, tau)
        landing_gap, pair_gap = _gaps(landing, pairs, u)
        ok = snap.controlled & (status == STATUS_OK)
        hard = ok | (snap.controlled & (status == STATUS_LANDING_RELAXED))
        assert np.all(landing_gap[ok & used] >= -1e-6), "an ok UAV's landing row is violated"
        assert np.all(pair_gap[hard[pairs.i] | hard[pairs.j]] >= -1e-6), "a hard collision row is violated"
        stopped = (status == STATUS_BRAKING) | (status == STATUS_IDLE)
        assert np.all(u[stopped] == 0.0)
        relaxed = snap.controlled & (status == STATUS_COLLISIONS_RELAXED)
        if relaxed.any():
            value, least, least_violation = _fallback_certificates(landing, used, pairs, command.nominal, u,
                                                                   relaxed, SIGMA)
            assert least_violation > 0.0, "collisions relaxed though every row could hold"
            assert value <= least * (1.0 + 1e-3) + 1e-9, "not the nearest the box allows to the collision rows"
        reached["checked"] += 1
        for name, code in (("ok", STATUS_OK), ("landing_relaxed", STATUS_LANDING_RELAXED),
                           ("collisions_relaxed", STATUS_COLLISIONS_RELAXED)):
            reached[name] += int((snap.controlled & (status == code)).any())

    every_row_holds()
    assert all(reached[k] >= at_least for k, at_least in least.items()), reached


@pytest.mark.parametrize("order, tau_fast_ratio", LAWS)
@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(2, 60))
def test_pruned_filter_equals_all_pairs_filter(order, tau_fast_ratio, seed, n):
    rng = np.random.default_rng(seed)
    spread = float(rng.uniform(1.0, 12.0))
    controlled = rng.random(n) > 0.15
    snap = _random_snapshot(rng, n, spread=spread, controlled=controlled)
    tau = np.full(n, 0.5)
    pruned = SafetyFilter(_control(order=order, pruning=True, tau_fast_ratio=tau_fast_ratio), tau).step(snap)
    full = SafetyFilter(_control(order=order, pruning=False, tau_fast_ratio=tau_fast_ratio), tau).step(snap)
    if (full.status[controlled] == STATUS_OK).all():
        np.testing.assert_array_equal(pruned.status, full.status)
        np.testing.assert_allclose(pruned.velocity, full.velocity, atol=1e-6)
    else:  # the all-pairs QP fails as a whole; the split one only in the failing component (its
        # fallbacks: the every-row property)
        assert (pruned.status[controlled] != STATUS_OK).any()


@pytest.mark.parametrize("order, tau_fast_ratio", LAWS)
def test_row_generation_equals_the_all_pairs_filter_when_it_needs_more_rounds(order, tau_fast_ratio, monkeypatch):
    """Rows left out of the first round that its answer violates are added and their components solved
    again; the commands are those of the all-pairs QP, including on ticks that took several rounds."""
    rounds = [0]  # rounds of the tick under test (the last entry; a filter's warm-up tick counts in the one before)
    solve_rows = SafetyFilter._solve_rows

    def counting(self, *args):
        rounds[-1] += 1
        return solve_rows(self, *args)

    monkeypatch.setattr(SafetyFilter, "_solve_rows", counting)
    rng = np.random.default_rng(17 + order + _seed(tau_fast_ratio))
    compared = several = 0
    for _ in range(120):  # the lag class's tighter rows leave fewer all-pairs QPs feasible
        n = int(rng.integers(25, 60))
        controlled = rng.random(n) > 0.1
        snap = _random_snapshot(rng, n, spread=float(rng.uniform(2.0, 8.0)), controlled=controlled)
        tau = np.full(n, 0.5)
        barrier = dict(tau_fast_ratio=tau_fast_ratio, landing_shape="paper")  # UAVs above their boundaries: QPs solve
        pruned_filter = SafetyFilter(_control(order=order, **barrier), tau)
        rounds.append(0)
        pruned = pruned_filter.step(snap)
        full = SafetyFilter(_control(order=order, pruning=False, **barrier), tau).step(snap)
        if (full.status[controlled] == STATUS_OK).all():
            np.testing.assert_array_equal(pruned.status, full.status)
            np.testing.assert_allclose(pruned.velocity, full.velocity, atol=1e-6)
            compared += 1
            several += int(rounds[-1] >= 2)
    assert compared >= 15 and several >= 1  # ticks that needed a second round were among those compared


def _fleet_near_touchdown(rng, n, order):
    """A random snapshot with every feature the rows have: UAVs low over their pads (touchdown zone,
    with and without last tick's flag), some on the pad axis, obstacles, dropped landing rows, held targets."""
    snap = _random_snapshot(rng, n, spread=1.5, controlled=rng.random(n) > 0.2)
    position, velocity = snap.position.copy(), snap.velocity.copy()
    near = rng.random(n) < 0.4
    position[near] = snap.pad_position[near] + rng.uniform(-0.2, 0.2, (near.sum(), 3))
    position[near, 2] = snap.pad_position[near, 2] + rng.uniform(0.0, 0.35, near.sum())
    velocity[near] = snap.pad_velocity[near] + rng.uniform(-0.15, 0.15, (near.sum(), 3))
    on_axis = rng.random(n) < 0.1
    position[on_axis, :2] = snap.pad_position[on_axis, :2]
    target = snap.pad_position.copy()
    target[rng.random(n) < 0.2, 2] += 1.0
    return dataclasses.replace(snap, position=position, velocity=velocity, target_position=target,
                               landing=rng.random(n) > 0.1, touchdown=rng.random(n) < 0.4,
                               radius=rng.uniform(0.2, 0.3, n))


@pytest.mark.parametrize("shape", ["paper", "bowl"])
@pytest.mark.parametrize("order, tau_fast_ratio", LAWS)
def test_small_fleet_kernel_equals_vectorized_path(order, tau_fast_ratio, shape):
    """One-QP fleets build their QP with a compiled kernel (gcs.control.small_fleet); the all-pairs
    filter builds the same fixed-shape QP with numpy. Every output must agree, commands to 1e-9
    (UAVs below their boundaries, on the recovery branch, included; with and without the nominal's turn)."""
    rng = np.random.default_rng(order * 100 + _seed(tau_fast_ratio) + len(shape))
    fallbacks = 0
    for case in range(300):
        n = 1 + case % ONE_QP_UP_TO["daqp"]
        snap = _fleet_near_touchdown(rng, n, order)
        tau = [np.full(n, 0.5), rng.uniform(0.3, 0.9, (n, 2)), rng.uniform(0.3, 0.9, (n, 3))][case % 3]
        barrier = dict(tau_fast_ratio=tau_fast_ratio, radius_margin_m=[0.0, 0.1][case % 2], landing_shape=shape,
                       cone_radius_m=float(rng.uniform(0.8, 2.5)), clearance_m=float(rng.uniform(0.5, 1.5)))
        turn = [0.0, 15.0, 40.0][case % 3]
        kernel = SafetyFilter(_control(order=order, nominal_turn_deg=turn, **barrier), tau)
        assert kernel._small is not None  # the path under test
        vectorized = SafetyFilter(_control(order=order, pruning=False, nominal_turn_deg=turn, **barrier), tau)
        a, b = kernel.step(snap), vectorized.step(snap)
        np.testing.assert_array_equal(a.status, b.status)
        np.testing.assert_allclose(a.velocity, b.velocity, atol=1e-9, rtol=0)
        for name in ("nominal", "h_landing", "h_pairs"):
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), atol=1e-12, rtol=0)
        np.testing.assert_array_equal(a.in_touchdown_zone, b.in_touchdown_zone)
        np.testing.assert_array_equal(a.pairs, b.pairs)
        assert a.active_rows == b.active_rows and a.max_violation == pytest.approx(b.max_violation, abs=1e-9)
        fallbacks += int(not a.all_ok)
    assert 0 < fallbacks < 300  # both the QP and the fallback chain were exercised


def test_small_fleet_kernel_brakes_on_non_finite_snapshots():
    """The kernel hands a snapshot with a number that is not finite, in it or in the rows computed from
    it, to the vectorized path, which brakes (or decides as it decides when only the rows overflow)."""
    rng = np.random.default_rng(5)
    for value in (np.inf, -np.inf, np.nan):
        snap = _random_snapshot(rng, 3)
        pad_acceleration = snap.pad_acceleration.copy()
        pad_acceleration[1, 2] = value
        command = SafetyFilter(_control(order=2), np.full(3, 0.5)).step(
            dataclasses.replace(snap, pad_acceleration=pad_acceleration))
        assert (command.status == STATUS_BRAKING).all() and np.all(command.velocity == 0.0)
    huge = _random_snapshot(rng, 3)  # finite, but its sum overflows: decided as the vectorized path decides
    position = huge.position.copy()
    position[:, 0] = [1e308, 1e308, -1e308]
    huge = dataclasses.replace(huge, position=position)
    with np.errstate(all="ignore"):
        kernel = SafetyFilter(_control(order=1), np.full(3, 0.5)).step(huge)
        vectorized = SafetyFilter(_control(order=1, pruning=False), np.full(3, 0.5)).step(huge)
    np.testing.assert_array_equal(kernel.status, vectorized.status)
    np.testing.assert_array_equal(kernel.velocity, vectorized.velocity)


@pytest.mark.parametrize("n", [3, 30])
def test_nominal_command_inside_every_row_is_returned_without_a_solve(n):
    """When the box-clipped nominal command satisfies every row it is the QP's optimum: no backend call."""
    rng = np.random.default_rng(n)
    position = np.stack((np.arange(n) * 4.0, np.zeros(n), np.full(n, 1.5)), axis=1)  # far apart, high above
    pad = position - [0.0, 0.0, 1.4]
    snap = Snapshot.landing_fleet(0.0, position, rng.uniform(-0.2, 0.2, (n, 3)), pad, np.zeros((n, 3)),
                                  np.full(n, 0.25))
    snap = dataclasses.replace(snap, target_position=pad + rng.uniform(-3.0, 3.0, (n, 3)) * [1, 1, 0])
    filter_ = SafetyFilter(_control(order=2), np.full(n, 0.5))
    command = filter_.step(snap)
    assert (command.status == STATUS_OK).all() and command.solve_time_s == 0.0
    np.testing.assert_array_equal(command.velocity, np.clip(command.nominal, -SIGMA, SIGMA))
    assert np.abs(command.nominal).max() > SIGMA  # the box did clip
    A, lb = _all_rows(_control(order=2), snap, np.full(n, 0.5))
    assert np.min(A @ command.velocity.ravel() - lb) > 0.0


@pytest.mark.parametrize("order, tau_fast_ratio", LAWS)
def test_pairs_beyond_the_candidate_radius_cannot_bind(order, tau_fast_ratio):
    """The k-d tree's radius (in the space of ``candidate_points``) is exact: no pair farther apart has a
    row that can bind, for any speeds, lags per axis, obstacles and radii."""
    rng = np.random.default_rng(order + _seed(tau_fast_ratio))
    far_pairs = 0
    for _ in range(40):
        n = 60
        snap = _random_snapshot(rng, n, spread=float(rng.uniform(2.0, 30.0)), controlled=rng.random(n) > 0.2)
        velocity = rng.uniform(-1.0, 1.0, (n, 3)) * rng.uniform(0.0, 3.0)
        radius = rng.uniform(0.15, 0.35, n)
        tau = rng.uniform(0.3, 1.0, (n, 3))
        gains = LawGains.of(_control(order=order, tau_fast_ratio=tau_fast_ratio), tau)
        i, j = np.triu_indices(n, 1)
        rows = pair_rows(gains, snap.position, velocity, radius, snap.controlled, i, j)
        points = candidate_points(gains, snap.position, velocity)
        reach = candidate_radius(gains, float(radius.max()), float(np.linalg.norm(velocity, axis=1).max()))
        distance = np.linalg.norm(points[i] - points[j], axis=1)
        far = distance > reach
        if order == 2:  # each pair's own radius from its radii and speeds, tighter still
            speed = np.linalg.norm(velocity, axis=1)
            own = pair_candidate_radius(gains, radius[i] + radius[j], speed[i] + speed[j])
            assert np.all(own <= reach + 1e-9)
            far |= distance > own
        assert not rows_that_can_bind(rows.lb, SIGMA, rows.ci, rows.cj)[far].any()
        far_pairs += np.count_nonzero(far)
    assert far_pairs > 10000


@pytest.mark.parametrize("order, tau_fast_ratio", LAWS)
def test_kept_pair_rows_are_the_reference_rows_that_can_bind(order, tau_fast_ratio):
    """The compiled search and rows (``kept_pairs``) return exactly the rows of ``rows.pair_rows`` over all
    pairs that can bind and have a controlled end, sorted by pair, for any speeds, lags per axis, obstacles,
    radii and spreads (sparse fleets, one cell, empty results)."""
    rng = np.random.default_rng(40 + order + _seed(tau_fast_ratio))
    kept_total = 0
    for case in range(60):
        n = int(rng.integers(1, 80))
        snap = _random_snapshot(rng, n, spread=float(rng.uniform(0.5, 40.0)), controlled=rng.random(n) > 0.2)
        velocity = rng.uniform(-1.0, 1.0, (n, 3)) * rng.uniform(0.0, 3.0)
        radius = rng.uniform(0.15, 0.35, n)
        gains = LawGains.of(_control(order=order, tau_fast_ratio=tau_fast_ratio), rng.uniform(0.3, 1.0, (n, 3)))
        i, j = np.triu_indices(n, 1)
        reference = pair_rows(gains, snap.position, velocity, radius, snap.controlled, i, j)
        on = rows_that_can_bind(reference.lb, SIGMA, reference.ci, reference.cj)
        on &= snap.controlled[i] | snap.controlled[j]
        kept = kept_pair_rows(gains, snap.position, velocity, radius, snap.controlled)
        np.testing.assert_array_equal(kept.i, i[on])
        np.testing.assert_array_equal(kept.j, j[on])
        for name in ("h", "ci", "cj", "lb"):
            np.testing.assert_allclose(getattr(kept, name), getattr(reference, name)[on], rtol=1e-12, atol=1e-12)
        kept_total += kept.i.size
    assert kept_total > 200


@pytest.mark.parametrize("tau_fast_ratio", [1.0, 0.28, LAG_CLASS])
def test_within_pair_candidate_radius_is_the_radius_test(tau_fast_ratio):
    """The filter's per-pair test (a quadratic in the distance) keeps exactly the pairs within the radius."""
    rng = np.random.default_rng(10 * _seed(tau_fast_ratio))
    gains = LawGains.of(_control(order=2, tau_fast_ratio=tau_fast_ratio), rng.uniform(0.3, 1.0, (5, 3)))
    reach = float(rng.uniform(0.3, 0.8))
    closing_speed = rng.uniform(0.0, 6.0, 20000)
    radius = pair_candidate_radius(gains, reach, closing_speed)
    distance = radius * rng.uniform(0.5, 1.5, closing_speed.size)
    quadratic = tuple(gains.radius_quadratic)
    inside = np.array([within_pair_candidate_radius(d * d, reach, w, quadratic)
                       for d, w in zip(distance, closing_speed)])
    clear = np.abs(distance / radius - 1.0) > 1e-12  # rounding decides on the boundary itself
    np.testing.assert_array_equal(inside[clear], (distance <= radius)[clear])
    assert 0 < np.count_nonzero(inside) < inside.size


def test_pruned_rows_hold_for_every_command_in_the_box():
    """The pruning bound: a pair row left out holds at all corners of the box (and so everywhere)."""
    rng = np.random.default_rng(3)
    snap = _random_snapshot(rng, 30, spread=8.0)
    for order, tau_fast_ratio in LAWS:
        control = _control(order=order, tau_fast_ratio=tau_fast_ratio)
        tau = np.full(30, 0.5)
        kept = {tuple(p) for p in SafetyFilter(control, tau).step(snap).pairs.tolist()}
        A, lb = _all_rows(control, snap, tau)
        corners = SIGMA * np.sign(rng.standard_normal((400, A.shape[1])))
        landing_count = A.shape[0] - 30 * 29 // 2
        i, j = np.triu_indices(30, 1)
        for k in range(i.size):
            if (i[k], j[k]) in kept:
                continue
            row = A[landing_count + k]
            worst = -SIGMA * np.abs(row).sum()
            assert lb[landing_count + k] <= worst + 1e-12
            assert np.min(corners @ row) >= lb[landing_count + k] - 1e-9


def _project(target, a, b):
    """``project_one_halfspace_box`` on each row of ``target``, ``a`` (K, 3) and ``b`` (K,): ``(u, feasible)``."""
    answers = [project_one_halfspace_box(tuple(t), tuple(c), float(bound), SIGMA) for t, c, bound in zip(target, a, b)]
    return np.array([answer[1:] for answer in answers]), np.array([answer[0] for answer in answers])


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-5, 5), min_size=3, max_size=3), st.lists(st.floats(-3, 3), min_size=3, max_size=3),
       st.floats(-15, 15))
@example(target=[0.0, 0.0, -4.3468], a=[0.0, 0.5, 1.5], b=4.0)  # b is the row's largest value over the box
@example(target=[0.0, 2.0, -3.0], a=[0.0, 2.0, 2.0], b=1.1754943508222875e-38)  # b lost in rounding: was 0 / 0
def test_closed_form_projection_matches_dense_solve(target, a, b):
    """Where ``b`` is the row's largest value over the box (to rounding) only the corner reaches it,
    and rounding may call the row infeasible: either answer is right there, a claimed solution
    must still hold."""
    target, a = np.array(target), np.array(a)
    assume(np.abs(a).sum() >= 1e-3)
    u, feasible = _project(target[None], a[None], np.array([b]))
    reach = SIGMA * np.abs(a).sum()
    reachable = reach >= b
    if abs(reach - b) > 1e-9 * (1.0 + abs(b)):
        assert feasible[0] == reachable
    if feasible[0]:
        assert a @ u[0] >= b - 1e-9 and np.abs(u[0]).max() <= SIGMA
        assert _kkt_residual(u[0], target, a[None], np.array([b]), SIGMA) < 1e-7
        ref = _dense_reference(target, a[None], np.array([b]), SIGMA)
        if ref.success:
            assert 0.5 * np.sum((u[0] - target) ** 2) <= 0.5 * np.sum((ref.x - target) ** 2) + 1e-7


def test_closed_form_projection_of_many_rows_matches_one_qp_each():
    """The closed form on many UAVs (zero coefficients, targets on a face and rows no box point
    satisfies among them) against DAQP solving each UAV's QP."""
    rng = np.random.default_rng(11)
    k = 400
    target = rng.normal(0.0, 3.0, (k, 3))
    target[rng.random((k, 3)) < 0.1] = SIGMA
    a = rng.normal(0.0, 1.0, (k, 3))
    a[rng.random((k, 3)) < 0.15] = 0.0
    b = rng.normal(2.0, 5.0, k)
    u, feasible = _project(target, a, b)
    np.testing.assert_array_equal(feasible, SIGMA * np.abs(a).sum(axis=1) >= b)
    assert 0 < np.count_nonzero(~feasible) < k
    clipped = np.clip(target, -SIGMA, SIGMA)
    np.testing.assert_array_equal(u[~feasible], clipped[~feasible])
    moved = 0
    for row in np.flatnonzero(feasible):
        x, _, exitflag, _ = daqp.solve(np.eye(3), -target[row], a[row][None], np.array([SIGMA] * 3 + [1e30]),
                                       np.array([-SIGMA] * 3 + [b[row]]), np.zeros(4, dtype=np.intc),
                                       primal_tol=1e-12)
        assert exitflag == 1
        np.testing.assert_allclose(u[row], x, atol=1e-9)
        moved += int(a[row] @ clipped[row] < b[row])
    assert moved > 100  # most rows needed the breakpoint search, not just the box projection


def test_landing_row_dropped_on_the_pad_axis_of_the_paper_shape_kept_on_the_bowls():
    """On the axis of the paper's cone point the row is dropped (the nominal command goes through); the
    bowl is smooth there and its row slows a UAV 16 cm above the pad (above a touchdown zone 10 cm high) that
    is told to dive through it."""
    pad = np.array([[0.0, 0.0, 0.1]])
    snap = Snapshot.landing_fleet(0.0, np.array([[0.0, 0.0, 0.26]]), np.zeros((1, 3)), pad, np.zeros((1, 3)),
                                  np.array([0.25]))
    snap = dataclasses.replace(snap, target_position=pad - [0.0, 0.0, 2.0])
    low_zone = TouchdownConfig(height_m=0.1, exit_height_m=0.1)
    for order in (1, 2):
        paper = SafetyFilter(_control(order=order, landing_shape="paper"), np.array([0.5])).step(snap)
        np.testing.assert_allclose(paper.velocity, np.clip(paper.nominal, -SIGMA, SIGMA))
        assert paper.active_rows == 0 and paper.velocity[0, 2] == -SIGMA
        bowl_control = _control(order=order, landing_shape="bowl").model_copy(update={"touchdown": low_zone})
        bowl = SafetyFilter(bowl_control, np.array([0.5])).step(snap)
        assert bowl.active_rows == 1 and (bowl.status == STATUS_OK).all()
        expected = -10.0 * 0.16 if order == 1 else -0.5 * 9.0 * 0.16  # rho_l h; order 2: tau k1 k2 h
        assert bowl.velocity[0, 2] == pytest.approx(expected, abs=1e-6)


def test_nominal_turn_rotates_the_horizontal_tracking_command_clockwise():
    """``nominal_turn_deg``: the tracking part of the nominal command turned to the right (seen from above),
    its vertical part and the target's velocity untouched; a UAV due west of its target heads east-south-east."""
    position = np.array([[-3.0, 0.0, 1.5]])
    pad = np.array([[0.0, 0.0, 0.1]])
    pad_velocity = np.array([[0.3, -0.2, 0.0]])
    snap = Snapshot.landing_fleet(0.0, position, np.zeros((1, 3)), pad, pad_velocity, np.array([0.25]))
    for pruning in (True, False):
        straight = SafetyFilter(_control(nominal_turn_deg=0.0, pruning=pruning), np.array([0.5])).step(snap).nominal
        turned = SafetyFilter(_control(nominal_turn_deg=30.0, pruning=pruning), np.array([0.5])).step(snap).nominal
        tracking = straight[0] - [0.3, -0.2, 0.0]
        np.testing.assert_allclose(tracking, [6.0, 0.0, -2.8])
        np.testing.assert_allclose(turned[0], [6.0 * np.cos(np.pi / 6) + 0.3, -6.0 * np.sin(np.pi / 6) - 0.2, -2.8])


@pytest.mark.parametrize("order", [2])
def test_collision_rows_stay_hard_when_landing_rows_are_infeasible(order):
    """Two UAVs 0.6 m apart (radii 0.25 m), far below their landing boundaries and sinking: their
    landing rows cannot hold in the box, the filter relaxes them and keeps the pair row, which the
    command satisfies (built here from the snapshot). Order 2 only: the order-1 landing row recovers
    within the box from any depth (its saturating class-K function), so it is never infeasible."""
    position = np.array([[0.5, 0.0, -0.4], [0.5, 0.6, -0.4]])
    pad = np.array([[0.0, 0.0, 0.1], [5.0, 5.0, 0.1]])
    velocity = np.array([[0.0, 0.0, -2.0], [0.0, 0.0, -2.0]])
    snap = Snapshot.landing_fleet(0.0, position, velocity, pad, np.zeros((2, 3)), np.full(2, 0.25))
    control, tau = _control(order=order, landing_shape="paper"), np.full(2, 0.5)
    command = SafetyFilter(control, tau).step(snap)
    assert np.isfinite(command.velocity).all() and np.abs(command.velocity).max() <= SIGMA + 1e-9
    assert (command.status == STATUS_LANDING_RELAXED).all(), command.status
    landing, used, pairs = _reference_rows(control, snap, tau)
    landing_gap, pair_gap = _gaps(landing, pairs, command.velocity)
    assert used.all() and (landing_gap < -1e-3).any(), "a landing row was broken"
    assert pair_gap.min() >= -1e-6, "the pair row is broken"


@pytest.mark.parametrize("solver", ["daqp", "osqp"])
def test_uavs_closing_too_fast_for_their_lag_are_turned_apart_not_stopped(solver):
    """Order 2, tau 1.5 s: two UAVs 0.9 m apart closing at 3 m/s cannot satisfy their collision row
    inside the box. The fallback's command drives them apart at the box's limit along the line
    between them (a zero command would leave them closing for about tau)."""
    position = np.array([[0.0, 0.0, 1.0], [0.9, 0.0, 1.0]])
    velocity = np.array([[1.5, 0.0, 0.0], [-1.5, 0.0, 0.0]])
    pad = np.array([[5.0, 0.0, 0.1], [-5.0, 0.0, 0.1]])
    snap = Snapshot.landing_fleet(0.0, position, velocity, pad, np.zeros((2, 3)), np.full(2, 0.25))
    command = SafetyFilter(_control(order=2, solver=solver), np.full(2, 1.5)).step(snap)
    assert (command.status == STATUS_COLLISIONS_RELAXED).all()
    assert np.isfinite(command.velocity).all() and np.abs(command.velocity).max() <= SIGMA + 1e-9
    np.testing.assert_allclose(command.velocity[:, 0], [-SIGMA, SIGMA], atol=1e-3)


def test_nan_snapshot_brakes_and_returns_finite_commands():
    snap = Snapshot.landing_fleet(0.0, np.array([[np.nan, 0, 1], [1, 1, 1]]), np.zeros((2, 3)),
                                  np.zeros((2, 3)), np.zeros((2, 3)), np.full(2, 0.25))
    command = SafetyFilter(_control(), np.full(2, 0.5)).step(snap)
    assert np.isfinite(command.velocity).all()
    assert (command.status == STATUS_BRAKING).all()


def test_obstacle_is_avoided_but_not_commanded():
    """An uncontrolled UAV keeps no command; the controlled one heading at it is slowed by the pair row."""
    position = np.array([[0.0, 0.0, 1.0], [0.6, 0.0, 1.0]])
    pad = np.array([[3.0, 0.0, -0.2], [0.6, 0.0, 0.1]])  # UAV 0 above its boundary: tracking at full gain
    snap = Snapshot.landing_fleet(0.0, position, np.zeros((2, 3)), pad, np.zeros((2, 3)), np.full(2, 0.25),
                                  controlled=np.array([True, False]))
    command = SafetyFilter(_control(order=1), np.full(2, 0.5)).step(snap)
    assert np.all(command.velocity[1] == 0.0)
    r = position[0] - position[1]
    h = r @ r - 0.25
    assert 2 * r @ command.velocity[0] >= -10.0 * h - 1e-6
    assert command.velocity[0, 0] < command.nominal[0, 0] - 0.1


def test_connected_labels_finds_components():
    labels = connected_labels(7, np.array([0, 1, 4, 6]), np.array([1, 2, 5, 5]))
    assert labels.tolist() == [0, 0, 0, 3, 4, 4, 4]


def _random_blocks(rng, sizes, heights):
    """Random block-diagonal rows (block k: ``heights[k]`` rows over ``sizes[k]`` variables), their
    offsets, a target, lower bounds and the box half-width, for ``solve_blocks``."""
    A = [rng.standard_normal((m, n)) for n, m in zip(sizes, heights)]
    x_at, row_at = np.concatenate(([0], np.cumsum(sizes))), np.concatenate(([0], np.cumsum(heights)))
    target = rng.uniform(-3, 3, x_at[-1])
    lb = rng.uniform(-1, 1, row_at[-1])
    return A, x_at, row_at, target, lb, np.full(x_at[-1], SIGMA)


def _stored(A):
    """The blocks ``A`` row by row back to back, and where each starts: ``solve_blocks``'s ``entries, entry_at``."""
    return np.concatenate([block.ravel() for block in A]), np.concatenate(([0], np.cumsum([block.size for block in A])))


@pytest.mark.parametrize("solver", ["daqp", "osqp"])
@pytest.mark.parametrize("sizes, heights", [([3, 6, 9, 3], [1, 3, 4, 2]),  # one DAQP group
                                            ([6, 6, 6, 6, 9, 30, 3, 12, 6, 3, 3], [3, 2, 3, 1, 5, 14, 1, 6, 3, 1, 2])])
def test_batched_block_solve_equals_one_solve_per_block(solver, sizes, heights):
    """``solve_blocks`` (the split path's batch, several groups for DAQP) answers each block as ``solve`` alone would."""
    from gcs.control.solvers import make_backend

    A, x_at, row_at, target, lb, half_width = _random_blocks(np.random.default_rng(7), sizes, heights)
    x, solved = make_backend(solver).solve_blocks(target, *_stored(A), lb, half_width, x_at, row_at)
    single = make_backend(solver)
    for k, block in enumerate(A):
        x0, x1, r0, r1 = x_at[k], x_at[k + 1], row_at[k], row_at[k + 1]
        alone, ok = single.solve(target[x0:x1], np.ones(x1 - x0), block, lb[r0:r1], -half_width[x0:x1],
                                 half_width[x0:x1])
        assert solved[k] == ok
        if ok:
            np.testing.assert_allclose(x[x0:x1], alone, atol=1e-9)


def test_batched_block_solve_fails_only_the_infeasible_block():
    """DAQP solves small blocks together; a block that cannot be solved must not fail its neighbours."""
    from gcs.control.solvers import make_backend

    A, x_at, row_at, target, lb, half_width = _random_blocks(np.random.default_rng(11), [3, 3, 6, 3], [1, 2, 2, 1])
    lb[row_at[1]] = 1e3  # block 1 is infeasible in the box
    x, solved = make_backend("daqp").solve_blocks(target, *_stored(A), lb, half_width, x_at, row_at)
    assert solved.tolist() == [True, False, True, True]
    single = make_backend("daqp")
    for k in (0, 2, 3):
        x0, x1, r0, r1 = x_at[k], x_at[k + 1], row_at[k], row_at[k + 1]
        alone, ok = single.solve(target[x0:x1], np.ones(x1 - x0), A[k], lb[r0:r1], -half_width[x0:x1],
                                 half_width[x0:x1])
        assert ok
        np.testing.assert_allclose(x[x0:x1], alone, atol=1e-9)
