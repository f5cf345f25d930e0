"""QP backends for the safety filter, behind one interface, and the exact one-row projection.

Every sub-problem the filter solves has the form::

    minimize    sum_k w_k (x_k - target_k)^2
    subject to  A x >= lb,   lo <= x <= hi

with ``A`` dense (the filter's sub-problems are small). Backends:

- :class:`DaqpBackend`: DAQP, an exact dual active-set solver (default). Primal tolerance
  1e-10; rows it returns hold to float rounding.
- :class:`OsqpBackend`: OSQP (ADMM). With default tolerances OSQP violates rows by ~1e-3
  (osqp issues 225 and 609). Here: eps 1e-9, polishing on, and one solver object per problem
  shape, set up once with a fixed (dense) sparsity pattern and updated in place afterwards.
  The filter additionally tightens every row by a small margin before the solve and checks
  every returned command, so a command that fails the check is never used.

:func:`project_halfspace_box` solves the one-row case exactly in closed form, vectorized over
many UAVs: ``min ||u - t||^2 s.t. a . u >= b, |u_k| <= sigma``.
"""
from __future__ import annotations

import time
from collections import OrderedDict
from typing import Protocol

import numpy as np
import scipy.sparse as sp

DAQP_INF = 1e30


class QpBackend(Protocol):
    """A solver for the filter's sub-problems."""

    name: str
    solve_time_s: float
    margin: float  # rows are tightened by this much before the solve (absolute units of the row)

    def solve(self, target: np.ndarray, weights: np.ndarray, A: np.ndarray, lb: np.ndarray,
              lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, bool]:
        """Return ``(x, solved)``; ``x`` is meaningless when ``solved`` is False."""
        ...


class DaqpBackend:
    """DAQP dual active-set solver (exact to its primal tolerance)."""

    name = "daqp"
    margin = 1e-9

    def __init__(self, primal_tol: float = 1e-10, iter_limit: int = 1000):
        import daqp

        self._solve = daqp.solve
        self._settings = {"primal_tol": primal_tol, "iter_limit": iter_limit}
        self.solve_time_s = 0.0

    def solve(self, target: np.ndarray, weights: np.ndarray, A: np.ndarray, lb: np.ndarray,
              lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, bool]:
        m = A.shape[0]
        upper = np.concatenate((hi, np.full(m, DAQP_INF)))
        lower = np.concatenate((lo, lb))
        sense = np.zeros(upper.shape[0], dtype=np.intc)
        start = time.perf_counter()
        x, _, exitflag, _ = self._solve(np.diag(weights), -weights * target, A, upper, lower, sense, **self._settings)
        self.solve_time_s += time.perf_counter() - start
        return np.asarray(x), exitflag == 1


class OsqpBackend:
    """OSQP with a fixed sparsity pattern per problem shape, updated in place each call."""

    name = "osqp"
    margin = 5e-7

    def __init__(self, eps: float = 1e-9, max_iter: int = 20000, cache_size: int = 64):
        import osqp

        self._osqp = osqp
        self._settings = dict(eps_abs=eps, eps_rel=eps, polishing=True, verbose=False, max_iter=max_iter,
                              warm_starting=True, polish_refine_iter=10)
        self._cache: OrderedDict[tuple[int, int, bytes], object] = OrderedDict()
        self._cache_size = cache_size
        self.solve_time_s = 0.0

    def _solver(self, weights: np.ndarray, A: np.ndarray, q: np.ndarray, lower: np.ndarray, upper: np.ndarray):
        m, n = A.shape
        key = (m, n, weights.tobytes())
        solver = self._cache.get(key)
        data = self._a_data(A)
        if solver is None:
            pattern = sp.vstack([sp.csc_matrix(np.ones((m, n))), sp.identity(n, format="csc")], format="csc")
            pattern.data = data
            solver = self._osqp.OSQP()
            solver.setup(sp.diags(weights, format="csc"), q, pattern, lower, upper, **self._settings)
            self._cache[key] = solver
            if len(self._cache) > self._cache_size:
                self._cache.popitem(last=False)
        else:
            self._cache.move_to_end(key)
            solver.update(q=q, l=lower, u=upper, Ax=data)
        return solver

    @staticmethod
    def _a_data(A: np.ndarray) -> np.ndarray:
        # CSC data of [A; I] with A stored densely: column k holds A[:, k] then the 1 of I.
        return np.vstack((A, np.ones((1, A.shape[1])))).T.ravel()

    def solve(self, target: np.ndarray, weights: np.ndarray, A: np.ndarray, lb: np.ndarray,
              lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, bool]:
        m = A.shape[0]
        lower = np.concatenate((lb, lo))
        upper = np.concatenate((np.full(m, np.inf), hi))
        start = time.perf_counter()
        solver = self._solver(weights, A, -weights * target, lower, upper)
        result = solver.solve(raise_error=False)
        self.solve_time_s += time.perf_counter() - start
        solved = result.info.status_val == 1 and result.x is not None and bool(np.isfinite(result.x).all())
        return (np.asarray(result.x) if solved else np.zeros(A.shape[1])), solved


def make_backend(name: str) -> QpBackend:
    """The backend called ``name`` (``"daqp"`` or ``"osqp"``)."""
    if name == "daqp":
        return DaqpBackend()
    if name == "osqp":
        return OsqpBackend()
    raise ValueError(f"unknown QP backend {name!r} (expected 'daqp' or 'osqp')")


def project_halfspace_box(target: np.ndarray, a: np.ndarray, b: np.ndarray, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ``argmin ||u - t||^2  s.t.  a . u >= b,  |u_k| <= sigma`` for K independent UAVs.

    KKT: ``u(lam) = clip(t + lam a, -sigma, sigma)`` with ``lam >= 0``; ``g(lam) = a . u(lam)`` is
    continuous, nondecreasing and piecewise linear with breakpoints where a coordinate enters or
    leaves the box, so the smallest ``lam`` with ``g(lam) >= b`` is found exactly by evaluating
    ``g`` at the sorted breakpoints and interpolating in the bracketing segment.

    Parameters
    ----------
    target, a : (K, 3); b : (K,); sigma : box half-width (m/s).

    Returns
    -------
    u : (K, 3) the solution (the box projection of ``t`` where infeasible).
    feasible : (K,) bool, False where no box point satisfies the row.
    """
    base = np.clip(target, -sigma, sigma)
    g0 = np.einsum("ij,ij->i", a, base)
    moving = np.abs(a) > 1e-12
    safe_a = np.where(moving, a, 1.0)
    enter = (-sigma * np.sign(a) - target) / safe_a
    leave = (sigma * np.sign(a) - target) / safe_a
    breaks = np.concatenate((enter, leave), axis=1)
    breaks = np.where(np.tile(moving, 2) & (breaks > 0.0), breaks, 0.0)
    breaks.sort(axis=1)
    points = np.clip(target[:, None, :] + breaks[:, :, None] * a[:, None, :], -sigma, sigma)
    g = np.einsum("kbj,kj->kb", points, a)
    feasible = g[:, -1] >= b
    need = g0 < b
    # first breakpoint where g reaches b, and the segment before it
    reach = np.argmax(g >= b[:, None], axis=1)
    rows = np.arange(target.shape[0])
    lam_hi, g_hi = breaks[rows, reach], g[rows, reach]
    prev = np.maximum(reach - 1, 0)
    lam_lo = np.where(reach > 0, breaks[rows, prev], 0.0)
    g_lo = np.where(reach > 0, g[rows, prev], g0)
    slope_span = g_hi - g_lo
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = lam_lo + np.where(slope_span > 0.0, (b - g_lo) / slope_span, 0.0) * (lam_hi - lam_lo)
    lam = np.where(need & feasible, lam, 0.0)
    u = np.clip(target + lam[:, None] * a, -sigma, sigma)
    return u, feasible | ~need
