"""The run summary ``summary.json``: separation, landings, barrier dips, QP health.

Everything is computed from a :class:`~gcs.logs.ticks.TicksTable` (world ENU, metres,
seconds since controller switch-on) and the config, plus what only the run itself knows:
the touchdowns detected by the mission logic and the QP solver statistics.

Per-UAV entries are keyed by the UAV's config id as a string (``"1"``), per-pair entries by
``"i-j"`` with ``i < j`` in the log's UAV order, so the dict equals its JSON round trip. No
NaN or infinity is ever written: a missing or non-finite number is ``null``.
"""
from __future__ import annotations

import json
import logging
import math
import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from gcs.config import Config
from gcs.control.nominal import touchdown_zone
from gcs.control.snapshot import STATUS_NAMES
from gcs.logs.ticks import PerUavTicks, TicksTable

logger = logging.getLogger(__name__)

Touchdown = tuple[float, float] | None
"""``(time_s, error_m)``: touchdown time since switch-on and horizontal distance from the pad
centre at touchdown, or ``None`` when the UAV did not land."""

QUIET_STATUSES = ("ok", "idle")

TRANSIT_MARGIN_M = 0.5
"""A UAV is in transit when farther than the landing cone's radius plus this (m) from its pad's axis."""
REACHED_BOUNDARY_M = 0.02
"""A UAV has reached its landing boundary (taken off, or climbed back from below) once ``h_l`` is above
minus this (m): the landing rows bring ``h_l`` up to 0 asymptotically from below."""


def pair_distances(position: np.ndarray, radius: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centre distances and collision barrier values of every pair over time.

    Parameters
    ----------
    position : (T, N, 3) UAV positions, world ENU, m.
    radius : (N,) safety radii, m.

    Returns
    -------
    pairs : (P, 2) index pairs ``i < j`` (array indices, not ids).
    distance : (T, P) ``||p_i - p_j||``, m.
    h_s : (T, P) ``||p_i - p_j||^2 - (s_i + s_j)^2`` (paper ``eq:scbf``), m^2.
    """
    i, j = np.triu_indices(position.shape[1], k=1)
    r = position[:, i] - position[:, j]
    squared = np.einsum("tpk,tpk->tp", r, r)
    reach = radius[i] + radius[j]
    return np.column_stack([i, j]), np.sqrt(squared), squared - reach * reach


def uav_radii(config: Config, uav_ids: np.ndarray) -> np.ndarray:
    """(N,) the config's ``radius_m`` of each UAV in ``uav_ids`` order, m."""
    by_id = {u.id: u.radius_m for u in config.uavs}
    missing = [int(u) for u in uav_ids if int(u) not in by_id]
    if missing:
        raise ValueError(f"UAV id(s) {missing} in the ticks log are not in the config")
    return np.array([by_id[int(u)] for u in uav_ids])


def in_touchdown_zone(config: Config, ticks: PerUavTicks) -> np.ndarray:
    """(T, N) bool: the UAV is in its touchdown zone (``config.control.touchdown``) at the tick.

    The same test the safety filter applies, hysteresis included: the zone of each tick is
    computed from the previous tick's, in order.
    """
    t_count, n = ticks.h_landing.shape
    relative = ticks.position - ticks.pad_position
    distance = np.hypot(relative[..., 0], relative[..., 1])
    relative_velocity = ticks.velocity - ticks.pad_velocity
    zone = np.zeros((t_count, n), dtype=bool)
    previous = np.zeros(n, dtype=bool)
    for k in range(t_count):
        previous = touchdown_zone(config.control.touchdown, relative[k], distance[k], relative_velocity[k], previous)
        zone[k] = previous
    return zone


def landing_dips(ticks: PerUavTicks, zone: np.ndarray, touchdown_times: list[float | None]) -> list[float | None]:
    """Deepest dip of ``h_l`` below zero per UAV, m (a non-negative depth).

    Only ticks after ``h_l`` first became positive count, and of those only ticks outside the
    touchdown zone and before the UAV's touchdown. ``None`` for a UAV whose ``h_l`` never
    became positive.
    """
    dips: list[float | None] = []
    for k, touchdown_time in enumerate(touchdown_times):
        h = ticks.h_landing[:, k]
        positive = np.flatnonzero(h > 0.0)
        if positive.size == 0:
            dips.append(None)
            continue
        counted = np.arange(h.shape[0]) >= positive[0]
        counted &= ~zone[:, k]
        if touchdown_time is not None:
            counted &= ticks.t < touchdown_time
        dips.append(float(max(0.0, -h[counted].min())) if counted.any() else 0.0)
    return dips


def transit_heights(ticks: PerUavTicks, far_m: float, touchdown_times: list[float | None]) -> list[float | None]:
    """Lowest height above its pad (``e_z``, m) per UAV while farther than ``far_m`` (m) from the pad's axis.

    Counted from the tick the UAV first reached its boundary (``h_l > -REACHED_BOUNDARY_M``: after
    take-off, or after climbing back from below) up to its touchdown. ``None`` for a UAV with no such tick.
    """
    relative = ticks.position - ticks.pad_position
    far = np.hypot(relative[..., 0], relative[..., 1]) > far_m
    heights: list[float | None] = []
    for k, touchdown_time in enumerate(touchdown_times):
        reached = np.flatnonzero(ticks.h_landing[:, k] > -REACHED_BOUNDARY_M)
        counted = far[:, k] & (np.arange(far.shape[0]) >= (reached[0] if reached.size else far.shape[0]))
        if touchdown_time is not None:
            counted &= ticks.t < touchdown_time
        heights.append(float(relative[counted, k, 2].min()) if counted.any() else None)
    return heights


def qp_health(ticks: PerUavTicks, qp_stats: Mapping[str, object] | None) -> dict[str, object]:
    """The ``qp`` block: tick counts from the log, solver numbers from ``qp_stats``.

    ``ticks`` (control ticks logged), ``not_ok`` (ticks where any UAV's status is neither ``ok``
    nor ``idle``) and ``fallback_ticks`` (per fallback status, the ticks where any UAV had it)
    come from the log; ``median_solve_us`` and ``max_violation`` from ``qp_stats`` (``null``
    without it). Every key of ``qp_stats`` is passed through and takes precedence.
    """
    status = ticks.status
    quiet = np.isin(status, QUIET_STATUSES)
    names = [s for s in STATUS_NAMES if s not in QUIET_STATUSES]
    names += sorted(set(np.unique(status[~quiet]).tolist()) - set(names))
    block: dict[str, object] = {
        "ticks": int(status.shape[0]),
        "not_ok": int((~quiet).any(axis=1).sum()),
        "median_solve_us": None,
        "max_violation": None,
        "fallback_ticks": {name: int((status == name).any(axis=1).sum()) for name in names},
    }
    block.update(qp_stats or {})
    return block


def summarize(
    table: TicksTable,
    config: Config,
    touchdowns: Mapping[int, Touchdown],
    min_separation_m: float | None = None,
    qp_stats: Mapping[str, object] | None = None,
    inputs: Mapping[str, object] | None = None,
    pair_min_distance_m: Mapping[str, float] | None = None,
) -> dict[str, object]:
    """The summary of one run as a JSON-safe dict.

    Parameters
    ----------
    table : the run's ticks log.
    config : the run's config (UAV radii, touchdown zone).
    touchdowns : per UAV id, ``(time_s, error_m)`` of its touchdown or ``None``; a UAV of the
        log without an entry did not land.
    min_separation_m : the smallest centre distance of any pair measured by the caller (for
        example at the physics rate), m. Without it the tick-sampled minimum is used.
    pair_min_distance_m : per pair ``"i-j"``, the smallest centre distance measured by the
        caller, m; it replaces the tick-sampled one of that pair in ``min_distance_m``.
    qp_stats : solver statistics, at least ``median_solve_us`` and ``max_violation``; passed
        through into ``qp``.
    inputs : the live supervisor's input counts (dropped MAVLink data, rejected UGV states,
        blocked setpoints); written as ``inputs`` when given.

    Returns
    -------
    dict with

    - ``min_separation_m``: as given, else ``min_separation_ticks_m``;
    - ``min_separation_ticks_m``, ``min_separation_pair`` ([id, id]), ``min_separation_time_s``:
      the smallest centre distance over all pairs and logged ticks, and where it happened;
    - ``landed``, ``landing_time_s``, ``touchdown_error_m``: per UAV id;
    - ``max_landing_dip_m``: per UAV id, see :func:`landing_dips`;
    - ``min_transit_height_m``: per UAV id, its lowest height above its pad while farther than the
      cone radius plus ``TRANSIT_MARGIN_M`` from it, see :func:`transit_heights`;
    - ``min_distance_m``: per pair ``"i-j"``, the smallest centre distance (m): the caller's
      ``pair_min_distance_m`` where given, else over the logged ticks;
    - ``min_h_s_m2``: per pair ``"i-j"``, the smallest collision barrier value with the
      config's ``radius_m`` (m^2);
    - ``qp``: see :func:`qp_health`;
    - ``inputs``: ``inputs`` as given (live runs only).

    Raises
    ------
    ValueError : when ``touchdowns`` names a UAV that is not in the log, or the log a UAV that
        is not in the config.
    """
    ticks = table.per_uav()
    ids = [int(u) for u in ticks.uav_ids]
    unknown = sorted(set(touchdowns) - set(ids))
    if unknown:
        raise ValueError(f"touchdowns for UAV id(s) {unknown} that are not in the ticks log {ids}")
    radius = uav_radii(config, ticks.uav_ids)
    pairs, distance, h_s = pair_distances(ticks.position, radius)

    separation: dict[str, object] = {"min_separation_ticks_m": None, "min_separation_pair": None,
                                     "min_separation_time_s": None}
    if distance.size:
        tick, pair = np.unravel_index(int(np.argmin(distance)), distance.shape)
        separation = {
            "min_separation_ticks_m": float(distance[tick, pair]),
            "min_separation_pair": [ids[pairs[pair, 0]], ids[pairs[pair, 1]]],
            "min_separation_time_s": float(ticks.t[tick]),
        }

    landed_at = [touchdowns.get(uid) for uid in ids]
    touchdown_times = [None if td is None else float(td[0]) for td in landed_at]
    dips = landing_dips(ticks, in_touchdown_zone(config, ticks), touchdown_times)
    transit = transit_heights(ticks, config.control.barrier.cone_radius_m + TRANSIT_MARGIN_M, touchdown_times)
    summary: dict[str, object] = {
        "name": config.name,
        "uav_ids": ids,
        "duration_s": float(ticks.t[-1] - ticks.t[0]) if ticks.t.size else 0.0,
        "min_separation_m": separation["min_separation_ticks_m"] if min_separation_m is None else min_separation_m,
        **separation,
        "landed": {str(uid): td is not None for uid, td in zip(ids, landed_at)},
        "landing_time_s": {str(uid): time for uid, time in zip(ids, touchdown_times)},
        "touchdown_error_m": {str(uid): None if td is None else td[1] for uid, td in zip(ids, landed_at)},
        "max_landing_dip_m": {str(uid): dip for uid, dip in zip(ids, dips)},
        "min_transit_height_m": {str(uid): height for uid, height in zip(ids, transit)},
        "min_distance_m": {**{f"{ids[i]}-{ids[j]}": float(distance[:, p].min()) if distance.shape[0] else None
                              for p, (i, j) in enumerate(pairs)}, **(pair_min_distance_m or {})},
        "min_h_s_m2": {f"{ids[i]}-{ids[j]}": float(h_s[:, p].min()) if h_s.shape[0] else None
                       for p, (i, j) in enumerate(pairs)},
        "qp": qp_health(ticks, qp_stats),
    }
    if inputs is not None:
        summary["inputs"] = dict(inputs)
    return json_safe(summary)


def json_safe(value: object) -> object:
    """``value`` with numpy scalars and arrays made plain and NaN or infinity made ``None``."""
    if isinstance(value, Mapping):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [json_safe(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value


def write_summary(path: str | Path, summary: Mapping[str, object]) -> Path:
    """Write ``summary`` as strict JSON (no NaN), atomically: a reader never sees half a file."""
    path = Path(path)
    text = json.dumps(json_safe(summary), indent=2, allow_nan=False) + "\n"
    partial = path.with_name(path.name + ".partial")
    partial.write_text(text, encoding="utf-8")
    os.replace(partial, path)
    logger.info("summary written to %s", path)
    return path
