"""The setpoint guard: the supervisor's last check of every velocity setpoint before a link gets it.

The filter checks its own answers (``gcs.control.filter``); the guard checks them again from the
outside, on what is about to be sent, so that a fault anywhere between the law and the wire
(a solver that lies, a bug in the filter, an unforeseen case of the take-off climb) sends zero
velocity instead. A UAV's setpoint is unsafe when:

- it is not finite, or outside the box ``|u| <= sigma`` (to ``BOX_TOLERANCE``) on some axis;
- the law commands the UAV and its status promises rows the setpoint breaks by more than
  ``ROW_TOLERANCE``: ``ok`` promises its landing row (where the filter uses one: fresh pad,
  off the pad's axis, outside the touchdown zone) and every kept collision row it is in;
  ``landing_relaxed`` the collision rows; ``collisions_relaxed`` only the box; ``braking`` and
  ``idle`` promise zero.

The rows are rebuilt from the snapshot with :mod:`gcs.control.rows` (order 1 or 2, the lag
range of ``tau_fast_ratio``), each UAV's radius grown by ``barrier.radius_margin_m`` as in the
filter; the collision rows are those of the command's kept pairs (every other pair row holds
for any setpoint in the box: the filter's exact pruning).
"""
from __future__ import annotations

import numpy as np

from gcs.config import ControlConfig
from gcs.control.barriers import row_dot
from gcs.control.filter import BOX_TOLERANCE, ROW_TOLERANCE
from gcs.control.nominal import touchdown_zone
from gcs.control.rows import LawGains, landing_rows_relative, pair_rows
from gcs.control.snapshot import (STATUS_BRAKING, STATUS_IDLE, STATUS_LANDING_RELAXED, STATUS_OK, Command,
                                  Snapshot)


class SetpointGuard:
    """Which setpoints must not go out (see the module docstring)."""

    def __init__(self, control: ControlConfig, gains: LawGains):
        self.control = control
        self.gains = gains
        self.sigma = control.sigma_mps

    def outside_box(self, setpoints: np.ndarray) -> np.ndarray:
        """(N,) bool: rows of ``setpoints`` (N, 3) that are not finite or leave the box (NaN fails the comparison)."""
        return ~(np.abs(setpoints).max(axis=1, initial=0.0) <= self.sigma + BOX_TOLERANCE)

    def breaks_promise(self, setpoints: np.ndarray, snap: Snapshot, command: Command) -> np.ndarray:
        """(N,) bool: UAVs the law commands whose setpoint breaks a row their status promises (or
        is not zero though it should be); ``setpoints`` (N, 3) world ENU, m/s, zero for the others."""
        controlled, status = snap.controlled, command.status
        broken = controlled & ((status == STATUS_BRAKING) | (status == STATUS_IDLE)) & setpoints.any(axis=1)
        every_row = controlled & (status == STATUS_OK)
        collision_rows = every_row | (controlled & (status == STATUS_LANDING_RELAXED))
        if np.count_nonzero(every_row):
            broken |= every_row & self._landing_rows_broken(setpoints, snap)
        if command.pairs.size and np.count_nonzero(collision_rows):
            i, j = command.pairs[:, 0], command.pairs[:, 1]
            radius = snap.radius + self.control.barrier.radius_margin_m
            rows = pair_rows(self.gains, snap.position, snap.velocity, radius, controlled, i, j)
            bad = row_dot(rows.ci, setpoints[i]) + row_dot(rows.cj, setpoints[j]) - rows.lb < -ROW_TOLERANCE
            broken[i[bad & collision_rows[i]]] = True
            broken[j[bad & collision_rows[j]]] = True
        return broken

    def _landing_rows_broken(self, setpoints: np.ndarray, snap: Snapshot) -> np.ndarray:
        """(N,) bool: landing rows the filter uses that ``setpoints`` break by more than the tolerance."""
        relative_position = snap.position - snap.pad_position
        relative_velocity = snap.velocity - snap.pad_velocity
        rows = landing_rows_relative(self.gains, relative_position, relative_velocity, snap.velocity,
                                     snap.pad_velocity, snap.pad_acceleration)
        used = snap.landing & (rows.axis_distance >= self.control.barrier.axis_epsilon_m)
        used &= ~touchdown_zone(self.control.touchdown, relative_position, rows.axis_distance, relative_velocity,
                                snap.touchdown)
        return used & (row_dot(rows.a, setpoints) - rows.lb < -ROW_TOLERANCE)
