"""Timeline figures: one band per row, coloured by a state that changes over time.

Used for the law's per-tick status of each UAV (``ok``, a fallback, ``idle``) beside its phase
(flying under the law, in its touchdown zone, landed), and for the PX4 mode and arming state of
each vehicle in a MAVLink log.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib import colormaps
from matplotlib.figure import Figure
from matplotlib.patches import Patch

LAW_STATUS_COLOURS = {"ok": "#4daf4a", "idle": "#d9d9d9", "landing_relaxed": "#ff7f00",
                      "collisions_relaxed": "#e41a1c", "braking": "#000000"}
PHASE_COLOURS = {"under the law": "#377eb8", "touchdown zone": "#984ea3", "landed": "#a6a6a6"}
ARMING_COLOURS = {"armed": "#e41a1c", "disarmed": "#d9d9d9"}
LANDED_STATE_COLOURS = {"ON_GROUND": "#b3de69", "IN_AIR": "#80b1d3", "TAKEOFF": "#bebada", "LANDING": "#fb8072",
                        "UNDEFINED": "#eeeeee", "unknown": "#f7f7f7"}
PX4_MODE_COLOURS = {"OFFBOARD": "#1f78b4", "AUTO.LOITER": "#a6cee3", "AUTO.TAKEOFF": "#33a02c",
                    "AUTO.LAND": "#fdbf6f", "AUTO.RTL": "#cab2d6", "AUTO.MISSION": "#6a3d9a", "POSCTL": "#b15928",
                    "ALTCTL": "#ffff99", "MANUAL": "#fb9a99", "no heartbeat": "#f7f7f7"}


def runs(states: np.ndarray) -> list[tuple[int, int, str]]:
    """The runs of equal consecutive states: ``(first index, last index + 1, state)``."""
    if states.size == 0:
        return []
    change = np.flatnonzero(states[1:] != states[:-1]) + 1
    starts = np.concatenate(([0], change))
    ends = np.concatenate((change, [states.size]))
    return [(int(a), int(b), str(states[a])) for a, b in zip(starts, ends)]


def timeline_figure(t: np.ndarray, rows: Sequence[tuple[str, np.ndarray]], colours: Mapping[str, str],
                    title: str, time_label: str, window: tuple[float, float] | None = None,
                    row_height_in: float = 0.32) -> Figure:
    """A band per row over time, coloured by its state.

    Parameters
    ----------
    t : (T,) sample times, s; a state holds from its sample to the next one.
    rows : ``(label, states)`` per band, top to bottom; ``states`` (T,) strings.
    colours : colour per state; states not in it get colours of matplotlib's ``tab20`` cycle.
    title, time_label : the figure's title and time axis label.
    window : the time axis limits, s (default: all of ``t``).
    """
    palette = dict(colours)
    seen = [s for _, states in rows for s in dict.fromkeys(states.tolist())]
    for k, state in enumerate(s for s in dict.fromkeys(seen) if s not in palette):
        palette[state] = colormaps["tab20"](k % 20)
    figure = Figure(figsize=(9, 1.3 + row_height_in * len(rows)), layout="constrained")
    ax = figure.subplots()
    step = float(np.median(np.diff(t))) if t.size > 1 else 1.0
    ends = np.append(t[1:], t[-1] + step) if t.size else t
    for row, (_, states) in enumerate(rows):
        y = len(rows) - 1 - row
        for first, stop, state in runs(states):
            ax.broken_barh([(t[first], ends[stop - 1] - t[first])], (y - 0.4, 0.8),
                           facecolors=palette[state], edgecolors="none")
    ax.set_yticks(range(len(rows)), [label for label, _ in reversed(rows)], fontsize="small")
    ax.set_ylim(-0.6, len(rows) - 0.4)
    if window is not None:
        ax.set_xlim(*window)
    elif t.size:
        ax.set_xlim(float(t[0]), float(ends[-1]))
    ax.set_xlabel(time_label)
    ax.set_title(title)
    ax.grid(True, axis="x", alpha=0.3)
    used = list(dict.fromkeys(seen))
    figure.legend([Patch(facecolor=palette[s]) for s in used], used, loc="outside right upper",
                  fontsize="small")
    return figure

