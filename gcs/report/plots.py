"""The figures of a run, after the paper's (``sec:sim_res``), as PNG, PDF or SVG files.

- ``positions``: x, y, z of every UAV over time, its pad's coordinates dashed
  (paper ``fig:sce_1_2d``, ``fig:sce_2_2d``).
- ``separation``: every pair's centre distance against the distance it must keep (the sum of
  the two radii), the closest pair marked (:mod:`gcs.report.separation`).
- ``landing_barrier``: the landing barrier ``h_l`` per UAV over time, with the zero line
  (``fig:sce_1_h``, ``fig:sce_2_h``).
- ``commands``: per UAV, the safe command sent against the nominal one (:mod:`gcs.report.commands`).
- ``status``: per UAV and tick, the filter's status and the UAV's phase (:mod:`gcs.report.timeline`).
- ``trajectories``: the paths of the UAVs and of their UGV pads in 3-D with equal axes, and
  seen from above; circles at the start, squares at switch-on, stars at touchdown, triangles
  at the end (``fig:sce_2_traj_3d``).
- ``landing_barrier_error_frame``: each UAV's path in its pad's error frame, horizontal
  distance ``d`` to the pad axis against height ``e_z`` above the pad, with the configured
  boundary ``e_z = f(d)`` (``control.barrier.landing_shape``; the paper's is a 2-D cut of ``fig:lcbf_3d``).

World ENU frame, metres, seconds since controller switch-on. Every time axis, and the paths,
end a little after the last touchdown (:func:`gcs.report.canvas.time_window`); the run goes on
in ``ticks.csv``.
"""
from __future__ import annotations

import logging
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator
from mpl_toolkits.mplot3d import Axes3D

from gcs.config import Config
from gcs.control.barriers import LandingShape
from gcs.logs.ticks import PerUavTicks, TicksTable
from gcs.report.canvas import FIGURE_FORMATS, colour, crop_rows, legend_beside, save, time_window
from gcs.report.commands import command_figure
from gcs.report.separation import separation_figure
from gcs.report.summary import in_touchdown_zone, pair_distances, uav_radii
from gcs.report.timeline import LAW_STATUS_COLOURS, PHASE_COLOURS, timeline_figure

__all__ = ["FIGURE_FORMATS", "plot_run"]

logger = logging.getLogger(__name__)

_MARKERS = (("o", "start"), ("s", "switch-on"), ("*", "touchdown"), ("^", "end"))
TIME_LABEL = "t since switch-on (s)"


def plot_run(
    table: TicksTable,
    config: Config,
    summary: Mapping[str, object],
    out_dir: str | Path,
    ugv_tracks: Mapping[int, np.ndarray] | None = None,
    figure_format: str = "png",
) -> list[Path]:
    """Write the run's figures into ``out_dir`` and return their paths.

    Parameters
    ----------
    table : the run's ticks log.
    config : the run's config (radii, barrier shape, which UAV targets and rides which UGV).
    summary : the run's summary (:func:`~gcs.report.summary.summarize`); its
        ``landing_time_s`` places the touchdown markers and ends the time axes.
    out_dir : directory for the figures (created if missing).
    ugv_tracks : per UGV id, an (K, 4) array of rows ``[t, x, y, z]`` (s, world ENU m) of the
        pad centre, covering at least the time before switch-on. Its part before the first
        logged tick extends the UGV paths in the trajectories figure, and the UAVs that start
        on a UGV ride along it. Without it that figure starts at switch-on.
    figure_format : ``png``, ``pdf`` or ``svg``.
    """
    if figure_format not in FIGURE_FORMATS:
        raise ValueError(f"figure format {figure_format!r} is not one of {FIGURE_FORMATS}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ticks = table.per_uav()
    touchdown_times = _touchdown_times(ticks, summary)
    window = time_window(ticks.t, touchdown_times)
    landing_ticks = _touchdown_ticks(ticks, touchdown_times)
    shown = _cropped(ticks, window)
    figures = {
        "positions": _positions_figure(shown, config, landing_ticks),
        "separation": _separation_figure(shown, config, window),
        "landing_barrier": _landing_barrier_figure(shown, config, landing_ticks),
        "commands": command_figure(shown.t, [("sent", "-", shown.command), ("nominal", "--", shown.nominal)],
                                   [f"UAV {u}" for u in shown.uav_ids],
                                   f"{config.name}: safe command sent (solid) and nominal command (dashed)",
                                   TIME_LABEL, window, box=config.control.sigma_mps),
        "status": _status_figure(ticks, config, touchdown_times, window),
        "trajectories": _trajectories_figure(shown, config, landing_ticks, ugv_tracks or {}),
        "landing_barrier_error_frame": _error_frame_figure(shown, config, landing_ticks),
    }
    paths = [save(figure, out / f"{name}.{figure_format}") for name, figure in figures.items() if figure is not None]
    logger.info("figures written to %s: %s", out, ", ".join(p.name for p in paths))
    return paths


def _touchdown_times(ticks: PerUavTicks, summary: Mapping[str, object]) -> list[float | None]:
    """Per UAV of the log, its touchdown time from the summary (s), None when it did not land."""
    times = summary.get("landing_time_s", {})
    return [times.get(str(int(uid))) for uid in ticks.uav_ids]


def _touchdown_ticks(ticks: PerUavTicks, touchdown_times: list[float | None]) -> list[int | None]:
    """Per UAV, the index of the first tick at or after its touchdown time (None: no landing)."""
    indices: list[int | None] = []
    for time in touchdown_times:
        index = None if time is None else int(np.searchsorted(ticks.t, time))
        indices.append(None if index is None or index >= ticks.t.shape[0] else index)
    return indices


def _cropped(ticks: PerUavTicks, window: tuple[float, float]) -> PerUavTicks:
    """``ticks`` within the figures' time window (the rows from its start to its end)."""
    rows = crop_rows(ticks.t, window)
    return PerUavTicks(**{name: value if name == "uav_ids" else value[rows] for name, value in vars(ticks).items()})


def _target_of(config: Config) -> dict[int, int]:
    return {u.id: u.target_ugv for u in config.uavs}


def _positions_figure(ticks: PerUavTicks, config: Config, landing_ticks: list[int | None]) -> Figure:
    figure = Figure(figsize=(9, 7), layout="constrained")
    axes = figure.subplots(3, 1, sharex=True)
    target = _target_of(config)
    for k, uid in enumerate(ticks.uav_ids):
        for a, ax in enumerate(axes):
            ax.plot(ticks.t, ticks.position[:, k, a], color=colour(k), label=f"UAV {uid}")
            ax.plot(ticks.t, ticks.pad_position[:, k, a], "--", color=colour(k), linewidth=1.0,
                    label=f"its pad (UGV {target.get(int(uid))})")
            if landing_ticks[k] is not None and landing_ticks[k] < ticks.t.size:
                i = landing_ticks[k]
                ax.plot(ticks.t[i], ticks.position[i, k, a], "*", color=colour(k), markersize=9)
    for ax, label in zip(axes, ("x (m)", "y (m)", "z (m)")):
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel(TIME_LABEL)
    axes[0].set_title(f"{config.name}: UAV positions (solid) and their pads (dashed), stars at touchdown")
    legend_beside(figure, axes)
    return figure


def _separation_figure(ticks: PerUavTicks, config: Config, window: tuple[float, float]) -> Figure | None:
    if ticks.uav_ids.size < 2:
        return None
    radius = uav_radii(config, ticks.uav_ids)
    pairs, distance, _ = pair_distances(ticks.position, radius)
    labels = [f"UAVs {ticks.uav_ids[i]}-{ticks.uav_ids[j]}" for i, j in pairs]
    return separation_figure(ticks.t, distance, labels, radius[pairs[:, 0]] + radius[pairs[:, 1]],
                             f"{config.name}: distance between UAV centres, at the control ticks", TIME_LABEL,
                             window)


def _landing_barrier_figure(ticks: PerUavTicks, config: Config, landing_ticks: list[int | None]) -> Figure:
    figure = Figure(figsize=(9, 4.2), layout="constrained")
    ax = figure.subplots()
    for k, uid in enumerate(ticks.uav_ids):
        ax.plot(ticks.t, ticks.h_landing[:, k], color=colour(k), label=f"UAV {uid}")
        if landing_ticks[k] is not None and landing_ticks[k] < ticks.t.size:
            i = landing_ticks[k]
            ax.plot(ticks.t[i], ticks.h_landing[i, k], "*", color=colour(k), markersize=9)
    ax.axhline(0.0, color="black", linewidth=0.8)
    ax.set_ylabel("$h_l$ (m): height above the landing boundary")
    ax.set_xlabel(TIME_LABEL)
    ax.set_title(f"{config.name}: landing barriers (below 0: under the boundary), stars at touchdown")
    ax.grid(True, alpha=0.3)
    legend_beside(figure, ax)
    return figure


def _status_figure(ticks: PerUavTicks, config: Config, touchdown_times: list[float | None],
                   window: tuple[float, float]) -> Figure:
    """Per UAV two bands: the filter's status at each tick, and its phase."""
    zone = in_touchdown_zone(config, ticks)
    rows = []
    for k, uid in enumerate(ticks.uav_ids):
        phase = np.where(zone[:, k], "touchdown zone", "under the law").astype(object)
        if touchdown_times[k] is not None:
            phase[ticks.t >= touchdown_times[k]] = "landed"
        rows += [(f"UAV {uid} law", ticks.status[:, k]), (f"UAV {uid} phase", phase)]
    return timeline_figure(ticks.t, rows, {**LAW_STATUS_COLOURS, **PHASE_COLOURS},
                           f"{config.name}: the filter's status and each UAV's phase, per tick", TIME_LABEL,
                           window)


def _mark_path(ax: Axes, path: np.ndarray, switch_on: int, touchdown: int | None, colour_name: str) -> None:
    """Markers on a (K, 3) path, in 3-D or (x, y only) from above: start, switch-on, touchdown, end."""
    rows = (0, switch_on, touchdown, path.shape[0] - 1)
    for (marker, _), row in zip(_MARKERS, rows):
        if row is None or not 0 <= row < path.shape[0]:
            continue
        size = 60 if marker == "*" else 30
        if isinstance(ax, Axes3D):
            ax.scatter(*path[row], marker=marker, color=colour_name, s=size, depthshade=False)
        else:
            ax.scatter(*path[row, :2], marker=marker, color=colour_name, s=size, zorder=3)


def _before(track: np.ndarray | None, t0: float) -> np.ndarray:
    """The (K, 3) positions of a ``[t, x, y, z]`` track strictly before ``t0``."""
    if track is None:
        return np.zeros((0, 3))
    track = np.asarray(track, dtype=float)
    return track[track[:, 0] < t0, 1:4]


def _paths(ticks: PerUavTicks, config: Config, landing_ticks: list[int | None],
           ugv_tracks: Mapping[int, np.ndarray]) -> list[tuple[str, str, str, np.ndarray, int, int | None]]:
    """Every path to draw: ``(label, line style, colour, (K, 3) points, switch-on row, touchdown row)``."""
    t0 = float(ticks.t[0]) if ticks.t.size else 0.0
    column = {int(uid): k for k, uid in enumerate(ticks.uav_ids)}
    uavs = {u.id: u for u in config.uavs}
    targeted_by = {u.target_ugv: u.id for u in config.uavs if u.id in column}
    paths = []
    for uid, k in column.items():
        carrier = uavs[uid].start_on_ugv
        before = _before(ugv_tracks.get(carrier), t0) if carrier is not None else np.zeros((0, 3))
        touchdown = None if landing_ticks[k] is None else before.shape[0] + landing_ticks[k]
        paths.append((f"UAV {uid}", "-", colour(k), np.vstack([before, ticks.position[:, k]]), before.shape[0],
                      touchdown))
    for ugv in config.ugvs:
        track = ugv_tracks.get(ugv.id)
        uid = targeted_by.get(ugv.id)
        if uid is None and track is None:
            continue
        if uid is None:
            points = np.asarray(track, dtype=float)[:, 1:4]
            switch_on, touchdown, colour_name = int(np.searchsorted(np.asarray(track)[:, 0], t0)), None, "grey"
        else:
            k = column[uid]
            before = _before(track, t0)
            points = np.vstack([before, ticks.pad_position[:, k]])
            switch_on, colour_name = before.shape[0], colour(k)
            touchdown = None if landing_ticks[k] is None else switch_on + landing_ticks[k]
        paths.append((f"UGV {ugv.id} pad", "--", colour_name, points, min(switch_on, points.shape[0] - 1), touchdown))
    return paths


def _trajectories_figure(ticks: PerUavTicks, config: Config, landing_ticks: list[int | None],
                         ugv_tracks: Mapping[int, np.ndarray]) -> Figure:
    """3-D paths with equal axes (metres are metres on every axis) and the same paths seen from above."""
    figure = Figure(figsize=(13, 6), layout="constrained")
    ax3d: Axes3D = figure.add_subplot(1, 2, 1, projection="3d")
    top: Axes = figure.add_subplot(1, 2, 2)
    paths = _paths(ticks, config, landing_ticks, ugv_tracks)
    for label, style, colour_name, points, switch_on, touchdown in paths:
        width = 1.6 if style == "-" else 1.0
        ax3d.plot(*points.T, style, color=colour_name, linewidth=width, label=label)
        top.plot(points[:, 0], points[:, 1], style, color=colour_name, linewidth=width)
        _mark_path(ax3d, points, switch_on, touchdown, colour_name)
        _mark_path(top, points, switch_on, touchdown, colour_name)
    for marker, meaning in _MARKERS:
        ax3d.scatter([], [], [], marker=marker, color="black", label=meaning)
    ax3d.set_aspect("equal")
    for axis in (ax3d.xaxis, ax3d.yaxis, ax3d.zaxis):
        axis.set_major_locator(MaxNLocator(5))
    ax3d.set_xlabel("x (m)", labelpad=8)
    ax3d.set_ylabel("y (m)", labelpad=8)
    ax3d.set_zlabel("z (m)", labelpad=8)
    ax3d.set_title("3-D, equal scale on every axis")
    top.set_aspect("equal", adjustable="datalim")
    top.set_xlabel("x, east (m)")
    top.set_ylabel("y, north (m)")
    top.set_title("seen from above")
    top.grid(True, alpha=0.3)
    figure.suptitle(f"{config.name}: UAV paths (solid) and UGV pads (dashed)")
    legend_beside(figure, ax3d)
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
    figure = Figure(figsize=(9, 5), layout="constrained")
    ax: Axes = figure.subplots()
    e = ticks.position - ticks.pad_position
    d = np.hypot(e[..., 0], e[..., 1])
    for k, uid in enumerate(ticks.uav_ids):
        ax.plot(d[:, k], e[:, k, 2], color=colour(k), label=f"UAV {uid}")
        if d.shape[0]:
            ax.plot(d[0, k], e[0, k, 2], "s", color=colour(k))
        if landing_ticks[k] is not None and landing_ticks[k] < d.shape[0]:
            ax.plot(d[landing_ticks[k], k], e[landing_ticks[k], k, 2], "*", color=colour(k), markersize=10)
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
    legend_beside(figure, ax)
    return figure
