"""Simulated time and its pacing against the wall clock.

The simulator advances its own clock in fixed steps; :class:`SimClock` only decides how long
the driving loop sleeps so that simulated seconds pass ``speed`` times faster than wall
seconds (``speed = 0`` or ``inf``: never sleep). Every time field the simulator sends is
derived from simulated time, so a client that uses those fields needs no wall clock.
"""
from __future__ import annotations

import logging
import math
import time

log = logging.getLogger(__name__)

#: how far (wall seconds) the loop may fall behind before pacing restarts from now
MAX_LAG_S = 0.5


def parse_speed(text: str) -> float:
    """``"1"``, ``"2.5"``, ``"0"`` or ``"max"`` -> speed factor (``inf`` for as fast as possible)."""
    if text.strip().lower() in ("max", "inf", "0"):
        return math.inf
    value = float(text)
    if not math.isfinite(value) or value < 0.0:
        raise ValueError(f"speed must be a positive number, 0 or 'max', got {text!r}")
    return value


class SimClock:
    """Paces simulated time ``t`` (s) against ``time.monotonic``.

    ``boot_t`` is the simulated time at which the simulated vehicles booted: MAVLink's
    ``time_boot_ms`` and ``time_usec`` count from it.
    """

    def __init__(self, start_t: float, speed: float = 1.0, unix_epoch_s: float | None = None):
        if not (speed > 0.0):
            raise ValueError("speed must be > 0 (use math.inf for as fast as possible)")
        self.boot_t = float(start_t)
        self.speed = float(speed)
        self._anchor_t = float(start_t)
        self._anchor_wall = time.monotonic()
        self.unix_epoch_s = time.time() if unix_epoch_s is None else float(unix_epoch_s)
        self.rebases = 0

    def restart(self, t: float) -> None:
        """Pace from now on as if simulated time ``t`` were due at this instant."""
        self._anchor_t, self._anchor_wall = float(t), time.monotonic()

    @property
    def unpaced(self) -> bool:
        """True when the loop never sleeps (``speed`` infinite)."""
        return math.isinf(self.speed)

    def boot_ms(self, t: float) -> int:
        """``time_boot_ms`` at simulated time ``t`` (ms since boot, uint32)."""
        return int((t - self.boot_t) * 1000.0) & 0xFFFFFFFF

    def boot_us(self, t: float) -> int:
        """``time_usec`` since boot at simulated time ``t`` (us)."""
        return max(0, int((t - self.boot_t) * 1e6))

    def unix_us(self, t: float) -> int:
        """Unix time in microseconds that corresponds to simulated time ``t``."""
        return int((self.unix_epoch_s + (t - self.boot_t)) * 1e6)

    def wall_deadline(self, t: float) -> float:
        """The ``time.monotonic`` value at which simulated time ``t`` is due."""
        return self._anchor_wall + (t - self._anchor_t) / self.speed

    def wait_time(self, t: float) -> float:
        """Seconds to sleep before simulated time ``t`` is due (0 when late or unpaced).

        When the loop is more than :data:`MAX_LAG_S` behind, pacing restarts from now
        instead of racing to catch up.
        """
        if self.unpaced:
            return 0.0
        now = time.monotonic()
        delay = self.wall_deadline(t) - now
        if delay < -MAX_LAG_S:
            self._anchor_t, self._anchor_wall = t, now
            self.rebases += 1
            if self.rebases in (1, 10, 100):
                log.warning("simulation cannot keep up with speed %.3g (re-paced %d times)", self.speed, self.rebases)
            return 0.0
        return max(0.0, delay)
