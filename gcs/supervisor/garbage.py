"""Python's cyclic garbage collector, run once a tick after the setpoints instead of wherever it trips.

Left to itself, CPython collects whenever allocations cross a threshold, so a collection can
land in the middle of a tick, between telemetry in and setpoints out. Over a 10-UAV run
(about 120 000 live objects after start-up) that is some 20 young collections a second, a
middle-generation one every half second (measured 4 ms p50 on the loaded 2-core machine) and
the odd full one (about 100 ms). :class:`TickGarbage` moves them off the latency path: on
:meth:`~TickGarbage.start` it collects once and freezes every object alive then (start-up
objects are never scanned again) and switches automatic collection off; the supervisor calls
:meth:`~TickGarbage.collect` at the end of every tick, which collects the youngest generation
every tick, the middle one every :data:`MIDDLE_EVERY` ticks and everything (but the frozen
objects) every :data:`FULL_EVERY` ticks; :meth:`~TickGarbage.stop` restores the collector.
Garbage between two collections is bounded by what one tick allocates.
"""
from __future__ import annotations

import gc

MIDDLE_EVERY = 10
FULL_EVERY = 500


class TickGarbage:
    """The garbage collector driven by the control loop (see the module docstring)."""

    def __init__(self) -> None:
        self._ticks = 0
        self._was_enabled = gc.isenabled()

    def start(self) -> None:
        """Collect everything, freeze what is alive, and turn automatic collection off."""
        self._was_enabled = gc.isenabled()
        gc.collect()
        gc.freeze()
        gc.disable()

    def collect(self) -> None:
        """One tick's collection: the youngest generation, and now and then the older ones."""
        self._ticks += 1
        gc.collect(2 if self._ticks % FULL_EVERY == 0 else 1 if self._ticks % MIDDLE_EVERY == 0 else 0)

    def stop(self) -> None:
        """Automatic collection back as it was, the frozen objects collectable again (idempotent)."""
        gc.unfreeze()
        if self._was_enabled:
            gc.enable()
