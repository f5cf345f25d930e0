"""PX4's multicopter land detector and take-off handling, as v1.17 runs them.

:class:`LandDetector` follows ``src/modules/land_detector/MulticopterLandDetector.cpp``: three
stages, each a hysteresis that turns true only after its condition held ``LNDMC_TRIG_TIME / 3``
(three times that while the distance to the ground is observable but not valid, as on the
ground), and false at once:

- *ground contact*: armed, low thrust (at most ``MPC_THR_MIN + 0.3 (hover - MPC_THR_MIN)``,
  0.6 with a valid hover-thrust estimate, as in flight), a commanded descent faster than
  ``1.1 LNDMC_Z_VEL_MAX`` (required until landed), no vertical movement (estimated ``|vz|``
  under ``LNDMC_Z_VEL_MAX``, 2.5 times that once landed), no horizontal movement (estimated
  horizontal speed under ``LNDMC_XY_VEL_MAX``);
- *maybe landed*: ground contact, minimum thrust (``MPC_THR_MIN + 0.1 (hover - MPC_THR_MIN)``),
  no free fall (specific force under 2 m/s^2 for 0.3 s), roll and pitch rates under
  ``LNDMC_ROT_MAX``;
- *landed*: maybe landed held once more.

So PX4 judges landing from thrust and its own estimates, never from being at rest: a vehicle
resting on the ground with a gentle descent setpoint (under 0.275 m/s) keeps its thrust up and
is never landed, and one that merely throttles up is in the air at once (``Takeoff detected``)
while it may still stand on the ground. ``in_ground_effect`` is PX4's flag that EKF2 uses to
ignore the barometer's negative innovations (``_get_ground_effect_state``).

:class:`TakeoffHandling` follows ``src/modules/mc_pos_control/Takeoff/Takeoff.cpp`` and the
OFFBOARD part of ``MulticopterPositionControl.cpp``: disarmed -> spool-up (``COM_SPOOLUP_TIME``)
-> ready -> (a climb is wanted) ramp-up of the upward speed limit from ``-g / MPC_Z_VEL_P_ACC``
to the mode's limit over ``MPC_TKO_RAMP_T`` -> flight, and back to ready whenever the land
detector says landed. Before the ramp (and in flight while in ground contact) PX4 replaces the
setpoint by a strong downward acceleration and resets its integrators: the motors idle; until
flight the thrust may go down to zero (``MPC_THR_MIN`` in flight).

Units: SI, local NED velocities (m/s), thrust as PX4's normalized collective thrust (0..1).
"""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass

G = 9.80665
#: free fall: specific force under this (m/s^2) ...
FREEFALL_ACC_MPS2 = 2.0
#: ... for this long (s)
FREEFALL_TRIGGER_S = 0.3
#: ground contact needs a commanded descent of at least this times LNDMC_Z_VEL_MAX
DESCENT_FACTOR = 1.1
#: thresholds widened by this factor once landed
LANDED_WIDENING = 2.5
#: the distance sensor (SIH's downward range finder) reads valid distances above this (m); below,
#: on the ground, the land detector's hysteresis is three times longer
RANGE_VALID_M = 0.1
#: PX4 considers the hover-thrust estimate valid this long (s) after take-off into flight
HOVER_ESTIMATE_AFTER_S = 2.0
#: PX4's position controller left its spool-up 1.05-1.25 s after the arm (COM_SPOOLUP_TIME 1 s): it
#: sees the arming through the commander's control mode, measured on genuine PX4 (s)
ARMING_LATENCY_S = 0.2


class Hysteresis:
    """PX4's ``systemlib::Hysteresis``: follows a requested state after it held for the
    transition's time (``to_true_s`` from false to true, ``to_false_s`` from true to false)."""

    def __init__(self, state: bool, to_true_s: float = 0.0, to_false_s: float = 0.0):
        self.state = state
        self.to_true_s, self.to_false_s = to_true_s, to_false_s
        self._requested = state
        self._since = 0.0

    def update(self, t: float, requested: bool) -> bool:
        """Request ``requested`` at simulated ``t`` (s); returns the (possibly unchanged) state."""
        if requested != self._requested:
            self._requested, self._since = requested, t
        if requested != self.state:
            delay = self.to_true_s if requested else self.to_false_s
            if t - self._since >= delay - 1e-9:
                self.state = requested
        return self.state


@dataclass
class LandInputs:
    """What PX4's land detector reads at one instant.

    ``thrust``: normalized collective thrust setpoint; ``vel``: estimated local NED velocity
    (m/s); ``descent_sp``: the trajectory setpoint's vertical speed (m/s, NED, positive down;
    NaN when not commanded); ``tilt_rate``: norm of the roll and pitch rates (rad/s);
    ``specific_force``: norm of the accelerometer's specific force (m/s^2); ``dist_bottom``:
    the estimated height above the ground (m); ``dist_valid``: the range finder reads a valid
    distance; ``flying_s``: time since the take-off handling reached flight (s, NaN when not).
    """

    armed: bool
    thrust: float
    vel: tuple[float, float, float]
    descent_sp: float
    tilt_rate: float = 0.0
    specific_force: float = G
    dist_bottom: float = 0.0
    dist_valid: bool = False
    ramping: bool = False
    flying_s: float = math.nan


class LandDetector:
    """PX4's MulticopterLandDetector for one vehicle; ``params`` is the live parameter table
    (name -> (value, type)), read on every update."""

    def __init__(self, params: dict[str, tuple[float, int]]):
        self.params = params
        self.ground_contact = Hysteresis(True)
        self.maybe_landed = Hysteresis(True)
        self.landed = Hysteresis(True)
        self.freefall = Hysteresis(False, FREEFALL_TRIGGER_S)
        self.in_ground_effect = False
        self.in_descend = False

    def p(self, name: str) -> float:
        return self.params[name][0]

    def update(self, t: float, x: LandInputs) -> bool:
        """One land-detector cycle at simulated ``t`` (s); returns ``landed``."""
        trig = self.p("LNDMC_TRIG_TIME") / 3.0 * (1.0 if x.dist_valid else 3.0)
        for stage in (self.ground_contact, self.maybe_landed, self.landed):
            stage.to_true_s = trig
        self.freefall.update(t, x.specific_force < FREEFALL_ACC_MPS2)
        self.ground_contact.update(t, self._ground_contact(x))
        self.maybe_landed.update(t, self._maybe_landed(x))
        self.landed.update(t, not x.armed or self.maybe_landed.state)
        below_ground_effect = x.dist_valid and x.dist_bottom < self.p("LNDMC_ALT_GND")
        horizontal = math.hypot(x.vel[0], x.vel[1]) > self.p("LNDMC_XY_VEL_MAX")
        self.in_ground_effect = (self.in_descend and not horizontal) or x.ramping or (
            below_ground_effect and not math.isnan(x.flying_s))
        return self.landed.state

    def _thrust_range(self) -> tuple[float, float]:
        """(hover thrust, MPC_THR_MIN)."""
        return self.p("MPC_THR_HOVER"), self.p("MPC_THR_MIN")

    def _ground_contact(self, x: LandInputs) -> bool:
        z_max = self.p("LNDMC_Z_VEL_MAX")
        vertical_limit = z_max * (LANDED_WIDENING if self.landed.state else 1.0)
        vertical_movement = abs(x.vel[2]) >= vertical_limit
        horizontal_movement = math.hypot(x.vel[0], x.vel[1]) > self.p("LNDMC_XY_VEL_MAX")
        hover, thr_min = self._thrust_range()
        estimate_valid = not math.isnan(x.flying_s) and x.flying_s >= HOVER_ESTIMATE_AFTER_S
        low = x.thrust <= thr_min + (hover - thr_min) * (0.6 if estimate_valid else 0.3)
        self.in_descend = not math.isnan(x.descent_sp) and x.descent_sp >= DESCENT_FACTOR * z_max
        if not self.maybe_landed.state and not self.landed.state:
            low = low and self.in_descend
        return not x.armed or (low and not horizontal_movement and not vertical_movement)

    def _maybe_landed(self, x: LandInputs) -> bool:
        hover, thr_min = self._thrust_range()
        minimum = x.thrust <= thr_min + (hover - thr_min) * 0.1
        rate_limit = math.radians(self.p("LNDMC_ROT_MAX")) * (LANDED_WIDENING if self.landed.state else 1.0)
        return not x.armed or (minimum and not self.freefall.state and x.tilt_rate <= rate_limit
                               and self.ground_contact.state)


class TakeoffState(enum.IntEnum):
    """``takeoff_status.takeoff_state`` without PX4's offset of one."""

    DISARMED = 0
    SPOOLUP = 1
    READY = 2
    RAMPUP = 3
    FLIGHT = 4


class TakeoffHandling:
    """PX4's TakeoffHandling for one vehicle (see the module docstring)."""

    def __init__(self):
        self.state = TakeoffState.DISARMED
        self.progress = 0.0
        self._t_armed = math.nan
        self._t_flight = math.nan

    def update(self, t: float, armed: bool, landed: bool, want_takeoff: bool, spoolup_s: float) -> None:
        """Advance the state at simulated ``t`` (s) (PX4's ``updateTakeoffState``)."""
        if not armed:
            self.state, self._t_armed, self._t_flight = TakeoffState.DISARMED, math.nan, math.nan
            return
        if self.state == TakeoffState.DISARMED:
            self.state, self._t_armed = TakeoffState.SPOOLUP, t
        if self.state == TakeoffState.SPOOLUP and t - self._t_armed >= spoolup_s + ARMING_LATENCY_S:
            self.state = TakeoffState.READY
        if self.state == TakeoffState.READY and want_takeoff:
            self.state, self.progress = TakeoffState.RAMPUP, 0.0
        if self.state == TakeoffState.RAMPUP and self.progress >= 1.0:
            self.state, self._t_flight = TakeoffState.FLIGHT, t
        if self.state == TakeoffState.FLIGHT and landed:
            self.state, self._t_flight = TakeoffState.READY, math.nan

    def up_limit(self, dt: float, speed_up: float, vz_init: float, ramp_s: float) -> float:
        """The upward speed limit (m/s; negative pushes down) after ``dt`` s: ``vz_init`` before the
        ramp, then ramped to ``speed_up`` over ``ramp_s`` (PX4's ``updateRamp``)."""
        if self.state < TakeoffState.RAMPUP:
            return vz_init
        if self.state == TakeoffState.RAMPUP:
            self.progress = self.progress + dt / ramp_s if ramp_s > dt else 1.0
            if self.progress < 1.0:
                return vz_init + self.progress * (speed_up - vz_init)
        return speed_up

    def flying_s(self, t: float) -> float:
        """Time since flight began (s), NaN when not in flight."""
        return t - self._t_flight if self.state == TakeoffState.FLIGHT else math.nan

    @property
    def idle(self) -> bool:
        """Before the ramp: PX4 commands no thrust and resets its integrators."""
        return self.state < TakeoffState.RAMPUP
