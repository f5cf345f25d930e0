"""Landing and collision barrier functions, vectorized over UAVs and pairs.

World ENU frame (z up), metres, seconds. ``e = p - p_d`` is a UAV's position relative to the
landing spot of its own target UGV, ``d = sqrt(e_x^2 + e_y^2)`` its horizontal distance to the
pad's vertical axis.

Landing barrier (paper ``eq:lcbf``)::

    h_l = e_z - f(d),   f(d) = alpha beta d exp(-alpha d)

    grad h_l = [c e_x, c e_y, 1],   c = alpha beta (alpha d - 1) exp(-alpha d) / d
    dh_l/dt  = -grad h_l . p_d'     (the paper's printed formula is wrong, PAPER-NOTES.md)

The Hessian (needed by the second-order law) is zero in z; in the horizontal plane, with
``n = e_xy / d``::

    Hess h_l = -f''(d) n n^T + c (I - n n^T),   f''(d) = alpha^2 beta (alpha d - 2) exp(-alpha d)

Collision barrier (paper ``eq:scbf``) for a pair ``(i, j)`` with radii ``s_i, s_j``::

    h_s = ||p_i - p_j||^2 - (s_i + s_j)^2,   grad_i h_s = 2 (p_i - p_j) = -grad_j h_s

Gradient and Hessian of ``h_l`` are undefined on the axis (``d = 0``); callers drop the
landing row there, as the paper does. These functions return finite values for ``d = 0``
(``c`` evaluated at a floor of ``d``) so that no NaN ever propagates.
"""
from __future__ import annotations

import numpy as np

_D_FLOOR = 1e-12


def landing_barrier(e: np.ndarray, alpha: float, beta: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Value, gradient and axis distance of the landing barrier.

    Parameters
    ----------
    e : (N, 3) position relative to the landing spot, world ENU, m.
    alpha : 1/m, shape of the boundary (peak at ``d = 1/alpha``).
    beta : m, height scale of the boundary (peak height ``beta / e``).

    Returns
    -------
    h : (N,) barrier value, m.
    grad : (N, 3) gradient with respect to the UAV position, dimensionless.
    d : (N,) horizontal distance to the pad axis, m.
    """
    d = np.hypot(e[:, 0], e[:, 1])
    decay = np.exp(-alpha * d)
    h = e[:, 2] - alpha * beta * d * decay
    c = alpha * beta * (alpha * d - 1.0) * decay / np.maximum(d, _D_FLOOR)
    grad = np.empty_like(e)
    grad[:, 0] = c * e[:, 0]
    grad[:, 1] = c * e[:, 1]
    grad[:, 2] = 1.0
    return h, grad, d


def landing_curvature_terms(e: np.ndarray, alpha: float, beta: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The pieces of the landing barrier's Hessian: ``(radial, tangential, n)``.

    ``Hess h_l = radial n n^T + tangential (I - n n^T)`` in the horizontal plane, zero in z.
    ``radial = -f''(d)`` and ``tangential = c`` (both 1/m), ``n`` (N, 2) the horizontal unit
    vector away from the axis (``[1, 0]`` on the axis).
    """
    d = np.hypot(e[:, 0], e[:, 1])
    safe_d = np.maximum(d, _D_FLOOR)
    decay = np.exp(-alpha * d)
    radial = -(alpha * alpha * beta * (alpha * d - 2.0) * decay)
    tangential = alpha * beta * (alpha * d - 1.0) * decay / safe_d
    n = np.where(d[:, None] > _D_FLOOR, e[:, :2] / safe_d[:, None], np.array([1.0, 0.0]))
    return radial, tangential, n


def landing_hessian(e: np.ndarray, alpha: float, beta: float) -> np.ndarray:
    """Hessian of the landing barrier with respect to the UAV position, (N, 3, 3), 1/m."""
    radial, tangential, n = landing_curvature_terms(e, alpha, beta)
    outer = n[:, :, None] * n[:, None, :]
    hessian = np.zeros((e.shape[0], 3, 3))
    hessian[:, :2, :2] = radial[:, None, None] * outer + tangential[:, None, None] * (np.eye(2) - outer)
    return hessian


def landing_quadratic_form(e: np.ndarray, w: np.ndarray, alpha: float, beta: float) -> np.ndarray:
    """``w^T Hess(h_l) w`` per UAV without forming the Hessian; ``w`` (N, 3) in m/s gives m/s^2."""
    radial, tangential, n = landing_curvature_terms(e, alpha, beta)
    along = n[:, 0] * w[:, 0] + n[:, 1] * w[:, 1]
    horizontal_sq = w[:, 0] ** 2 + w[:, 1] ** 2
    return radial * along * along + tangential * (horizontal_sq - along * along)


def landing_time_derivative(grad: np.ndarray, pad_velocity: np.ndarray) -> np.ndarray:
    """Partial time derivative ``dh_l/dt = -grad h_l . p_d'`` (N,), m/s."""
    return -np.einsum("ij,ij->i", grad, pad_velocity)


def pair_barrier(position: np.ndarray, radius: np.ndarray, i: np.ndarray, j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Collision barrier of the pairs ``(i[k], j[k])``.

    Returns ``h`` (P,) in m^2 and ``r = p_i - p_j`` (P, 3) in m; ``grad_i h = 2 r``.
    """
    r = position[i] - position[j]
    reach = radius[i] + radius[j]
    return np.einsum("ij,ij->i", r, r) - reach * reach, r
