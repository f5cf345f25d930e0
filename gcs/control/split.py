"""The pruned QP's kept rows as one table, its independent components and their dense blocks, compiled.

World ENU, SI units: commands ``u`` (N, 3) in m/s, one per UAV. A :class:`RowTable` holds the kept
landing rows (first) and pair rows of a tick; row ``r`` reads
``coef0[r] . u[end0[r]] + coef1[r] . u[end1[r]] >= lb[r]``, where an *end* is a controlled UAV and
its coefficients (``end1[r] = -1`` when the row has one end: a landing row, or a pair row with an
obstacle, which has no decision variable and so no end).

UAVs that share no row are independent (the QP's objective and box are separable per UAV), so
the QP of a set of rows splits exactly into the connected components of the rows with two ends
(:func:`connected_labels`). :func:`split` classifies each component of the rows it is given:

- its rows all hold at the box-clipped nominal commands: that point is the component's exact
  optimum, no solve;
- one UAV with one row: the exact closed form
  (:func:`project_one_halfspace_box`), when a box point satisfies the row;
- otherwise a dense block for the backend: its members' commands as variables (members and rows
  in ascending order, so landing rows come first), see :class:`Blocks`.

Every compiled function these kernels call is defined in this module: numba's cache watches only
the file a cached kernel is defined in (numba issue 1833), so a kernel that called a function of
another module would keep that function's old code from its cache after it changed.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from gcs.control.rows import LandingRows, PairRows


class RowTable(NamedTuple):
    """The kept rows of a pruned tick: landing rows ``[0, n_landing)``, then pair rows (module docstring)."""

    end0: np.ndarray  # (R,) int64
    coef0: np.ndarray  # (R, 3)
    end1: np.ndarray  # (R,) int64, -1 for a row with one end
    coef1: np.ndarray  # (R, 3), zero for a row with one end
    lb: np.ndarray  # (R,)
    n_landing: int

    @classmethod
    def gather(cls, landing: LandingRows, landing_on: np.ndarray, pairs: PairRows,
               controlled: np.ndarray) -> "RowTable":
        """The landing rows where ``landing_on`` (each of a controlled UAV) and every row of ``pairs`` (each
        with a controlled end)."""
        return cls(*_gather(np.ascontiguousarray(landing.a), np.ascontiguousarray(landing.lb), landing_on, pairs.i,
                            pairs.j, pairs.ci, pairs.cj, pairs.lb, controlled),
                   n_landing=int(np.count_nonzero(landing_on)))

    def gaps(self, velocity: np.ndarray) -> np.ndarray:
        """``a . u - lb`` of every row for the commands ``velocity`` (N, 3)."""
        return _gaps(self.end0, self.coef0, self.end1, self.coef1, self.lb, velocity)


class Blocks(NamedTuple):
    """The dense QPs of several components, back to back, their landing rows first.

    Block ``k`` is ``A_k x >= lb[row_at[k]:row_at[k+1]]`` over the commands ``x[x_at[k]:x_at[k+1]]``
    of ``members[x_at[k] // 3:x_at[k+1] // 3]``; ``A_k`` is ``entries[entry_at[k]:entry_at[k+1]]`` row by
    row, and its first ``n_landing[k]`` rows are landing rows.
    """

    members: np.ndarray
    entries: np.ndarray
    entry_at: np.ndarray
    lb: np.ndarray
    x_at: np.ndarray
    row_at: np.ndarray
    n_landing: np.ndarray

    def matrix(self, k: int) -> np.ndarray:
        """``A_k``, (rows, 3 members)."""
        width = int(self.x_at[k + 1] - self.x_at[k])
        return self.entries[self.entry_at[k]:self.entry_at[k + 1]].reshape(-1, width)


def split(table: RowTable, rows: np.ndarray, velocity: np.ndarray, nominal: np.ndarray, margin: float,
          sigma: float) -> Blocks:
    """Split the QP of the table's ``rows`` (mask) into components (module docstring).

    ``velocity`` (N, 3) holds the box-clipped nominal commands; the closed-form answers are written
    into it. Returns the blocks left for the backend (components whose rows do not all hold within
    ``margin`` at ``velocity``, and single rows no box point satisfies).
    """
    return Blocks(*_split(table.end0, table.coef0, table.end1, table.coef1, table.lb, table.n_landing, rows,
                          table.gaps(velocity), velocity, nominal, margin, sigma))


@njit(cache=True)
def connected_labels(n: int, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Component label (the smallest member index) of each of ``n`` nodes joined by edges ``(i, j)``.

    Union-find: each edge joins the trees of its ends under the smaller root, so every root is the
    smallest node of its tree; paths are halved as they are walked.
    """
    parent = np.empty(n, dtype=np.int64)
    for node in range(n):
        parent[node] = node
    for k in range(i.size):
        a, b = i[k], j[k]
        while parent[a] != a:  # the roots of both ends, halving the paths on the way
            parent[a] = parent[parent[a]]
            a = parent[a]
        while parent[b] != b:
            parent[b] = parent[parent[b]]
            b = parent[b]
        if a < b:
            parent[b] = a
        elif b < a:
            parent[a] = b
    for node in range(n):
        parent[node] = parent[parent[node]]  # parents precede their nodes: one pass settles every label
    return parent


@njit(cache=True)
def _gather(landing_a, landing_lb, landing_on, pair_i, pair_j, pair_ci, pair_cj, pair_lb, controlled):
    """:meth:`RowTable.gather`'s arrays ``(end0, coef0, end1, coef1, lb)``."""
    n_landing = 0
    for k in range(landing_on.size):
        n_landing += landing_on[k]
    size = n_landing + pair_i.size
    end0 = np.empty(size, dtype=np.int64)
    end1 = np.full(size, -1, dtype=np.int64)
    coef0 = np.empty((size, 3))
    coef1 = np.zeros((size, 3))
    lb = np.empty(size)
    r = 0
    for k in range(landing_on.size):
        if landing_on[k]:
            end0[r] = k
            for axis in range(3):
                coef0[r, axis] = landing_a[k, axis]
            lb[r] = landing_lb[k]
            r += 1
    for k in range(pair_i.size):
        i, j = pair_i[k], pair_j[k]
        lb[r] = pair_lb[k]
        end0[r] = i if controlled[i] else j
        if controlled[i] and controlled[j]:
            end1[r] = j
        for axis in range(3):
            coef0[r, axis] = pair_ci[k, axis] if controlled[i] else pair_cj[k, axis]
            if end1[r] >= 0:
                coef1[r, axis] = pair_cj[k, axis]
        r += 1
    return end0, coef0, end1, coef1, lb


@njit(cache=True)
def _gaps(end0, coef0, end1, coef1, lb, x):
    """:meth:`RowTable.gaps`."""
    out = np.empty(lb.size)
    for r in range(lb.size):
        a, b = end0[r], end1[r]
        value = coef0[r, 0] * x[a, 0] + coef0[r, 1] * x[a, 1] + coef0[r, 2] * x[a, 2]
        if b >= 0:
            value += coef1[r, 0] * x[b, 0] + coef1[r, 1] * x[b, 1] + coef1[r, 2] * x[b, 2]
        out[r] = value - lb[r]
    return out


@njit(cache=True)
def held_rows(gaps: np.ndarray, coef0: np.ndarray, coef1: np.ndarray, margin: float, fraction: float) -> np.ndarray:
    """(R,) bool: rows whose gap is at least ``max(margin, fraction * (||coef0||_1 + ||coef1||_1))``
    (``fraction`` in m/s: how far a share of the box moves the row's value)."""
    out = np.empty(gaps.size, dtype=np.bool_)
    for r in range(gaps.size):
        reach = 0.0
        for axis in range(3):
            reach += abs(coef0[r, axis]) + abs(coef1[r, axis])
        out[r] = gaps[r] >= max(margin, fraction * reach)
    return out


@njit(cache=True)
def grown_rows(end0: np.ndarray, end1: np.ndarray, held: np.ndarray, gaps: np.ndarray, margin: float,
               n: int) -> tuple[np.ndarray, np.ndarray]:
    """One round of row generation: the rows left out (``held``) whose ``gaps`` at the last answer are below
    ``margin`` join the rows (``held`` is updated in place). Returns ``(rows, changed)``: the rows of the
    components of the grown row set that hold a new row, and those components' UAVs (N,) bool; no UAV
    changes when no row was violated."""
    size = gaps.size
    violated = np.zeros(size, dtype=np.bool_)
    links = 0
    for r in range(size):
        if held[r] and gaps[r] < margin:
            violated[r] = True
            held[r] = False
        if not held[r] and end1[r] >= 0:
            links += 1
    link_i = np.empty(links, dtype=np.int64)
    link_j = np.empty(links, dtype=np.int64)
    links = 0
    for r in range(size):
        if not held[r] and end1[r] >= 0:
            link_i[links], link_j[links] = end0[r], end1[r]
            links += 1
    label = connected_labels(n, link_i, link_j)
    touched = np.zeros(n, dtype=np.bool_)
    for r in range(size):
        if violated[r]:
            touched[label[end0[r]]] = True
    changed = np.empty(n, dtype=np.bool_)
    for node in range(n):
        changed[node] = touched[label[node]]
    rows = np.empty(size, dtype=np.bool_)
    for r in range(size):
        rows[r] = not held[r] and changed[end0[r]]
    return rows, changed


@njit(cache=True)
def _split(end0, coef0, end1, coef1, lb, n_landing, rows, gaps, velocity, nominal, margin, sigma):
    """:func:`split`: labels, the solved and closed-form components, then the blocks' arrays."""
    n = velocity.shape[0]
    size = lb.size
    links = 0
    for r in range(size):
        links += rows[r] and end1[r] >= 0
    link_i = np.empty(links, dtype=np.int64)
    link_j = np.empty(links, dtype=np.int64)
    links = 0
    for r in range(size):
        if rows[r] and end1[r] >= 0:
            link_i[links], link_j[links] = end0[r], end1[r]
            links += 1
    label = connected_labels(n, link_i, link_j)
    # per component (at its label): rows, members, a row the clipped nominal commands violate, its last row
    row_count = np.zeros(n, dtype=np.int64)
    member_count = np.zeros(n, dtype=np.int64)
    needs_qp = np.zeros(n, dtype=np.bool_)
    a_row = np.empty(n, dtype=np.int64)
    has_row = np.zeros(n, dtype=np.bool_)
    for r in range(size):
        if rows[r]:
            component = label[end0[r]]
            row_count[component] += 1
            a_row[component] = r
            has_row[end0[r]] = True
            if end1[r] >= 0:
                has_row[end1[r]] = True
            if gaps[r] < margin:
                needs_qp[component] = True
    for node in range(n):
        member_count[label[node]] += has_row[node]
    # one UAV with one row: the closed form
    for component in range(n):
        if needs_qp[component] and member_count[component] == 1 and row_count[component] == 1:
            r = a_row[component]
            uav = end0[r]
            feasible, u_x, u_y, u_z = project_one_halfspace_box(
                (nominal[uav, 0], nominal[uav, 1], nominal[uav, 2]), (coef0[r, 0], coef0[r, 1], coef0[r, 2]), lb[r],
                sigma)
            if feasible:
                velocity[uav, 0], velocity[uav, 1], velocity[uav, 2] = u_x, u_y, u_z
                needs_qp[component] = False
    # the blocks, in label order; members and rows ascending in each
    block_of = np.full(n, -1, dtype=np.int64)
    blocks = 0
    for node in range(n):
        if has_row[node] and needs_qp[label[node]] and label[node] == node:
            block_of[node] = blocks
            blocks += 1
    member_at = np.zeros(blocks + 1, dtype=np.int64)
    row_at = np.zeros(blocks + 1, dtype=np.int64)
    n_landing_of = np.zeros(blocks, dtype=np.int64)
    for node in range(n):
        if has_row[node] and block_of[label[node]] >= 0:
            member_at[block_of[label[node]] + 1] += 1
    for r in range(size):
        if rows[r] and block_of[label[end0[r]]] >= 0:
            row_at[block_of[label[end0[r]]] + 1] += 1
            if r < n_landing:
                n_landing_of[block_of[label[end0[r]]]] += 1
    entry_at = np.zeros(blocks + 1, dtype=np.int64)
    for k in range(blocks):
        entry_at[k + 1] = entry_at[k] + 3 * member_at[k + 1] * row_at[k + 1]
        member_at[k + 1] += member_at[k]
        row_at[k + 1] += row_at[k]
    members = np.empty(member_at[blocks], dtype=np.int64)
    column = np.empty(n, dtype=np.int64)  # of each member's first variable in its block
    filled = np.empty(blocks, dtype=np.int64)  # members (then rows) placed so far, per block
    for k in range(blocks):
        filled[k] = member_at[k]
    for node in range(n):
        if has_row[node] and block_of[label[node]] >= 0:
            k = block_of[label[node]]
            members[filled[k]] = node
            column[node] = 3 * (filled[k] - member_at[k])
            filled[k] += 1
    entries = np.zeros(entry_at[blocks])
    block_lb = np.empty(row_at[blocks])
    for k in range(blocks):
        filled[k] = row_at[k]
    for r in range(size):
        if rows[r] and block_of[label[end0[r]]] >= 0:
            k = block_of[label[end0[r]]]
            width = 3 * (member_at[k + 1] - member_at[k])
            start = entry_at[k] + (filled[k] - row_at[k]) * width
            for axis in range(3):
                entries[start + column[end0[r]] + axis] = coef0[r, axis]
            if end1[r] >= 0:
                for axis in range(3):
                    entries[start + column[end1[r]] + axis] = coef1[r, axis]
            block_lb[filled[k]] = lb[r]
            filled[k] += 1
    x_at = np.empty(blocks + 1, dtype=np.int64)
    for k in range(blocks + 1):
        x_at[k] = 3 * member_at[k]
    return members, entries, entry_at, block_lb, x_at, row_at, n_landing_of


@njit(cache=True)
def block_answers(x: np.ndarray, entries: np.ndarray, entry_at: np.ndarray, x_at: np.ndarray, row_at: np.ndarray,
                  lb: np.ndarray, sigma: float, box_tolerance: float, row_tolerance: float) -> np.ndarray:
    """(B,) bool: blocks whose answer ``x`` is inside the box to ``box_tolerance`` and, clipped to the box
    (in place), satisfies its rows to ``row_tolerance``."""
    blocks = x_at.size - 1
    good = np.empty(blocks, dtype=np.bool_)
    for k in range(blocks):
        inside = True
        for v in range(x_at[k], x_at[k + 1]):
            inside &= abs(x[v]) <= sigma + box_tolerance  # NaN fails
            x[v] = min(max(x[v], -sigma), sigma)
        width = x_at[k + 1] - x_at[k]
        for t in range(row_at[k + 1] - row_at[k]):
            value = 0.0
            start = entry_at[k] + t * width
            for v in range(width):
                value += entries[start + v] * x[x_at[k] + v]
            inside &= value - lb[row_at[k] + t] >= -row_tolerance
        good[k] = inside
    return good


@njit(cache=True)
def check_rows(end0: np.ndarray, end1: np.ndarray, gaps: np.ndarray, velocity: np.ndarray, status: np.ndarray, ok: int,
               idle: int, braking: int, row_tolerance: float, active_tolerance: float) -> tuple[float, int]:
    """The final check of :meth:`gcs.control.filter.SafetyFilter._check` on the table's rows.

    ``gaps`` are the rows' gaps at ``velocity``. A row is checked where every end is ``ok`` or ``idle`` (a
    landing row: ``ok``); a checked row
    violated by more than ``row_tolerance`` brakes its ``ok`` ends (``velocity`` and ``status`` in
    place). Returns the largest violation of a checked row (0 when some UAV braked) and the number
    of rows within ``active_tolerance`` of their bound.
    """
    n = velocity.shape[0]
    failed = np.zeros(n, dtype=np.bool_)
    worst = 0.0
    active = 0
    for r in range(gaps.size):
        gap = gaps[r]
        active += abs(gap) < active_tolerance
        a, b = end0[r], end1[r]
        checked = status[a] == ok or status[a] == idle
        if b >= 0:
            checked &= status[b] == ok or status[b] == idle
        if checked:
            worst = max(worst, -gap)
            if gap < -row_tolerance:
                failed[a] = True
                if b >= 0:
                    failed[b] = True
    braked = False
    for node in range(n):
        if failed[node] and status[node] == ok:
            for axis in range(3):
                velocity[node, axis] = 0.0
            status[node] = braking
            braked = True
    return (0.0 if braked else worst), active


@njit(cache=True, error_model="numpy")
def project_one_halfspace_box(target: tuple[float, float, float], a: tuple[float, float, float], b: float,
                              sigma: float) -> tuple[bool, float, float, float]:
    """``argmin ||u - t||^2  s.t.  a . u >= b,  |u_k| <= sigma`` for one UAV (``t``, ``a`` tuples of 3, m/s).

    Returns ``(feasible, u_x, u_y, u_z)``; where no box point satisfies the row, ``feasible`` is False and
    ``u`` the box projection of ``t``.

    KKT: ``u(lam) = clip(t + lam a, -sigma, sigma)`` with ``lam >= 0``; ``g(lam) = a . u(lam)`` is
    continuous, nondecreasing and piecewise linear. Where the box projection of ``t`` already satisfies
    the row (``lam = 0``), it is the answer. Otherwise coordinate ``k`` of ``u(lam)`` moves, at rate
    ``a_k``, from where it enters the box (``lam = e_k``) to where it leaves it (``lam = l_k``), both
    clipped at 0 (both 0 when ``a_k = 0``), so ``g(lam) = g(0) + sum_k a_k^2 (clip(lam, e_k, l_k) - e_k)``.
    Its breakpoints are the ``e_k`` and ``l_k``; since ``g`` is nondecreasing, those where ``g < b`` all
    lie below those where ``g >= b``, and ``g`` is linear between the largest of the former (or 0) and
    the smallest of the latter: the smallest ``lam`` with ``g(lam) >= b`` is found exactly by
    interpolating there (or is the latter, when rounding makes the two levels equal).
    """
    base = (min(max(target[0], -sigma), sigma), min(max(target[1], -sigma), sigma),
            min(max(target[2], -sigma), sigma))
    base_value = a[0] * base[0] + a[1] * base[1] + a[2] * base[2]
    if base_value >= b:
        return True, base[0], base[1], base[2]
    e_x, l_x = _box_interval(target[0], a[0], sigma)
    e_y, l_y = _box_interval(target[1], a[1], sigma)
    e_z, l_z = _box_interval(target[2], a[2], sigma)
    enter, leave = (e_x, e_y, e_z), (l_x, l_y, l_z)
    at_zero = a[0] * a[0] * enter[0] + a[1] * a[1] * enter[1] + a[2] * a[2] * enter[2]
    needed = b - base_value + at_zero  # the row holds where G = sum_k a_k^2 clip(lam, e_k, l_k) reaches this
    lam_lo, level_lo, lam_hi, level_hi = 0.0, at_zero, np.inf, np.inf
    for m in range(6):
        lam = enter[m] if m < 3 else leave[m - 3]
        level = 0.0
        for k in range(3):
            level += min(max(lam, enter[k]), leave[k]) * (a[k] * a[k])
        if level < needed:
            lam_lo, level_lo = max(lam_lo, lam), max(level_lo, level)
        else:
            lam_hi, level_hi = min(lam_hi, lam), min(level_hi, level)
    if lam_hi == np.inf:
        return False, base[0], base[1], base[2]
    if level_hi > level_lo:
        lam = lam_lo + (needed - level_lo) * ((lam_hi - lam_lo) / (level_hi - level_lo))
    else:  # ``needed`` rounded onto a level already reached (b within rounding of the box point's value)
        lam = lam_hi
    return (True, min(max(target[0] + lam * a[0], -sigma), sigma), min(max(target[1] + lam * a[1], -sigma), sigma),
            min(max(target[2] + lam * a[2], -sigma), sigma))


@njit(cache=True, inline="always")
def _box_interval(target, a, sigma):
    """``(e, l)``: where ``t + lam a`` enters and leaves ``[-sigma, sigma]`` as ``lam`` grows, clipped at 0
    (both 0 when ``a = 0``)."""
    inverse = 1.0 / a if abs(a) > 1e-12 else 0.0
    to_lower, to_upper = (-sigma - target) * inverse, (sigma - target) * inverse
    return max(min(to_lower, to_upper), 0.0), max(max(to_lower, to_upper), 0.0)
