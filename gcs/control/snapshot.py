"""What the control law sees at one tick, and what it returns.

Both are plain immutable containers of numpy arrays (``Command`` a named tuple: it is built every
tick, and a frozen dataclass costs some 3 us to build); world ENU frame, SI units, UAVs indexed
from 0 in config order. The law is a pure function ``SafetyFilter.step(Snapshot) -> Command``:
no clock, no I/O, so the offline harness, the live supervisor and log replay compute the
same command from the same snapshot.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

STATUS_OK = 0
STATUS_LANDING_RELAXED = 1
STATUS_BRAKING = 2
STATUS_IDLE = 3
STATUS_COLLISIONS_RELAXED = 4
STATUS_NAMES = ("ok", "landing_relaxed", "braking", "idle", "collisions_relaxed")
_NO_PAIRS = np.zeros((0, 2), dtype=int)  # empty and read-only: commands share them
_NO_PAIR_VALUES = np.zeros(0)
_NO_PAIRS.flags.writeable = _NO_PAIR_VALUES.flags.writeable = False


@dataclass(frozen=True)
class Snapshot:
    """The fleet at controller time ``t`` (s since switch-on).

    Attributes
    ----------
    position, velocity : (N, 3) UAV positions (m) and velocities (m/s), world ENU.
    pad_position, pad_velocity, pad_acceleration : (N, 3) the landing spot of each UAV's own
        target UGV (pad centre, top surface) and its first two derivatives, extrapolated to ``t``.
    radius : (N,) safety radius of each UAV (m), already grown for stale data.
    controlled : (N,) bool. ``False``: the UAV is only an obstacle (landed, or its telemetry is
        stale); it gets no command and is assumed to keep its velocity (order 1) or to have
        zero acceleration (order 2).
    landing : (N,) bool. ``False`` drops the UAV's landing row (for example while it holds
        above a pad whose state is stale).
    target_position, target_velocity : (N, 3) what the nominal command tracks; the pad itself
        unless the supervisor holds the UAV elsewhere.
    touchdown : (N,) bool, the UAV was in its touchdown zone at the previous tick
        (``Command.in_touchdown_zone``); the zone's hysteresis needs it.
    """

    t: float
    position: np.ndarray
    velocity: np.ndarray
    pad_position: np.ndarray
    pad_velocity: np.ndarray
    pad_acceleration: np.ndarray
    radius: np.ndarray
    controlled: np.ndarray
    landing: np.ndarray
    target_position: np.ndarray
    target_velocity: np.ndarray
    touchdown: np.ndarray

    @classmethod
    def landing_fleet(
        cls,
        t: float,
        position: np.ndarray,
        velocity: np.ndarray,
        pad_position: np.ndarray,
        pad_velocity: np.ndarray,
        radius: np.ndarray,
        pad_acceleration: np.ndarray | None = None,
        controlled: np.ndarray | None = None,
        touchdown: np.ndarray | None = None,
    ) -> "Snapshot":
        """A snapshot where every UAV tracks its own pad (the usual case)."""
        n = position.shape[0]
        return cls(
            t=float(t),
            position=np.asarray(position, dtype=float),
            velocity=np.asarray(velocity, dtype=float),
            pad_position=np.asarray(pad_position, dtype=float),
            pad_velocity=np.asarray(pad_velocity, dtype=float),
            pad_acceleration=np.zeros((n, 3)) if pad_acceleration is None else np.asarray(pad_acceleration, dtype=float),
            radius=np.asarray(radius, dtype=float),
            controlled=np.ones(n, dtype=bool) if controlled is None else np.asarray(controlled, dtype=bool),
            landing=np.ones(n, dtype=bool),
            target_position=np.asarray(pad_position, dtype=float),
            target_velocity=np.asarray(pad_velocity, dtype=float),
            touchdown=np.zeros(n, dtype=bool) if touchdown is None else np.asarray(touchdown, dtype=bool),
        )

    @property
    def n_uavs(self) -> int:
        return int(self.position.shape[0])

    def is_finite(self) -> bool:
        """True when every number in the snapshot is finite."""
        arrays = (self.position, self.velocity, self.pad_position, self.pad_velocity, self.pad_acceleration,
                  self.radius, self.target_position, self.target_velocity)
        numbers = np.concatenate([a.ravel() for a in arrays])
        return math.isfinite(self.t) and np.count_nonzero(np.isfinite(numbers)) == numbers.size


class Command(NamedTuple):
    """The filter's answer for one snapshot.

    Attributes
    ----------
    velocity : (N, 3) safe velocity setpoint, world ENU, m/s, inside ``|u_k| <= sigma``
        (zero for UAVs that are not controlled).
    nominal : (N, 3) the nominal tracking command ``u'`` before filtering, m/s.
    status : (N,) int codes into :data:`STATUS_NAMES`, per UAV (a UAV's status is the one of
        the sub-problem it was solved in).
    h_landing : (N,) landing barrier values, m.
    in_touchdown_zone : (N,) bool, the landing row was dropped for the final descent.
    pairs : (P, 2) UAV index pairs whose collision rows were kept (could bind).
    h_pairs : (P,) their barrier values, m^2.
    active_rows : number of rows that hold with equality (within 1e-7) at the solution.
    max_violation : largest row or box violation of the returned command (0 when all hold).
    solve_time_s : time spent inside the QP backend this tick.
    """

    velocity: np.ndarray
    nominal: np.ndarray
    status: np.ndarray
    h_landing: np.ndarray
    in_touchdown_zone: np.ndarray
    pairs: np.ndarray = _NO_PAIRS
    h_pairs: np.ndarray = _NO_PAIR_VALUES
    active_rows: int = 0
    max_violation: float = 0.0
    solve_time_s: float = 0.0

    def status_names(self) -> list[str]:
        return [STATUS_NAMES[s] for s in self.status]

    def fallbacks(self, among: np.ndarray) -> list[str]:
        """Names of the statuses other than ``ok`` among the UAVs selected by the (N,) bool ``among``."""
        active = self.status[among]
        return [STATUS_NAMES[code] for code in np.unique(active[active != STATUS_OK])]

    @property
    def all_ok(self) -> bool:
        return bool(np.all((self.status == STATUS_OK) | (self.status == STATUS_IDLE)))
