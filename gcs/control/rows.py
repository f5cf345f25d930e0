"""The QP's constraint rows, first and second order, and the exact test for rows that cannot bind.

Every row is linear in the velocity setpoints: a landing row ``a_k . u_k >= lb_k`` for UAV k,
a pair row ``c_i . u_i + c_j . u_j >= lb_ij``. World ENU, SI units.

Order 1 (the paper, ``eq:cbf_form``)::

    landing:  grad h_l . u_k >= -rho_l h_l + grad h_l . p_d'
    pair:     2 r . (u_i - u_j) >= -rho_s h_s,   r = p_i - p_j

Order 2 (lag-aware: velocity loop ``v' = (u - v)/tau``, ``h'' + (k1 + k2) h' + k1 k2 h >= 0``)::

    h_l'  = grad . (v - p_d'),   h_l'' = (v - p_d')^T Hess (v - p_d') + grad . ((u - v)/tau - p_d'')
    h_s'  = 2 r . (v_i - v_j),   h_s'' = 2 ||v_i - v_j||^2 + 2 r . ((u_i - v_i)/tau_i - (u_j - v_j)/tau_j)

so ``a_k = grad / tau_k`` and ``c_i = 2 r / tau_i``, ``c_j = -2 r / tau_j``.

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

from dataclasses import dataclass

import numpy as np

from gcs.control.barriers import landing_barrier, landing_quadratic_form, pair_barrier


@dataclass(frozen=True)
class LawGains:
    """Gains of the barrier law (paper ``eq:cbf_form`` and the lag-aware extension).

    ``tau`` (N, 3) is each UAV's velocity-loop time constant per world axis x, y, z in seconds
    (order 2 only): the model is ``v_k' = (u_k - v_k) / tau_k`` axis by axis.
    """

    order: int
    alpha: float
    beta: float
    rho_l: float
    rho_s: float
    k1: float
    k2: float
    sigma: float
    tau: np.ndarray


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
    e = position - pad_position
    h, grad, d = landing_barrier(e, gains.alpha, gains.beta)
    if gains.order == 1:
        lb = -gains.rho_l * h + np.einsum("ij,ij->i", grad, pad_velocity)
        return LandingRows(h=h, axis_distance=d, a=grad, lb=lb)
    inv_tau = 1.0 / gains.tau
    relative_velocity = velocity - pad_velocity
    h_dot = np.einsum("ij,ij->i", grad, relative_velocity)
    curvature = landing_quadratic_form(e, relative_velocity, gains.alpha, gains.beta)
    drift = np.einsum("ij,ij->i", grad, velocity * inv_tau + pad_acceleration)
    lb = -(curvature - drift + (gains.k1 + gains.k2) * h_dot + gains.k1 * gains.k2 * h)
    return LandingRows(h=h, axis_distance=d, a=grad * inv_tau, lb=lb)


def pair_rows(gains: LawGains, position: np.ndarray, velocity: np.ndarray, radius: np.ndarray,
              controlled: np.ndarray, i: np.ndarray, j: np.ndarray) -> PairRows:
    """The collision rows of the pairs ``(i[k], j[k])``."""
    h, r = pair_barrier(position, radius, i, j)
    ctrl_i = controlled[i][:, None]
    ctrl_j = controlled[j][:, None]
    if gains.order == 1:
        full = 2.0 * r
        ci = np.where(ctrl_i, full, 0.0)
        cj = np.where(ctrl_j, -full, 0.0)
        known = np.einsum("ij,ij->i", np.where(ctrl_i, 0.0, full), velocity[i]) - np.einsum(
            "ij,ij->i", np.where(ctrl_j, 0.0, full), velocity[j])
        return PairRows(i=i, j=j, h=h, ci=ci, cj=cj, lb=-gains.rho_s * h - known)
    inv_tau = 1.0 / gains.tau
    ci = np.where(ctrl_i, 2.0 * r * inv_tau[i], 0.0)
    cj = np.where(ctrl_j, -2.0 * r * inv_tau[j], 0.0)
    dv = velocity[i] - velocity[j]
    h_dot = 2.0 * np.einsum("ij,ij->i", r, dv)
    free = 2.0 * np.einsum("ij,ij->i", dv, dv) + (gains.k1 + gains.k2) * h_dot + gains.k1 * gains.k2 * h
    lb = -free + np.einsum("ij,ij->i", ci, velocity[i]) + np.einsum("ij,ij->i", cj, velocity[j])
    return PairRows(i=i, j=j, h=h, ci=ci, cj=cj, lb=lb)


def rows_that_can_bind(lb: np.ndarray, sigma: float, *coefficients: np.ndarray) -> np.ndarray:
    """(R,) bool: rows whose ``lb`` exceeds the least value of their left side over the box."""
    least = sum(np.abs(c).sum(axis=1) for c in coefficients)
    return lb > -sigma * least


def candidate_radius(gains: LawGains, max_radius: float, max_speed: float) -> float:
    """Centre distance beyond which no pair row can bind, for any pair of this fleet (m).

    With ``D = ||r||``, ``||r||_1 <= sqrt(3) D``, ``S = 2 max_radius``, speeds at most ``V``,
    both row orders reduce to the sufficient condition ``a (D^2 - S^2) >= b D``:
    order 1 ``a = rho_s``, ``b = 4 sqrt(3) sigma + 2 V``; order 2 ``a = k1 k2``,
    ``b = 4 (k1 + k2) V + (4 V + 4 sqrt(3) sigma) / tau_min``. Its root is the radius.
    """
    reach = 2.0 * max_radius
    root3 = np.sqrt(3.0)
    if gains.order == 1:
        a, b = gains.rho_s, 4.0 * root3 * gains.sigma + 2.0 * max_speed
    else:
        tau_min = float(np.min(gains.tau))
        a = gains.k1 * gains.k2
        b = 4.0 * (gains.k1 + gains.k2) * max_speed + (4.0 * max_speed + 4.0 * root3 * gains.sigma) / tau_min
    return float((b + np.sqrt(b * b + 4.0 * a * a * reach * reach)) / (2.0 * a))
