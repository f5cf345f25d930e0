"""Landing and collision barrier functions, vectorized over UAVs and pairs.

World ENU frame (z up), metres, seconds. ``e = p - p_d`` is a UAV's position relative to the
landing spot of its own target UGV, ``d = sqrt(e_x^2 + e_y^2)`` its horizontal distance to the
pad's vertical axis.

Landing barrier ``h_l = e_z - f(d)``: the UAV must stay above the boundary ``e_z = f(d)``. Every
shape is written through the same three numbers per UAV (:class:`LandingProfile`)::

    grad h_l = [c e_x, c e_y, 1],   Hess h_l = c I + kappa e_xy e_xy^T  (horizontal block; zero in z)
    dh_l/dt  = -grad h_l . p_d'     (the paper's printed formula is wrong, PAPER-NOTES.md)

Two shapes (:class:`LandingShape`, ``control.barrier.landing_shape``):

- ``paper`` (``eq:lcbf``): ``f(d) = alpha beta d exp(-alpha d)``, a ridge of height ``beta / e`` at
  ``d = 1/alpha`` that falls back to zero far from the pad, so far away a UAV may fly at pad height.
  ``c = alpha beta (alpha d - 1) exp(-alpha d) / d``, ``kappa = (r - c) / d^2`` with the radial
  curvature ``r = -f''(d) = alpha^2 beta (2 - alpha d) exp(-alpha d)``. The boundary has a cone
  point on the axis: gradient and Hessian are undefined at ``d = 0`` and callers drop the landing
  row within ``axis_epsilon`` of it, as the paper does (the values here stay finite there, ``d``
  floored at ``AXIS_DISTANCE_FLOOR``).
- ``bowl``: a boundary that is zero on the axis and rises to a clearance height ``H`` at the cone
  radius ``R``, flat at ``H`` beyond, so that a UAV transits at least ``H`` above its pad's height
  and comes down only over the pad. With ``q = d^2 / R^2``::

      f = H (1 - (1 - q)^3)        for q < 1,   H beyond
      c = -6 H (1 - q)^2 / R^2,    kappa = 24 H (1 - q) / R^4   (both 0 beyond)

  A polynomial in ``d^2``: no singularity on the axis (its row is kept there), and C2 at ``d = R``
  (``f'`` and ``f''`` vanish there from both sides). Its steepest slope is ``1.72 H / R`` at
  ``d = R / sqrt(5)``; near the axis ``f = 3 H d^2 / R^2``.

Collision barrier (paper ``eq:scbf``) for a pair ``(i, j)`` with radii ``s_i, s_j``::

    h_s = ||p_i - p_j||^2 - (s_i + s_j)^2,   grad_i h_s = 2 (p_i - p_j) = -grad_j h_s
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np

AXIS_DISTANCE_FLOOR = 1e-12  # m: the paper shape's gradient divides by d floored at this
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


@dataclass(frozen=True)
class LandingShape:
    """The landing boundary ``e_z = f(d)`` (module docstring).

    ``alpha`` (1/m) and ``beta`` (m) shape the ``paper`` boundary; ``clearance`` (m, ``H``) and
    ``cone_radius`` (m, ``R``) the ``bowl``. ``axis_epsilon`` (m): the landing row is dropped
    closer than this to the pad axis (the paper shape's singularity; 0 for the bowl).
    """

    kind: Literal["paper", "bowl"]
    alpha: float = 2.0
    beta: float = 1.0
    clearance: float = 1.0
    cone_radius: float = 1.5
    axis_epsilon: float = 1e-3

    @classmethod
    def of(cls, barrier) -> "LandingShape":
        """The shape of a ``control.barrier`` config (:class:`gcs.config.BarrierConfig`)."""
        paper = barrier.landing_shape == "paper"
        return cls(kind=barrier.landing_shape, alpha=barrier.alpha, beta=barrier.beta, clearance=barrier.clearance_m,
                   cone_radius=barrier.cone_radius_m, axis_epsilon=barrier.axis_epsilon_m if paper else 0.0)

    def boundary(self, d: np.ndarray) -> np.ndarray:
        """``f(d)``, m, for horizontal distances ``d`` (m) to the pad axis (any shape of array)."""
        d = np.asarray(d, dtype=float)
        if self.kind == "paper":
            return self.alpha * self.beta * d * np.exp(-self.alpha * d)
        rest = np.maximum(1.0 - d * d / self.cone_radius**2, 0.0)
        return self.clearance * (1.0 - rest**3)


class LandingProfile(NamedTuple):
    """Per UAV, the numbers every landing-barrier quantity is built from (module docstring)."""

    d: np.ndarray  # (N,) horizontal distance to the pad axis, m
    h: np.ndarray  # (N,) h_l = e_z - f(d), m
    c: np.ndarray  # (N,) grad h_l = [c e_x, c e_y, 1], 1/m
    kappa: np.ndarray  # (N,) Hess h_l = c I + kappa e_xy e_xy^T, 1/m^3


def landing_profile(e: np.ndarray, shape: LandingShape) -> LandingProfile:
    """The :class:`LandingProfile` of positions ``e`` (N, 3) relative to the landing spot (m)."""
    d_sq = e[:, 0] * e[:, 0] + e[:, 1] * e[:, 1]
    d = np.sqrt(d_sq)
    if shape.kind == "paper":
        alpha = shape.alpha
        scaled_decay = (alpha * shape.beta) * np.exp(-alpha * d)
        floored = np.maximum(d, AXIS_DISTANCE_FLOOR)
        c = (alpha * d - 1.0) * scaled_decay / floored
        radial = (alpha * (2.0 - alpha * d)) * scaled_decay
        return LandingProfile(d=d, h=e[:, 2] - d * scaled_decay, c=c, kappa=(radial - c) / (floored * floored))
    inv_r_sq = 1.0 / shape.cone_radius**2
    rest = np.maximum(1.0 - d_sq * inv_r_sq, 0.0)
    height = shape.clearance
    return LandingProfile(d=d, h=e[:, 2] - height * (1.0 - rest * rest * rest), c=(-6.0 * height * inv_r_sq) * rest * rest,
                          kappa=(24.0 * height * inv_r_sq * inv_r_sq) * rest)


def landing_gradient(e: np.ndarray, profile: LandingProfile) -> np.ndarray:
    """``grad h_l`` (N, 3), dimensionless, from :func:`landing_profile`."""
    grad = e * profile.c[:, None]
    grad[:, 2] = 1.0
    return grad


def landing_barrier(e: np.ndarray, shape: LandingShape) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Value ``h`` (N,) in m, gradient (N, 3) and axis distance ``d`` (N,) in m of the landing barrier."""
    profile = landing_profile(e, shape)
    return profile.h, landing_gradient(e, profile), profile.d


def landing_hessian(e: np.ndarray, shape: LandingShape) -> np.ndarray:
    """Hessian of the landing barrier with respect to the UAV position, (N, 3, 3), 1/m."""
    profile = landing_profile(e, shape)
    e_xy = e[:, :2]
    hessian = np.zeros((e.shape[0], 3, 3))
    hessian[:, :2, :2] = (profile.c[:, None, None] * np.eye(2)
                          + profile.kappa[:, None, None] * e_xy[:, :, None] * e_xy[:, None, :])
    return hessian


def landing_quadratic_form_from_profile(e: np.ndarray, w: np.ndarray, profile: LandingProfile) -> np.ndarray:
    """``w^T Hess(h_l) w = c |w_xy|^2 + kappa (e_xy . w_xy)^2`` (N,); ``w`` (N, 3) in m/s gives m/s^2."""
    w_xy = w[:, :2]
    along = row_dot(e[:, :2], w_xy)
    return profile.c * row_dot(w_xy, w_xy) + profile.kappa * (along * along)


def landing_quadratic_form(e: np.ndarray, w: np.ndarray, shape: LandingShape) -> np.ndarray:
    """``w^T Hess(h_l) w`` per UAV without forming the Hessian; ``w`` (N, 3) in m/s gives m/s^2."""
    return landing_quadratic_form_from_profile(e, w, landing_profile(e, shape))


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
