"""Per-UAV mission: from first heartbeat to landed and disarmed, every transition logged.

Phases (``Phase``)::

    WAIT_LINK -> PREFLIGHT -> STREAM -> OFFBOARD -> ARM -> TAKEOFF -> READY -> LANDING -> DISARM -> LANDED
                                                                  \\-> RESUME (after stale telemetry) -/
    any -> FAILED (with a reason: PX4's refusal, a check pre-flight refused, PX4 taking the vehicle
                   over, or a timeout)
    RESUME -> STREAM (the vehicle is back disarmed on the ground: it restarted; start over)

PX4 judges take-off and landing from its own land detector (thrust, vertical speed), which
knows better than a position estimate that may be tens of centimetres off; the mission trusts it:

- PREFLIGHT: :class:`gcs.supervisor.preflight.Preflight` reads the parameters that decide what
  PX4 does without the supervisor, sets ``px4_params``, waits for PX4's pre-arm checks, a GPS
  fix and a good enough estimate; a refusal fails the UAV with the reason.
- STREAM: zero-velocity setpoints for ``stream_before_offboard_s`` before asking for OFFBOARD
  (PX4 wants a live stream before and during OFFBOARD).
- OFFBOARD / ARM / DISARM: one :class:`CommandStep` each: the COMMAND_LONG is sent, its
  COMMAND_ACK awaited for ``command_timeout_s``, resent at most ``command_attempts`` times; the
  step succeeds when the heartbeat shows the requested state (genuine PX4 ACKs DO_SET_MODE
  twice, first ACCEPTED from its MAVLink receiver, then the commander's real answer), or, for
  arm and disarm, whose ACK is the commander's, on ACCEPTED (heartbeats come at 1 Hz only). A
  refusal is reported with PX4's result name and its newest warning (STATUSTEXT). Disarm falls
  back to the forced disarm (21196) when the plain one is refused.
- TAKEOFF: a climb at ``takeoff_speed_mps`` (moving with the carrier). PX4 spools up, ramps the
  climb over MPC_TKO_RAMP_T and reports IN_AIR; the UAV is READY once PX4 says IN_AIR *and* it
  has climbed ``takeoff_height_m`` (an estimate can drift 0.4 m up on the ground; PX4 reports
  IN_AIR during its ramp, before the vehicle lifts). Not airborne ``takeoff_timeout_s`` after
  arming: disarmed and failed, kept out of the law (an obstacle where it stands). A heartbeat
  that shows the vehicle disarmed again before it climbed (PX4 disarms a vehicle it judges
  landed) sends it back to ARM, at most ``command_attempts`` times.
- READY hovers and waits for the others: the supervisor switches the CBF law on for every UAV
  at once.
- LANDING ends when PX4's land detector reports ON_GROUND: on the pad (within its radius plus
  the UAV's horizontal position uncertainty) that is the touchdown, else the UAV landed off its
  pad and fails. Either way it is then disarmed (DISARM): PX4 disarms a landed vehicle by itself
  after COM_DISARM_LAND, and the supervisor disarms it if PX4 has not a second later.
- A vehicle PX4 takes over while airborne (it left OFFBOARD: a failsafe, a pilot) fails at once
  with PX4's mode and words and gets no setpoint; one PX4 disarmed fails unless it was on its
  pad. A UAV without touchdown ``landing_timeout_s`` after the law took it over fails with that
  reason (and, if its UGV's state was stale for some of that time, for how long) and is
  commanded to hold (AUTO.LOITER). Every failed UAV stays in the law as an obstacle.
"""
from __future__ import annotations

import enum
import logging
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from gcs.config import Config, UavConfig
from gcs.links.base import (CMD_ARM_DISARM, CMD_DO_SET_MODE, FORCE_DISARM, LANDED_STATE_IN_AIR,
                            LANDED_STATE_ON_GROUND, SEVERITY_INFO, CommandAck, VehicleState)
from gcs.supervisor.preflight import Preflight

log = logging.getLogger(__name__)


class Phase(enum.Enum):
    WAIT_LINK = "wait_link"
    PREFLIGHT = "preflight"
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


AIRBORNE_PHASES = {Phase.TAKEOFF, Phase.READY, Phase.LANDING, Phase.RESUME}
STREAMING_PHASES = {Phase.STREAM, Phase.OFFBOARD, Phase.ARM, Phase.TAKEOFF, Phase.READY, Phase.LANDING, Phase.RESUME,
                    Phase.DISARM}
#: the phases in which PX4 flies the vehicle in OFFBOARD on the supervisor's setpoints
OFFBOARD_PHASES = {Phase.TAKEOFF, Phase.READY, Phase.LANDING}
#: a disarmed heartbeat counts in TAKEOFF only when it arrived this long after the arm was accepted (s):
#: one sent just before the arm may arrive after its ACK
REARM_GRACE_S = 0.5
#: heartbeats older than this (s) say nothing about the vehicle's mode or arming now
HEARTBEAT_FRESH_S = 1.5
#: how long after COM_DISARM_LAND the supervisor waits for PX4's own disarm before sending one (s)
OWN_DISARM_GRACE_S = 1.0
#: PX4's COM_DISARM_LAND default (s), when the vehicle did not report it
DEFAULT_DISARM_LAND_S = 2.0
HOLD_MODE_PARAMS = (129.0, 4.0, 3.0, 0.0, 0.0, 0.0, 0.0)  # AUTO.LOITER, as MAVSDK's Offboard.stop()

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
    first_sent_at: float = -np.inf
    sent: int = 0
    refusal: CommandAck | None = None
    said: str | None = None

    def update(self, state: VehicleState, now: float, send: SendCommand) -> str:
        """``"done"``, ``"waiting"`` or ``"failed"``; sends or resends the command when due."""
        if self.done(state):
            return "done"
        ack = state.ack_since(self.command, self.sent_at) if self.sent else None  # not an earlier step's
        if ack is not None and ack.result == 0 and self.accepted_is_done:
            return "done"
        if ack is not None and ack.result not in (0, 5):
            self.refusal = ack
            self.said = state.warning_since(self.first_sent_at) or self.said
        if self.sent == 0 or now - self.sent_at >= self.timeout_s:
            if self.sent >= self.attempts:
                return "failed"
            send(self.command, self.params)
            self.sent_at, self.sent = now, self.sent + 1
            self.first_sent_at = min(self.first_sent_at, now) if self.sent > 1 else now
        return "waiting"

    def failure(self) -> str:
        said = f': "{self.said}"' if self.said else ""
        if self.refusal is not None:
            return f"{self.name} refused: {self.refusal.result_name} ({self.refusal.result}){said}"
        return f"{self.name}: no outcome after {self.sent} attempts of {self.timeout_s:.1f} s"


def offboard_step(cfg) -> CommandStep:
    return CommandStep("OFFBOARD", CMD_DO_SET_MODE, (1.0, 6.0, 0.0, 0.0, 0.0, 0.0, 0.0),
                       lambda s: s.mode == "OFFBOARD", cfg.command_timeout_s, cfg.command_attempts)


def arm_step(cfg) -> CommandStep:
    """Arm; PX4's commander ACKs ARM_DISARM with its final answer, so ACCEPTED is done."""
    return CommandStep("arm", CMD_ARM_DISARM, (1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), lambda s: s.armed,
                       cfg.command_timeout_s, cfg.command_attempts, accepted_is_done=True)


def disarm_step(cfg, force: bool) -> CommandStep:
    """Disarm (forced: 21196); ACCEPTED is done, as for :func:`arm_step`."""
    return CommandStep("forced disarm" if force else "disarm", CMD_ARM_DISARM,
                       (0.0, FORCE_DISARM if force else 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), lambda s: not s.armed,
                       cfg.command_timeout_s, cfg.command_attempts, accepted_is_done=True)


@dataclass(frozen=True)
class PadView:
    """Where a UAV is relative to its pad this tick: horizontal distance (m) and whether that is on
    the pad (within its radius plus the UAV's horizontal position uncertainty)."""

    distance_m: float
    on_pad: bool


class Mission:
    """The mission of one UAV; :meth:`update` is called once per supervisor tick.

    ``send`` sends a COMMAND_LONG to the vehicle; ``link`` is the UAV link (pre-flight reads and
    sets parameters through it).
    """

    def __init__(self, uav: UavConfig, config: Config, send: SendCommand, link,
                 on_transition: Callable[[int, Phase, Phase, str], None]):
        self.uav_id = uav.id
        self.uav = uav
        self.config = config
        self.cfg = config.supervisor
        self._send = send
        self._link = link
        self._on_transition = on_transition
        self.phase = Phase.WAIT_LINK
        self.reason = ""
        self.phase_since = 0.0
        self.warnings: list[str] = []
        self._step: CommandStep | None = None
        self._preflight: Preflight | None = None
        self._takeoff_from: float | None = None
        self._armed_at: float | None = None
        self._landing_since: float | None = None
        self._on_ground_since: float | None = None
        self._failure_after_disarm: str | None = None
        self._rearms = 0
        self._watched_at: float | None = None
        self.pad_stale_s = 0.0  # time in LANDING with its UGV's state stale or gone, s

    def _go(self, phase: Phase, now: float, reason: str = "") -> None:
        before, self.phase, self.phase_since = self.phase, phase, now
        self.reason = reason
        self._on_transition(self.uav_id, before, phase, reason)

    def fail(self, now: float, reason: str, hold: bool = True) -> None:
        """FAILED with ``reason``; an airborne UAV is commanded to hold (AUTO.LOITER) unless ``hold``
        is False (PX4 has it already: its failsafe, or it landed)."""
        airborne = self.phase in AIRBORNE_PHASES
        self._go(Phase.FAILED, now, reason)
        if hold and airborne:
            self._send(CMD_DO_SET_MODE, HOLD_MODE_PARAMS)

    def switch_on(self, now: float) -> None:
        """READY -> LANDING: the CBF law takes over."""
        if self.phase is Phase.READY:
            self._landing_since = now
            self._go(Phase.LANDING, now)

    def telemetry_returned(self, now: float) -> None:
        """Fresh telemetry after a stale spell: hold for ``resume_hold_s``, then resume."""
        if self.phase is Phase.LANDING:
            self._go(Phase.RESUME, now, "telemetry returned")

    def update(self, state: VehicleState, now: float, fresh: bool, pad: PadView, uncertainty_m: float,
               pad_fresh: bool = True) -> None:
        """Advance the phase machine (see the module docstring). ``uncertainty_m``: the UAV's
        position uncertainty (m); ``pad_fresh``: its UGV's state is usable."""
        if self.phase in OFFBOARD_PHASES and self._taken_over(state, now, pad):
            return
        if self.phase is Phase.WAIT_LINK:
            if fresh and now - state.heartbeat_time < self.cfg.telemetry_timeout_s * 4:
                self._preflight = Preflight(self.uav, self.config, started_at=now)
                self._go(Phase.PREFLIGHT, now)
        elif self.phase is Phase.PREFLIGHT:
            report = self._preflight.update(state, now, uncertainty_m, self._link)
            if report is not None and report.refusal is not None:
                self.fail(now, f"pre-flight: {report.refusal}")
            elif report is not None:
                self.warnings = report.warnings
                for warning in report.warnings:
                    log.warning("UAV %d: %s", self.uav_id, warning)
                self._go(Phase.STREAM, now, "; ".join(report.warnings))
        elif self.phase is Phase.STREAM:
            if now - self.phase_since >= self.cfg.stream_before_offboard_s:
                self._step = offboard_step(self.cfg)
                self._go(Phase.OFFBOARD, now)
        elif self.phase is Phase.OFFBOARD:
            self._run_step(state, now, Phase.ARM, arm_step(self.cfg))
        elif self.phase is Phase.ARM:
            self._run_step(state, now, Phase.TAKEOFF, None)
            if self.phase is Phase.TAKEOFF:
                self._armed_at = now
        elif self.phase is Phase.TAKEOFF:
            self._take_off(state, now)
        elif self.phase is Phase.RESUME:
            self._resume(state, now)
        elif self.phase is Phase.LANDING:
            self._watch_landing(state, now, pad, pad_fresh)
        elif self.phase is Phase.DISARM:
            self._run_disarm(state, now)

    # ----------------------------------------------------------------- PX4's own judgement
    def _taken_over(self, state: VehicleState, now: float, pad: PadView) -> bool:
        """PX4 left OFFBOARD or disarmed on its own: report it at once and stop commanding the UAV."""
        if now - state.heartbeat_time >= HEARTBEAT_FRESH_S or state.heartbeat_time < self.phase_since:
            return False
        if state.armed and state.mode != "OFFBOARD":
            said = state.warning_since(self.phase_since - HEARTBEAT_FRESH_S)
            self.fail(now, f"PX4 took it over in {state.mode}" + (f' ("{said}")' if said else ""), hold=False)
            return True
        if not state.armed and self.phase is Phase.LANDING:
            said = state.warning_since(self.phase_since - HEARTBEAT_FRESH_S, SEVERITY_INFO)
            words = f' ("{said}")' if said else ""
            if state.landed_state == LANDED_STATE_ON_GROUND and pad.on_pad:
                self._go(Phase.LANDED, now, f"disarmed by PX4 on its pad{words}")
            else:
                self.fail(now, f"disarmed by PX4 {pad.distance_m:.2f} m from its pad centre, "
                               f"{state.landed_state_name}{words}", hold=False)
            return True
        return False

    # ----------------------------------------------------------------- phases
    def _take_off(self, state: VehicleState, now: float) -> None:
        if not state.armed and state.heartbeat_time > self.phase_since + REARM_GRACE_S:
            self._rearm(now)
            return
        if self._takeoff_from is None and state.position is not None:
            self._takeoff_from = float(state.position[2])
        climbed = -math.inf if self._takeoff_from is None else float(state.position[2]) - self._takeoff_from
        if state.landed_state == LANDED_STATE_IN_AIR and climbed >= self.cfg.takeoff_height_m:
            self._go(Phase.READY, now)
        elif now - self._armed_at > self.cfg.takeoff_timeout_s:
            self._disarm_then_fail(now, f"not airborne within takeoff_timeout_s = {self.cfg.takeoff_timeout_s:g} s "
                                        f"(PX4: {state.landed_state_name}, climbed {max(climbed, 0.0):.2f} m)")

    def _rearm(self, now: float) -> None:
        """TAKEOFF -> ARM: the vehicle disarmed itself before it climbed."""
        self._rearms += 1
        if self._rearms > self.cfg.command_attempts:
            self.fail(now, f"disarmed by the vehicle before take-off {self._rearms} times", hold=False)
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
            self._step, self._takeoff_from = None, None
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

    def _watch_landing(self, state: VehicleState, now: float, pad: PadView, pad_fresh: bool) -> None:
        if not pad_fresh and self._watched_at is not None:
            self.pad_stale_s += now - self._watched_at
        self._watched_at = now
        if state.landed_state == LANDED_STATE_ON_GROUND:
            if pad.on_pad:
                self._step, self._on_ground_since = None, now
                self._go(Phase.DISARM, now, "touchdown (PX4: ON_GROUND)")
            else:
                self._disarm_then_fail(now, f"landed {pad.distance_m:.2f} m from its pad centre (PX4: ON_GROUND)")
        elif now - self._landing_since > self.cfg.landing_timeout_s:
            stale = f" (its UGV's state stale for {self.pad_stale_s:.1f} s of it)" if self.pad_stale_s > 0.0 else ""
            self.fail(now, f"no touchdown within landing_timeout_s = {self.cfg.landing_timeout_s:g} s{stale}")

    def _disarm_then_fail(self, now: float, reason: str) -> None:
        """A UAV on the ground that must not fly on: disarm it, then fail it with ``reason``."""
        self._step, self._on_ground_since, self._failure_after_disarm = None, now, reason
        self._go(Phase.DISARM, now, reason)

    def _run_disarm(self, state: VehicleState, now: float) -> None:
        """Wait for PX4's own disarm after landing, then disarm it (forced if the plain one is refused)."""
        if self._step is None:
            if not state.armed:
                self._finish_disarm(now)
                return
            wait = state.params.get("COM_DISARM_LAND", DEFAULT_DISARM_LAND_S)
            if wait > 0 and now - self._on_ground_since < wait + OWN_DISARM_GRACE_S:
                return
            self._step = disarm_step(self.cfg, force=False)
        outcome = self._step.update(state, now, self._send)
        if outcome == "done":
            self._finish_disarm(now)
        elif outcome == "failed" or (self._step.refusal is not None and self._step.params[1] != FORCE_DISARM):
            if self._step.params[1] != FORCE_DISARM:
                log.info("UAV %d: %s, forcing", self.uav_id, self._step.failure())
                self._step = disarm_step(self.cfg, force=True)
            else:
                self.fail(now, self._step.failure(), hold=False)

    def _finish_disarm(self, now: float) -> None:
        if self._failure_after_disarm is not None:
            self.fail(now, self._failure_after_disarm, hold=False)
        else:
            self._go(Phase.LANDED, now)
