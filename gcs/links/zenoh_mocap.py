"""Motion-capture poses over Zenoh (key space :mod:`gcs.mocap`): the supervisor's subscriber.

:class:`ZenohMocapSource` subscribes to ``safeland/@v1/mocap/*/pose`` and keeps the newest valid
pose of every configured body (``uavs[k].mocap_body`` of the ``external_vision`` UAVs), stamped
with the supervisor clock's time of arrival. Payloads that :func:`~gcs.mocap.decode_pose`
rejects, poses of bodies nobody flies, and poses older (by the sender's ``t``) than the last one
taken are dropped and counted by reason (``rejections``), unless the last one arrived more than
:data:`SENDER_RESTART_S` ago: then the sender restarted (its clock with it) and its poses are
taken again; at most :data:`REJECTION_LOG_EVERY`-th
rejection of each reason is logged.

Its Zenoh session is the supervisor's (``zenoh``) and also connects to ``mocap.connect`` (the
endpoints of motion-capture bridges that listen). Zenoh delivers samples on its own threads;
they are queued (bounded) and taken in by :meth:`ZenohMocapSource.poll` on the supervisor's
thread.
"""
from __future__ import annotations

import json
import logging
import threading
from collections import deque
from typing import Callable

from gcs.config import Config, zenoh_session_settings
from gcs.links.zenoh_ugv import close_session
from gcs.mocap import POSE_KEY_EXPR, MocapPose, RejectedPose, body_of_key, decode_pose

log = logging.getLogger(__name__)

QUEUE_LIMIT = 4096
#: a body silent this long (s, receiver's clock) whose poses then come with an older ``t`` has a restarted sender
SENDER_RESTART_S = 1.0
REJECTION_LOG_EVERY = 100


class MocapPoses:
    """The newest valid pose of each of ``bodies``, and the poses taken (``received``) and dropped
    (``rejected``, and by reason in ``rejections``)."""

    def __init__(self, bodies: list[str]) -> None:
        self.received = 0
        self.rejected = 0
        self.rejections: dict[str, int] = {}
        self._latest: dict[str, MocapPose | None] = {body: None for body in bodies}

    def _reject(self, reason: str) -> None:
        self.rejected += 1
        count = self.rejections[reason] = self.rejections.get(reason, 0) + 1
        if count % REJECTION_LOG_EVERY == 1:
            log.warning("motion capture: pose dropped (%s; %d so far)", reason, count)

    def take(self, key: str, payload: bytes, arrived: float) -> MocapPose | None:
        """Validate one sample of ``key``; the pose, or None (counted) when it must not be used."""
        body = body_of_key(key)
        if body is None or body not in self._latest:
            self._reject("not a configured body")
            return None
        try:
            pose = decode_pose(payload, body, arrived)
        except RejectedPose as error:
            self._reject(str(error).split(":")[0])
            return None
        previous = self._latest[body]
        if previous is not None and pose.t <= previous.t and arrived - previous.arrived <= SENDER_RESTART_S:
            self._reject("not newer than the last pose")
            return None
        self.received += 1
        self._latest[body] = pose
        return pose

    def latest(self, body: str) -> MocapPose | None:
        """The newest valid pose of ``body`` (None before the first)."""
        return self._latest.get(body)


class ZenohMocapSource(MocapPoses):
    """The newest valid pose of every configured motion-capture body (see the module docstring)."""

    def __init__(self, config: Config, clock: Callable[[], float]):
        import zenoh

        super().__init__([u.body for u in config.external_vision_uavs()])
        self._clock = clock
        self._queue: deque = deque(maxlen=QUEUE_LIMIT)
        self._lock = threading.Lock()
        settings = zenoh_session_settings(config.zenoh, "supervisor")
        settings["connect/endpoints"] = list(settings["connect/endpoints"]) + list(config.mocap.connect)
        conf = zenoh.Config()
        for path, value in settings.items():
            conf.insert_json5(path, json.dumps(value))
        self._session = zenoh.open(conf)
        self._subscriber = self._session.declare_subscriber(POSE_KEY_EXPR, self._on_sample)

    def _on_sample(self, sample) -> None:  # a Zenoh thread
        with self._lock:
            self._queue.append((str(sample.key_expr), sample.payload.to_bytes(), self._clock()))

    def poll(self, now: float) -> None:
        """Take in every pose queued since the last poll."""
        with self._lock:
            items = list(self._queue)
            self._queue.clear()
        for key, payload, arrived in items:
            self.take(key, payload, arrived)

    def close(self) -> None:
        session, self._session = getattr(self, "_session", None), None
        close_session(session)
