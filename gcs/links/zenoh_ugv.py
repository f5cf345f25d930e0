"""UGV states over Zenoh: subscriber, liveliness watcher and payload validation.

Key space (schema version 1): ``safeland/@v1/ugv/<id>/state`` carries JSON::

    {"schema": "safeland/ugv_state", "version": 1, "id": 2, "seq": 17, "t": 12.34,
     "position_enu_m": [x, y, z], "velocity_enu_mps": [vx, vy, vz],
     "pad_radius_m": 0.3, "pad_height_m": 0.1}

(pad centre on the pad's top surface, world ENU, at the sender's time ``t``), and each live UGV
holds the liveliness token ``safeland/@v1/ugv/<id>/alive``. Unknown keys are ignored. A payload
that is not valid JSON, has another schema or version, non-finite numbers, an id that does not
match its key, a sequence number that goes backwards, a speed beyond the UGV's
``max_speed_mps``, a position jump the UGV could not have driven since its previous state, or
a time stamp in the future or too old is rejected and counted; it never reaches the filter,
and its UAV sees the UGV as stale until a good state arrives. When a UGV's liveliness token
comes back after it was lost, the UGV is a new incarnation (restarted): its sequence number and
clock start afresh.

Time stamps come from the sender's clock. The smallest ``arrival - stamp`` over the last
``FLOOR_WINDOW_S`` of accepted states is the link's latency floor (a window, so that a sender
clock that slowly drifts, such as a simulator that cannot keep its pace, is followed); a stamp
more than ``STAMP_AHEAD_S`` ahead of it is in the future, one more than
``supervisor.ugv_timeout_s`` behind it is too old.

Zenoh delivers samples on its own threads; they are queued (bounded) and taken in by
:meth:`ZenohUgvSource.poll` on the supervisor's thread, stamped with the supervisor clock's
time of arrival.
"""
from __future__ import annotations

import json
import logging
import math
import threading
from collections import deque
from typing import Callable

import numpy as np

from gcs.config import Config, zenoh_session_config
from gcs.links.base import UgvInputTally, UgvObservation

log = logging.getLogger(__name__)

KEY_PREFIX = "safeland/@v1/ugv"
SCHEMA, VERSION = "safeland/ugv_state", 1
QUEUE_LIMIT = 4096
STAMP_AHEAD_S = 0.25
FLOOR_WINDOW_S = 2.0
JUMP_SLACK_M = 0.1


class RejectedState(ValueError):
    """A UGV payload that must not be used."""


def decode_ugv_state(payload: bytes, key_id: int | None = None) -> dict:
    """Validate one state payload; returns ``{"id", "seq", "t", "position", "velocity"}`` (arrays) or raises."""
    ugv_id, seq, t, position, velocity = _decode(payload, key_id)
    return {"id": ugv_id, "seq": seq, "t": t, "position": np.array(position), "velocity": np.array(velocity)}


def _decode(payload: bytes, key_id: int | None) -> tuple[int, int, float, list[float], list[float]]:
    """:func:`decode_ugv_state` on plain Python numbers: (id, seq, t, position, velocity)."""
    try:
        data = json.loads(payload)
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise RejectedState(f"not JSON: {error}") from None
    if not isinstance(data, dict) or data.get("schema") != SCHEMA or data.get("version") != VERSION:
        raise RejectedState("unknown schema or version")
    try:
        ugv_id, seq, t = int(data["id"]), int(data["seq"]), float(data["t"])
        position, velocity = data["position_enu_m"], data["velocity_enu_mps"]
    except (KeyError, TypeError, ValueError, OverflowError) as error:
        raise RejectedState(f"bad field: {error}") from None
    if not (isinstance(position, list) and isinstance(velocity, list) and len(position) == len(velocity) == 3):
        raise RejectedState("position and velocity must have 3 components")
    try:
        position, velocity = [float(x) for x in position], [float(x) for x in velocity]
    except (TypeError, ValueError, OverflowError) as error:
        raise RejectedState(f"bad field: {error}") from None
    if not all(map(math.isfinite, (t, *position, *velocity))):
        raise RejectedState("non-finite number")
    if key_id is not None and ugv_id != key_id:
        raise RejectedState(f"id {ugv_id} on the key of UGV {key_id}")
    return ugv_id, seq, t, position, velocity


def _key_id(key: str) -> int | None:
    parts = key.split("/")
    try:
        return int(parts[3]) if len(parts) >= 5 else None
    except ValueError:
        return None


class ZenohUgvSource(UgvInputTally):
    """The newest valid state of every configured UGV, and whether its liveliness token lives."""

    def __init__(self, config: Config, clock: Callable[[], float]):
        import zenoh

        super().__init__()
        self._clock = clock
        self._max_speed = {g.id: g.max_speed_mps for g in config.ugvs}
        self._latest: dict[int, UgvObservation] = {}
        self._seq: dict[int, int] = {}
        self._previous: dict[int, tuple[float, list[float]]] = {}
        self._offsets: dict[int, deque] = {g.id: deque(maxlen=256) for g in config.ugvs}
        self._too_old_s = config.supervisor.ugv_timeout_s
        self._gone: set[int] = set()
        self._queue: deque = deque(maxlen=QUEUE_LIMIT)
        self._lock = threading.Lock()
        self.log_sink: Callable[[dict], None] | None = None
        self._session = zenoh.open(zenoh_session_config(config.zenoh, "supervisor"))
        self._subscriber = self._session.declare_subscriber(f"{KEY_PREFIX}/*/state", self._on_sample)
        self._alive = self._session.liveliness().declare_subscriber(f"{KEY_PREFIX}/*/alive", self._on_token,
                                                                     history=True)

    # zenoh threads ---------------------------------------------------------------
    def _on_sample(self, sample) -> None:
        with self._lock:
            self._queue.append(("state", str(sample.key_expr), sample.payload.to_bytes(), self._clock()))

    def _on_token(self, sample) -> None:
        import zenoh

        kind = "alive" if sample.kind == zenoh.SampleKind.PUT else "gone"
        with self._lock:
            self._queue.append((kind, str(sample.key_expr), b"", self._clock()))

    # supervisor thread -------------------------------------------------------------
    def poll(self, now: float) -> None:
        with self._lock:
            items = list(self._queue)
            self._queue.clear()
        for kind, key, payload, arrived in items:
            ugv_id = _key_id(key)
            if ugv_id is None or ugv_id not in self._max_speed:
                self._reject("not a configured UGV")
                continue
            if kind == "alive":
                if ugv_id in self._gone:  # a new incarnation of the UGV: its sequence and clock restart
                    self._forget(ugv_id)
                self._gone.discard(ugv_id)
            elif kind == "gone":
                self._gone.add(ugv_id)
            else:
                self._take(ugv_id, payload, arrived)

    def _forget(self, ugv_id: int) -> None:
        """Drop what the checks remember of a UGV (sequence, last position, clock offsets)."""
        self._seq.pop(ugv_id, None)
        self._previous.pop(ugv_id, None)
        self._offsets[ugv_id].clear()

    def _take(self, ugv_id: int, payload: bytes, arrived: float) -> None:
        try:
            _, seq, t, position, velocity = _decode(payload, ugv_id)
            if seq <= self._seq.get(ugv_id, -1):
                raise RejectedState("sequence number went backwards")
            if math.hypot(*velocity) > self._max_speed[ugv_id]:
                raise RejectedState("faster than the UGV can go")
            self._check_stamp(ugv_id, t, arrived)
            self._check_jump(ugv_id, t, position)
        except RejectedState as error:
            self._reject(str(error))
            log.debug("UGV %d: state rejected: %s", ugv_id, error)
            return
        self.received += 1
        self._seq[ugv_id] = seq
        self._previous[ugv_id] = (t, position)
        self._latest[ugv_id] = UgvObservation(ugv_id, np.array(position), np.array(velocity), arrived)
        if self.log_sink is not None:
            self.log_sink({"arrived": arrived, "id": ugv_id, "seq": seq, "t": t, "position": position,
                           "velocity": velocity})

    def _check_stamp(self, ugv_id: int, stamp: float, arrived: float) -> None:
        offset, recent = arrived - stamp, self._offsets[ugv_id]
        while recent and arrived - recent[0][0] > FLOOR_WINDOW_S:
            recent.popleft()
        if recent:
            floor = min(o for _, o in recent)
            if offset < floor - STAMP_AHEAD_S:
                raise RejectedState("time stamp in the future")
            if offset > floor + self._too_old_s:
                raise RejectedState("time stamp too old")
        recent.append((arrived, offset))

    def _check_jump(self, ugv_id: int, stamp: float, position: list[float]) -> None:
        previous = self._previous.get(ugv_id)
        if previous is None:
            return
        elapsed = max(stamp - previous[0], 0.0)
        if math.dist(position, previous[1]) > self._max_speed[ugv_id] * elapsed + JUMP_SLACK_M:
            raise RejectedState("position jump beyond the UGV's speed")

    def latest(self, ugv_id: int) -> UgvObservation | None:
        return self._latest.get(ugv_id)

    def alive(self, ugv_id: int) -> bool:
        return ugv_id not in self._gone

    def close(self) -> None:
        session, self._session = getattr(self, "_session", None), None
        close_session(session)


def close_session(session) -> None:
    """Close a Zenoh session (None: nothing to close), logging instead of raising when it cannot."""
    if session is None:
        return
    try:
        session.close()
    except Exception as error:  # zenoh raises its own error type when a peer is frozen
        log.warning("closing the Zenoh session: %s", error)
