"""The figures of a run, after the paper's (``sec:sim_res``), as PNG files.

- ``positions.png``: x, y, z of every UAV over time, its pad's coordinates dashed
  (paper ``fig:sce_1_2d``, ``fig:sce_2_2d``).
- ``barriers.png``: the landing barrier ``h_l`` per UAV and the collision barrier ``h_s`` per
  pair over time, with the zero line (``fig:sce_1_h``, ``fig:sce_2_h``).
- ``trajectories_3d.png``: 3-D paths of the UAVs and of their UGV pads; circles at the start,
  squares at switch-on, stars at touchdown, triangles at the end (``fig:sce_2_traj_3d``).
- ``landing_barrier_error_frame.png``: each UAV's path in its pad's error frame, horizontal
  distance ``d`` to the pad axis against height ``e_z`` above the pad, with the configured
  boundary ``e_z = f(d)`` (``control.barrier.landing_shape``; the paper's is a 2-D cut of ``fig:lcbf_3d``).

World ENU frame, metres, seconds since controller switch-on. Figures are drawn on
matplotlib's Agg canvas directly (no pyplot, no screen, no global figure registry).
"""
from __future__ import annotations

import logging
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from mpl_toolkits.mplot3d import Axes3D

from gcs.config import Config
from gcs.control.barriers import LandingShape
from gcs.logs.ticks import PerUavTicks, TicksTable
from gcs.report.summary import pair_distances, uav_radii

logger = logging.getLogger(__name__)

DPI = 110
_MARKERS = (("o", "start"), ("s", "switch-on"), ("*", "touchdown"), ("^", "end"))


def plot_run(
    table: TicksTable,
    config: Config,
    summary: Mapping[str, object],
    out_dir: str | Path,
    ugv_tracks: Mapping[int, np.ndarray] | None = None,
) -> list[Path]:
    """Write the run's four figures into ``out_dir`` and return their paths.

    Parameters
    ----------
    table : the run's ticks log.
    config : the run's config (radii, barrier shape, which UAV targets and rides which UGV).
    summary : the run's summary (:func:`~gcs.report.summary.summarize`); its
        ``landing_time_s`` places the touchdown markers.
    out_dir : directory for the PNGs (created if missing).
    ugv_tracks : per UGV id, an (K, 4) array of rows ``[t, x, y, z]`` (s, world ENU m) of the
        pad centre, covering at least the time before switch-on. Its part before the first
        logged tick extends the UGV paths in the 3-D figure, and the UAVs that start on a UGV
        ride along it. Without it the 3-D figure starts at switch-on.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ticks = table.per_uav()
    landing_ticks = _touchdown_ticks(ticks, summary)
    figures = {
        "positions.png": _positions_figure(ticks, config, landing_ticks),
        "barriers.png": _barriers_figure(ticks, config),
        "trajectories_3d.png": _trajectories_figure(ticks, config, landing_ticks, ugv_tracks or {}),
        "landing_barrier_error_frame.png": _error_frame_figure(ticks, config, landing_ticks),
    }
    paths = []
    for name, figure in figures.items():
        path = out / name
        FigureCanvasAgg(figure)
        figure.savefig(path, dpi=DPI)
        paths.append(path)
    logger.info("figures written to %s: %s", out, ", ".join(figures))
    return paths


def _touchdown_ticks(ticks: PerUavTicks, summary: Mapping[str, object]) -> list[int | None]:
    """Per UAV, the index of the first tick at or after its touchdown time (None: no landing)."""
    times = summary.get("landing_time_s", {})
    indices: list[int | None] = []
    for uid in ticks.uav_ids:
        time = times.get(str(int(uid)))
        index = None if time is None else int(np.searchsorted(ticks.t, time))
        indices.append(None if index is None or index >= ticks.t.shape[0] else index)
    return indices


def _colour(k: int) -> str:
    return f"C{k % 10}"


def _target_of(config: Config) -> dict[int, int]:
    return {u.id: u.target_ugv for u in config.uavs}


def _positions_figure(ticks: PerUavTicks, config: Config, landing_ticks: list[int | None]) -> Figure:
    figure = Figure(figsize=(8, 7), layout="constrained")
    axes = figure.subplots(3, 1, sharex=True)
    target = _target_of(config)
    for k, uid in enumerate(ticks.uav_ids):
        for a, ax in enumerate(axes):
            ax.plot(ticks.t, ticks.position[:, k, a], color=_colour(k), label=f"UAV {uid}")
            ax.plot(ticks.t, ticks.pad_position[:, k, a], "--", color=_colour(k), linewidth=1.0,
                    label=f"pad of UAV {uid} (UGV {target.get(int(uid))})")
            if landing_ticks[k] is not None:
                i = landing_ticks[k]
                ax.plot(ticks.t[i], ticks.position[i, k, a], "*", color=_colour(k), markersize=9)
    for ax, label in zip(axes, ("x (m)", "y (m)", "z (m)")):
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("t since switch-on (s)")
    axes[0].set_title(f"{config.name}: UAV positions (solid) and their pads (dashed), stars at touchdown")
    axes[0].legend(loc="best", fontsize="small", ncols=2)
    return figure


def _barriers_figure(ticks: PerUavTicks, config: Config) -> Figure:
    figure = Figure(figsize=(8, 6), layout="constrained")
    landing_ax, pair_ax = figure.subplots(2, 1, sharex=True)
    for k, uid in enumerate(ticks.uav_ids):
        landing_ax.plot(ticks.t, ticks.h_landing[:, k], color=_colour(k), label=f"UAV {uid}")
    pairs, _, h_s = pair_distances(ticks.position, uav_radii(config, ticks.uav_ids))
    for p, (i, j) in enumerate(pairs):
        pair_ax.plot(ticks.t, h_s[:, p], color=_colour(p), label=f"UAVs {ticks.uav_ids[i]}-{ticks.uav_ids[j]}")
    landing_ax.set_ylabel("$h_l$ (m)")
    landing_ax.set_title("landing barriers")
    pair_ax.set_ylabel("$h_s$ (m$^2$)")
    pair_ax.set_title("collision barriers (config radius_m)")
    pair_ax.set_xlabel("t since switch-on (s)")
    for ax in (landing_ax, pair_ax):
        ax.axhline(0.0, color="black", linewidth=0.8)
        ax.grid(True, alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="best", fontsize="small")
    return figure


def _mark_path(ax: Axes3D, path: np.ndarray, switch_on: int, touchdown: int | None, colour: str) -> None:
    """Markers on a (K, 3) path: start, switch-on (row ``switch_on``), touchdown row, end."""
    rows = (0, switch_on, touchdown, path.shape[0] - 1)
    for (marker, _), row in zip(_MARKERS, rows):
        if row is not None:
            ax.scatter(*path[row], marker=marker, color=colour, s=60 if marker == "*" else 30, depthshade=False)


def _before(track: np.ndarray | None, t0: float) -> np.ndarray:
    """The (K, 3) positions of a ``[t, x, y, z]`` track strictly before ``t0``."""
    if track is None:
        return np.zeros((0, 3))
    track = np.asarray(track, dtype=float)
    return track[track[:, 0] < t0, 1:4]


def _trajectories_figure(ticks: PerUavTicks, config: Config, landing_ticks: list[int | None],
                         ugv_tracks: Mapping[int, np.ndarray]) -> Figure:
    figure = Figure(figsize=(8, 7), layout="constrained")
    ax: Axes3D = figure.add_subplot(projection="3d")
    t0 = float(ticks.t[0]) if ticks.t.size else 0.0
    column = {int(uid): k for k, uid in enumerate(ticks.uav_ids)}
    uavs = {u.id: u for u in config.uavs}
    targeted_by = {u.target_ugv: u.id for u in config.uavs if u.id in column}
    for uid, k in column.items():
        carrier = uavs[uid].start_on_ugv
        before = _before(ugv_tracks.get(carrier), t0) if carrier is not None else np.zeros((0, 3))
        path = np.vstack([before, ticks.position[:, k]])
        touchdown = None if landing_ticks[k] is None else before.shape[0] + landing_ticks[k]
        ax.plot(*path.T, color=_colour(k), label=f"UAV {uid}")
        _mark_path(ax, path, before.shape[0], touchdown, _colour(k))
    for g, ugv in enumerate(config.ugvs):
        track = ugv_tracks.get(ugv.id)
        uid = targeted_by.get(ugv.id)
        if uid is None and track is None:
            continue
        if uid is None:
            path = np.asarray(track, dtype=float)[:, 1:4]
            switch_on, touchdown, colour = int(np.searchsorted(np.asarray(track)[:, 0], t0)), None, "grey"
        else:
            k = column[uid]
            before = _before(track, t0)
            path = np.vstack([before, ticks.pad_position[:, k]])
            switch_on, colour = before.shape[0], _colour(k)
            touchdown = None if landing_ticks[k] is None else switch_on + landing_ticks[k]
        ax.plot(*path.T, "--", color=colour, linewidth=1.0, label=f"UGV {ugv.id} pad")
        _mark_path(ax, path, min(switch_on, path.shape[0] - 1), touchdown, colour)
    for marker, meaning in _MARKERS:
        ax.scatter([], [], [], marker=marker, color="black", label=meaning)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(f"{config.name}: UAV paths (solid) and UGV pads (dashed)")
    ax.legend(loc="upper left", fontsize="small", ncols=2)
    return figure


def _boundary_label(shape: LandingShape) -> str:
    """The legend entry of the landing boundary ``e_z = f(d)``."""
    if shape.kind == "paper":
        return rf"$e_z = \alpha\beta d\,e^{{-\alpha d}}$ ($\alpha$={shape.alpha:g}, $\beta$={shape.beta:g})"
    return (rf"$e_z = H\,(1 - (1 - d^2/R^2)^3)$, $H$ beyond $R$ ($H$={shape.clearance:g} m, "
            rf"$R$={shape.cone_radius:g} m)")


def _error_frame_figure(ticks: PerUavTicks, config: Config, landing_ticks: list[int | None]) -> Figure:
    barrier = config.control.barrier
    shape = LandingShape.of(barrier)
    figure = Figure(figsize=(7, 5), layout="constrained")
    ax: Axes = figure.subplots()
    e = ticks.position - ticks.pad_position
    d = np.hypot(e[..., 0], e[..., 1])
    for k, uid in enumerate(ticks.uav_ids):
        ax.plot(d[:, k], e[:, k, 2], color=_colour(k), label=f"UAV {uid}")
        if d.shape[0]:
            ax.plot(d[0, k], e[0, k, 2], "s", color=_colour(k))
        if landing_ticks[k] is not None:
            ax.plot(d[landing_ticks[k], k], e[landing_ticks[k], k, 2], "*", color=_colour(k), markersize=10)
    reach = 3.0 / shape.alpha if shape.kind == "paper" else 1.5 * shape.cone_radius
    d_max = max(float(d.max()) if d.size else 0.0, reach) * 1.05
    grid = np.linspace(0.0, d_max, 400)
    boundary = shape.boundary(grid)
    floor = min(float(e[..., 2].min()) if e.size else 0.0, 0.0) - 0.05
    ax.plot(grid, boundary, color="black", linewidth=1.5, label=_boundary_label(shape))
    ax.fill_between(grid, floor, boundary, color="grey", alpha=0.25, label="unsafe ($h_l < 0$)")
    ax.set_xlim(0.0, d_max)
    ax.set_ylim(bottom=floor)
    ax.set_xlabel("d: horizontal distance to the pad axis (m)")
    ax.set_ylabel("$e_z$: height above the pad (m)")
    ax.set_title("landing barrier in each UAV's error frame (squares: switch-on, stars: touchdown)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    return figure
