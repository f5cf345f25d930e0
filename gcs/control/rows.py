"""The QP's constraint rows, first and second order, and the exact test for rows that cannot bind.

Every row is linear in the velocity setpoints: a landing row ``a_k . u_k >= lb_k`` for UAV k,
a pair row ``c_i . u_i + c_j . u_j >= lb_ij``. World ENU, SI units.

Order 1 (the paper, ``eq:cbf_form``)::

    landing:  grad h_l . u_k >= -a_l(h_l) + grad h_l . p_d'
    pair:     2 r . (u_i - u_j) >= -rho_s h_s,   r = p_i - p_j

Order 2 (lag-aware: velocity loop ``v' = (u - v)/tau``, ``h'' + (k1 + k2) h' + k1 k2 h >= 0``)::

    h_l'  = grad . (v - p_d'),   h_l'' = (v - p_d')^T Hess (v - p_d') + grad . ((u - v)/tau - p_d'')
    h_s'  = 2 r . (v_i - v_j),   h_s'' = 2 ||v_i - v_j||^2 + 2 r . ((u_i - v_i)/tau_i - (u_j - v_j)/tau_j)

so ``a_k = grad / tau_k`` and ``c_i = 2 r / tau_i``, ``c_j = -2 r / tau_j``.

Recovery (landing rows): a UAV may start well below its boundary (on another UGV, on the ground
far from its pad: ``h_l = -1 m`` under a bowl of 1 m clearance), and a linear rate would then ask
for ``rho_l |h_l| = 10 m/s``, far outside the box: the QP would be infeasible. So the landing
rows use an extended class-K function that is linear above zero and saturates below it,
:func:`recovery` ``a(x) = g x`` for ``x >= 0``, ``cap tanh(g x / cap)`` for ``x < 0`` (C2 at 0,
strictly increasing, so the boundary stays forward invariant and attracts from below). Order 1
uses it with gain ``rho_l`` and cap ``v_rec`` (``recovery_speed``): a UAV far below its boundary
is asked to climb at ``v_rec`` relative to its pad. Order 2 is written ``psi' + k2 psi >= 0``
with ``psi = h' + a_1(h)``, ``a_1`` of gain ``k1`` and cap ``v_1 = min(v_rec, sigma / (2 k2
tau_z))``; for ``h >= 0`` it is exactly the row above. A UAV resting far below its boundary is
then asked for ``tau_z k2 v_1 <= sigma / 2`` at first and, as it climbs, for at most
``max(v_z, sigma / 2)``: inside the box (``v_rec <= sigma / 2``, a config check).

A lag known only within a range (order 2): a real velocity loop is not one first-order lag. PX4's
rises to about 0.8 of a step within half a second, then creeps to the rest, so a unit-gain fit
(``tau``, the slow side) understates how fast a command takes effect at first. The law assumes
the true lag is ``s tau`` for some ``s`` in ``[tau_fast_ratio, 1]``, common to the fleet. Write a
row as ``L(u) / s >= -rest`` with ``L(u) = c . (u - v)`` (the command's part of ``h''`` for
``s = 1``) and ``rest`` everything else in ``psi' + k2 psi``. It holds for every such ``s`` exactly
when ``L(u) >= -s* rest`` with ``s* = tau_fast_ratio`` if ``rest > 0`` (the vehicle may close
faster than the model says: closing commands are limited by the fast side) and ``s* = 1``
otherwise (it may turn away more slowly: the slow side is the worst case). The row stays linear
in ``u``: ``lb = c . v - s* rest``.

A declared vehicle class (``control.vehicle_class.tau_max_s``: one lag ``tau`` on every axis and
UAV, anywhere in ``[0, tau_max]``): the order-2 rows are built for ``tau_max`` and each is also held
to the order-1 row on the command, ``psi(u) >= 0`` (``psi`` with the command in place of the
velocity: ``grad . (u - p_d') + a_1(h) >= 0`` for a landing row, ``2 r . (u_i - u_j) + k1 h >= 0`` for
a pair). Both share the order-2 row's normal, so the row stays one row with the larger bound,
``lb = c . v - min(psi / tau_max, rest)`` (:func:`lag_robust_bound`); docs/lag-class.md proves that
it keeps ``psi >= 0``, and with it ``h >= 0``, for every lag in the class.

A UAV that is not controlled (an obstacle) has no decision variable: order 1 assumes it keeps
its measured velocity, order 2 that its acceleration is zero; its coefficients are zero and its
known contribution moves into ``lb``.

Exact pruning: over the box ``|u_k| <= sigma`` the left side of a row is at least
``-sigma (||c_i||_1 + ||c_j||_1)``. A row whose ``lb`` is not above that bound holds for every
command in the box, so the feasible set, and with it the QP's solution, is the same without
it (:func:`rows_that_can_bind`). For order 1 and two controlled UAVs this is the bound
``rho_s h_ij >= 4 sigma ||p_i - p_j||_1``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple

import numpy as np

from gcs.control.barriers import (LandingShape, landing_gradient, landing_profile, landing_quadratic_form_from_profile,
                                  pair_barrier, pair_difference, row_dot, row_l1)


@dataclass(frozen=True)
class LawGains:
    """Gains of the barrier law (paper ``eq:cbf_form`` and the lag-aware extension).

    ``tau`` (N, 3) is each UAV's velocity-loop time constant per world axis x, y, z in seconds
    (order 2 only): the model is ``v_k' = (u_k - v_k) / tau_k`` axis by axis. The true lag may be
    as short as ``tau_fast_ratio * tau`` (in ``(0, 1]``; see the module docstring).
    ``recovery_speed`` (m/s) caps the climb asked of a UAV below its landing boundary.
    """

    order: int
    shape: LandingShape
    rho_l: float
    rho_s: float
    k1: float
    k2: float
    sigma: float
    tau: np.ndarray
    tau_fast_ratio: float = 1.0
    recovery_speed: float = 1.0
    lag_class: bool = False

    @classmethod
    def of(cls, control, tau: np.ndarray) -> "LawGains":
        """The gains of a ``control`` config (:class:`gcs.config.ControlConfig`) for lags ``tau`` (N, 3), s.

        With a vehicle class (``control.vehicle_class.tau_max_s``) every entry of ``tau`` is ``tau_max_s``.
        """
        barrier, tau_max = control.barrier, control.vehicle_class.tau_max_s
        if tau_max is not None:
            tau = np.full(np.shape(tau), float(tau_max))
        return cls(order=barrier.order, shape=LandingShape.of(barrier), rho_l=barrier.rho_l, rho_s=barrier.rho_s,
                   k1=barrier.k1, k2=barrier.k2, sigma=control.sigma_mps, tau=tau,
                   tau_fast_ratio=barrier.tau_fast_ratio, recovery_speed=barrier.recovery_speed_mps,
                   lag_class=tau_max is not None)

    @cached_property
    def inv_tau(self) -> np.ndarray:
        """``1 / tau`` (N, 3), 1/s."""
        return 1.0 / self.tau

    @cached_property
    def order2_recovery_speed(self) -> np.ndarray:
        """``v_1 = min(v_rec, sigma / (2 k2 tau_z))`` (N,), m/s: the order-2 rows' recovery cap (module docstring)."""
        return np.minimum(self.recovery_speed, self.sigma * 0.5 * self.inv_tau[:, 2] / self.k2)

    @cached_property
    def tau_min(self) -> float:
        """The shortest time constant of the fleet, s."""
        return float(np.min(self.tau))

    @cached_property
    def radius_quadratic(self) -> "RadiusQuadratic":
        """The pruning radius of this law (:class:`RadiusQuadratic`)."""
        return RadiusQuadratic.of(self)


@dataclass(frozen=True)
class LandingRows:
    """One row per UAV: ``a[k] . u_k >= lb[k]`` (used where ``enabled``)."""

    h: np.ndarray
    axis_distance: np.ndarray
    a: np.ndarray
    lb: np.ndarray


@dataclass(frozen=True)
class PairRows:
    """One row per pair ``(i[k], j[k])``: ``ci[k] . u_i + cj[k] . u_j >= lb[k]``."""

    i: np.ndarray
    j: np.ndarray
    h: np.ndarray
    ci: np.ndarray
    cj: np.ndarray
    lb: np.ndarray


def landing_rows(gains: LawGains, position: np.ndarray, velocity: np.ndarray, pad_position: np.ndarray,
                 pad_velocity: np.ndarray, pad_acceleration: np.ndarray) -> LandingRows:
    """The landing rows of every UAV (order 1 or 2 per ``gains.order``)."""
    return landing_rows_relative(gains, position - pad_position, velocity - pad_velocity, velocity, pad_velocity,
                                 pad_acceleration)


def landing_rows_relative(gains: LawGains, relative_position: np.ndarray, relative_velocity: np.ndarray,
                          velocity: np.ndarray, pad_velocity: np.ndarray, pad_acceleration: np.ndarray) -> LandingRows:
    """:func:`landing_rows` from ``e = p - p_d`` and ``v - p_d'`` (N, 3), which the caller also needs."""
    e = relative_position
    profile = landing_profile(e, gains.shape)
    h, grad = profile.h, landing_gradient(e, profile)
    if gains.order == 1:
        lb = row_dot(grad, pad_velocity) - recovery(h, gains.rho_l, gains.recovery_speed)
        return LandingRows(h=h, axis_distance=profile.d, a=grad, lb=lb)
    # rest = h'' without L(u) + a_1'(h) h' + k2 psi, psi = h' + a_1(h), h' = grad . (v - p_d')
    a = grad * gains.inv_tau
    h_dot = row_dot(grad, relative_velocity)
    cap = gains.order2_recovery_speed
    curvature = landing_quadratic_form_from_profile(e, relative_velocity, profile)
    rest = (curvature - row_dot(grad, pad_acceleration) + recovery_slope(h, gains.k1, cap) * h_dot
            + gains.k2 * (h_dot + recovery(h, gains.k1, cap)))
    psi_over_tau = (h_dot + recovery(h, gains.k1, cap)) * gains.inv_tau[:, 2] if gains.lag_class else None
    lb = lag_robust_bound(row_dot(a, velocity), rest, gains.tau_fast_ratio, psi_over_tau)
    return LandingRows(h=h, axis_distance=profile.d, a=a, lb=lb)


def recovery(x: np.ndarray, gain: float, cap: np.ndarray | float) -> np.ndarray:
    """The landing rows' class-K function (module docstring): ``gain x`` above 0, ``cap tanh(gain x / cap)`` below."""
    return np.where(x >= 0.0, gain * x, cap * np.tanh(gain * np.minimum(x, 0.0) / cap))


def recovery_slope(x: np.ndarray, gain: float, cap: np.ndarray | float) -> np.ndarray:
    """The derivative of :func:`recovery` in ``x``: ``gain`` above 0, ``gain (1 - tanh^2)`` below."""
    squashed = np.tanh(gain * np.minimum(x, 0.0) / cap)
    return gain * (1.0 - squashed * squashed)


def pair_rows(gains: LawGains, position: np.ndarray, velocity: np.ndarray, radius: np.ndarray,
              controlled: np.ndarray, i: np.ndarray, j: np.ndarray) -> PairRows:
    """The collision rows of the pairs ``(i[k], j[k])``.

    Per UAV, ``g`` is the factor of its command in ``h_s'`` (order 1: 1) or ``h_s''`` (order 2:
    ``1 / tau``), zero for an obstacle; then ``c_i = 2 r g_i`` and ``c_j = -2 r g_j``.
    """
    h, r = pair_barrier(position, radius, i, j)
    full = 2.0 * r
    every = np.count_nonzero(controlled) == controlled.size  # no obstacle: no known terms, no zero factors
    if gains.order == 1:
        lb = -gains.rho_s * h
        if every:
            return PairRows(i=i, j=j, h=h, ci=full, cj=-full, lb=lb)
        g = controlled[:, None]
        lb -= row_dot(full, pair_difference(velocity * ~g, i, j))  # an obstacle keeps its velocity: known in h_s'
        return PairRows(i=i, j=j, h=h, ci=full * g.take(i, axis=0), cj=-(full * g.take(j, axis=0)), lb=lb)
    g = gains.inv_tau if every else gains.inv_tau * controlled[:, None]
    # h_s'' = 2 |dv|^2 + L(u) with L(u) = c_i . u_i + c_j . u_j - 2 r . (g_i v_i - g_j v_j), so
    # rest = 2 |dv|^2 + (k1 + k2) 2 r . dv + k1 k2 h (an obstacle's velocity stays in dv)
    dv = pair_difference(velocity, i, j)
    rest = 2.0 * row_dot(dv, dv) + gains.k1 * gains.k2 * h + (gains.k1 + gains.k2) * row_dot(full, dv)
    known = row_dot(full, pair_difference(g * velocity, i, j))
    psi_over_tau = ((row_dot(full, dv) + gains.k1 * h) * gains.inv_tau[0, 0]) if gains.lag_class else None
    lb = lag_robust_bound(known, rest, gains.tau_fast_ratio, psi_over_tau)
    return PairRows(i=i, j=j, h=h, ci=full * g.take(i, axis=0), cj=-(full * g.take(j, axis=0)), lb=lb)


def lag_robust_bound(known: np.ndarray, rest: np.ndarray, tau_fast_ratio: float,
                     psi_over_tau: np.ndarray | None = None) -> np.ndarray:
    """The order-2 row's ``lb = c . v - s* rest`` for a lag anywhere in ``[tau_fast_ratio, 1] tau``.

    ``known`` is ``c . v`` (the command coefficients times the velocities); ``s*`` is
    ``tau_fast_ratio`` where ``rest > 0`` and 1 elsewhere (module docstring). With ``psi_over_tau``
    (``psi / tau_max`` per row, 1/s^2 times the row's scale; a vehicle class) the bound is
    ``known - min(psi / tau_max, rest)``: the order-2 row and the order-1 row ``psi(u) >= 0``, one row.
    """
    if psi_over_tau is not None:
        return known - np.minimum(psi_over_tau, rest)
    if tau_fast_ratio == 1.0:
        return known - rest
    return known - np.where(rest > 0.0, tau_fast_ratio * rest, rest)


def rows_that_can_bind(lb: np.ndarray, sigma: float, *coefficients: np.ndarray) -> np.ndarray:
    """(R,) bool: rows whose ``lb`` exceeds the least value of their left side over the box."""
    least = sum(row_l1(c) for c in coefficients)
    return lb > -sigma * least


def candidate_lag(gains: LawGains) -> float:
    """``lambda`` (s) of :func:`candidate_points`: 0 for order 1, ``(k1 + k2) / (k1 k2)`` for order 2."""
    return 0.0 if gains.order == 1 else (gains.k1 + gains.k2) / (gains.k1 * gains.k2)


def candidate_points(gains: LawGains, position: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """(N, 3) points, m, whose distance decides which pairs may bind (:func:`candidate_radius`).

    Order 1: the positions. Order 2: ``q = p + lambda v`` with ``lambda = (k1 + k2) / (k1 k2)`` (s,
    :func:`candidate_lag`), where a pair's ``rest`` is ``k1 k2 (|q_i - q_j|^2 - S^2) - mu |v_i - v_j|^2``
    with ``mu = (k1 + k2)^2 / (k1 k2) - 2`` (>= 2): the term ``2 (k1 + k2) r . dv`` of closing pairs is in
    the distance of their ``q`` points.
    """
    if gains.order == 1:
        return position
    return position + candidate_lag(gains) * velocity


class RadiusQuadratic(NamedTuple):
    """The pruning radius as the positive root of ``a D^2 - b D - c`` in the distance ``D`` (m) of
    :func:`candidate_points`, with ``b = b1 w + b0`` and ``c = c_reach S^2 + w (c2 w + c1)`` for a reach
    ``S`` (m, at least the sum of the radii) and a closing speed ``w`` (m/s); see
    :func:`candidate_radius` and :func:`pair_candidate_radius`. ``a > 0`` and ``c >= 0``, so ``D`` is
    within the radius exactly when ``a D^2 - b D - c <= 0``.
    """

    a: float
    b1: float
    b0: float
    c2: float
    c1: float
    c_reach: float

    @classmethod
    def of(cls, gains: LawGains) -> "RadiusQuadratic":
        """The quadratic of ``gains``'s law (order 1 or 2)."""
        box = 4.0 * math.sqrt(3.0) * gains.sigma
        if gains.order == 1:
            return cls(a=gains.rho_s, b1=1.0, b0=box, c2=0.0, c1=0.0, c_reach=gains.rho_s)
        k_product, k_sum, s = gains.k1 * gains.k2, gains.k1 + gains.k2, gains.tau_fast_ratio
        lag, mu = k_sum / k_product, k_sum * k_sum / k_product - 2.0
        b1, b0 = 2.0 / gains.tau_min, box / gains.tau_min
        second = cls(a=s * k_product, b1=b1, b0=b0, c2=s * mu + lag * b1, c1=lag * b0, c_reach=s * k_product)
        if not gains.lag_class:
            return second
        # the order-1 part psi / tau >= |r| b0' + 2 w |r| / tau: with psi >= k1 (|r|^2 - S^2) - 2 w |r| and
        # |r| >= D - lag w it holds beyond the root of (k1 D^2 - ((2 k1 lag + 4) w + box) D - k1 S^2) / tau;
        # one quadratic that is below both in the whole range has a root beyond both
        inv_tau = 1.0 / gains.tau_min
        first = cls(a=gains.k1 * inv_tau, b1=(2.0 * gains.k1 * lag + 4.0) * inv_tau, b0=box * inv_tau, c2=0.0,
                    c1=0.0, c_reach=gains.k1 * inv_tau)
        return cls(a=min(first.a, second.a), b1=max(first.b1, second.b1), b0=max(first.b0, second.b0),
                   c2=max(first.c2, second.c2), c1=max(first.c1, second.c1),
                   c_reach=max(first.c_reach, second.c_reach))

    def root(self, reach: np.ndarray | float, closing_speed: np.ndarray | float) -> np.ndarray | float:
        """The radius (m) for ``S = reach`` and ``w = closing_speed``, per pair or for the whole fleet."""
        b = self.b1 * closing_speed + self.b0
        c = self.c_reach * reach * reach + closing_speed * (self.c2 * closing_speed + self.c1)
        return (b + np.sqrt(b * b + 4.0 * self.a * c)) / (2.0 * self.a)


def candidate_radius(gains: LawGains, max_radius: float, max_speed: float) -> float:
    """Distance of :func:`candidate_points` beyond which no pair row can bind, for any pair of this fleet (m).

    With ``S = 2 max_radius``, speeds at most ``V``, ``r = p_i - p_j`` and ``||r||_1 <= sqrt(3) |r|``,
    order 1 reduces to the sufficient condition ``a D^2 - b D - c >= 0`` on ``D = |r|``, with
    ``a = rho_s``, ``b = 4 sqrt(3) sigma + 2 V``, ``c = rho_s S^2``; its positive root is the radius
    (:class:`RadiusQuadratic` with ``w = 2 V``). Order 2: :func:`pair_candidate_radius` with ``S`` and
    ``w = 2 V``.
    """
    return float(gains.radius_quadratic.root(2.0 * max_radius, 2.0 * max_speed))


def pair_candidate_radius(gains: LawGains, reach: np.ndarray | float,
                          closing_speed: np.ndarray | float) -> np.ndarray | float:
    """Order 2: distance of :func:`candidate_points` beyond which a pair's row cannot bind (m).

    ``reach`` is ``S >= s_i + s_j`` (m) and ``closing_speed`` is ``w >= |v_i| + |v_j|`` (m/s), per
    pair or for the whole fleet. With ``D = |q_i - q_j|``: ``|v_i - v_j| <= w``, ``|r| <= D + lambda w``,
    ``c . v <= 2 w |r| / tau_min`` and the box term is at most ``4 sqrt(3) sigma |r| / tau_min``, so the
    row holds in the whole box when ``s (k1 k2 (D^2 - S^2) - mu w^2) >= (D + lambda w) b`` with
    ``b = (2 w + 4 sqrt(3) sigma) / tau_min`` and ``s = tau_fast_ratio`` (such a row has ``rest > 0``,
    so its bound is the fast side's): ``a D^2 - b D - c >= 0`` with ``a = s k1 k2`` and
    ``c = s (k1 k2 S^2 + mu w^2) + lambda w b``; its positive root is the radius
    (:class:`RadiusQuadratic`).
    """
    return gains.radius_quadratic.root(reach, closing_speed)
