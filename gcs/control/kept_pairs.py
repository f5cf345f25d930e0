"""The pair rows of a large fleet that can bind, found and built in one compiled pass.

World ENU, SI units. :func:`kept_pair_rows` returns the :class:`~gcs.control.rows.PairRows` of
exactly the pairs whose row can bind somewhere in the box ``|u_k| <= sigma`` and that constrain
a command (at least one end controlled), sorted by ``(i, j)`` with ``i < j``. Each row is the one
:func:`~gcs.control.rows.pair_rows` builds (the documented reference; tests hold the two equal),
and the test is the one of :func:`~gcs.control.rows.rows_that_can_bind`.

Which pairs are looked at (exact, see :mod:`gcs.control.rows`): no pair farther apart than
:func:`~gcs.control.rows.candidate_radius` in the space of
:func:`~gcs.control.rows.candidate_points` can bind, so the search visits only pairs of points in
nearby cells of a horizontal grid with half that spacing (points sorted by cell; a run of cells found by
binary search, so the grid costs ``O(N log N)`` however sparse the fleet). Order 2 bounds the
radius of every pair of UAV ``k`` by the radius for the closing speed ``|v_k| + max |v|`` (it
grows with the speed), searches only the cells within that bound of each point, and then holds
each pair found to its own radius from its speeds (:func:`within_pair_candidate_radius`) before its
row is built.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from gcs.control.rows import LawGains, PairRows, candidate_lag

_CELL_GROWTH = 1.0 + 1e-9  # grid cells a little wider than the radius: rounding never splits a pair 2 cells apart
_CELLS_PER_RADIUS = 2  # grid cells this many to the radius: a point's own reach covers fewer of them
_FIRST_CAPACITY_PER_UAV = 64  # room for this many pairs per UAV before the search runs again with room for all


def kept_pair_rows(gains: LawGains, position: np.ndarray, velocity: np.ndarray, radius: np.ndarray,
                   controlled: np.ndarray) -> PairRows:
    """The rows of every pair that can bind and has a controlled end (module docstring).

    ``position``, ``velocity`` (N, 3) in m and m/s; ``radius`` (N,) in m (margin included);
    ``controlled`` (N,) bool. ``gains.tau`` must have the fleet's N rows.
    """
    return PairRows(*_kept_pairs(
        np.ascontiguousarray(position, dtype=float), np.ascontiguousarray(velocity, dtype=float),
        np.ascontiguousarray(radius, dtype=float), np.ascontiguousarray(controlled, dtype=np.bool_),
        np.ascontiguousarray(gains.inv_tau), gains.order, candidate_lag(gains), tuple(gains.radius_quadratic),
        gains.rho_s, gains.k1, gains.k2, gains.tau_fast_ratio, gains.lag_class, gains.sigma))


@njit(cache=True)
def within_pair_candidate_radius(distance_sq: float, reach: float, closing_speed: float,
                                 quadratic: tuple[float, ...]) -> bool:
    """True when ``D = sqrt(distance_sq)`` (m) is within the radius of :class:`~gcs.control.rows.RadiusQuadratic`
    ``quadratic`` (as a tuple) for the reach ``S`` (m) and closing speed ``w`` (m/s): ``a D^2 - b D - c <= 0``."""
    a, b, c = _radius_terms(quadratic, reach, closing_speed)
    return a * distance_sq - b * np.sqrt(distance_sq) - c <= 0.0


@njit(cache=True, inline="always")
def _root(quadratic, reach, closing_speed):
    """The radius (m) of :class:`~gcs.control.rows.RadiusQuadratic` ``quadratic`` for ``S = reach`` and
    ``w = closing_speed`` (as ``RadiusQuadratic.root``)."""
    a, b, c = _radius_terms(quadratic, reach, closing_speed)
    return (b + np.sqrt(b * b + 4.0 * a * c)) / (2.0 * a)


@njit(cache=True, inline="always")
def _radius_terms(quadratic, reach, closing_speed):
    """``(a, b, c)`` of :class:`~gcs.control.rows.RadiusQuadratic` for ``S = reach`` and ``w = closing_speed``."""
    w = closing_speed
    return quadratic[0], quadratic[1] * w + quadratic[2], quadratic[5] * reach * reach + w * (quadratic[3] * w
                                                                                             + quadratic[4])


@njit(cache=True)
def _kept_pairs(position, velocity, radius, controlled, inv_tau, order, lag, quadratic, rho_s, k1, k2,
                tau_fast_ratio, lag_class, sigma):
    """:func:`kept_pair_rows`'s ``(i, j, h, ci, cj, lb)``: the candidate points and the fleet's radius, the grid
    search, then the rows that can bind."""
    n = position.shape[0]
    speed = np.empty(n)
    points = np.empty((n, 3))
    factor = np.empty((n, 3))  # of each command in the row: 1 (order 1) or 1 / tau (order 2), 0 for an obstacle
    max_speed, max_radius = 0.0, 0.0
    for k in range(n):
        speed[k] = np.sqrt(velocity[k, 0] ** 2 + velocity[k, 1] ** 2 + velocity[k, 2] ** 2)
        max_speed, max_radius = max(max_speed, speed[k]), max(max_radius, radius[k])
        for x in range(3):
            points[k, x] = position[k, x] + lag * velocity[k, x]
            factor[k, x] = (1.0 if order == 1 else inv_tau[k, x]) if controlled[k] else 0.0
    reach = 2.0 * max_radius
    distance = _root(quadratic, reach, 2.0 * max_speed)  # the fleet's radius: candidate_radius
    point_reach = np.empty(n)  # no pair of UAV k is farther apart than this and can bind
    for k in range(n):
        point_reach[k] = distance if order == 1 else min(distance, _root(quadratic, reach, speed[k] + max_speed))
    near = np.empty((2, _FIRST_CAPACITY_PER_UAV * n + 16), dtype=np.int64)
    count = _near_pairs(points, speed, point_reach, controlled, order, distance, reach, quadratic, near)
    if count > near.shape[1]:  # more pairs than room for them: once more with room for all
        near = np.empty((2, count), dtype=np.int64)
        _near_pairs(points, speed, point_reach, controlled, order, distance, reach, quadratic, near)
    return _binding_rows(near[0, :count], near[1, :count], position, velocity, radius, controlled, factor, inv_tau,
                         order, rho_s, k1, k2, tau_fast_ratio, lag_class, sigma)


@njit(cache=True)
def _near_pairs(points, speed, point_reach, controlled, order, distance, reach, quadratic, near):
    """The grid search of the module docstring: writes the pairs ``i < j`` within the radius with a controlled
    end into ``near`` (2, capacity), sorted by ``(i, j)`` (for each ``i`` in turn, its neighbours ``j > i`` in
    the cells around its own within ``point_reach[i]``), as many as fit; returns how many there are."""
    n = points.shape[0]
    if n < 2:
        return 0
    cell = distance * _CELL_GROWTH / _CELLS_PER_RADIUS
    x_low, y_low = points[0, 0], points[0, 1]
    for k in range(n):
        x_low, y_low = min(x_low, points[k, 0]), min(y_low, points[k, 1])
    column = np.empty(n, dtype=np.int64)
    row = np.empty(n, dtype=np.int64)
    rows = 0
    for k in range(n):
        column[k] = int(math.floor((points[k, 0] - x_low) / cell))
        row[k] = int(math.floor((points[k, 1] - y_low) / cell))
        rows = max(rows, row[k] + 1)
    key = np.empty(n, dtype=np.int64)
    for k in range(n):
        key[k] = column[k] * rows + row[k]
    by_cell = _argsort(key)
    sorted_key = np.empty(n, dtype=np.int64)
    for k in range(n):
        sorted_key[k] = key[by_cell[k]]
    capacity = near.shape[1]
    found = np.empty(n, dtype=np.int64)
    count = 0
    for a in range(n):
        m = 0
        span = min(_CELLS_PER_RADIUS, int(math.ceil(point_reach[a] * _CELL_GROWTH / cell)))
        first_row, last_row = max(row[a] - span, 0), min(row[a] + span, rows - 1)
        for dc in range(-span, span + 1):  # per column, the cells of the rows around a's are consecutive keys
            first = (column[a] + dc) * rows + first_row
            last = (column[a] + dc) * rows + last_row
            low, high = 0, n  # the first point at or after the first cell: binary search
            while low < high:
                middle = (low + high) >> 1
                if sorted_key[middle] < first:
                    low = middle + 1
                else:
                    high = middle
            for at in range(low, n):
                if sorted_key[at] > last:
                    break
                b = by_cell[at]
                if b <= a or not (controlled[a] or controlled[b]):
                    continue
                d0 = points[a, 0] - points[b, 0]
                d1 = points[a, 1] - points[b, 1]
                d2 = points[a, 2] - points[b, 2]
                distance_sq = d0 * d0 + d1 * d1 + d2 * d2
                limit = min(point_reach[a], point_reach[b])
                if distance_sq > limit * limit:
                    continue
                if order == 2 and not within_pair_candidate_radius(distance_sq, reach, speed[a] + speed[b], quadratic):
                    continue
                k = m  # insertion sort: a handful of neighbours
                while k > 0 and found[k - 1] > b:
                    found[k] = found[k - 1]
                    k -= 1
                found[k] = b
                m += 1
        for k in range(m):
            if count < capacity:
                near[0, count] = a
                near[1, count] = found[k]
            count += 1
    return count


@njit(cache=True)
def _binding_rows(near_i, near_j, position, velocity, radius, controlled, factor, inv_tau, order, rho_s, k1, k2,
                  tau_fast_ratio, lag_class, sigma):
    """``(i, j, h, ci, cj, lb)`` of the pairs ``(near_i, near_j)`` whose row can bind, in their order: each row
    as :func:`~gcs.control.rows.pair_rows` builds it, tested as :func:`~gcs.control.rows.rows_that_can_bind`."""
    count = near_i.size
    i = np.empty(count, dtype=np.int64)
    j = np.empty(count, dtype=np.int64)
    h = np.empty(count)
    ci = np.empty((count, 3))
    cj = np.empty((count, 3))
    lb = np.empty(count)
    at = 0
    for k in range(count):
        a, b = near_i[k], near_j[k]
        reach = radius[a] + radius[b]
        r_sq = 0.0
        for x in range(3):
            r = position[a, x] - position[b, x]
            r_sq += r * r
        h[at] = r_sq - reach * reach
        least = 0.0
        known = 0.0  # order 1: an obstacle's part of h_s' (it keeps its velocity); order 2: c . v
        dv_sq = 0.0
        full_dv = 0.0
        for x in range(3):
            full = 2.0 * (position[a, x] - position[b, x])
            ci[at, x] = full * factor[a, x]
            cj[at, x] = -(full * factor[b, x])
            least += abs(ci[at, x]) + abs(cj[at, x])
            if order == 1:
                known += full * (velocity[a, x] * (not controlled[a]) - velocity[b, x] * (not controlled[b]))
            else:
                dv = velocity[a, x] - velocity[b, x]
                dv_sq += dv * dv
                full_dv += full * dv
                known += full * (factor[a, x] * velocity[a, x] - factor[b, x] * velocity[b, x])
        if order == 1:
            lb[at] = -rho_s * h[at] - known
        else:
            rest = 2.0 * dv_sq + k1 * k2 * h[at] + (k1 + k2) * full_dv
            if lag_class:  # the order-1 row psi(u) >= 0 too (rows.lag_robust_bound)
                lb[at] = known - min((full_dv + k1 * h[at]) * inv_tau[a, 0], rest)
            else:
                lb[at] = known - (tau_fast_ratio * rest if rest > 0.0 and tau_fast_ratio != 1.0 else rest)
        if lb[at] > -sigma * least:
            i[at], j[at] = a, b
            at += 1
    return i[:at], j[:at], h[:at], ci[:at], cj[:at], lb[:at]


@njit(cache=True)
def _argsort(key):
    """Indices that sort ``key`` (heapsort, written out: numba's own sorts take seconds to compile)."""
    n = key.size
    order = np.empty(n, dtype=np.int64)
    for k in range(n):
        order[k] = k
    for start in range(n // 2 - 1, -1, -1):
        _sift_down(key, order, start, n)
    for end in range(n - 1, 0, -1):
        order[0], order[end] = order[end], order[0]
        _sift_down(key, order, np.int64(0), end)  # an int64, not the literal 0: one compiled version
    return order


@njit(cache=True)
def _sift_down(key, order, root, end):
    """Restore the max-heap of ``key[order[root:end]]`` below ``root``."""
    while 2 * root + 1 < end:
        child = 2 * root + 1
        if child + 1 < end and key[order[child + 1]] > key[order[child]]:
            child += 1
        if key[order[root]] >= key[order[child]]:
            return
        order[root], order[child] = order[child], order[root]
        root = child
