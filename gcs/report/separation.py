"""The separation figure: every pair's centre distance over time against the distance it must keep.

The distance a pair must keep is the sum of the two UAVs' radii (``2r`` for equal radii); a
pair below its line has broken the collision barrier. The closest pair is drawn on top, its
closest moment marked and written out. With many pairs, all are drawn thin and grey and only
the closest few in colour.
"""
from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from gcs.report.canvas import colour, legend_beside

PAIRS_IN_COLOUR = 6


def separation_figure(t: np.ndarray, distance: np.ndarray, labels: list[str], required: np.ndarray,
                      title: str, time_label: str, window: tuple[float, float] | None = None) -> Figure:
    """Pair distances against their required distance.

    Parameters
    ----------
    t : (T,) times, s.
    distance : (T, P) centre distance of each pair, m (NaN where unknown).
    labels : (P,) pair names, e.g. ``"UAVs 1-3"``.
    required : (P,) the distance each pair must keep, m (the sum of its radii).
    title, time_label : the figure's title and its time axis label.
    window : the time axis limits, s (default: all of ``t``).
    """
    figure = Figure(figsize=(9, 4.8), layout="constrained")
    ax = figure.subplots()
    closest = _closest_pairs(distance, required)
    shown = set(closest[:PAIRS_IN_COLOUR])
    for p in range(distance.shape[1]):
        if p not in shown:
            ax.plot(t, distance[:, p], color="0.75", linewidth=0.7, zorder=1)
    for rank, p in reversed(list(enumerate(closest[:PAIRS_IN_COLOUR]))):
        ax.plot(t, distance[:, p], color=colour(p), linewidth=2.2 if rank == 0 else 1.2, label=labels[p],
                zorder=3 if rank == 0 else 2)
    if distance.shape[1] > len(shown):
        ax.plot([], [], color="0.75", linewidth=0.7, label=f"{distance.shape[1] - len(shown)} other pairs")
    if required.size and np.allclose(required, required[0]):
        ax.axhline(required[0], color="red", linestyle="--", linewidth=1.2,
                   label=f"must keep {required[0]:.2f} m (2r)")
    else:
        for p in closest[:PAIRS_IN_COLOUR]:
            ax.axhline(required[p], color=colour(p), linestyle="--", linewidth=1.0,
                       label=f"{labels[p]} must keep {required[p]:.2f} m")
    if closest:
        title += "\n" + _mark_closest(ax, t, distance[:, closest[0]], labels[closest[0]], required[closest[0]])
    ax.set_ylim(bottom=0.0)
    if window is not None:
        ax.set_xlim(*window)
    ax.set_xlabel(time_label)
    ax.set_ylabel("centre distance (m)")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    legend_beside(figure, ax)
    return figure


def _closest_pairs(distance: np.ndarray, required: np.ndarray) -> list[int]:
    """Pair indices ordered by their smallest margin ``distance - required``; pairs never seen left out."""
    if distance.size == 0:
        return []
    margins = np.where(np.isnan(distance), np.inf, distance).min(axis=0) - required
    return [int(p) for p in np.argsort(margins, kind="stable") if np.isfinite(margins[p])]


def _mark_closest(ax, t: np.ndarray, distance: np.ndarray, label: str, required: float) -> str:
    """A marker and a dotted line at the pair's smallest distance; returns the note that says it."""
    k = int(np.nanargmin(distance))
    side = "BELOW" if distance[k] < required else "above"
    ax.axvline(t[k], color="black", linestyle=":", linewidth=0.8)
    ax.plot(t[k], distance[k], "v", color="black", markersize=9, zorder=4)
    return f"closest: {label}, {distance[k]:.3f} m at {t[k]:.2f} s, {side} the {required:.2f} m it must keep"
