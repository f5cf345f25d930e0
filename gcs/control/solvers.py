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
from typing import Any, Hashable, Protocol

import numpy as np
import scipy.sparse as sp

from gcs.control.barriers import row_dot

DAQP_INF = 1e30
GROUP_VARIABLES = 24


#: OSQP statuses whose answer an ``approximate`` solve accepts (its iterate, finite, short of eps)
APPROXIMATE_STATUSES = ("solved", "solved inaccurate", "maximum iterations reached")


class QpBackend(Protocol):
    """A solver for the filter's sub-problems."""

    name: str
    solve_time_s: float
    margin: float  # rows are tightened by this much before the solve (absolute units of the row)

    def solve(self, target: np.ndarray, weights: np.ndarray, A: np.ndarray, lb: np.ndarray,
              lo: np.ndarray, hi: np.ndarray, approximate: bool = False) -> tuple[np.ndarray, bool]:
        """Return ``(x, solved)``; ``x`` is meaningless when ``solved`` is False.

        ``approximate``: a finite answer short of the solver's tolerance counts as solved (for
        the always-feasible relaxed fallback, where the nearest answer is good enough).
        """
        ...

    def solve_blocks(self, target: np.ndarray, A: list[np.ndarray], lb: np.ndarray, half_width: np.ndarray,
                     x_at: list[int], row_at: list[int]) -> tuple[np.ndarray, np.ndarray]:
        """Independent unit-weight problems stored back to back; returns ``(x, solved per block)``.

        Block ``k``: ``min ||x_k - t_k||^2 s.t. A[k] x_k >= lb_k, |x_k| <= w_k`` with
        ``x_k, t_k, w_k = x, target, half_width [x_at[k]:x_at[k+1]]`` and ``lb_k = lb[row_at[k]:row_at[k+1]]``.
        """
        ...


class _LruCache(OrderedDict):
    """A mapping that keeps only its ``size`` most recently used entries."""

    def __init__(self, size: int):
        super().__init__()
        self._size = size

    def lookup(self, key: Hashable) -> Any:
        """The entry for ``key`` (now the most recently used), or None."""
        value = self.get(key)
        if value is not None:
            self.move_to_end(key)
        return value

    def insert(self, key: Hashable, value: Any) -> Any:
        """Store ``value`` under ``key``, dropping the least recently used entry if full; returns ``value``."""
        self[key] = value
        if len(self) > self._size:
            self.popitem(last=False)
        return value


class _DaqpWorkspace:
    """The arguments of a DAQP call that depend only on the problem's shape and weights."""

    def __init__(self, weights: np.ndarray, m: int):
        n = weights.size
        self.hessian = np.diag(weights)
        self.neg_weights = -weights
        self.upper = np.concatenate((np.zeros(n), np.full(m, DAQP_INF)))  # the box part is rewritten each call
        self.sense = np.zeros(n + m, dtype=np.intc)


class DaqpBackend:
    """DAQP dual active-set solver (exact to its primal tolerance)."""

    name = "daqp"
    margin = 1e-9

    def __init__(self, primal_tol: float = 1e-10, iter_limit: int = 1000, cache_size: int = 64):
        import daqp

        self._daqp = daqp.solve
        self._settings = {"primal_tol": primal_tol, "iter_limit": iter_limit}
        self._workspaces = _LruCache(cache_size)
        self._identities = _LruCache(cache_size)
        self.solve_time_s = 0.0

    def solve(self, target: np.ndarray, weights: np.ndarray, A: np.ndarray, lb: np.ndarray,
              lo: np.ndarray, hi: np.ndarray, approximate: bool = False) -> tuple[np.ndarray, bool]:
        m = A.shape[0]
        key = (m, weights.tobytes())
        work = self._workspaces.lookup(key) or self._workspaces.insert(key, _DaqpWorkspace(weights, m))
        work.upper[:hi.size] = hi
        return self._call(work.hessian, work.neg_weights * target, A, work.upper, np.concatenate((lo, lb)), work.sense)

    def solve_blocks(self, target: np.ndarray, A: list[np.ndarray], lb: np.ndarray, half_width: np.ndarray,
                     x_at: list[int], row_at: list[int]) -> tuple[np.ndarray, np.ndarray]:
        """Consecutive blocks are solved together, as one block-diagonal QP of about
        ``GROUP_VARIABLES`` variables (the blocks are independent, so its solution is theirs);
        the blocks of a group that fails are solved one by one, so a failing block fails alone."""
        runs = _groups(x_at, GROUP_VARIABLES)
        group_x_at = [x_at[first] for first, _ in runs] + [x_at[-1]]
        group_row_at = [row_at[first] for first, _ in runs] + [row_at[-1]]
        x = np.empty(target.size)
        solved = np.empty(len(A), dtype=bool)
        f = -target
        upper, lower, sense = _daqp_bounds(half_width, lb, group_x_at, group_row_at)
        for (first, last), x0, x1, r0, r1 in zip(runs, group_x_at[:-1], group_x_at[1:], group_row_at[:-1],
                                                 group_row_at[1:]):
            group = A[first] if last - first == 1 else _block_diagonal(A[first:last], x_at[first:last + 1],
                                                                       row_at[first:last + 1])
            x[x0:x1], solved[first:last] = self._call(self._identity(x1 - x0), f[x0:x1], group,
                                                      upper[x0 + r0:x1 + r1], lower[x0 + r0:x1 + r1],
                                                      sense[x0 + r0:x1 + r1])
            if last - first > 1 and not solved[first]:
                for k in range(first, last):
                    y0, y1, s0, s1 = x_at[k], x_at[k + 1], row_at[k], row_at[k + 1]
                    alone = _daqp_bounds(half_width[y0:y1], lb[s0:s1], [0, y1 - y0], [0, s1 - s0])
                    x[y0:y1], solved[k] = self._call(self._identity(y1 - y0), f[y0:y1], A[k], *alone)
        return x, solved

    def _identity(self, n: int) -> np.ndarray:
        """The (n, n) identity (cached)."""
        identity = self._identities.lookup(n)
        return identity if identity is not None else self._identities.insert(n, np.eye(n))

    def _call(self, H: np.ndarray, f: np.ndarray, A: np.ndarray, upper: np.ndarray, lower: np.ndarray,
              sense: np.ndarray) -> tuple[np.ndarray, bool]:
        start = time.perf_counter()
        x, _, exitflag, _ = self._daqp(H, f, A, upper, lower, sense, **self._settings)
        self.solve_time_s += time.perf_counter() - start
        return x, exitflag == 1


class OsqpBackend:
    """OSQP with a fixed sparsity pattern per problem shape, updated in place each call."""

    name = "osqp"
    margin = 5e-7

    def __init__(self, eps: float = 1e-9, max_iter: int = 20000, cache_size: int = 64):
        import osqp

        self._osqp = osqp
        self._settings = dict(eps_abs=eps, eps_rel=eps, polishing=True, verbose=False, max_iter=max_iter,
                              warm_starting=True, polish_refine_iter=10)
        self._solvers = _LruCache(cache_size)
        self.solve_time_s = 0.0

    def _solver(self, weights: np.ndarray, A: np.ndarray, q: np.ndarray, lower: np.ndarray, upper: np.ndarray):
        m, n = A.shape
        key = (m, n, weights.tobytes())
        solver = self._solvers.lookup(key)
        data = self._a_data(A)
        if solver is None:
            pattern = sp.vstack([sp.csc_matrix(np.ones((m, n))), sp.identity(n, format="csc")], format="csc")
            pattern.data = data
            solver = self._osqp.OSQP()
            solver.setup(sp.diags(weights, format="csc"), q, pattern, lower, upper, **self._settings)
            self._solvers.insert(key, solver)
        else:
            solver.update(q=q, l=lower, u=upper, Ax=data)
        return solver

    @staticmethod
    def _a_data(A: np.ndarray) -> np.ndarray:
        # CSC data of [A; I] with A stored densely: column k holds A[:, k] then the 1 of I.
        return np.vstack((A, np.ones((1, A.shape[1])))).T.ravel()

    def solve_blocks(self, target: np.ndarray, A: list[np.ndarray], lb: np.ndarray, half_width: np.ndarray,
                     x_at: list[int], row_at: list[int]) -> tuple[np.ndarray, np.ndarray]:
        x = np.empty(target.size)
        solved = np.empty(len(A), dtype=bool)
        for k, (x0, x1, r0, r1) in enumerate(zip(x_at[:-1], x_at[1:], row_at[:-1], row_at[1:])):
            w = half_width[x0:x1]
            x[x0:x1], solved[k] = self.solve(target[x0:x1], np.ones(x1 - x0), A[k], lb[r0:r1], -w, w)
        return x, solved

    def solve(self, target: np.ndarray, weights: np.ndarray, A: np.ndarray, lb: np.ndarray,
              lo: np.ndarray, hi: np.ndarray, approximate: bool = False) -> tuple[np.ndarray, bool]:
        m = A.shape[0]
        lower = np.concatenate((lb, lo))
        upper = np.concatenate((np.full(m, np.inf), hi))
        start = time.perf_counter()
        solver = self._solver(weights, A, -weights * target, lower, upper)
        result = solver.solve(raise_error=False)
        self.solve_time_s += time.perf_counter() - start
        accepted = APPROXIMATE_STATUSES if approximate else ("solved",)
        solved = result.info.status in accepted and result.x is not None and bool(np.isfinite(result.x).all())
        return (np.asarray(result.x) if solved else np.zeros(A.shape[1])), solved


def make_backend(name: str) -> QpBackend:
    """The backend called ``name`` (``"daqp"`` or ``"osqp"``)."""
    if name == "daqp":
        return DaqpBackend()
    if name == "osqp":
        return OsqpBackend()
    raise ValueError(f"unknown QP backend {name!r} (expected 'daqp' or 'osqp')")


def _groups(x_at: list[int], size: int) -> list[tuple[int, int]]:
    """Runs ``[first, last)`` of consecutive blocks (block ``k`` spans ``x_at[k]:x_at[k+1]``) whose first
    variables fall in the same window of ``size`` variables (a run ends with the block that crosses the
    window's end, so it has fewer than ``size`` variables plus its last block's)."""
    window = np.array(x_at[:-1]) // size
    bounds = [0] + (np.flatnonzero(np.diff(window)) + 1).tolist() + [len(x_at) - 1]
    return list(zip(bounds[:-1], bounds[1:])) if len(x_at) > 1 else []


def _daqp_bounds(half_width: np.ndarray, lb: np.ndarray, x_at: list[int],
                 row_at: list[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """DAQP's ``(upper, lower, sense)`` of blocks stored back to back, each block as ``[box; rows]``.

    Block ``k`` (variables ``x_at[k]:x_at[k+1]``, rows ``row_at[k]:row_at[k+1]``) occupies
    ``[x_at[k] + row_at[k], x_at[k+1] + row_at[k+1])``: its box ``|x| <= half_width``, then its rows ``>= lb``.
    """
    x_start, row_start = np.array(x_at), np.array(row_at)
    box_at = np.arange(half_width.size) + np.repeat(row_start[:-1], np.diff(x_start))
    rows_at = np.arange(lb.size) + np.repeat(x_start[1:], np.diff(row_start))
    upper = np.empty(half_width.size + lb.size)
    lower = np.empty_like(upper)
    upper[box_at], lower[box_at] = half_width, -half_width
    upper[rows_at], lower[rows_at] = DAQP_INF, lb
    return upper, lower, np.zeros(upper.size, dtype=np.intc)


def _block_diagonal(A: list[np.ndarray], x_at: list[int], row_at: list[int]) -> np.ndarray:
    """The blocks ``A[k]`` on the diagonal of one matrix, block ``k`` at rows ``row_at[k] - row_at[0]``
    and columns ``x_at[k] - x_at[0]``."""
    out = np.zeros((row_at[-1] - row_at[0], x_at[-1] - x_at[0]))
    for block, x0, r0 in zip(A, x_at, row_at):
        out[r0 - row_at[0]:r0 - row_at[0] + block.shape[0], x0 - x_at[0]:x0 - x_at[0] + block.shape[1]] = block
    return out


def project_halfspace_box(target: np.ndarray, a: np.ndarray, b: np.ndarray, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ``argmin ||u - t||^2  s.t.  a . u >= b,  |u_k| <= sigma`` for K independent UAVs.

    KKT: ``u(lam) = clip(t + lam a, -sigma, sigma)`` with ``lam >= 0``; ``g(lam) = a . u(lam)`` is
    continuous, nondecreasing and piecewise linear with breakpoints where a coordinate enters or
    leaves the box, so the smallest ``lam`` with ``g(lam) >= b`` is found exactly by evaluating
    ``g`` at the sorted breakpoints and interpolating in the bracketing segment. Where the box
    projection of ``t`` already satisfies the row (``lam = 0``), it is the answer.

    Parameters
    ----------
    target, a : (K, 3); b : (K,); sigma : box half-width (m/s).

    Returns
    -------
    u : (K, 3) the solution (the box projection of ``t`` where infeasible).
    feasible : (K,) bool, False where no box point satisfies the row.
    """
    u = np.minimum(np.maximum(target, -sigma), sigma)
    feasible = np.ones(target.shape[0], dtype=bool)
    need = np.flatnonzero(row_dot(a, u) < b)
    if need.size:
        u[need], feasible[need] = _move_onto_row(target.take(need, axis=0), a.take(need, axis=0), b.take(need),
                                                 u.take(need, axis=0), sigma)
    return u, feasible


def _move_onto_row(target: np.ndarray, a: np.ndarray, b: np.ndarray, base: np.ndarray,
                   sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`project_halfspace_box` where the box projection ``base`` of ``target`` violates the row.

    For ``lam >= 0`` coordinate ``k`` of ``u(lam)`` moves, at rate ``a_k``, from where it enters the
    box (``lam = e_k``) to where it leaves it (``lam = l_k``), both clipped at 0 (both 0 when
    ``a_k = 0``), so ``g(lam) = g(0) + sum_k a_k^2 (clip(lam, e_k, l_k) - e_k)``. Its breakpoints are
    the ``e_k`` and ``l_k``; since ``g`` is nondecreasing, those where ``g < b`` all lie below those
    where ``g >= b``, and ``g`` is linear between the largest of the former (or 0) and the smallest
    of the latter. Arrays are axis-major ((3, K), (6, K), (6, 3, K)): numpy's inner loops run over rows.
    """
    t, a_t = np.ascontiguousarray(target.T), np.ascontiguousarray(a.T)
    moving = np.abs(a_t) > 1e-12
    inverse = np.divide(1.0, a_t, out=np.zeros_like(a_t), where=moving)
    to_lower, to_upper = (-sigma - t) * inverse, (sigma - t) * inverse
    enter = np.maximum(np.minimum(to_lower, to_upper), 0.0)
    leave = np.maximum(np.maximum(to_lower, to_upper), 0.0)
    rate = a_t * a_t
    breaks = np.concatenate((enter, leave))  # (6, K)
    # G = sum_k a_k^2 clip(lam, e_k, l_k) at every breakpoint; G(0) = sum_k a_k^2 e_k
    level = (np.minimum(np.maximum(breaks[:, None, :], enter), leave) * rate).sum(axis=1)
    at_zero = (rate * enter).sum(axis=0)
    needed = b - row_dot(a, base) + at_zero  # the row holds where G reaches this
    below = level < needed
    lam_lo = np.where(below, breaks, 0.0).max(axis=0)
    level_lo = np.where(below, level, at_zero).max(axis=0)
    lam_hi = np.where(below, np.inf, breaks).min(axis=0)
    level_hi = np.where(below, np.inf, level).min(axis=0)
    feasible = lam_hi < np.inf
    step = np.divide(lam_hi - lam_lo, level_hi - level_lo, out=np.zeros_like(lam_lo), where=feasible)
    lam = np.where(feasible, lam_lo + (needed - level_lo) * step, 0.0)  # infeasible: the box projection
    return np.minimum(np.maximum(target + lam[:, None] * a, -sigma), sigma), feasible

