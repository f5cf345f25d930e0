"""How far each UAV may truly be from where its position estimate says (m).

PX4 estimates its position (EKF2 on GPS and the barometer, or on motion capture) and reports how
good it believes the estimate is (ESTIMATOR_STATUS ``pos_horiz_accuracy``, ``pos_vert_accuracy``).
Two UAVs whose estimates are ``D`` apart are truly at least ``D - u_i - u_j`` apart when each
true position lies within ``u`` of its estimate, so every UAV's collision radius grows by its
``u`` and the true separation keeps ``2r``.

Per UAV, with ``cfg = supervisor.uncertainty``::

    horizontal = max(cfg.scale * pos_horiz_accuracy, floor_h)
    vertical   = max(cfg.scale * pos_vert_accuracy,  floor_v)
    u          = sqrt(horizontal**2 + vertical**2)

with the floors of the UAV's positioning mode (``cfg.gps_floor_m``, ``cfg.external_vision_floor_m``).
A UAV that has not reported its accuracy yet gets ``cfg.max_m`` (the largest pre-flight accepts).
"""
from __future__ import annotations

import math

import numpy as np

from gcs.config import Config
from gcs.links.base import VehicleState


def floors(config: Config) -> np.ndarray:
    """(N, 2) horizontal and vertical floors (m) of every UAV's positioning mode."""
    cfg = config.supervisor.uncertainty
    by_mode = {"gps": cfg.gps_floor_m, "external_vision": cfg.external_vision_floor_m}
    return np.array([by_mode[u.positioning] for u in config.uavs], dtype=float)


def position_uncertainty(states: list[VehicleState], floor: np.ndarray, scale: float,
                         unknown_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Per UAV: ``(horizontal, total)`` uncertainty (m) from the states' reported accuracies.

    ``floor`` is :func:`floors`; ``unknown_m`` is used (for both) where an accuracy is not known.
    """
    reported = np.array([(s.horizontal_accuracy_m, s.vertical_accuracy_m) for s in states], dtype=float)
    known = np.isfinite(reported).all(axis=1)
    bounded = np.maximum(scale * np.where(np.isfinite(reported), reported, 0.0), floor)
    horizontal = np.where(known, bounded[:, 0], unknown_m)
    total = np.where(known, np.hypot(bounded[:, 0], bounded[:, 1]), unknown_m)
    return horizontal, total


def one_uncertainty(state: VehicleState, floor: tuple[float, float], scale: float) -> float:
    """The total uncertainty (m) of one UAV, NaN when it has not reported its accuracy."""
    h, v = state.horizontal_accuracy_m, state.vertical_accuracy_m
    if not (math.isfinite(h) and math.isfinite(v)):
        return math.nan
    return math.hypot(max(scale * h, floor[0]), max(scale * v, floor[1]))
