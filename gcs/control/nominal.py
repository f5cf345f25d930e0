"""Nominal tracking command and the touchdown zone.

Paper ``eq:position_control``: ``u' = Kp (p_target - p) + p_target'`` (world ENU, m/s), with the
horizontal part of ``Kp (p_target - p)`` turned clockwise (seen from above, to the UAV's right)
by ``turn`` radians (``control.nominal_turn_deg``). Two UAVs that meet head-on at the same height
then pass each other instead of stopping nose to nose on their collision boundary (the CBF-QP has
no deadlock resolution of its own, and a bowl-shaped landing boundary puts every transit at the
same clearance height). The turned field still converges to the target for turns below 90
degrees (its eigenvalues are ``Kp exp(+-i turn)``), along a path longer by at most
``1 / cos(turn)``. Safety never depends on it: it only shapes the command the filter projects.

A UAV below its landing boundary (one that starts on another UGV or on the ground far from its pad)
is climbed back to it by its landing row; :func:`climb_gate` takes the horizontal tracking out of its
nominal command meanwhile (``control.climb_band_m``), so that it climbs before it transits instead of
crossing the fleet low while it climbs.

The touchdown zone is where the landing boundary no longer helps: it meets the pad only on
its axis, so a UAV a few centimetres off-centre would hover above the boundary's floor
forever. A UAV enters its zone when it is closer than ``radius_m`` to the pad axis, lower than
``height_m`` above the pad and slower than ``max_relative_speed_mps`` relative to it; there its
landing row is dropped (as the paper drops it on the axis) and its nominal vertical command
relative to the pad is at most ``-descent_speed_mps``, so it settles onto the pad.

The zone has hysteresis: a UAV that was in it last tick stays in it while it is closer than
``exit_radius_m`` to the axis and lower than ``exit_height_m``, so that the velocity loop's
lag, drifting it a few centimetres off while it descends, cannot throw it back under its
boundary. The caller carries the flag from tick to tick (``Snapshot.touchdown``); the law
itself stays a pure function of the snapshot.
"""
from __future__ import annotations

import math

import numpy as np

from gcs.config import TouchdownConfig
from gcs.control.barriers import row_dot


def nominal_command(kp: float, position: np.ndarray, target_position: np.ndarray, target_velocity: np.ndarray,
                    turn: float = 0.0, horizontal_gate: np.ndarray | None = None) -> np.ndarray:
    """``u' = kp (p_target - p) + p_target'`` for every UAV, (N, 3) m/s, its tracking part turned by ``turn``
    (rad, clockwise seen from above; module docstring) and its horizontal tracking scaled by
    ``horizontal_gate`` (N,) in [0, 1] (:func:`climb_gate`)."""
    tracking = kp * (target_position - position)
    if horizontal_gate is not None:
        tracking[:, :2] *= horizontal_gate[:, None]
    if turn:
        cos, sin = math.cos(turn), math.sin(turn)
        east, north = tracking[:, 0].copy(), tracking[:, 1].copy()
        tracking[:, 0] = cos * east + sin * north
        tracking[:, 1] = cos * north - sin * east
    return tracking + target_velocity


def climb_gate(h_landing: np.ndarray, band: float, applies: np.ndarray) -> np.ndarray:
    """(N,) the horizontal tracking's factor: ``clip(1 + h_l / band, 0, 1)`` where ``applies`` (a landing row
    that is on outside the touchdown zone), 1 elsewhere and for ``band = 0``; ``h_l`` and ``band`` in m."""
    if band == 0.0:
        return np.ones(h_landing.shape)
    return np.where(applies, np.clip(1.0 + h_landing / band, 0.0, 1.0), 1.0)


def touchdown_zone(
    touchdown: TouchdownConfig,
    relative_position: np.ndarray,
    axis_distance: np.ndarray,
    relative_velocity: np.ndarray,
    was_in_zone: np.ndarray | None = None,
) -> np.ndarray:
    """(N,) bool: UAVs in their touchdown zone this tick (entry test, or stay test if ``was_in_zone``).

    Both tests start with the distance to the axis, so a fleet that is nowhere near its pads (most
    ticks) costs one comparison.
    """
    height = relative_position[:, 2]
    zone = axis_distance < touchdown.radius_m
    if np.count_nonzero(zone):
        zone &= height < touchdown.height_m
        zone &= row_dot(relative_velocity, relative_velocity) < touchdown.max_relative_speed_mps**2
    if was_in_zone is not None and np.count_nonzero(was_in_zone):
        stays = axis_distance < touchdown.exit_radius_m
        stays &= height < touchdown.exit_height_m
        stays &= was_in_zone
        zone |= stays
    return zone


def apply_touchdown_descent(nominal: np.ndarray, in_zone: np.ndarray, pad_velocity: np.ndarray, descent_speed: float) -> np.ndarray:
    """Nominal command with the vertical part capped at ``pad_vz - descent_speed`` inside the zone."""
    if not np.count_nonzero(in_zone):
        return nominal
    out = nominal.copy()
    out[in_zone, 2] = np.minimum(nominal[in_zone, 2], pad_velocity[in_zone, 2] - descent_speed)
    return out
