"""The supervisor's control tick: links -> snapshot -> ``gcs.control`` -> one setpoint per UAV.

:class:`Supervisor` is driven by its caller, one :meth:`Supervisor.tick` per control period on
a monotonic clock (``gcs.supervisor.main`` runs it live; tests drive it with the mock link). A
tick:

1. takes in everything the links received: what :meth:`Supervisor.idle_until` already read and
   decoded between the ticks, and what is still waiting; UAV telemetry is stamped with the
   tick's time, UGV states with their arrival time;
2. builds the snapshot: every UAV's last position and velocity; every pad extrapolated to the
   tick with its velocity. Data older than its timeout is stale and never used as fresh:

   - a UAV with stale telemetry stays in the QP as an obstacle at its last position, its radius
     grown by ``sigma`` times the age, with no command; when its telemetry returns it holds
     (zero velocity, OFFBOARD regained if PX4's failsafe took it) for ``resume_hold_s``, then
     resumes;
   - with ``latency_margin`` (the default) a UAV's collision radius is grown by
     ``min(|v|, sigma) * round_trip``, at most ``latency_margin_max_m``: its measured speed
     times the largest recent link round trip (:attr:`~gcs.links.base.VehicleState.round_trip_s`).
     The law takes the state as current and the command as acting at once; over the round trip
     the UAV moves on at about its speed (its velocity loop's lag, modelled by the order-2
     barrier, keeps it from changing much), so each UAV may be that far from where the law
     believes it is. The cap keeps a link that stalls (a round trip of seconds) from growing
     the radii until no command is feasible: such a link is the stale-telemetry failsafe's job;
   - the nominal command tracks a point ``approach_height_m`` above each UAV's pad until the UAV is
     in its touchdown zone, then the pad itself;
   - a UAV that has come to rest in its final descent (:mod:`gcs.supervisor.contact`) tracks its
     pad's motion from where it rests instead of the pad's centre;
   - a UAV whose UGV state is stale, or whose UGV's liveliness token is gone, stops descending:
     its landing row is dropped and it tracks a point ``hold_height_m`` above the pad's last
     known position until fresh state returns;
3. runs the filter;
4. sends the setpoints (zero before switch-on and while holding) through the setpoint guard
   (:mod:`gcs.supervisor.guard`): a setpoint that is not finite, leaves the box or breaks a row
   its filter status promises goes out as zero velocity, counted in
   :attr:`SupervisorStats.unsafe_setpoints_blocked`;
5. then, off the latency path: lets the UAV link send its periodic traffic and log the setpoints
   (:meth:`~gcs.links.base.UavLink.after_setpoints`), relays motion capture to the
   ``external_vision`` UAVs (:mod:`gcs.supervisor.mocap_relay`; also at each take-in between
   ticks), counts the filter's fallbacks, records the tick
   (``ticks.csv``, ``snapshots.jsonl``), advances every UAV's mission
   (:mod:`gcs.supervisor.mission`), flushes every log (:meth:`RunRecorder.flush`) and, when
   the loop drives the garbage collector (:mod:`gcs.supervisor.garbage`), collects.

Per tick, :class:`SupervisorStats` keeps how long the polls took (``poll_seconds``), the way
from the polls to the last setpoint (``tick_seconds``; ``filter_seconds`` is the filter's part)
and the rest (``after_seconds``), on the ``perf_counter`` clock.

The CBF law switches on for all UAVs together once every one is armed in OFFBOARD; ``t = 0``
of ``ticks.csv`` and the snapshots is that moment.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from gcs.config import Config
from gcs.control.filter import SafetyFilter
from gcs.control.snapshot import Command, Snapshot
from gcs.links.base import CMD_DO_SET_MODE, SEVERITY_WARNING, UavLink, UgvSource
from gcs.supervisor.contact import GroundContact
from gcs.supervisor.garbage import TickGarbage
from gcs.supervisor.guard import SetpointGuard
from gcs.supervisor.mocap_relay import MocapRelay
from gcs.supervisor.mission import AIRBORNE_PHASES, HOLD_MODE_PARAMS, STREAMING_PHASES, Mission, PadView, Phase
from gcs.supervisor.stale import stale_reach
from gcs.supervisor.uncertainty import floors, position_uncertainty

log = logging.getLogger(__name__)

_ZERO3 = np.zeros(3)
TAKE_IN_LEADS_S = (0.002, 0.0003)
"""Between ticks, telemetry is taken in this long (wall clock, s) before the next tick, at each lead.

A vehicle's stream bursts arrive on its own clock: a burst that lands in the last lead before a
tick is on the tick's latency path. The first read takes the period's traffic, the second,
cheap one shrinks that window to 0.3 ms."""


@dataclass
class SupervisorStats:
    """What the supervisor counts over a run."""

    ticks: int = 0
    law_ticks: int = 0
    not_ok_ticks: int = 0
    max_violation: float = 0.0
    min_separation_m: float = np.inf
    fallback_ticks: dict[str, int] = field(default_factory=dict)
    unsafe_setpoints_blocked: int = 0
    max_latency_margin_m: float = 0.0
    poll_seconds: list[float] = field(default_factory=list)
    """per tick: both link polls (s)"""
    tick_seconds: list[float] = field(default_factory=list)
    """per tick: from after the polls to the last setpoint handed to the link (s)"""
    after_seconds: list[float] = field(default_factory=list)
    """per tick: after the last setpoint: counting, recording, missions, log flush, garbage collection (s)"""
    filter_seconds: list[float] = field(default_factory=list)
    """per tick with the law on: ``filter.step`` (s, part of ``tick_seconds``)"""
    solve_seconds: list[float] = field(default_factory=list)

    def qp(self, solver: str, order: int) -> dict:
        """The ``qp`` block of summary.json."""
        solves = np.array(self.solve_seconds) * 1e6
        return {"ticks": self.law_ticks, "not_ok": self.not_ok_ticks,
                "median_solve_us": float(np.median(solves)) if solves.size else None,
                "max_violation": self.max_violation, "fallback_ticks": dict(self.fallback_ticks),
                "solver": solver, "order": order, "max_latency_margin_m": self.max_latency_margin_m}


class Supervisor:
    """Lands every UAV of ``config`` through ``uavs`` with UGV states from ``ugvs``."""

    def __init__(self, config: Config, uavs: UavLink, ugvs: UgvSource, recorder=None,
                 garbage: TickGarbage | None = None, mocap: MocapRelay | None = None):
        self.config = config
        self.mocap = mocap
        self.garbage = garbage
        self.cfg = config.supervisor
        self.uavs = uavs
        self.ugvs = ugvs
        self.recorder = recorder
        self.filter = SafetyFilter.from_config(config)
        self.guard = SetpointGuard(config.control, self.filter.gains)
        self.uav_ids = [u.id for u in config.uavs]
        self.target_ugv = [u.target_ugv for u in config.uavs]
        self.radius = np.array([u.radius_m for u in config.uavs])
        pads = {g.id: g for g in config.ugvs}
        self.pad_radius = np.array([pads[u.target_ugv].pad_radius_m for u in config.uavs])
        self._pairs = np.triu_indices(len(self.uav_ids), 1)
        self._hold_offset = np.array([0.0, 0.0, self.cfg.hold_height_m])
        self._approach_offset = np.array([0.0, 0.0, self.cfg.approach_height_m])
        self.missions = [Mission(u, config, self._sender(u.id), uavs, self._transition) for u in config.uavs]
        self._uncertainty_floor = floors(config)
        self.uncertainty = np.full(len(self.uav_ids), self.cfg.uncertainty.max_m)
        self.horizontal_uncertainty = self.uncertainty.copy()
        self._last_setpoint = np.zeros((len(self.uav_ids), 3))
        self._statustexts_seen = [0.0] * len(self.uav_ids)
        self.switch_on_time: float | None = None
        self.in_touchdown = np.zeros(len(self.uav_ids), dtype=bool)
        self.contact = GroundContact(len(self.uav_ids))
        self._was_fresh = np.zeros(len(self.uav_ids), dtype=bool)
        self._started_at: float | None = None
        self.stats = SupervisorStats()
        self.last_command: Command | None = None
        self.events: list[tuple[float, int, str, str, str]] = []
        self.touchdowns: dict[int, tuple[float, float] | None] = {u: None for u in self.uav_ids}
        self._now = 0.0

    # ----------------------------------------------------------------- helpers
    def _sender(self, uav_id: int):
        return lambda command, params: self.uavs.send_command(uav_id, command, params, self._now)

    def _transition(self, uav_id: int, before: Phase, after: Phase, reason: str) -> None:
        self.events.append((self._now, uav_id, before.value, after.value, reason))
        log.log(logging.WARNING if after is Phase.FAILED else logging.INFO, "UAV %d: %s -> %s %s", uav_id,
                before.value, after.value, reason)
        if self.recorder is not None:
            self.recorder.event(self._now, uav_id, before.value, after.value, reason)

    @property
    def done(self) -> bool:
        """Every UAV landed and disarmed, or failed."""
        return all(m.phase in (Phase.LANDED, Phase.FAILED) for m in self.missions)

    @property
    def all_landed(self) -> bool:
        return all(m.phase is Phase.LANDED for m in self.missions)

    # ----------------------------------------------------------------- the tick
    def tick(self, now: float) -> Command | None:
        """One control period at supervisor-clock time ``now`` (s); returns the filter's command."""
        started = time.perf_counter()
        self._now = now
        self._started_at = now if self._started_at is None else self._started_at
        self.uavs.poll(now)
        self.ugvs.poll(now)
        polled = time.perf_counter()
        states = [self.uavs.state(u) for u in self.uav_ids]
        fresh = np.array([s.position is not None and s.position_age(now) < self.cfg.telemetry_timeout_s
                          for s in states])
        self.horizontal_uncertainty, self.uncertainty = position_uncertainty(
            states, self._uncertainty_floor, self.cfg.uncertainty.scale, self.cfg.uncertainty.max_m)
        if self.mocap is not None:  # an estimate that far from motion capture is at least that uncertain
            horizontal, total = self.mocap.disagreement(self.uav_ids, states, now)
            np.maximum(self.horizontal_uncertainty, horizontal, out=self.horizontal_uncertainty)
            np.maximum(self.uncertainty, total, out=self.uncertainty)
        command = snapshot = None
        velocity = np.zeros((len(states), 3))
        pads = self._pads(now)
        if self.switch_on_time is not None:
            snapshot = self._snapshot(now, states, fresh, pads)
            step_started = time.perf_counter()
            command = self.filter.step(snapshot)
            self.stats.filter_seconds.append(time.perf_counter() - step_started)
            self.in_touchdown = command.in_touchdown_zone.copy()
            velocity = np.where(snapshot.controlled[:, None], command.velocity, 0.0)
        velocity = self._send_setpoints(now, velocity, snapshot, command)
        sent = time.perf_counter()
        self.uavs.after_setpoints(now)
        if self.mocap is not None:
            self.mocap.relay(now)
        if command is not None:
            self._count(command, snapshot)
            if self.recorder is not None:
                self.recorder.tick(snapshot, command, velocity, self.uncertainty)
        self._advance_missions(now, states, fresh, pads)
        self._take_statustexts(states)
        if self.recorder is not None:
            self.recorder.flush()
        if self.garbage is not None:
            self.garbage.collect()
        self.stats.ticks += 1
        self.last_command = command
        self.stats.poll_seconds.append(polled - started)
        self.stats.tick_seconds.append(sent - polled)
        self.stats.after_seconds.append(time.perf_counter() - sent)
        return command

    def idle_until(self, t: float, clock: Callable[[], float], speed: float = 1.0) -> None:
        """Between ticks: return at supervisor-clock time ``t`` (s), having taken the telemetry in
        at each of :data:`TAKE_IN_LEADS_S` before it.

        ``clock`` is the supervisor clock (s), running ``speed`` times faster than the wall clock.
        The UAV link reads and decodes what arrived so far (:meth:`~gcs.links.base.UavLink.wait`;
        the next tick's poll stamps it) and the UGV source takes in its states: first everything
        since the last tick, then the little that came during the last 2 ms, so the tick's polls
        find only the last 0.3 ms of traffic. Two reads a period, not one per datagram: every
        wake-up costs CPU.
        """
        delay = (t - clock()) / speed
        for lead in TAKE_IN_LEADS_S:
            if delay > lead:
                self.uavs.wait(delay - lead)
                self.ugvs.poll(clock())
                if self.mocap is not None:
                    self.mocap.relay(clock())
                delay = (t - clock()) / speed
        if delay > 0:
            time.sleep(delay)

    def _pads(self, now: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pad positions and velocities extrapolated to ``now``, and which are fresh and alive.

        A pad never heard from is at the origin, not fresh; a stale one stays where it was last
        seen, with zero velocity.
        """
        observations = [self.ugvs.latest(ugv_id) for ugv_id in self.target_ugv]
        position = np.array([_ZERO3 if obs is None else obs.position for obs in observations])
        velocity = np.array([_ZERO3 if obs is None else obs.velocity for obs in observations])
        age = now - np.array([-np.inf if obs is None else obs.time for obs in observations])
        alive = [self.ugvs.alive(ugv_id) for ugv_id in self.target_ugv]
        fresh = (age < self.cfg.ugv_timeout_s) & np.array(alive)
        fresh_age = np.where(fresh, age, 0.0)[:, None]
        return position + velocity * fresh_age, np.where(fresh[:, None], velocity, 0.0), fresh

    def _snapshot(self, now: float, states, fresh: np.ndarray,
                  pads: tuple[np.ndarray, np.ndarray, np.ndarray]) -> Snapshot:
        pad_position, pad_velocity, pad_fresh = pads
        flying = np.array([m.phase in (Phase.LANDING, Phase.DISARM) for m in self.missions])
        position = np.array([s.position for s in states], dtype=float)
        measured = np.array([s.velocity for s in states], dtype=float)
        age = np.array([s.position_age(now) for s in states])
        velocity = np.where(fresh[:, None], measured, 0.0)
        sigma = self.config.control.sigma_mps
        reach = np.array([stale_reach(s, self._last_setpoint[k]) for k, s in enumerate(states)])
        grown = np.where(fresh, self._latency_margin(states, measured), np.minimum(sigma * age, reach))
        radius = self.radius + self.uncertainty + grown
        resting = self.contact.update(now, self.in_touchdown & flying & fresh, velocity[:, 2] - pad_velocity[:, 2],
                                      np.hypot(*(position[:, :2] - pad_position[:, :2]).T))
        approach = np.where(self.in_touchdown[:, None], pad_position, pad_position + self._approach_offset)
        approach[resting, :2] = position[resting, :2]
        target_position = np.where(pad_fresh[:, None], approach, pad_position + self._hold_offset)
        target_velocity = np.where(pad_fresh[:, None], pad_velocity, 0.0)
        return Snapshot(
            t=now - self.switch_on_time, position=position, velocity=velocity, pad_position=pad_position,
            pad_velocity=pad_velocity, pad_acceleration=np.zeros_like(pad_position), radius=radius,
            controlled=flying & fresh, landing=pad_fresh, target_position=target_position,
            target_velocity=target_velocity, touchdown=self.in_touchdown & flying,
        )

    def _latency_margin(self, states, measured_velocity: np.ndarray) -> np.ndarray:
        """Per UAV: ``min(|v|, sigma) * round_trip`` (m), capped, with ``latency_margin``; else zeros."""
        if not self.cfg.latency_margin:
            return np.zeros(len(states))
        round_trip = np.array([s.round_trip_s for s in states])
        speed = np.minimum(np.linalg.norm(measured_velocity, axis=1), self.config.control.sigma_mps)
        margin = np.minimum(speed * round_trip, self.cfg.latency_margin_max_m)
        self.stats.max_latency_margin_m = max(self.stats.max_latency_margin_m, float(margin.max(initial=0.0)))
        return margin

    def _count(self, command: Command, snapshot: Snapshot) -> None:
        self.stats.law_ticks += 1
        self.stats.solve_seconds.append(command.solve_time_s)
        self.stats.max_violation = max(self.stats.max_violation, command.max_violation)
        fallbacks = command.fallbacks(snapshot.controlled)
        self.stats.not_ok_ticks += int(bool(fallbacks))
        for name in fallbacks:
            self.stats.fallback_ticks[name] = self.stats.fallback_ticks.get(name, 0) + 1
        p = snapshot.position
        if p.shape[0] > 1:
            i, j = self._pairs
            self.stats.min_separation_m = min(self.stats.min_separation_m,
                                              float(np.min(np.linalg.norm(p[i] - p[j], axis=1))))

    def _send_setpoints(self, now: float, velocity: np.ndarray, snapshot: Snapshot | None,
                        command: Command | None) -> np.ndarray:
        """One setpoint to every streaming UAV: the law's ``velocity`` (N, 3), or the climb while
        taking off, each through the guard; returns ``velocity`` as sent (blocked ones zero).

        ``velocity`` is already zero for every UAV the law does not command (not landing or
        disarming, stale, or before switch-on); ``snapshot`` and ``command`` are the law's tick
        (None before switch-on).
        """
        streaming = [k for k, m in enumerate(self.missions) if m.phase in STREAMING_PHASES]
        if not streaming:
            return velocity
        setpoints = velocity.copy()
        for k in streaming:
            if self.missions[k].phase is Phase.TAKEOFF:
                setpoints[k] = self._carrier_velocity(k) + np.array([0.0, 0.0, self.cfg.takeoff_speed_mps])
        unsafe = self.guard.outside_box(setpoints)
        if command is not None:
            unsafe |= self.guard.breaks_promise(setpoints, snapshot, command)
        for k in streaming:
            if unsafe[k]:
                self.stats.unsafe_setpoints_blocked += 1
                log.error("UAV %d: setpoint %s blocked (non-finite, outside the box or breaking a row of status %s)",
                          self.uav_ids[k], setpoints[k], "none" if command is None else command.status_names()[k])
                setpoints[k] = 0.0
            self.uavs.send_velocity(self.uav_ids[k], setpoints[k], 0.0, now)
            self._last_setpoint[k] = setpoints[k]
        return np.where(unsafe[:, None], 0.0, velocity)

    def _carrier_velocity(self, k: int) -> np.ndarray:
        """Horizontal velocity of the UGV UAV ``k`` starts on (zero if unknown or stale)."""
        carrier = self.config.uavs[k].start_on_ugv
        obs = self.ugvs.latest(carrier) if carrier is not None else None
        if obs is None or self._now - obs.time >= self.cfg.ugv_timeout_s:
            return np.zeros(3)
        return np.array([obs.velocity[0], obs.velocity[1], 0.0])

    def _advance_missions(self, now: float, states, fresh: np.ndarray,
                          pads: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
        pad_position, _, pad_fresh = pads
        distance = self._pad_distance(states, pad_position)
        rested = self.contact.in_contact & np.isfinite(self.contact.distance_at_contact)
        distance = np.where(rested, self.contact.distance_at_contact, distance)  # where it came to rest on the pad
        on_pad = (distance <= self.pad_radius + self.horizontal_uncertainty).tolist()
        distance, uncertainty = distance.tolist(), self.uncertainty.tolist()
        is_fresh, was_fresh, is_pad_fresh = fresh.tolist(), self._was_fresh.tolist(), pad_fresh.tolist()
        for k, (mission, state) in enumerate(zip(self.missions, states)):
            if is_fresh[k] and not was_fresh[k] and self.switch_on_time is not None:
                mission.telemetry_returned(now)
            before = mission.phase
            mission.update(state, now, is_fresh[k], PadView(distance[k], on_pad[k]), uncertainty[k], is_pad_fresh[k])
            touched = mission.phase is Phase.LANDED or (mission.phase is Phase.DISARM and on_pad[k])
            if before is Phase.LANDING and touched and self.switch_on_time is not None:
                self.touchdowns[self.uav_ids[k]] = (now - self.switch_on_time, distance[k])
        self._was_fresh = fresh
        self._maybe_switch_on(now)

    def _take_statustexts(self, states) -> None:
        """Log what each vehicle said since the last tick (PX4's reasons for what it does; the tlog
        keeps every STATUSTEXT too)."""
        for k, state in enumerate(states):
            for when, severity, text in state.statustexts:
                if when > self._statustexts_seen[k]:
                    log.log(logging.WARNING if severity <= SEVERITY_WARNING else logging.INFO, "UAV %d says: %s",
                            self.uav_ids[k], text)
            if state.statustexts:
                self._statustexts_seen[k] = max(self._statustexts_seen[k], state.statustexts[-1][0])

    @staticmethod
    def _pad_distance(states, pad_position: np.ndarray) -> np.ndarray:
        """Per UAV: horizontal distance to its pad's centre (m, world ENU); infinite with no position yet."""
        distance = np.full(len(states), np.inf)
        known = [k for k, state in enumerate(states) if state.position is not None]
        if known:
            offset = np.array([states[k].position for k in known]) - pad_position[known]
            distance[known] = np.hypot(offset[:, 0], offset[:, 1])
        return distance

    def _maybe_switch_on(self, now: float) -> None:
        """The law switches on once every UAV is READY; a UAV that is READY later (it started over
        after its vehicle restarted) joins at once."""
        if self.switch_on_time is not None:
            for mission in self.missions:
                mission.switch_on(now)
            return
        waiting = [m for m in self.missions if m.phase is not Phase.FAILED]
        if waiting and all(m.phase is Phase.READY for m in waiting):
            self.switch_on_time = now
            log.info("all UAVs armed in OFFBOARD: CBF law on")
            for mission in waiting:
                mission.switch_on(now)
        elif now - self._started_at > self.cfg.start_timeout_s:
            for mission in waiting:
                if mission.phase is not Phase.READY:
                    mission.fail(now, f"not armed in OFFBOARD within start_timeout_s = {self.cfg.start_timeout_s} s")

    def close(self, plots: bool = True) -> dict | None:
        """Close the recorder (summary.json, plots); returns the summary."""
        if self.recorder is None:
            return None
        qp = self.stats.qp(self.filter.backend.name, self.filter.gains.order)
        return self.recorder.close(self.touchdowns, self.stats.min_separation_m, qp, inputs=self.input_counts(),
                                   plots=plots)

    def input_counts(self) -> dict[str, object]:
        """The ``inputs`` block of summary.json: what the links dropped or rejected, what was blocked."""
        counts = {"uav_dropped": {str(u): self.uavs.state(u).dropped for u in self.uav_ids},
                  "ugv_received": self.ugvs.received, "ugv_rejected": self.ugvs.rejected,
                  "ugv_rejected_why": dict(self.ugvs.rejections), "setpoints_blocked": self.stats.unsafe_setpoints_blocked,
                  "setpoints_refused_by_link": self.uavs.setpoints_refused}
        if self.mocap is not None:
            counts["mocap"] = self.mocap.counts()
        return counts

    def hold_airborne(self) -> list[int]:
        """Command every airborne UAV to hold (AUTO.LOITER); returns their ids."""
        held = []
        for uav_id, mission in zip(self.uav_ids, self.missions):
            if mission.phase in AIRBORNE_PHASES:
                self.uavs.send_command(uav_id, CMD_DO_SET_MODE, HOLD_MODE_PARAMS, self._now)
                held.append(uav_id)
        return held
