"""The pair rows of a large fleet that can bind, found and built in one compiled pass.

World ENU, SI units. :func:`kept_pair_rows` returns the :class:`~gcs.control.rows.PairRows` of
exactly the pairs whose row can bind somewhere in the box ``|u_k| <= sigma`` and that constrain
a command (at least one end controlled), sorted by ``(i, j)`` with ``i < j``. Each row is the one
:func:`~gcs.control.rows.pair_rows` builds (the documented reference; tests hold the two equal),
and the test is the one of :func:`~gcs.control.rows.rows_that_can_bind`.

Which pairs are looked at (exact, see :mod:`gcs.control.rows`): no pair farther apart than
:func:`~gcs.control.rows.candidate_radius` in the space of
:func:`~gcs.control.rows.candidate_points` can bind, so the search visits only pairs of points in
the same or neighbouring cells of a horizontal grid with that spacing (points sorted by cell; a
cell found by binary search, so the grid costs ``O(N log N)`` however sparse the
fleet). Order 2 then holds each such pair to its own radius from its speeds
(:func:`within_pair_candidate_radius`) before its row is built.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from gcs.control.rows import LawGains, PairRows, candidate_points, candidate_radius, pair_radius_quadratic

_CELL_GROWTH = 1.0 + 1e-9  # grid cells a little wider than the radius: rounding never splits a pair 2 cells apart
_FIRST_CAPACITY_PER_UAV = 16  # room for this many pairs per UAV before the search runs again with room for all


def kept_pair_rows(gains: LawGains, position: np.ndarray, velocity: np.ndarray, radius: np.ndarray,
                   controlled: np.ndarray) -> PairRows:
    """The rows of every pair that can bind and has a controlled end (module docstring).

    ``position``, ``velocity`` (N, 3) in m and m/s; ``radius`` (N,) in m (margin included);
    ``controlled`` (N,) bool. ``gains.tau`` must have the fleet's N rows.
    """
    n = position.shape[0]
    speed = np.sqrt(np.einsum("ij,ij->i", velocity, velocity))
    max_radius = float(radius.max()) if n else 0.0
    reach = candidate_radius(gains, max_radius, float(speed.max()) if n else 0.0)
    points = np.ascontiguousarray(candidate_points(gains, position, velocity), dtype=float)
    controlled = np.ascontiguousarray(controlled, dtype=np.bool_)
    quadratic = np.array(pair_radius_quadratic(gains, 2.0 * max_radius) if gains.order == 2 else (0.0,) * 6)
    near = np.empty((2, _FIRST_CAPACITY_PER_UAV * n + 16), dtype=np.int64)
    count = _near_pairs(points, speed, controlled, gains.order, reach, quadratic, near)
    if count > near.shape[1]:  # more pairs than room for them: once more with room for all
        near = np.empty((2, count), dtype=np.int64)
        _near_pairs(points, speed, controlled, gains.order, reach, quadratic, near)
    on = controlled.astype(float)
    factor = np.repeat(on[:, None], 3, axis=1) if gains.order == 1 else gains.inv_tau * on[:, None]
    i, j, h, ci, cj, lb = _binding_rows(
        near[0, :count], near[1, :count], np.ascontiguousarray(position, dtype=float),
        np.ascontiguousarray(velocity, dtype=float), np.ascontiguousarray(radius, dtype=float), controlled, factor,
        gains.order, gains.rho_s, gains.k1, gains.k2, gains.tau_fast_ratio, gains.sigma)
    return PairRows(i=i, j=j, h=h, ci=ci, cj=cj, lb=lb)


@njit(cache=True)
def within_pair_candidate_radius(distance_sq: float, closing_speed: float, quadratic: np.ndarray) -> bool:
    """Order 2: True when ``D = sqrt(distance_sq)`` (m) is within the pair's radius
    (:func:`~gcs.control.rows.pair_candidate_radius` for the closing speed ``w`` in m/s).

    The radius is the positive root of ``a D^2 - b D - c`` (``a > 0``, ``c >= 0``), so ``D`` is
    within it exactly when ``a D^2 - b D - c <= 0``; ``quadratic`` is ``(a, b1, b0, c2, c1, c0)`` of
    :func:`~gcs.control.rows.pair_radius_quadratic` with ``b = b1 w + b0`` and ``c = c0 + w (c2 w + c1)``.
    """
    a, b1, b0, c2, c1, c0 = quadratic[0], quadratic[1], quadratic[2], quadratic[3], quadratic[4], quadratic[5]
    w = closing_speed
    return a * distance_sq - (b1 * w + b0) * np.sqrt(distance_sq) - (w * (c2 * w + c1) + c0) <= 0.0


@njit(cache=True)
def _near_pairs(points, speed, controlled, order, reach, quadratic, near):
    """The grid search of the module docstring: writes the pairs ``i < j`` within the radius with a controlled
    end into ``near`` (2, capacity), sorted by ``(i, j)`` (for each ``i`` in turn, its neighbours ``j > i`` in
    the 9 cells around its own), as many as fit; returns how many there are."""
    n = points.shape[0]
    if n < 2:
        return 0
    cell = reach * _CELL_GROWTH
    x_low, y_low = points[:, 0].min(), points[:, 1].min()
    column = np.floor((points[:, 0] - x_low) / cell).astype(np.int64)
    row = np.floor((points[:, 1] - y_low) / cell).astype(np.int64)
    rows = row.max() + 1
    key = column * rows + row
    by_cell = np.argsort(key)
    sorted_key = key[by_cell]
    reach_sq = reach * reach
    capacity = near.shape[1]
    found = np.empty(n, dtype=np.int64)
    count = 0
    for a in range(n):
        m = 0
        for dc in range(-1, 2):
            for dr in range(-1, 2):
                r = row[a] + dr
                if r < 0 or r >= rows:
                    continue
                other = (column[a] + dc) * rows + r
                for at in range(_first_at_least(sorted_key, other), n):
                    if sorted_key[at] != other:
                        break
                    b = by_cell[at]
                    if b <= a or not (controlled[a] or controlled[b]):
                        continue
                    d0 = points[a, 0] - points[b, 0]
                    d1 = points[a, 1] - points[b, 1]
                    d2 = points[a, 2] - points[b, 2]
                    distance_sq = d0 * d0 + d1 * d1 + d2 * d2
                    if distance_sq > reach_sq:
                        continue
                    if order == 2 and not within_pair_candidate_radius(distance_sq, speed[a] + speed[b], quadratic):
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
def _binding_rows(near_i, near_j, position, velocity, radius, controlled, factor, order, rho_s, k1, k2,
                  tau_fast_ratio, sigma):
    """``(i, j, h, ci, cj, lb)`` of the pairs ``(near_i, near_j)`` whose row can bind, in their order."""
    count = near_i.size
    i = np.empty(count, dtype=np.int64)
    j = np.empty(count, dtype=np.int64)
    h = np.empty(count)
    ci = np.empty((count, 3))
    cj = np.empty((count, 3))
    lb = np.empty(count)
    kept = 0
    for k in range(count):
        if _pair_row(near_i[k], near_j[k], position, velocity, radius, controlled, factor, order, rho_s, k1, k2,
                     tau_fast_ratio, sigma, h, ci, cj, lb, kept):
            i[kept], j[kept] = near_i[k], near_j[k]
            kept += 1
    return i[:kept], j[:kept], h[:kept], ci[:kept], cj[:kept], lb[:kept]


@njit(cache=True, inline="always")
def _pair_row(a, b, position, velocity, radius, controlled, factor, order, rho_s, k1, k2, tau_fast_ratio, sigma,
              h, ci, cj, lb, at):
    """Write the row of pair ``(a, b)`` at ``at`` (as :func:`~gcs.control.rows.pair_rows`); True when it can bind."""
    reach = radius[a] + radius[b]
    r_sq = 0.0
    for x in range(3):
        r = position[a, x] - position[b, x]
        r_sq += r * r
    h[at] = r_sq - reach * reach
    bound = 0.0
    least = 0.0
    if order == 1:
        bound = -rho_s * h[at]
        obstacle = 0.0  # an obstacle keeps its velocity: its part of h_s' is known
        for x in range(3):
            full = 2.0 * (position[a, x] - position[b, x])
            ci[at, x] = full * factor[a, x]
            cj[at, x] = -(full * factor[b, x])
            obstacle += full * (velocity[a, x] * (not controlled[a]) - velocity[b, x] * (not controlled[b]))
            least += abs(ci[at, x])
        bound -= obstacle
    else:
        dv_sq = 0.0
        full_dv = 0.0
        known = 0.0
        for x in range(3):
            full = 2.0 * (position[a, x] - position[b, x])
            dv = velocity[a, x] - velocity[b, x]
            dv_sq += dv * dv
            full_dv += full * dv
            known += full * (factor[a, x] * velocity[a, x] - factor[b, x] * velocity[b, x])
            ci[at, x] = full * factor[a, x]
            cj[at, x] = -(full * factor[b, x])
            least += abs(ci[at, x])
        rest = 2.0 * dv_sq + k1 * k2 * h[at] + (k1 + k2) * full_dv
        bound = known - (tau_fast_ratio * rest if rest > 0.0 and tau_fast_ratio != 1.0 else rest)
    least_j = 0.0
    for x in range(3):
        least_j += abs(cj[at, x])
    lb[at] = bound
    return bound > -sigma * (least + least_j)


@njit(cache=True, inline="always")
def _first_at_least(values, value):
    """The first index of the sorted ``values`` whose entry is at least ``value`` (binary search)."""
    low, high = 0, values.size
    while low < high:
        middle = (low + high) >> 1
        if values[middle] < value:
            low = middle + 1
        else:
            high = middle
    return low
