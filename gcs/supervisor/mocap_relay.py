"""Motion capture to PX4: every ``external_vision`` UAV's pose, relayed as ODOMETRY.

PX4 positions such a vehicle from the external-vision data it is sent (EKF2_EV_CTRL), so the
supervisor relays what the motion-capture source (:mod:`gcs.links.zenoh_mocap`) received for
the UAV's body over the UAV's own link (:meth:`~gcs.links.base.UavLink.send_odometry`; ODOMETRY
fields in :mod:`gcs.links.odometry`). :meth:`MocapRelay.relay` runs after each tick's setpoints
and at each take-in between ticks (three times a control period), and sends a body's newest
pose when

- it arrived at most ``mocap.timeout_s`` ago (supervisor clock): PX4 stamps ODOMETRY on
  receipt, so an old pose relayed would be fused as a current one;
- it has not been relayed yet (each pose once);
- the UAV's previous ODOMETRY went out at least ``0.8 / mocap.relay_hz`` ago (the 0.8 keeps a
  rate equal to the control rate from beating against the tick grid).

A body with no fresh pose is stale: the UAV gets no ODOMETRY, the episode is logged when it
starts (WARNING) and ends (INFO) and counted (``stale_episodes``, and the supervisor-clock
seconds spent stale after the first pose, :meth:`MocapRelay.stale_seconds`); a body never seen is
listed in :meth:`MocapRelay.counts` as ``never_seen``. PX4 then dead-reckons and, after
EKF2_EV timeouts, loses its position: its own failsafe acts, which the supervisor reports.

:meth:`MocapRelay.disagreement` measures how far PX4's estimate is from the body's fresh pose; the
supervisor takes it as a lower bound of the UAV's position uncertainty, so an estimate that does
not follow motion capture (PX4 rejecting the poses, an origin reset moving its local frame) grows
the UAV's collision radius and is refused at pre-flight (``supervisor.uncertainty.max_m``). An
episode of disagreement above ``max_m`` is logged (WARNING) and the largest seen is counted.
"""
from __future__ import annotations

import logging
import math

import numpy as np

from gcs.config import Config
from gcs.links.base import UavLink, VehicleState
from gcs.links.zenoh_mocap import MocapPoses

log = logging.getLogger(__name__)

RATE_SLACK = 0.8


class MocapRelay:
    """Relays ``source``'s poses to the ``external_vision`` UAVs of ``config`` through ``link``."""

    def __init__(self, config: Config, source: MocapPoses, link: UavLink):
        self.source = source
        self.link = link
        self._bodies = {u.id: u.body for u in config.external_vision_uavs()}
        self._timeout_s = config.mocap.timeout_s
        self._min_interval_s = RATE_SLACK / config.mocap.relay_hz
        self._relayed_t: dict[int, float] = {u: -math.inf for u in self._bodies}
        """per UAV: the sender's time of the last pose relayed"""
        self._sent_at: dict[int, float] = {u: -math.inf for u in self._bodies}
        self._stale_since: dict[int, float | None] = {u: None for u in self._bodies}
        self._seen: set[int] = set()
        self.relayed: dict[int, int] = {u: 0 for u in self._bodies}
        self.stale_episodes: dict[int, int] = {u: 0 for u in self._bodies}
        self.stale_s: dict[int, float] = {u: 0.0 for u in self._bodies}
        """per UAV: supervisor-clock seconds of the stale episodes that ended"""
        self._now = -math.inf
        self._max_agreeing_m = config.supervisor.uncertainty.max_m
        self._disagreeing: set[int] = set()
        self.max_disagreement_m: dict[int, float] = {u: 0.0 for u in self._bodies}

    def relay(self, now: float) -> None:
        """Take in the source's poses and send each UAV's newest fresh one when due (``now``: supervisor clock, s)."""
        self.source.poll(now)
        self._now = now
        for uav_id, body in self._bodies.items():
            pose = self.source.latest(body)
            fresh = pose is not None and now - pose.arrived <= self._timeout_s
            self._watch(uav_id, body, fresh, pose.arrived if pose is not None else None, now)
            if not fresh or pose.t <= self._relayed_t[uav_id] or now - self._sent_at[uav_id] < self._min_interval_s:
                continue
            self.link.send_odometry(uav_id, pose, now)
            self._relayed_t[uav_id], self._sent_at[uav_id] = pose.t, now
            self.relayed[uav_id] += 1

    def _watch(self, uav_id: int, body: str, fresh: bool, arrived: float | None, now: float) -> None:
        """Log and count the start and end of a stale episode (one with no pose at all is not counted)."""
        if fresh:
            if uav_id not in self._seen:
                self._seen.add(uav_id)
                log.info("UAV %d: motion capture of body %r: first pose", uav_id, body)
            elif self._stale_since[uav_id] is not None:
                self.stale_s[uav_id] += now - self._stale_since[uav_id]
                log.info("UAV %d: motion capture of body %r back after %.2f s", uav_id, body,
                         now - self._stale_since[uav_id])
            self._stale_since[uav_id] = None
            return
        if uav_id not in self._seen:
            return
        if self._stale_since[uav_id] is None:
            self._stale_since[uav_id] = arrived
            self.stale_episodes[uav_id] += 1
            log.warning("UAV %d: motion capture stale: no pose of body %r for %.2f s (mocap.timeout_s %.2f): "
                        "nothing relayed to PX4", uav_id, body, now - arrived, self._timeout_s)

    def disagreement(self, uav_ids: list[int], states: list[VehicleState], now: float) -> tuple[np.ndarray, np.ndarray]:
        """Per UAV of ``uav_ids``: horizontal and total distance (m) between its estimate in ``states``
        and its body's pose, where that pose is fresh at ``now``; 0 for the others."""
        horizontal, total = np.zeros(len(uav_ids)), np.zeros(len(uav_ids))
        for k, (uav_id, state) in enumerate(zip(uav_ids, states)):
            body = self._bodies.get(uav_id)
            pose = self.source.latest(body) if body is not None else None
            if pose is None or state.position is None or now - pose.arrived > self._timeout_s:
                continue
            offset = state.position - pose.position
            horizontal[k], total[k] = math.hypot(offset[0], offset[1]), float(np.linalg.norm(offset))
            self.max_disagreement_m[uav_id] = max(self.max_disagreement_m[uav_id], total[k])
            if total[k] > self._max_agreeing_m and uav_id not in self._disagreeing:
                self._disagreeing.add(uav_id)
                log.warning("UAV %d: PX4's position estimate is %.2f m from motion capture of body %r", uav_id,
                            total[k], body)
            elif total[k] <= self._max_agreeing_m and uav_id in self._disagreeing:
                self._disagreeing.discard(uav_id)
                log.info("UAV %d: PX4's position estimate agrees with motion capture again (%.2f m)", uav_id, total[k])
        return horizontal, total

    def stale_seconds(self, uav_id: int) -> float:
        """Supervisor-clock seconds UAV ``uav_id``'s body has been stale since its first pose, so far."""
        since = self._stale_since[uav_id]
        return self.stale_s[uav_id] + (self._now - since if since is not None else 0.0)

    def counts(self) -> dict[str, object]:
        """The ``mocap`` block of summary.json's ``inputs``."""
        return {"received": self.source.received, "rejected": self.source.rejected,
                "rejected_why": dict(self.source.rejections),
                "relayed": {str(u): n for u, n in self.relayed.items()},
                "stale_episodes": {str(u): n for u, n in self.stale_episodes.items()},
                "stale_s": {str(u): round(self.stale_seconds(u), 3) for u in self._bodies},
                "never_seen": sorted(set(self._bodies) - self._seen),
                "max_disagreement_m": {str(u): round(d, 3) for u, d in self.max_disagreement_m.items()}}
