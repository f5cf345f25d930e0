"""What every SafeLand figure shares: colours, the time window, legends beside the plot, saving.

Figures are drawn on matplotlib's Agg canvas directly (no pyplot, no screen, no global figure
registry) and saved as PNG (raster, 110 dpi), PDF or SVG (vector).
"""
from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

DPI = 110
FIGURE_FORMATS = ("png", "pdf", "svg")
LANDED_MARGIN_FRACTION = 0.15
LANDED_MARGIN_MIN_S = 2.0
"""After the last touchdown a time axis runs on for this fraction of the time to it, at least
:data:`LANDED_MARGIN_MIN_S`; what follows is UAVs resting on their pads."""


def colour(k: int) -> str:
    """Matplotlib's k-th cycle colour (the k-th UAV or pair keeps it in every figure)."""
    return f"C{k % 10}"


def time_window(t: np.ndarray, touchdown_times: Iterable[float | None]) -> tuple[float, float]:
    """The time axis of a run's figures, s: from its first sample to the last touchdown plus a margin.

    When some UAV did not land (a ``None`` touchdown), the whole run.
    """
    if t.size == 0:
        return 0.0, 1.0
    start, end = float(t[0]), float(t[-1])
    times = list(touchdown_times)
    if not times or any(time is None for time in times):
        return start, max(end, start + 1e-3)
    last = max(float(time) for time in times)
    margin = max(LANDED_MARGIN_MIN_S, LANDED_MARGIN_FRACTION * (last - start))
    return start, max(min(end, last + margin), start + 1e-3)


def crop_rows(t: np.ndarray, window: tuple[float, float]) -> slice:
    """The rows of the sorted times ``t`` inside ``window`` (a slice, ends included)."""
    return slice(int(np.searchsorted(t, window[0], side="left")), int(np.searchsorted(t, window[1], side="right")))


def legend_beside(figure: Figure, axes: Axes | Iterable[Axes], title: str | None = None) -> None:
    """One legend for ``axes`` (the labels of all of them, each once), right of the plots."""
    handles, labels = [], []
    for ax in [axes] if isinstance(axes, Axes) else axes:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            if label not in labels:
                handles.append(handle)
                labels.append(label)
    if handles:
        figure.legend(handles, labels, loc="outside right upper", fontsize="small", title=title)


def save(figure: Figure, path: Path) -> Path:
    """Write ``figure`` to ``path`` (format from its suffix) and return the path."""
    FigureCanvasAgg(figure)
    figure.savefig(path, dpi=DPI)
    return path
