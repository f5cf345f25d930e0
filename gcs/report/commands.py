"""Velocity commands per UAV over time, two series compared axis by axis.

In a run: the safe command the filter sent (solid) against the nominal tracking command it
started from (dashed); where they differ, a barrier was active. In a log audit with a shadow
law: the command that was logged against what SafeLand would have sent, with the ticks where
the logged command broke a barrier row shaded.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from matplotlib.figure import Figure

from gcs.report.canvas import legend_beside
from gcs.report.timeline import runs

AXES = ("x (east)", "y (north)", "z (up)")
AXIS_COLOURS = ("C0", "C1", "C2")
UAVS_SHOWN = 8


def command_figure(t: np.ndarray, series: Sequence[tuple[str, str, np.ndarray]], uav_labels: Sequence[str],
                   title: str, time_label: str, window: tuple[float, float] | None = None,
                   shaded: np.ndarray | None = None, shaded_label: str = "", box: float | None = None) -> Figure:
    """One panel per UAV (at most :data:`UAVS_SHOWN`), world ENU velocity components over time.

    Parameters
    ----------
    t : (T,) times, s.
    series : ``(label, line style, (T, N, 3) velocities in m/s)``, e.g. the sent and the nominal command.
    uav_labels : (N,) panel titles.
    title, time_label : the figure's title and time axis label.
    window : time axis limits, s.
    shaded : (T, N) bool, ticks to shade in each panel (``shaded_label`` in the legend).
    box : the command box ``|u| <= box`` (m/s): drawn dotted, and the view is ``1.5 box``
        either side (larger values, a far nominal command, run off the panel).
    """
    shown = min(len(uav_labels), UAVS_SHOWN)
    figure = Figure(figsize=(9, 1.2 + 1.9 * shown), layout="constrained")
    axes = np.atleast_1d(figure.subplots(shown, 1, sharex=True, squeeze=False)[:, 0])
    for k, ax in enumerate(axes):
        if shaded is not None:
            for first, stop, state in runs(shaded[:, k]):
                if state == "True":
                    ax.axvspan(t[first], t[min(stop, t.size - 1)], color="#fdb462", alpha=0.5, linewidth=0,
                               label=shaded_label)
        for label, style, velocity in series:
            for a, name in enumerate(AXES):
                ax.plot(t, velocity[:, k, a], style, color=AXIS_COLOURS[a], linewidth=1.2,
                        label=f"{label}, {name}")
        if box is not None:
            for level in (-box, box):
                ax.axhline(level, color="grey", linestyle=":", linewidth=1.0,
                           label=f"box |u| <= {box:g} m/s")
            ax.set_ylim(-1.5 * box, 1.5 * box)
        ax.set_ylabel(f"{uav_labels[k]}\n(m/s)")
        ax.grid(True, alpha=0.3)
    if window is not None:
        axes[-1].set_xlim(*window)
    axes[-1].set_xlabel(time_label)
    more = f" (first {shown} of {len(uav_labels)} UAVs)" if shown < len(uav_labels) else ""
    view = f"\nview +-{1.5 * box:g} m/s, box dotted" if box is not None else ""
    axes[0].set_title(title + more + view)
    legend_beside(figure, axes)
    return figure
