"""Waiting on an event, never on the clock: every wait has a generous timeout and returns at the event."""
from __future__ import annotations

import time
from typing import Callable

#: wall seconds a test waits for something that takes a fraction of that on an idle machine
GENEROUS_S = 30.0


def wait_until(predicate: Callable[[], object], timeout_s: float = GENEROUS_S, period_s: float = 0.02) -> bool:
    """Call ``predicate`` every ``period_s`` until it is true; False once ``timeout_s`` wall seconds passed."""
    deadline = time.monotonic() + timeout_s
    while True:
        if predicate():
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(period_s)
