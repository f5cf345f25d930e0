"""Unsafe commands injected past the safety filter, to show that none of them reaches the wire.

:class:`UnsafeInjector` stands in for a filter's ``step``: it runs the real filter, then on
every ``every``-th tick replaces one commanded UAV's velocity with an unsafe one, the kinds in
turn: not finite (NaN), outside the box (three times ``sigma`` east), and, while that UAV's
landing row can bind, inside the box but breaking that row by more than a millimetre per second
(``-sigma`` times the sign of each of its coefficients: the least the row's left side can be
in the box). The rows are built here with :mod:`gcs.control.rows`, not by the guard under test.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gcs.control.barriers import row_dot, row_l1
from gcs.control.filter import SafetyFilter
from gcs.control.rows import landing_rows
from gcs.control.snapshot import STATUS_OK, Command, Snapshot

KINDS = ("nan", "box", "row")
ROW_BROKEN_BY = 1e-3  # how far below its bound an injected command puts a landing row's left side


@dataclass(frozen=True)
class Injection:
    """One unsafe command: the tick's law time ``t`` (s), the UAV's index, the kind, the velocity,
    and the UAVs that share a kept collision row with it (a broken row stops all of its UAVs)."""

    t: float
    uav: int
    kind: str
    velocity: np.ndarray
    partners: frozenset[int]


class UnsafeInjector:
    """The filter's ``step`` with unsafe commands injected (see the module docstring)."""

    def __init__(self, law: SafetyFilter, every: int = 4):
        self.law = law
        self.step = law.step
        self.every = every
        self.sigma = law.gains.sigma
        self.injections: list[Injection] = []
        self.law_velocity: dict[float, np.ndarray] = {}
        """the filter's own command (N, 3) at each injected tick, by law time"""
        self._ticks = 0

    def install(self) -> "UnsafeInjector":
        """Make the filter's ``step`` this injector's; returns it."""
        self.law.step = self
        return self

    def __call__(self, snap: Snapshot) -> Command:
        command = self.step(snap)
        self._ticks += 1
        if self._ticks % self.every:
            return command
        kind = KINDS[len(self.injections) % len(KINDS)]
        candidates = snap.controlled & (command.status == STATUS_OK)
        if kind == "row":
            candidates &= self._landing_row_can_break(snap, command)
        if not candidates.any():
            return command
        k = int(np.flatnonzero(candidates)[0])
        velocity = command.velocity.copy()
        velocity[k] = self._unsafe(kind, snap, k)
        pairs = command.pairs
        partners = frozenset(pairs[pairs[:, 1] == k, 0].tolist() + pairs[pairs[:, 0] == k, 1].tolist())
        self.injections.append(Injection(snap.t, k, kind, velocity[k].copy(), partners))
        self.law_velocity[snap.t] = command.velocity.copy()
        return command._replace(velocity=velocity)

    def _landing_rows(self, snap: Snapshot):
        return landing_rows(self.law.gains, snap.position, snap.velocity, snap.pad_position, snap.pad_velocity,
                            snap.pad_acceleration)

    def _landing_row_can_break(self, snap: Snapshot, command: Command) -> np.ndarray:
        """(N,) bool: UAVs whose landing row is in use and can be broken by ``ROW_BROKEN_BY`` inside the box."""
        rows = self._landing_rows(snap)
        in_use = snap.landing & ~command.in_touchdown_zone
        in_use &= rows.axis_distance >= self.law.control.barrier.axis_epsilon_m
        return in_use & (rows.lb - ROW_BROKEN_BY > -self.sigma * row_l1(rows.a))

    def _unsafe(self, kind: str, snap: Snapshot, k: int) -> np.ndarray:
        if kind == "nan":
            return np.array([np.nan, 0.0, 0.0])
        if kind == "box":
            return np.array([3.0 * self.sigma, 0.0, 0.0])
        rows = self._landing_rows(snap)
        velocity = -self.sigma * np.sign(rows.a[k])
        assert row_dot(rows.a[k:k + 1], velocity[None])[0] < rows.lb[k] - ROW_BROKEN_BY
        return velocity
