"""Per-UAV mission: from first heartbeat to landed and disarmed, every transition logged.

Phases (``Phase``)::

    WAIT_LINK -> STREAM -> OFFBOARD -> ARM -> TAKEOFF -> READY -> LANDING -> DISARM -> LANDED
                                                   \\-> RESUME (after stale telemetry) -/
    any -> FAILED (with a reason: a refusal with PX4's result code, or a timeout)
    RESUME -> STREAM (the vehicle is back disarmed on the ground: it restarted; start over)

- STREAM: zero-velocity setpoints for ``stream_before_offboard_s`` before asking for OFFBOARD
  (PX4 wants a live stream before and during OFFBOARD).
- OFFBOARD / ARM / DISARM: one :class:`CommandStep` each: the COMMAND_LONG is sent, its
  COMMAND_ACK awaited for ``command_timeout_s``, resent at most ``command_attempts`` times; the
  step succeeds when the heartbeat shows the requested state (genuine PX4 ACKs DO_SET_MODE
  twice, first ACCEPTED from its MAVLink receiver, then the commander's real answer), or, for
  arm and disarm, whose ACK is the commander's, on ACCEPTED (heartbeats come at 1 Hz only). A
  refusal is reported with PX4's result name. Disarm falls back to the forced disarm (21196)
  when the plain one is refused.
- TAKEOFF: PX4 leaves the ground only for a climb setpoint above 0.3 m/s, and ramps it over
  MPC_TKO_RAMP_T, so a UAV climbs ``takeoff_height_m`` off its carrier at
  ``takeoff_speed_mps`` (moving with the carrier) before the law takes over. A heartbeat that
  shows the vehicle disarmed again before it climbed (PX4 disarms a vehicle it has just landed,
  as after an offboard-loss landing, a moment after it accepted the arm) sends the UAV back to
  ARM, at most ``command_attempts`` times.
- READY hovers and waits for the others: the supervisor switches the CBF law on for every UAV
  at once.
- LANDING ends at touchdown: over the pad, lower than ``landed_height_m`` above it and slower
  than ``landed_speed_mps`` relative to it for ``landed_hold_s`` (or PX4's land detector
  reporting ON_GROUND). A UAV without touchdown ``landing_timeout_s`` after the law took it
  over fails with that reason (and, if its UGV's state was stale for some of that time, for how
  long: it was holding above the pad then), and the supervisor commands it to hold (AUTO.LOITER).
"""
from __future__ import annotations

import enum
import logging
from dataclasses import dataclass
from typing import Callable

import numpy as np

from gcs.config import SupervisorConfig
from gcs.links.base import (CMD_ARM_DISARM, CMD_DO_SET_MODE, FORCE_DISARM, LANDED_STATE_ON_GROUND, CommandAck,
                            VehicleState)

log = logging.getLogger(__name__)


class Phase(enum.Enum):
    WAIT_LINK = "wait_link"
    STREAM = "stream"
    OFFBOARD = "offboard"
    ARM = "arm"
    TAKEOFF = "takeoff"
    READY = "ready"
    LANDING = "landing"
    RESUME = "resume"
    DISARM = "disarm"
    LANDED = "landed"
    FAILED = "failed"


AIRBORNE_PHASES = {Phase.TAKEOFF, Phase.READY, Phase.LANDING, Phase.RESUME, Phase.DISARM}
STREAMING_PHASES = {Phase.STREAM, Phase.OFFBOARD, Phase.ARM, Phase.TAKEOFF, Phase.READY, Phase.LANDING, Phase.RESUME,
                    Phase.DISARM}
#: a disarmed heartbeat counts in TAKEOFF only when it arrived this long after the arm was accepted (s):
#: one sent just before the arm may arrive after its ACK
REARM_GRACE_S = 0.5

SendCommand = Callable[[int, tuple[float, ...]], None]


@dataclass
class CommandStep:
    """One command with bounded retries: send, await the ACK, check the outcome in the heartbeat."""

    name: str
    command: int
    params: tuple[float, ...]
    done: Callable[[VehicleState], bool]
    timeout_s: float
    attempts: int
    accepted_is_done: bool = False
    sent_at: float = -np.inf
    sent: int = 0
    refusal: CommandAck | None = None

    def update(self, state: VehicleState, now: float, send: SendCommand) -> str:
        """``"done"``, ``"waiting"`` or ``"failed"``; sends or resends the command when due."""
        if self.done(state):
            return "done"
        ack = state.ack_since(self.command, self.sent_at) if self.sent else None  # not an earlier step's
        if ack is not None and ack.result == 0 and self.accepted_is_done:
            return "done"
        if ack is not None and ack.result not in (0, 5):
            self.refusal = ack
        if self.sent == 0 or now - self.sent_at >= self.timeout_s:
            if self.sent >= self.attempts:
                return "failed"
            send(self.command, self.params)
            self.sent_at, self.sent = now, self.sent + 1
        return "waiting"

    def failure(self) -> str:
        if self.refusal is not None:
            return f"{self.name} refused: {self.refusal.result_name} ({self.refusal.result})"
        return f"{self.name}: no outcome after {self.sent} attempts of {self.timeout_s:.1f} s"


def offboard_step(cfg: SupervisorConfig) -> CommandStep:
    return CommandStep("OFFBOARD", CMD_DO_SET_MODE, (1.0, 6.0, 0.0, 0.0, 0.0, 0.0, 0.0),
                       lambda s: s.mode == "OFFBOARD", cfg.command_timeout_s, cfg.command_attempts)


def arm_step(cfg: SupervisorConfig) -> CommandStep:
    """Arm; PX4's commander ACKs ARM_DISARM with its final answer, so ACCEPTED is done."""
    return CommandStep("arm", CMD_ARM_DISARM, (1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), lambda s: s.armed,
                       cfg.command_timeout_s, cfg.command_attempts, accepted_is_done=True)


def disarm_step(cfg: SupervisorConfig, force: bool) -> CommandStep:
    """Disarm (forced: 21196); ACCEPTED is done, as for :func:`arm_step`."""
    return CommandStep("forced disarm" if force else "disarm", CMD_ARM_DISARM,
                       (0.0, FORCE_DISARM if force else 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), lambda s: not s.armed,
                       cfg.command_timeout_s, cfg.command_attempts, accepted_is_done=True)


class Mission:
    """The mission of one UAV; :meth:`update` is called once per supervisor tick."""

    def __init__(self, uav_id: int, cfg: SupervisorConfig, send: SendCommand,
                 on_transition: Callable[[int, Phase, Phase, str], None]):
        self.uav_id = uav_id
        self.cfg = cfg
        self._send = send
        self._on_transition = on_transition
        self.phase = Phase.WAIT_LINK
        self.reason = ""
        self.phase_since = 0.0
        self._step: CommandStep | None = None
        self._low_since: float | None = None
        self._takeoff_from: float | None = None
        self._landing_since: float | None = None
        self._rearms = 0
        self._watched_at: float | None = None
        self.pad_stale_s = 0.0  # time in LANDING with its UGV's state stale or gone, s

    def _go(self, phase: Phase, now: float, reason: str = "") -> None:
        before, self.phase, self.phase_since = self.phase, phase, now
        self.reason = reason
        self._on_transition(self.uav_id, before, phase, reason)

    def fail(self, now: float, reason: str) -> None:
        self._go(Phase.FAILED, now, reason)

    def switch_on(self, now: float) -> None:
        """READY -> LANDING: the CBF law takes over."""
        if self.phase is Phase.READY:
            self._landing_since = now
            self._go(Phase.LANDING, now)

    def telemetry_returned(self, now: float) -> None:
        """Fresh telemetry after a stale spell: hold for ``resume_hold_s``, then resume."""
        if self.phase is Phase.LANDING:
            self._go(Phase.RESUME, now, "telemetry returned")

    def update(self, state: VehicleState, now: float, fresh: bool, over_pad: bool, height_above_pad: float,
               relative_speed: float, pad_fresh: bool = True) -> None:
        """Advance the phase machine (see the module docstring); ``pad_fresh``: the UGV's state is usable."""
        if self.phase is Phase.WAIT_LINK:
            if fresh and now - state.heartbeat_time < self.cfg.telemetry_timeout_s * 4:
                self._go(Phase.STREAM, now)
        elif self.phase is Phase.STREAM:
            if now - self.phase_since >= self.cfg.stream_before_offboard_s:
                self._step = offboard_step(self.cfg)
                self._go(Phase.OFFBOARD, now)
        elif self.phase is Phase.OFFBOARD:
            self._run_step(state, now, Phase.ARM, arm_step(self.cfg))
        elif self.phase is Phase.ARM:
            self._run_step(state, now, Phase.TAKEOFF, None)
        elif self.phase is Phase.TAKEOFF:
            if not state.armed and state.heartbeat_time > self.phase_since + REARM_GRACE_S:
                self._rearm(now)
                return
            if self._takeoff_from is None and state.position is not None:
                self._takeoff_from = float(state.position[2])
            if self._takeoff_from is not None and state.position[2] - self._takeoff_from >= self.cfg.takeoff_height_m:
                self._go(Phase.READY, now)
        elif self.phase is Phase.RESUME:
            self._resume(state, now)
        elif self.phase is Phase.LANDING:
            self._watch_landing(state, now, over_pad, height_above_pad, relative_speed, pad_fresh)
        elif self.phase is Phase.DISARM:
            self._run_disarm(state, now)

    def _rearm(self, now: float) -> None:
        """TAKEOFF -> ARM: the vehicle disarmed itself before it climbed."""
        self._rearms += 1
        if self._rearms > self.cfg.command_attempts:
            self.fail(now, f"disarmed by the vehicle before take-off {self._rearms} times")
            return
        self._step, self._takeoff_from = arm_step(self.cfg), None
        self._go(Phase.ARM, now, "disarmed by the vehicle before take-off: arming again")

    def _run_step(self, state: VehicleState, now: float, next_phase: Phase, next_step: CommandStep | None) -> None:
        outcome = self._step.update(state, now, self._send)
        if outcome == "done":
            self._step = next_step
            self._go(next_phase, now)
        elif outcome == "failed":
            self.fail(now, self._step.failure())

    def _resume(self, state: VehicleState, now: float) -> None:
        """Hold (zero velocity); first win OFFBOARD back if PX4's offboard-loss failsafe took it.

        A vehicle that comes back disarmed and on the ground (it restarted, or PX4 landed and
        disarmed it during the outage) starts its mission over from STREAM.
        """
        if not state.armed and state.landed_state == LANDED_STATE_ON_GROUND:
            self._step, self._takeoff_from, self._low_since = None, None, None
            self._go(Phase.STREAM, now, "back disarmed on the ground: starting over")
        elif state.mode != "OFFBOARD":
            if self._step is None or self._step.name != "OFFBOARD":
                self._step = offboard_step(self.cfg)
            if self._step.update(state, now, self._send) == "failed":
                self.fail(now, self._step.failure())
            self.phase_since = now
        elif now - self.phase_since >= self.cfg.resume_hold_s:
            self._step = None
            self._go(Phase.LANDING, now, "resuming")

    def _watch_landing(self, state: VehicleState, now: float, over_pad: bool, height: float, speed: float,
                       pad_fresh: bool) -> None:
        if not pad_fresh and self._watched_at is not None:
            self.pad_stale_s += now - self._watched_at
        self._watched_at = now
        low = over_pad and height < self.cfg.landed_height_m and speed < self.cfg.landed_speed_mps
        if low and self._low_since is None:
            self._low_since = now
        elif not low:
            self._low_since = None
        on_ground = over_pad and state.landed_state == LANDED_STATE_ON_GROUND
        if on_ground or (self._low_since is not None and now - self._low_since >= self.cfg.landed_hold_s):
            self._step = disarm_step(self.cfg, force=False)
            self._go(Phase.DISARM, now, "touchdown")
        elif state.armed and state.mode != "OFFBOARD" and now - state.heartbeat_time < 1.5:
            self.fail(now, f"vehicle left OFFBOARD for {state.mode}")
        elif now - self._landing_since > self.cfg.landing_timeout_s:
            stale = f" (its UGV's state stale for {self.pad_stale_s:.1f} s of it)" if self.pad_stale_s > 0.0 else ""
            self.fail(now, f"no touchdown within landing_timeout_s = {self.cfg.landing_timeout_s:g} s{stale}")

    def _run_disarm(self, state: VehicleState, now: float) -> None:
        outcome = self._step.update(state, now, self._send)
        if outcome == "done":
            self._go(Phase.LANDED, now)
        elif outcome == "failed" or (self._step.refusal is not None and self._step.params[1] != FORCE_DISARM):
            if self._step.params[1] != FORCE_DISARM:
                log.info("UAV %d: %s, forcing", self.uav_id, self._step.failure())
                self._step = disarm_step(self.cfg, force=True)
            else:
                self.fail(now, self._step.failure())
