"""The figures of a MAVLink log audit (``safeland replay FILE.tlog``), as PNG, PDF or SVG files.

- ``log_trajectories``: every vehicle's path seen from above (equal axes) and its height over
  time, world ENU about the audit's origin (the vehicles' own position estimates);
- ``log_separation``: every aircraft pair's centre distance against the distance a pair must keep
  (:mod:`gcs.report.separation`);
- ``log_modes``: per vehicle its flight mode, arming state and landed state over time;
- ``log_shadow`` (with ``--shadow CONFIG``): per configured UAV the logged command against what
  SafeLand would have sent, the ticks where the logged one broke a row shaded.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from gcs.logs.audit import LogAudit, Separations
from gcs.logs.shadow import Shadow
from gcs.logs.tlog import enum_name
from gcs.report.canvas import FIGURE_FORMATS, colour, legend_beside, save
from gcs.report.commands import command_figure
from gcs.report.separation import separation_figure
from gcs.report.timeline import ARMING_COLOURS, LANDED_STATE_COLOURS, PX4_MODE_COLOURS, timeline_figure

TIME_LABEL = "t since the log's first record (s)"
TIMELINE_HZ = 10.0


def plot_audit(audit: LogAudit, separation: Separations, required_m: float, out_dir: Path,
               shadow: Shadow | None = None, figure_format: str = "png") -> list[Path]:
    """Write the audit's figures into ``out_dir`` (created if missing) and return their paths."""
    if figure_format not in FIGURE_FORMATS:
        raise ValueError(f"figure format {figure_format!r} is not one of {FIGURE_FORMATS}")
    out_dir.mkdir(parents=True, exist_ok=True)
    name = audit.path.name
    figures = {"log_trajectories": _trajectories(audit, name), "log_modes": _modes(audit, name)}
    if separation.pairs.size:
        labels = [f"systems {a}-{b}" for a, b in separation.pairs]
        figures["log_separation"] = separation_figure(
            separation.t, separation.distance, labels, np.full(len(labels), required_m),
            f"{name}: distance between aircraft centres (own estimates)", TIME_LABEL)
    if shadow is not None:
        labels = [f"UAV {u} (system {s})" for u, s in zip(shadow.uav_ids, shadow.system_ids)]
        figures["log_shadow"] = command_figure(
            shadow.t, [("logged", "-", shadow.logged), ("SafeLand", "--", shadow.law)], labels,
            f"{name}, shadow law of {shadow.config_name}:\nlogged command (solid), "
            "what SafeLand would have sent (dashed)", TIME_LABEL,
            shaded=shadow.broken & shadow.commanded, shaded_label="logged command broke a row",
            box=None)
    return [save(figure, out_dir / f"{key}.{figure_format}") for key, figure in figures.items()]


def _trajectories(audit: LogAudit, name: str) -> Figure:
    figure = Figure(figsize=(12, 5.5), layout="constrained")
    top, height = figure.subplots(1, 2, width_ratios=(1, 1.3))
    for k, (sid, vehicle) in enumerate(audit.vehicles.items()):
        track = vehicle.track
        if track is None or not track.t.size:
            continue
        label = f"system {sid} ({enum_name('MAV_TYPE', vehicle.mav_type).lower().replace('_', ' ')})"
        top.plot(track.position[:, 0], track.position[:, 1], color=colour(k), label=label)
        top.plot(*track.position[0, :2], "o", color=colour(k))
        top.plot(*track.position[-1, :2], "^", color=colour(k))
        height.plot(track.t, track.position[:, 2], color=colour(k), label=label)
    top.plot([], [], "o", color="black", label="first position")
    top.plot([], [], "^", color="black", label="last position")
    top.set_aspect("equal", adjustable="datalim")
    top.set_xlabel("x, east (m)")
    top.set_ylabel("y, north (m)")
    top.set_title("seen from above")
    height.set_xlabel(TIME_LABEL)
    height.set_ylabel("z, up (m)")
    height.set_title("height above the origin")
    for ax in (top, height):
        ax.grid(True, alpha=0.3)
    lat, lon, alt = audit.origin
    figure.suptitle(f"{name}: vehicle positions (GLOBAL_POSITION_INT: their own estimates)\nworld ENU about "
                    f"{lat:.6f}, {lon:.6f}, {alt:.1f} m ({audit.origin_source})", fontsize="medium")
    legend_beside(figure, top)
    return figure


def _modes(audit: LogAudit, name: str) -> Figure:
    t = np.arange(0.0, audit.duration_s + 1e-9, 1.0 / TIMELINE_HZ)
    rows = []
    for sid, vehicle in audit.vehicles.items():
        modes, armed = vehicle.state_at(t)
        rows.append((f"system {sid} mode", modes))
        rows.append((f"system {sid} armed", np.where(armed, "armed", "disarmed").astype(object)))
        if vehicle.landed_states:
            rows.append((f"system {sid} landed state", vehicle.landed_at(t)))
    colours = {**PX4_MODE_COLOURS, **ARMING_COLOURS, **LANDED_STATE_COLOURS}
    return timeline_figure(t, rows, colours, f"{name}: flight mode and arming (HEARTBEAT),\nlanded state "
                                             "(EXTENDED_SYS_STATE)", TIME_LABEL)
