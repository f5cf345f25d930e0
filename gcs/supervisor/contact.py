"""Ground contact in the touchdown zone, seen from the UAV's own vertical speed.

In its touchdown zone a UAV is commanded down at ``descent_speed_mps`` relative to its pad. When
it has been descending (faster than :data:`DESCENDING_MPS` relative to the pad) and then stops
(slower than :data:`STILL_MPS`) for :data:`CONTACT_S` while still commanded down, it is resting on
something: its pad, or, if the pad moved on, the ground. From then on the nominal command stops
pulling it towards the pad's centre and moves it with the pad from where it touched down
(:class:`~gcs.supervisor.loop.Supervisor`): a UAV carried by its pad then has nothing left to
correct, which PX4's land detector needs (it sees a landing only while the vehicle's thrust is
low, and a horizontal velocity error keeps it up), and one left on the ground beside a pad that
drove on is not dragged along it. PX4's ON_GROUND still decides the touchdown, judged against
the pad where the UAV came to rest (:attr:`GroundContact.distance_at_contact`): a pad that
carries its UAV keeps that distance, and one that drove on has left it there.
"""
from __future__ import annotations

import numpy as np

#: relative vertical speed (m/s, downwards) above which a UAV in its zone is descending
DESCENDING_MPS = 0.4
#: relative vertical speed (m/s, either way) below which a descending UAV has stopped
STILL_MPS = 0.15
#: how long (s) it must have stopped to be resting on something
CONTACT_S = 0.3


class GroundContact:
    """Per UAV: has it come to rest during its final descent? (see the module docstring)."""

    def __init__(self, n_uavs: int):
        self.descended = np.zeros(n_uavs, dtype=bool)
        self.still_since = np.full(n_uavs, np.nan)
        self.in_contact = np.zeros(n_uavs, dtype=bool)
        self.distance_at_contact = np.full(n_uavs, np.nan)
        """per UAV in contact: its horizontal distance from its pad's centre when it came to rest (m)"""

    def update(self, now: float, in_zone: np.ndarray, relative_vz: np.ndarray, pad_distance: np.ndarray) -> np.ndarray:
        """(N,) bool: UAVs resting on something at supervisor time ``now`` (s), given who is in
        its touchdown zone, each UAV's vertical speed relative to its pad (m/s, up positive) and
        its horizontal distance from the pad's centre (m)."""
        descending = relative_vz < -DESCENDING_MPS
        still = np.abs(relative_vz) < STILL_MPS
        self.descended = in_zone & (self.descended | descending)
        stopped = self.descended & still
        self.still_since = np.where(stopped, np.where(np.isnan(self.still_since), now, self.still_since), np.nan)
        was = self.in_contact
        self.in_contact = in_zone & (was | (stopped & (now - self.still_since >= CONTACT_S)))
        self.distance_at_contact = np.where(self.in_contact, np.where(was, self.distance_at_contact, pad_distance),
                                            np.nan)
        return self.in_contact
