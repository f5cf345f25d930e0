"""Ground vehicles of the simulator: closed-form pad-centre motion, vectorized over the fleet.

Every UGV carries a landing pad; its state is the pad centre on the pad's top surface, in
world ENU (x east, y north, z up), metres, m/s and m/s^2, at simulated time ``t`` (seconds,
``t = 0`` at controller switch-on). A UGV's config ``start`` is its pad centre at the fleet's
``start_time_s``. Motions (``gcs.config``):

- ``constant``: ``p(t) = p0 + v (t - t0)``.
- ``sinusoid``: per axis ``v = c + a cos(w t + phi)``, so
  ``p(t) = p0 + c (t - t0) + a/w (sin(w t + phi) - sin(w t0 + phi))``; an axis with ``w = 0``
  moves at the constant ``c + a cos(phi)``.
- ``waypoints``: from ``start`` through ``points`` in order at ``speed_mps`` along straight
  segments, stopping at the last point; with ``loop`` it drives from the last point back to
  the first one and goes round ``points`` forever (``start`` is only the lead-in). Velocity
  is piecewise constant; the acceleration is reported as zero (the corners are impulses).

Vehicles are grouped by motion kind and each group is evaluated with array operations; the
fleet never loops over vehicles in Python when evaluated.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gcs.config import ConstantMotion, SinusoidMotion, UgvConfig, WaypointMotion


@dataclass(frozen=True)
class UgvState:
    """Pad-centre state of every UGV at one time (world ENU, shapes (M, 3)).

    Attributes
    ----------
    position : ndarray, shape (M, 3)
        Pad centre on its top surface, m.
    velocity : ndarray, shape (M, 3)
        m/s.
    acceleration : ndarray, shape (M, 3)
        m/s^2.
    """

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray


def _index(members: list[int]) -> slice | np.ndarray:
    """Rows of a group in the fleet arrays: a slice when contiguous (cheaper to assign through)."""
    if members == list(range(members[0], members[-1] + 1)):
        return slice(members[0], members[-1] + 1)
    return np.array(members, dtype=int)


class _ConstantGroup:
    """UGVs at constant velocity."""

    def __init__(self, index: slice | np.ndarray, p0: np.ndarray, motions: list[ConstantMotion], t0: float):
        self.index, self.p0, self.t0 = index, p0, t0
        self.v = np.array([m.velocity for m in motions], dtype=float)

    def evaluate(self, t: float, p: np.ndarray, v: np.ndarray, a: np.ndarray, refresh_constant: bool = True) -> None:
        p[self.index] = self.p0 + self.v * (t - self.t0)
        if refresh_constant:
            v[self.index] = self.v
            a[self.index] = 0.0


class _SinusoidGroup:
    """UGVs with per-axis velocity ``c + a cos(w t + phi)``.

    Position, velocity and acceleration are all linear in the features
    ``[1, t - t0, sin(w t + phi), cos(w t + phi)]``, so one product with a fixed coefficient
    array evaluates the three at once. An axis with ``w = 0`` drifts at ``c + a cos(phi)``.
    """

    def __init__(self, index: slice | np.ndarray, p0: np.ndarray, motions: list[SinusoidMotion], t0: float):
        self.index, self.t0 = index, t0
        c = np.array([m.c for m in motions], dtype=float)
        a = np.array([m.a for m in motions], dtype=float)
        w = np.array([m.w for m in motions], dtype=float)
        phi = np.array([m.phi for m in motions], dtype=float)
        still = w == 0.0
        amplitude = np.where(still, 0.0, a / np.where(still, 1.0, w))
        drift = c + np.where(still, a * np.cos(phi), 0.0)
        oscillating_a = np.where(still, 0.0, a)
        zero = np.zeros_like(c)
        base = p0 - amplitude * np.sin(w * t0 + phi)
        # coefficients[feature, quantity (p, v, a), vehicle, axis]
        self.coefficients = np.array(
            [
                [base, drift, zero],
                [drift, zero, zero],
                [amplitude, zero, -oscillating_a * w],
                [zero, oscillating_a, zero],
            ]
        )
        self.omega = np.stack([w, w])
        self.phase = np.stack([phi, phi + np.pi / 2.0])
        self.features = np.ones((4, 1) + c.shape)

    def evaluate(self, t: float, p: np.ndarray, v: np.ndarray, a: np.ndarray, refresh_constant: bool = True) -> None:
        features = self.features
        features[1] = t - self.t0
        np.sin(self.omega * t + self.phase, out=features[2:, 0])
        state = (self.coefficients * features).sum(axis=0)
        p[self.index], v[self.index], a[self.index] = state


class _WaypointGroup:
    """UGVs driving polylines at constant speed, padded to a common number of vertices."""

    def __init__(self, index: slice | np.ndarray, p0: np.ndarray, motions: list[WaypointMotion], t0: float):
        self.index, self.t0 = index, t0
        paths = []
        for start, motion in zip(p0, motions):
            points = np.array(motion.points, dtype=float)
            vertices = np.vstack([start, points, points[:1]] if motion.loop else [start, points])
            paths.append(vertices)
        n_vertices = max(len(path) for path in paths)
        count = len(paths)
        self.vertices = np.zeros((count, n_vertices, 3))
        self.cumulative = np.full((count, n_vertices), np.inf)
        for k, path in enumerate(paths):
            self.vertices[k, : len(path)] = path
            self.vertices[k, len(path):] = path[-1]
            lengths = np.linalg.norm(np.diff(path, axis=0), axis=1)
            self.cumulative[k, : len(path)] = np.concatenate([[0.0], np.cumsum(lengths)])
        self.n_segments = np.array([len(path) - 1 for path in paths])
        self.total = self.cumulative[np.arange(count), self.n_segments]
        self.speed = np.array([m.speed_mps for m in motions], dtype=float)
        loop = np.array([m.loop for m in motions], dtype=bool)
        self.lead_in = np.where(loop, self.cumulative[:, 1], 0.0)
        cycle = np.where(loop, self.total - self.lead_in, 0.0)
        self.cycles = cycle > 0.0
        self.cycle_safe = np.where(self.cycles, cycle, 1.0)
        self.rows = np.arange(count)

    def evaluate(self, t: float, p: np.ndarray, v: np.ndarray, a: np.ndarray, refresh_constant: bool = True) -> None:
        s = self.speed * max(t - self.t0, 0.0)
        cycling = self.cycles & (s > self.lead_in)
        s = np.where(cycling, self.lead_in + np.mod(s - self.lead_in, self.cycle_safe), s)
        moving = cycling | (s < self.total)
        s = np.minimum(s, self.total)
        segment = np.minimum((self.cumulative[:, 1:] <= s[:, None]).sum(axis=1), self.n_segments - 1)
        begin = self.vertices[self.rows, segment]
        end = self.vertices[self.rows, segment + 1]
        length = self.cumulative[self.rows, segment + 1] - self.cumulative[self.rows, segment]
        length_safe = np.where(length > 0.0, length, 1.0)
        fraction = np.clip((s - self.cumulative[self.rows, segment]) / length_safe, 0.0, 1.0)
        direction = (end - begin) / length_safe[:, None]
        p[self.index] = begin + fraction[:, None] * (end - begin)
        v[self.index] = np.where((moving & (length > 0.0))[:, None], direction * self.speed[:, None], 0.0)
        a[self.index] = 0.0


def _climb_bound(motion: ConstantMotion | SinusoidMotion | WaypointMotion) -> float:
    """A bound on the vertical speed (m/s) of a pad driven by ``motion``."""
    if isinstance(motion, ConstantMotion):
        return abs(motion.velocity[2])
    if isinstance(motion, SinusoidMotion):
        return abs(motion.c[2]) + abs(motion.a[2])
    return motion.speed_mps


class UgvFleet:
    """All UGVs of a scenario, evaluated in closed form at any simulated time.

    Parameters
    ----------
    configs : list of UgvConfig
        The UGVs in config order (array index k is ``configs[k]``).
    start_time_s : float
        Simulated time (s) at which each ``start`` is the pad-centre position.

    Attributes
    ----------
    pad_radius : ndarray, shape (M,)
        Pad radii, m.
    max_speed : ndarray, shape (M,)
        Configured speed limits, m/s (informational; the motions are not clipped).
    max_climb_mps : float
        Bound on every pad's vertical speed, m/s, from the motions themselves (0 for level ones).
    """

    def __init__(self, configs: list[UgvConfig], start_time_s: float = 0.0):
        self.count = len(configs)
        self.start_time_s = float(start_time_s)
        self.pad_radius = np.array([c.pad_radius_m for c in configs], dtype=float)
        self.max_speed = np.array([c.max_speed_mps for c in configs], dtype=float)
        starts = np.array([c.start for c in configs], dtype=float).reshape(-1, 3)
        self.max_climb_mps = max((_climb_bound(c.motion) for c in configs), default=0.0)
        self._groups: list[_ConstantGroup | _SinusoidGroup | _WaypointGroup] = []
        for kind, group in ((ConstantMotion, _ConstantGroup), (SinusoidMotion, _SinusoidGroup), (WaypointMotion, _WaypointGroup)):
            members = [k for k, c in enumerate(configs) if isinstance(c.motion, kind)]
            if not members:
                continue
            motions = [configs[k].motion for k in members]
            self._groups.append(group(_index(members), starts[members], motions, self.start_time_s))

    def evaluate_into(
        self, t: float, position: np.ndarray, velocity: np.ndarray, acceleration: np.ndarray, refresh_constant: bool = True
    ) -> None:
        """Write the pad-centre state at time ``t`` (s) into caller-owned (M, 3) arrays (world ENU).

        With ``refresh_constant=False`` the velocity and acceleration rows of constant-velocity
        UGVs are left as they are: for a caller that keeps the same arrays between calls.
        """
        for group in self._groups:
            group.evaluate(t, position, velocity, acceleration, refresh_constant)

    def state(self, t: float) -> UgvState:
        """Pad-centre position (m), velocity (m/s) and acceleration (m/s^2) at time ``t`` (s), world ENU."""
        p, v, a = np.empty((self.count, 3)), np.empty((self.count, 3)), np.empty((self.count, 3))
        self.evaluate_into(t, p, v, a)
        return UgvState(p, v, a)

    def position(self, t: float) -> np.ndarray:
        """Pad-centre positions (M, 3) at time ``t`` (s), world ENU, m."""
        return self.state(t).position

    def velocity(self, t: float) -> np.ndarray:
        """Pad-centre velocities (M, 3) at time ``t`` (s), world ENU, m/s."""
        return self.state(t).velocity

    def acceleration(self, t: float) -> np.ndarray:
        """Pad-centre accelerations (M, 3) at time ``t`` (s), world ENU, m/s^2."""
        return self.state(t).acceleration
