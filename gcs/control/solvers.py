"""QP backends for the safety filter, behind one interface.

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

The one-row case is solved exactly in closed form by
:func:`gcs.control.split.project_one_halfspace_box`, beside the kernels that call it.
"""
from __future__ import annotations

import time
from collections import OrderedDict
from typing import Any, Hashable, Protocol

import numpy as np
import scipy.sparse as sp
from numba import njit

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

    def solve_blocks(self, target: np.ndarray, entries: np.ndarray, entry_at: np.ndarray, lb: np.ndarray,
                     half_width: np.ndarray, x_at: np.ndarray, row_at: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Independent unit-weight problems stored back to back; returns ``(x, solved per block)``.

        Block ``k``: ``min ||x_k - t_k||^2 s.t. A_k x_k >= lb_k, |x_k| <= w_k`` with
        ``x_k, t_k, w_k = x, target, half_width [x_at[k]:x_at[k+1]]``, ``lb_k = lb[row_at[k]:row_at[k+1]]``
        and ``A_k`` stored row by row in ``entries[entry_at[k]:entry_at[k+1]]``.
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

    def solve_blocks(self, target: np.ndarray, entries: np.ndarray, entry_at: np.ndarray, lb: np.ndarray,
                     half_width: np.ndarray, x_at: np.ndarray, row_at: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Consecutive blocks are solved together, as one block-diagonal QP of about
        ``GROUP_VARIABLES`` variables (the blocks are independent, so its solution is theirs);
        the blocks of a group that fails are solved one by one, so a failing block fails alone."""
        first, group_x_at, group_row_at, group_entry_at, group_entries, upper, lower = _daqp_groups(
            entries, entry_at, lb, half_width, x_at, row_at, GROUP_VARIABLES)
        x = np.empty(target.size)
        solved = np.empty(x_at.size - 1, dtype=bool)
        f = -target
        sense = np.zeros(upper.size, dtype=np.intc)
        for g, (x0, x1, r0, r1, e0, e1) in enumerate(zip(group_x_at[:-1].tolist(), group_x_at[1:].tolist(),
                                                         group_row_at[:-1].tolist(), group_row_at[1:].tolist(),
                                                         group_entry_at[:-1].tolist(), group_entry_at[1:].tolist())):
            at, to = x0 + r0, x1 + r1
            x[x0:x1], ok = self._call(self._identity(x1 - x0), f[x0:x1], group_entries[e0:e1].reshape(-1, x1 - x0),
                                      upper[at:to], lower[at:to], sense[at:to])
            blocks = range(first[g], first[g + 1])
            solved[blocks.start:blocks.stop] = ok
            if not ok and len(blocks) > 1:
                for k in blocks:
                    y0, y1, s0, s1 = x_at[k], x_at[k + 1], row_at[k], row_at[k + 1]
                    w = half_width[y0:y1]
                    x[y0:y1], solved[k] = self.solve(target[y0:y1], np.ones(y1 - y0),
                                                     entries[entry_at[k]:entry_at[k + 1]].reshape(-1, y1 - y0),
                                                     lb[s0:s1], -w, w)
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

    def solve_blocks(self, target: np.ndarray, entries: np.ndarray, entry_at: np.ndarray, lb: np.ndarray,
                     half_width: np.ndarray, x_at: np.ndarray, row_at: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = np.empty(target.size)
        solved = np.empty(x_at.size - 1, dtype=bool)
        for k, (x0, x1, r0, r1) in enumerate(zip(x_at[:-1].tolist(), x_at[1:].tolist(), row_at[:-1].tolist(),
                                                 row_at[1:].tolist())):
            w = half_width[x0:x1]
            x[x0:x1], solved[k] = self.solve(target[x0:x1], np.ones(x1 - x0),
                                             entries[entry_at[k]:entry_at[k + 1]].reshape(-1, x1 - x0), lb[r0:r1],
                                             -w, w)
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


@njit(cache=True)
def _daqp_groups(entries, entry_at, lb, half_width, x_at, row_at, size):
    """The blocks (as in :meth:`QpBackend.solve_blocks`) gathered into groups for DAQP.

    A group is a run of consecutive blocks whose first variables fall in the same window of ``size``
    variables (it ends with the block that crosses the window's end). Returns ``first`` (the first
    block of each group, and the number of blocks), the groups' variable, row and entry offsets, their
    block-diagonal matrices row by row, and DAQP's ``upper`` and ``lower``: group ``g`` occupies
    ``[x_at + row_at, ...)`` of its own offsets, its box ``|x| <= half_width`` first, then its rows ``>= lb``.
    """
    blocks = x_at.size - 1
    groups = 0
    first = np.empty(blocks + 1, dtype=np.int64)
    for k in range(blocks):
        if k == 0 or x_at[k] // size != x_at[k - 1] // size:
            first[groups] = k
            groups += 1
    first[groups] = blocks
    first = first[:groups + 1]
    group_x_at = np.empty(groups + 1, dtype=np.int64)
    group_row_at = np.empty(groups + 1, dtype=np.int64)
    group_entry_at = np.zeros(groups + 1, dtype=np.int64)
    for g in range(groups + 1):
        group_x_at[g] = x_at[first[g]]
        group_row_at[g] = row_at[first[g]]
    for g in range(groups):
        group_entry_at[g + 1] = group_entry_at[g] + ((group_x_at[g + 1] - group_x_at[g])
                                                     * (group_row_at[g + 1] - group_row_at[g]))
    group_entries = np.zeros(group_entry_at[groups])
    upper = np.empty(x_at[blocks] + row_at[blocks])
    lower = np.empty(upper.size)
    for g in range(groups):
        width = group_x_at[g + 1] - group_x_at[g]
        at = group_x_at[g] + group_row_at[g]
        for v in range(width):
            upper[at + v] = half_width[group_x_at[g] + v]
            lower[at + v] = -half_width[group_x_at[g] + v]
        for t in range(group_row_at[g + 1] - group_row_at[g]):
            upper[at + width + t] = DAQP_INF
            lower[at + width + t] = lb[group_row_at[g] + t]
        for k in range(first[g], first[g + 1]):
            block_width = x_at[k + 1] - x_at[k]
            column = x_at[k] - group_x_at[g]
            for t in range(row_at[k + 1] - row_at[k]):
                to = group_entry_at[g] + (row_at[k] - group_row_at[g] + t) * width + column
                start = entry_at[k] + t * block_width
                for v in range(block_width):
                    group_entries[to + v] = entries[start + v]
    return first, group_x_at, group_row_at, group_entry_at, group_entries, upper, lower
