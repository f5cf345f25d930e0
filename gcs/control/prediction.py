"""The fleet as it will be when a command now takes effect: the snapshot rolled forward over a dead time.

A vehicle with dead time ``delay`` acts on a command ``delay`` seconds after it was sent, so the rows
built on the measured state constrain a command for a state that has moved on. :class:`DelayPredictor`
rolls each snapshot forward by ``delay`` (``control.vehicle_class.delay_max_s``) with the commands
still in flight (the filter's last ``delay * rate`` answers, oldest first, one control period each)
through each UAV's modelled lag ``v' = (u - v) / tau`` per axis (exact for a piecewise-constant
command; ``tau = 0`` follows the command at once), and the pads and targets at their measured velocity
and acceleration. World ENU, SI units.
"""
from __future__ import annotations

import dataclasses
from collections import deque

import numpy as np

from gcs.control.snapshot import Snapshot


class DelayPredictor:
    """Rolls snapshots forward over ``delay_s`` (s) for a fleet with lags ``tau`` (N, 3), s, at ``rate_hz``."""

    def __init__(self, tau: np.ndarray, delay_s: float, rate_hz: float):
        self.period = 1.0 / rate_hz
        self.steps = max(1, round(delay_s * rate_hz))
        self.tau = np.asarray(tau, dtype=float)
        self._in_flight: deque[np.ndarray] = deque(maxlen=self.steps)

    def record(self, command: np.ndarray) -> None:
        """The command (N, 3), m/s, the filter has just sent."""
        self._in_flight.append(np.array(command, dtype=float))

    def advance(self, snap: Snapshot) -> Snapshot:
        """``snap`` as it will be ``steps`` control periods on (``t`` unchanged: the tick's own time).

        Before the first commands are recorded, the missing ones are taken to be the measured velocity.
        """
        position, velocity = snap.position.copy(), snap.velocity.copy()
        missing = [snap.velocity] * (self.steps - len(self._in_flight))
        decay = np.exp(-self.period / np.maximum(self.tau, 1e-9))
        for command in missing + list(self._in_flight):
            command = np.where(snap.controlled[:, None], command, velocity)  # an obstacle keeps its velocity
            # exact over one period: v = u + (v0 - u) e^{-s/tau}, p += u T + (v0 - u) tau (1 - e^{-T/tau})
            position += command * self.period + (velocity - command) * self.tau * (1.0 - decay)
            velocity = command + (velocity - command) * decay
        horizon = self.steps * self.period
        pad_position = snap.pad_position + horizon * snap.pad_velocity + 0.5 * horizon**2 * snap.pad_acceleration
        return dataclasses.replace(
            snap, position=position, velocity=velocity, pad_position=pad_position,
            pad_velocity=snap.pad_velocity + horizon * snap.pad_acceleration,
            target_position=snap.target_position + horizon * snap.target_velocity)
