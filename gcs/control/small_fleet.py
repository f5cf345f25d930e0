"""The one QP of a small fleet, built and first checked by one compiled kernel.

For a few UAVs a tick is dominated by per-call overhead: numpy's is about a microsecond a call
on arrays of three numbers, and building the rows with numpy takes some forty calls.
:func:`_one_qp_tick` computes the same quantities as :mod:`gcs.control.rows` and
:mod:`gcs.control.nominal` (same formulas, see there) in one numba-compiled loop over the UAVs
and the pairs, straight into the layout of the filter's fixed-shape QP: N landing rows, then one
row per pair ``i < j`` in ``numpy.triu_indices`` order (``A`` (N + P, 3N), UAV ``k``'s command
at columns ``3k:3k+3``). In the same pass it evaluates every row at the nominal command clipped
to the box, so a tick whose clipped nominal command satisfies every row needs no solver at all;
:func:`_settle` checks a solver's answer the same way. World ENU frame, SI units. Tests hold
this path equal to the vectorized one.

The kernels compile on first use (a second or so; numba caches them on disk for later
processes); :class:`SmallFleetLaw` compiles them when it is built, not on the first tick.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from gcs.config import ControlConfig
from gcs.control.barriers import AXIS_DISTANCE_FLOOR
from gcs.control.rows import LawGains
from gcs.control.snapshot import Snapshot

# where each law constant sits in the vector the kernel takes (numba is cheapest with one array; and a
# constant a kernel read from another module would be frozen into numba's cache, which only watches this file)
(_ORDER, _BOWL, _ALPHA, _ALPHA_BETA, _CLEARANCE, _INV_CONE_RADIUS_SQ, _RECOVERY_SPEED, _RHO_L, _RHO_S, _K1, _K2,
 _TAU_FAST_RATIO, _KP, _TURN_COS, _TURN_SIN, _AXIS_EPSILON, _RADIUS_MARGIN, _ZONE_RADIUS, _ZONE_HEIGHT,
 _ZONE_SPEED_SQ, _EXIT_RADIUS, _EXIT_HEIGHT, _DESCENT, _SIGMA, _AXIS_FLOOR, _NO_BOUND, _MARGIN, _BOX_TOLERANCE,
 _ROW_TOLERANCE, _ACTIVE_TOLERANCE, _LAG_CLASS, _CLIMB_BAND, _LAW_SIZE) = range(33)


class SmallFleetTick(NamedTuple):
    """One tick's QP data and what the kernel learnt at the clipped nominal command.

    ``target`` (3N), ``A`` and ``lb`` are the filter's buffers, rewritten by the next tick (``lb``
    is ``no_bound`` where a row is off, ``held`` says which rows are on); the other arrays are new
    each tick. ``x`` is the nominal command clipped to the box (zero for an obstacle) and
    ``holds`` is True when every row holds there with the backend's margin: then ``x`` is the QP's
    exact optimum, ``worst`` the largest violation among held rows (0) and ``active`` how many
    held rows hold with equality (within ``active_tolerance``).
    """

    nominal: np.ndarray  # (N, 3) m/s
    target: np.ndarray
    A: np.ndarray
    lb: np.ndarray
    held: np.ndarray
    h_landing: np.ndarray  # (N,) m
    zone: np.ndarray  # (N,) bool
    h_pairs: np.ndarray  # (K,) m^2, the pairs with a controlled end, in pair order
    x: np.ndarray  # (N, 3) m/s
    holds: bool
    worst: float
    active: int


class Tolerances(NamedTuple):
    """The filter's numerical margins (see :mod:`gcs.control.filter`)."""

    no_bound: float  # the lower bound of a row that is off
    margin: float  # a row holds at a point without a solve when its gap there is at least this
    box: float  # m/s: how far outside the box a solver's answer may be
    row: float  # how far a row of an accepted answer may be violated
    active: float  # a row with a gap smaller than this in magnitude holds with equality


class SmallFleetLaw:
    """The landing and pair rows, touchdown zone and nominal command of a one-QP fleet, compiled.

    ``pair_i``, ``pair_j`` are every pair ``i < j`` (``numpy.triu_indices`` order); ``A`` is the
    filter's (N + P, 3N) buffer, zero outside the entries the kernel writes.
    """

    def __init__(self, control: ControlConfig, gains: LawGains, pair_i: np.ndarray, pair_j: np.ndarray,
                 A: np.ndarray, tolerances: Tolerances):
        barrier, touchdown, shape = control.barrier, control.touchdown, gains.shape
        law = np.zeros(_LAW_SIZE)
        law[_ORDER], law[_BOWL] = gains.order, shape.kind == "bowl"
        law[_ALPHA], law[_ALPHA_BETA] = shape.alpha, shape.alpha * shape.beta
        law[_CLEARANCE], law[_INV_CONE_RADIUS_SQ] = shape.clearance, 1.0 / shape.cone_radius**2
        law[_RECOVERY_SPEED], law[_RHO_L], law[_RHO_S] = gains.recovery_speed, gains.rho_l, gains.rho_s
        law[_K1], law[_K2] = gains.k1, gains.k2
        law[_TAU_FAST_RATIO], law[_KP], law[_SIGMA] = gains.tau_fast_ratio, control.kp, gains.sigma
        turn = math.radians(control.nominal_turn_deg)
        law[_TURN_COS], law[_TURN_SIN] = (math.cos(turn), math.sin(turn)) if turn else (1.0, 0.0)
        law[_AXIS_EPSILON], law[_RADIUS_MARGIN] = shape.axis_epsilon, barrier.radius_margin_m
        law[_ZONE_RADIUS], law[_ZONE_HEIGHT] = touchdown.radius_m, touchdown.height_m
        law[_ZONE_SPEED_SQ] = touchdown.max_relative_speed_mps ** 2
        law[_EXIT_RADIUS], law[_EXIT_HEIGHT] = touchdown.exit_radius_m, touchdown.exit_height_m
        law[_DESCENT], law[_AXIS_FLOOR] = touchdown.descent_speed_mps, AXIS_DISTANCE_FLOOR
        law[_NO_BOUND], law[_MARGIN], law[_BOX_TOLERANCE] = tolerances.no_bound, tolerances.margin, tolerances.box
        law[_ROW_TOLERANCE], law[_ACTIVE_TOLERANCE] = tolerances.row, tolerances.active
        law[_LAG_CLASS], law[_CLIMB_BAND] = gains.lag_class, control.climb_band_m
        self._law = law
        self._inv_tau = np.ascontiguousarray(gains.inv_tau)
        self._pair_i = np.ascontiguousarray(pair_i, dtype=np.int64)
        self._pair_j = np.ascontiguousarray(pair_j, dtype=np.int64)
        n = self._inv_tau.shape[0]
        self._A = A
        self._target = np.zeros(3 * n)
        self._lb = np.zeros(A.shape[0])
        self._held = np.zeros(A.shape[0], dtype=bool)
        # compile the kernels now (or load them from numba's cache), not in flight
        self.tick(_resting_fleet(n), self._pair_i.size)
        self.settle(self._target.copy(), self._target.copy())

    def tick(self, snap: Snapshot, n_kept: int) -> SmallFleetTick | None:
        """The QP data of ``snap``, or None when a number in it, or one computed from it, is not finite.

        ``n_kept`` is the number of pairs with a controlled end. The arrays the kernel returns are
        allocated here: numba's own arrays cost about a microsecond each to hand back.
        """
        n = self._inv_tau.shape[0]
        nominal, x, h_landing, h_pairs = np.empty((n, 3)), np.empty((n, 3)), np.empty(n), np.empty(n_kept)
        zone = np.empty(n, dtype=bool)
        finite, holds, worst, active = _one_qp_tick(
            self._law, self._inv_tau, self._pair_i, self._pair_j, snap.position, snap.velocity, snap.pad_position,
            snap.pad_velocity, snap.pad_acceleration, snap.target_position, snap.target_velocity, snap.radius,
            snap.controlled, snap.landing, snap.touchdown, self._target, self._A, self._lb, self._held, nominal,
            x, h_landing, zone, h_pairs)
        if not (finite and math.isfinite(snap.t)):
            return None
        return SmallFleetTick(nominal=nominal, target=self._target, A=self._A, lb=self._lb, held=self._held,
                              h_landing=h_landing, zone=zone, h_pairs=h_pairs, x=x, holds=holds, worst=worst,
                              active=active)

    def settle(self, x: np.ndarray, half_width: np.ndarray) -> tuple[bool, np.ndarray, float, int]:
        """A solver's answer ``x`` (3N) checked against the last tick: ``(accepted, x clipped, worst, active)``.

        Accepted when ``x`` is finite, inside ``|x| <= sigma`` to ``tolerances.box`` and, clipped to
        ``|x| <= half_width``, meets every row to ``tolerances.row``; ``worst`` and ``active`` as in
        :class:`SmallFleetTick`.
        """
        return _settle(self._law, x, half_width, self._A, self._lb, self._held, self._pair_i, self._pair_j)


def _resting_fleet(n: int) -> Snapshot:
    """A finite snapshot of ``n`` UAVs (only used to compile the kernels)."""
    zeros = np.zeros((n, 3))
    return Snapshot.landing_fleet(0.0, zeros + [0.0, 0.0, 1.0], zeros, zeros, zeros, np.full(n, 0.25))


@njit(cache=True)
def _one_qp_tick(law, inv_tau, pair_i, pair_j, p, v, pad_p, pad_v, pad_a, target_p, target_v, radius, controlled,
                 landing, was_in_zone, target, A, lb, held, nominal, x, h_landing, zone, h_pairs):  # pragma: no cover
    """Fill ``target``, ``A``, ``lb``, ``held`` and the arrays after them (see :class:`SmallFleetTick`);
    return ``(finite, holds, worst, active)`` (``finite`` is False when an input or a row is not)."""
    n, n_pairs = p.shape[0], pair_i.shape[0]
    order, rho_l, k1, k2, cap = law[_ORDER], law[_RHO_L], law[_K1], law[_K2], law[_RECOVERY_SPEED]
    k_sum, k_product, fast, sigma, no_bound = k1 + k2, k1 * k2, law[_TAU_FAST_RATIO], law[_SIGMA], law[_NO_BOUND]
    lag_class = law[_LAG_CLASS] != 0.0
    finite = True
    for k in range(n):
        for axis in range(3):
            finite &= (math.isfinite(p[k, axis]) and math.isfinite(v[k, axis]) and math.isfinite(pad_p[k, axis])
                       and math.isfinite(pad_v[k, axis]) and math.isfinite(pad_a[k, axis])
                       and math.isfinite(target_p[k, axis]) and math.isfinite(target_v[k, axis]))
        finite &= math.isfinite(radius[k])
        ex, ey, ez = p[k, 0] - pad_p[k, 0], p[k, 1] - pad_p[k, 1], p[k, 2] - pad_p[k, 2]
        wx, wy, wz = v[k, 0] - pad_v[k, 0], v[k, 1] - pad_v[k, 1], v[k, 2] - pad_v[k, 2]
        # the landing row (rows.landing_rows_relative)
        d, boundary, c, kappa = _landing_profile(law, ex, ey)
        h = ez - boundary
        gx, gy = c * ex, c * ey
        if order == 1:
            ax, ay, az = gx, gy, 1.0
            row_lb = gx * pad_v[k, 0] + gy * pad_v[k, 1] + pad_v[k, 2] - _recovery(h, rho_l, cap)
        else:
            ax, ay, az = gx * inv_tau[k, 0], gy * inv_tau[k, 1], inv_tau[k, 2]
            along = ex * wx + ey * wy
            curvature = c * (wx * wx + wy * wy) + kappa * along * along
            h_dot = gx * wx + gy * wy + wz
            cap_k = min(cap, sigma * 0.5 * inv_tau[k, 2] / k2)
            rest = (curvature - (gx * pad_a[k, 0] + gy * pad_a[k, 1] + pad_a[k, 2])
                    + _recovery_slope(h, k1, cap_k) * h_dot + k2 * (h_dot + _recovery(h, k1, cap_k)))
            psi_over_tau = (h_dot + _recovery(h, k1, cap_k)) * inv_tau[k, 2]
            row_lb = _lag_robust_bound(ax * v[k, 0] + ay * v[k, 1] + az * v[k, 2], rest, fast, lag_class,
                                       psi_over_tau)
        # the touchdown zone (nominal.touchdown_zone) and the nominal command (nominal.nominal_command)
        in_zone = (d < law[_ZONE_RADIUS] and ez < law[_ZONE_HEIGHT]
                   and wx * wx + wy * wy + wz * wz < law[_ZONE_SPEED_SQ])
        in_zone = in_zone or (was_in_zone[k] and d < law[_EXIT_RADIUS] and ez < law[_EXIT_HEIGHT])
        kp = law[_KP]
        gate = 1.0  # nominal.climb_gate
        if law[_CLIMB_BAND] > 0.0 and landing[k] and not in_zone:
            gate = min(max(1.0 + h / law[_CLIMB_BAND], 0.0), 1.0)
        east, north = gate * kp * (target_p[k, 0] - p[k, 0]), gate * kp * (target_p[k, 1] - p[k, 1])
        nominal[k, 0] = law[_TURN_COS] * east + law[_TURN_SIN] * north + target_v[k, 0]
        nominal[k, 1] = law[_TURN_COS] * north - law[_TURN_SIN] * east + target_v[k, 1]
        nominal[k, 2] = kp * (target_p[k, 2] - p[k, 2]) + target_v[k, 2]
        if in_zone:
            nominal[k, 2] = min(nominal[k, 2], pad_v[k, 2] - law[_DESCENT])
        on = d >= law[_AXIS_EPSILON] and controlled[k] and landing[k] and not in_zone
        column = 3 * k
        A[k, column], A[k, column + 1], A[k, column + 2] = ax, ay, az
        for axis in range(3):
            target[column + axis] = nominal[k, axis] if controlled[k] else 0.0
            x[k, axis] = min(max(nominal[k, axis], -sigma), sigma) if controlled[k] else 0.0
        lb[k] = row_lb if on else no_bound
        held[k] = on
        h_landing[k] = h
        zone[k] = in_zone
        finite &= math.isfinite(h) and math.isfinite(ax) and math.isfinite(ay) and math.isfinite(row_lb)
    kept = 0
    for q in range(n_pairs):
        i, j = pair_i[q], pair_j[q]
        row = n + q
        reach = (radius[i] + law[_RADIUS_MARGIN]) + (radius[j] + law[_RADIUS_MARGIN])
        rx, ry, rz = p[i, 0] - p[j, 0], p[i, 1] - p[j, 1], p[i, 2] - p[j, 2]
        h = rx * rx + ry * ry + rz * rz - reach * reach
        fx, fy, fz = 2.0 * rx, 2.0 * ry, 2.0 * rz
        # the pair row (rows.pair_rows): a UAV that is not controlled has zero coefficients
        gi = 1.0 if controlled[i] else 0.0
        gj = 1.0 if controlled[j] else 0.0
        if order == 1:
            ci0, ci1, ci2 = fx * gi, fy * gi, fz * gi
            cj0, cj1, cj2 = -(fx * gj), -(fy * gj), -(fz * gj)
            row_lb = -law[_RHO_S] * h
            if not controlled[i]:  # an obstacle keeps its velocity: known in h_s'
                row_lb -= fx * v[i, 0] + fy * v[i, 1] + fz * v[i, 2]
            if not controlled[j]:
                row_lb += fx * v[j, 0] + fy * v[j, 1] + fz * v[j, 2]
        else:
            ti0, ti1, ti2 = inv_tau[i, 0] * gi, inv_tau[i, 1] * gi, inv_tau[i, 2] * gi
            tj0, tj1, tj2 = inv_tau[j, 0] * gj, inv_tau[j, 1] * gj, inv_tau[j, 2] * gj
            ci0, ci1, ci2 = fx * ti0, fy * ti1, fz * ti2
            cj0, cj1, cj2 = -(fx * tj0), -(fy * tj1), -(fz * tj2)
            dx, dy, dz = v[i, 0] - v[j, 0], v[i, 1] - v[j, 1], v[i, 2] - v[j, 2]
            rest = 2.0 * (dx * dx + dy * dy + dz * dz) + k_product * h + k_sum * (fx * dx + fy * dy + fz * dz)
            known = (fx * (ti0 * v[i, 0] - tj0 * v[j, 0]) + fy * (ti1 * v[i, 1] - tj1 * v[j, 1])
                     + fz * (ti2 * v[i, 2] - tj2 * v[j, 2]))
            psi_over_tau = ((fx * dx + fy * dy + fz * dz) + k1 * h) * inv_tau[i, 0]
            row_lb = _lag_robust_bound(known, rest, fast, lag_class, psi_over_tau)
        A[row, 3 * i], A[row, 3 * i + 1], A[row, 3 * i + 2] = ci0, ci1, ci2
        A[row, 3 * j], A[row, 3 * j + 1], A[row, 3 * j + 2] = cj0, cj1, cj2
        on = controlled[i] or controlled[j]
        lb[row] = row_lb if on else no_bound
        held[row] = on
        if on:
            h_pairs[kept] = h
            kept += 1
        finite &= math.isfinite(h) and math.isfinite(row_lb)
    holds, worst, active = _gaps_at(x.ravel(), A, lb, held, pair_i, pair_j, law[_MARGIN], law[_ACTIVE_TOLERANCE])
    return finite, holds, worst, active


@njit(cache=True)
def _settle(law, x, half_width, A, lb, held, pair_i, pair_j):  # pragma: no cover - compiled
    """See :meth:`SmallFleetLaw.settle`."""
    sigma = law[_SIGMA]
    clipped = np.empty(x.size)
    for column in range(x.size):
        if not abs(x[column]) <= sigma + law[_BOX_TOLERANCE]:  # NaN fails the comparison
            return False, clipped, 0.0, 0
        clipped[column] = min(max(x[column], -half_width[column]), half_width[column])
    holds, worst, active = _gaps_at(clipped, A, lb, held, pair_i, pair_j, -law[_ROW_TOLERANCE], law[_ACTIVE_TOLERANCE])
    return holds, clipped, worst, active


@njit(cache=True)
def _gaps_at(x, A, lb, held, pair_i, pair_j, margin, active_tolerance):  # pragma: no cover - compiled
    """``(every gap A x - lb >= margin, largest violation among held rows, held rows active)``.

    ``A`` has the fixed layout (the module docstring): landing row ``k`` touches UAV ``k``'s
    columns only, pair row ``n + q`` those of ``pair_i[q]`` and ``pair_j[q]``.
    """
    n = A.shape[0] - pair_i.shape[0]
    holds, least, active = True, math.inf, 0
    for row in range(A.shape[0]):
        gap = -lb[row]
        if row < n:
            gap += _dot3(A, row, 3 * row, x)
        else:
            gap += _dot3(A, row, 3 * pair_i[row - n], x) + _dot3(A, row, 3 * pair_j[row - n], x)
        holds &= gap >= margin
        if held[row]:
            least = min(least, gap)
            if abs(gap) < active_tolerance:
                active += 1
    return holds, max(0.0, -least) if least < math.inf else 0.0, active


@njit(cache=True)
def _dot3(A, row, first, x):  # pragma: no cover - compiled
    """``A[row, first:first + 3] . x[first:first + 3]``."""
    return A[row, first] * x[first] + A[row, first + 1] * x[first + 1] + A[row, first + 2] * x[first + 2]


@njit(cache=True)
def _landing_profile(law, ex, ey):  # pragma: no cover - compiled
    """``(d, f(d), c, kappa)`` of :func:`~gcs.control.barriers.landing_profile` for one UAV at ``e_xy = (ex, ey)``."""
    d_sq = ex * ex + ey * ey
    d = math.sqrt(d_sq)
    if law[_BOWL]:
        rest = max(1.0 - d_sq * law[_INV_CONE_RADIUS_SQ], 0.0)
        height, inv_r_sq = law[_CLEARANCE], law[_INV_CONE_RADIUS_SQ]
        return (d, height * (1.0 - rest * rest * rest), (-6.0 * height * inv_r_sq) * rest * rest,
                (24.0 * height * inv_r_sq * inv_r_sq) * rest)
    alpha = law[_ALPHA]
    scaled_decay = law[_ALPHA_BETA] * math.exp(-alpha * d)
    floored = max(d, law[_AXIS_FLOOR])
    c = (alpha * d - 1.0) * scaled_decay / floored
    radial = (alpha * (2.0 - alpha * d)) * scaled_decay
    return d, d * scaled_decay, c, (radial - c) / (floored * floored)


@njit(cache=True)
def _recovery(x, gain, cap):  # pragma: no cover - compiled
    """:func:`~gcs.control.rows.recovery` of one number."""
    return gain * x if x >= 0.0 else cap * math.tanh(gain * x / cap)


@njit(cache=True)
def _recovery_slope(x, gain, cap):  # pragma: no cover - compiled
    """:func:`~gcs.control.rows.recovery_slope` of one number."""
    if x >= 0.0:
        return gain
    squashed = math.tanh(gain * x / cap)
    return gain * (1.0 - squashed * squashed)


@njit(cache=True)
def _lag_robust_bound(known, rest, tau_fast_ratio, lag_class, psi_over_tau):  # pragma: no cover - compiled
    """:func:`~gcs.control.rows.lag_robust_bound` of one row (``psi_over_tau`` is used with a vehicle class)."""
    if lag_class:
        return known - min(psi_over_tau, rest)
    return known - (tau_fast_ratio * rest if rest > 0.0 else rest)
