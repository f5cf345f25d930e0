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

AXIS_DISTANCE_FLOOR = 1e-12  # m: below it, a UAV counts as on its pad axis (the gradient uses this floor)
_ONES = np.ones(3)
_FEW_ROWS = 64


def row_dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot product of (K, 2) or (K, 3) arrays, (K,).

    ``np.vecdot`` has the least call overhead for a few rows; for many, an elementwise product
    followed by a BLAS matrix-vector product is several times faster.
    """
    if a.shape[0] <= _FEW_ROWS:
        return np.vecdot(a, b)
    return (a * b) @ _ONES[:a.shape[1]]


def row_l1(a: np.ndarray) -> np.ndarray:
    """Row-wise L1 norm of a (K, 3) array, (K,) (``abs(a).sum(axis=1)``, much faster for many rows)."""
    return np.abs(a) @ _ONES


def landing_profile(e: np.ndarray, alpha: float, beta: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The scalars every landing-barrier quantity is built from, per UAV.

    Parameters
    ----------
    e : (N, 3) position relative to the landing spot, world ENU, m.
    alpha : 1/m, shape of the boundary (peak at ``d = 1/alpha``).
    beta : m, height scale of the boundary (peak height ``beta / e``).

    Returns
    -------
    d : (N,) horizontal distance to the pad axis, m.
    scaled_decay : (N,) ``alpha beta exp(-alpha d)``, dimensionless (``f(d) = d scaled_decay``).
    c : (N,) the gradient's horizontal factor (module docstring), 1/m; finite on the axis.
    """
    d = np.hypot(e[:, 0], e[:, 1])
    scaled_decay = (alpha * beta) * np.exp(-alpha * d)
    c = (alpha * d - 1.0) * scaled_decay / np.maximum(d, AXIS_DISTANCE_FLOOR)
    return d, scaled_decay, c


def landing_value_and_gradient(e: np.ndarray, d: np.ndarray, scaled_decay: np.ndarray,
                               c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``h_l`` (N,) in m and ``grad h_l`` (N, 3), dimensionless, from :func:`landing_profile`."""
    grad = e * c[:, None]
    grad[:, 2] = 1.0
    return e[:, 2] - d * scaled_decay, grad


def landing_barrier(e: np.ndarray, alpha: float, beta: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Value, gradient and axis distance of the landing barrier (parameters as :func:`landing_profile`).

    Returns
    -------
    h : (N,) barrier value, m.
    grad : (N, 3) gradient with respect to the UAV position, dimensionless.
    d : (N,) horizontal distance to the pad axis, m.
    """
    d, scaled_decay, c = landing_profile(e, alpha, beta)
    h, grad = landing_value_and_gradient(e, d, scaled_decay, c)
    return h, grad, d


def landing_curvature_terms(e: np.ndarray, alpha: float, beta: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The pieces of the landing barrier's Hessian: ``(radial, tangential, n)``.

    ``Hess h_l = radial n n^T + tangential (I - n n^T)`` in the horizontal plane, zero in z.
    ``radial = -f''(d)`` and ``tangential = c`` (both 1/m), ``n`` (N, 2) the horizontal unit
    vector away from the axis (``[1, 0]`` on the axis).
    """
    d, scaled_decay, c = landing_profile(e, alpha, beta)
    n = np.where(d[:, None] > AXIS_DISTANCE_FLOOR, e[:, :2] / np.maximum(d, AXIS_DISTANCE_FLOOR)[:, None], np.array([1.0, 0.0]))
    return _radial_curvature(d, scaled_decay, alpha), c, n


def _radial_curvature(d: np.ndarray, scaled_decay: np.ndarray, alpha: float) -> np.ndarray:
    """``-f''(d) = -alpha (alpha d - 2) alpha beta exp(-alpha d)`` (N,), 1/m."""
    return (alpha * (2.0 - alpha * d)) * scaled_decay


def landing_hessian(e: np.ndarray, alpha: float, beta: float) -> np.ndarray:
    """Hessian of the landing barrier with respect to the UAV position, (N, 3, 3), 1/m."""
    radial, tangential, n = landing_curvature_terms(e, alpha, beta)
    outer = n[:, :, None] * n[:, None, :]
    hessian = np.zeros((e.shape[0], 3, 3))
    hessian[:, :2, :2] = radial[:, None, None] * outer + tangential[:, None, None] * (np.eye(2) - outer)
    return hessian


def landing_quadratic_form_from_profile(e: np.ndarray, w: np.ndarray, d: np.ndarray, scaled_decay: np.ndarray,
                                        c: np.ndarray, alpha: float) -> np.ndarray:
    """``w^T Hess(h_l) w`` (N,) from :func:`landing_profile`; ``w`` (N, 3) in m/s gives m/s^2.

    ``radial along^2 + c (|w_xy|^2 - along^2)`` with ``along = n . w_xy`` (``w_x`` on the axis).
    """
    w_xy = w[:, :2]
    along = np.where(d > AXIS_DISTANCE_FLOOR, row_dot(e[:, :2], w_xy) / np.maximum(d, AXIS_DISTANCE_FLOOR), w[:, 0])
    along_sq = along * along
    return (_radial_curvature(d, scaled_decay, alpha) - c) * along_sq + c * row_dot(w_xy, w_xy)


def landing_quadratic_form(e: np.ndarray, w: np.ndarray, alpha: float, beta: float) -> np.ndarray:
    """``w^T Hess(h_l) w`` per UAV without forming the Hessian; ``w`` (N, 3) in m/s gives m/s^2."""
    return landing_quadratic_form_from_profile(e, w, *landing_profile(e, alpha, beta), alpha)


def landing_time_derivative(grad: np.ndarray, pad_velocity: np.ndarray) -> np.ndarray:
    """Partial time derivative ``dh_l/dt = -grad h_l . p_d'`` (N,), m/s."""
    return -row_dot(grad, pad_velocity)


def pair_barrier(position: np.ndarray, radius: np.ndarray, i: np.ndarray, j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Collision barrier of the pairs ``(i[k], j[k])``.

    Returns ``h`` (P,) in m^2 and ``r = p_i - p_j`` (P, 3) in m; ``grad_i h = 2 r``.
    """
    r = pair_difference(position, i, j)
    reach = radius.take(i) + radius.take(j)
    return row_dot(r, r) - reach * reach, r


def pair_difference(x: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """``x[i] - x[j]`` (P, 3) for per-UAV rows ``x`` (N, 3) and the pairs ``(i[k], j[k])``."""
    return x.take(i, axis=0) - x.take(j, axis=0)
