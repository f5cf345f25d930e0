"""PX4's commander as seen over MAVLink: modes, arming, failsafes, land detector, take-off ramp.

One :class:`Px4Commander` per simulated UAV. It is pure: no I/O, no clock of its own; every
call takes the simulated time ``t`` (s). Frames: this module works in the vehicle's local
NED frame (x north, y east, z down, metres, origin at the vehicle's boot position, as PX4's
EKF origin); yaw is NED (0 north, positive clockwise, rad).

What it reproduces, from a genuine PX4 v1.17 SITL (``shared/reference/px4-sih-profile.json``):

- HEARTBEAT ``base_mode``/``custom_mode``/``system_status``: boot AUTO.LOITER 29/3; OFFBOARD
  sets STABILIZE only once some offboard setpoint was seen; disarmed with failing pre-arm
  checks (OFFBOARD without a setpoint stream) reports status 0; armed 4, failsafe 5.
- DO_SET_MODE answered twice (ACCEPTED from the MAVLink receiver, then the commander's
  result); mode changes always allowed while disarmed; OFFBOARD when armed only while the
  last setpoint is younger than COM_OF_LOSS_T (PX4's OffboardChecks), else
  TEMPORARILY_REJECTED with "Switching to Offboard is currently not available".
- Offboard loss: COM_OF_LOSS_T (+ PX4's ~0.085 s latency) after the last setpoint,
  "Failsafe activated" and, in the air, COM_OBL_RC_ACT's mode (AUTO.LOITER for Hold, AUTO.LAND
  for Land, else AUTO.RTL, as PX4 without RC), AUTO.LAND on the ground; status 5 until the user
  picks a mode again.
- Take-off and landing are PX4's (:mod:`sim_bridge.land_detector`): COM_SPOOLUP_TIME of idle
  after arming, then the ramp of the upward speed limit over MPC_TKO_RAMP_T once a climb is
  wanted; the land detector judges from the thrust setpoint and the *estimated* velocity, so
  IN_AIR comes as soon as the thrust rises (the vehicle may still stand on the ground) and
  ON_GROUND only after a commanded descent with low thrust; COM_DISARM_LAND later "Disarmed by
  landing", and a temporary mode (LAND, TAKEOFF, RTL) gives way to the mode from before it.
  COM_DISARM_PRFLT after arming without take-off: auto disarm.

The commander sees what PX4 sees: the estimate (:class:`VehicleState`), never the truth.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from sim_bridge.land_detector import LandDetector, LandInputs, TakeoffHandling, TakeoffState

NAN = float("nan")
G = 9.80665

# MAVLink enums used here (common.xml)
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
MAV_STATE_UNINIT, MAV_STATE_STANDBY, MAV_STATE_ACTIVE, MAV_STATE_CRITICAL = 0, 3, 4, 5
FLAG_CUSTOM, FLAG_AUTO, FLAG_GUIDED, FLAG_STABILIZE, FLAG_ARMED = 1, 4, 8, 16, 128
LANDED_ON_GROUND, LANDED_IN_AIR, LANDED_TAKEOFF, LANDED_LANDING = 1, 2, 3, 4
SEV_CRITICAL, SEV_INFO = 2, 6

#: how long after COM_OF_LOSS_T the offboard-loss failsafe fires (s): genuine PX4 said
#: "Failsafe activated" 1.03..1.10 s after the last setpoint (commander and failsafe latency)
FAILSAFE_LATENCY_S = 0.085
#: a climb setpoint faster than this (m/s) asks an AUTO mode to take off (FlightTask::_checkTakeoff)
AUTO_TAKEOFF_CLIMB_MPS = 0.3
#: horizontal distance (m) to home at which RTL starts to land
RTL_ARRIVED_M = 0.5
#: take-off is done when this close (m) to the take-off altitude
TAKEOFF_REACHED_M = 0.15


class Mode(IntEnum):
    """PX4 ``custom_mode`` words, ``(sub << 24) | (main << 16)``."""

    MANUAL = 1 << 16
    ALTCTL = 2 << 16
    POSCTL = 3 << 16
    AUTO_READY = (1 << 24) | (4 << 16)
    AUTO_TAKEOFF = (2 << 24) | (4 << 16)
    AUTO_LOITER = (3 << 24) | (4 << 16)
    AUTO_MISSION = (4 << 24) | (4 << 16)
    AUTO_RTL = (5 << 24) | (4 << 16)
    AUTO_LAND = (6 << 24) | (4 << 16)
    AUTO_PRECLAND = (9 << 24) | (4 << 16)
    ACRO = 5 << 16
    OFFBOARD = 6 << 16
    STABILIZED = 7 << 16


#: modes this simulator flies; the others are refused as PX4 without RC refuses them
FLOWN = {Mode.AUTO_TAKEOFF, Mode.AUTO_LOITER, Mode.AUTO_RTL, Mode.AUTO_LAND, Mode.OFFBOARD}
#: PX4's names in "Switching to X is currently not available"
MODE_LABEL = {Mode.MANUAL: "Manual", Mode.ALTCTL: "Altitude", Mode.POSCTL: "Position",
              Mode.AUTO_READY: "Ready", Mode.AUTO_TAKEOFF: "Takeoff", Mode.AUTO_LOITER: "Hold",
              Mode.AUTO_MISSION: "Mission", Mode.AUTO_RTL: "Return", Mode.AUTO_LAND: "Land",
              Mode.AUTO_PRECLAND: "Precision Land", Mode.ACRO: "Acro", Mode.OFFBOARD: "Offboard",
              Mode.STABILIZED: "Stabilized"}
#: COM_OBL_RC_ACT -> the mode PX4's offboard-loss failsafe enters in the air (Land 4, Hold 5);
#: the others (Position, Altitude, Manual need a pilot: with no RC PX4 returns) end in AUTO.RTL
OFFBOARD_LOSS_MODE = {4: Mode.AUTO_LAND, 5: Mode.AUTO_LOITER}
#: modes PX4 leaves again after landing and disarming (its "temporary" user intentions)
TEMPORARY = {Mode.AUTO_TAKEOFF, Mode.AUTO_LAND, Mode.AUTO_RTL}

PARAM_INT32, PARAM_REAL32 = 6, 9


def default_params(system_id: int) -> dict[str, tuple[float, int]]:
    """PX4 defaults (v1.17, as read from a genuine SITL) of the parameters this simulator
    serves: name -> (value, MAV_PARAM_TYPE). The commander reads those it uses on every call."""
    real = {
        "COM_OF_LOSS_T": 1.0, "MPC_XY_VEL_MAX": 12.0, "MPC_Z_VEL_MAX_UP": 3.0, "MPC_Z_VEL_MAX_DN": 1.5,
        "MPC_XY_VEL_P_ACC": 1.8, "MPC_XY_VEL_I_ACC": 0.4, "MPC_XY_VEL_D_ACC": 0.2,
        "MPC_Z_VEL_P_ACC": 4.0, "MPC_Z_VEL_I_ACC": 2.0, "MPC_TILTMAX_AIR": 45.0, "MPC_ACC_HOR": 3.0,
        "MPC_LAND_SPEED": 0.7, "MPC_LAND_CRWL": 0.3, "MPC_LAND_ALT3": 1.0, "MPC_THR_HOVER": 0.5,
        "MPC_XY_CRUISE": 5.0, "MPC_XY_P": 0.95, "MPC_Z_P": 1.0, "MPC_Z_V_AUTO_UP": 3.0,
        "MPC_Z_V_AUTO_DN": 1.5, "MPC_TKO_SPEED": 1.5, "MPC_TKO_RAMP_T": 3.0, "COM_SPOOLUP_TIME": 1.0,
        "COM_FAIL_ACT_T": 5.0, "COM_DISARM_LAND": 2.0, "COM_DISARM_PRFLT": 10.0,
        "MPC_THR_MIN": 0.12, "MPC_THR_MAX": 1.0, "LNDMC_Z_VEL_MAX": 0.25, "LNDMC_XY_VEL_MAX": 1.5,
        "LNDMC_ROT_MAX": 20.0, "LNDMC_TRIG_TIME": 1.0, "LNDMC_ALT_GND": 2.0,
        "MIS_TAKEOFF_ALT": 2.5, "RTL_RETURN_ALT": 30.0, "RTL_DESCEND_ALT": 10.0, "RTL_CONE_ANG": 45.0,
    }
    integer = {
        "COM_OBL_RC_ACT": 0, "NAV_RCL_ACT": 2, "COM_RCL_EXCEPT": 0, "NAV_DLL_ACT": 0,
        "COM_DL_LOSS_T": 10, "COM_RC_IN_MODE": 1, "MAV_SYS_ID": system_id, "MAV_TYPE": 2,
    }
    params = {k: (float(v), PARAM_REAL32) for k, v in real.items()}
    params.update({k: (float(v), PARAM_INT32) for k, v in integer.items()})
    return dict(sorted(params.items()))


@dataclass
class OffboardSetpoint:
    """One valid SET_POSITION_TARGET_LOCAL_NED in local NED (NaN: axis not commanded).

    ``pos`` m, ``vel`` m/s, ``yaw`` rad, ``yaw_rate`` rad/s, received at simulated ``t``.
    """

    t: float
    pos: tuple[float, float, float]
    vel: tuple[float, float, float]
    yaw: float = NAN
    yaw_rate: float = NAN


@dataclass
class VehicleState:
    """What PX4's commander and land detector see of the vehicle at one instant (SI units).

    ``pos``, ``vel``: the *estimated* local NED position (m) and velocity (m/s); ``yaw`` rad NED;
    ``thrust``: the normalized collective thrust setpoint the velocity loop gave last;
    ``tilt_rate``: norm of the roll and pitch rates (rad/s); ``specific_force``: norm of the
    accelerometer's specific force (m/s^2); ``clearance``: the estimated height above the
    surface below (m); ``range_valid``: the range finder reads a valid distance (it does not on
    the ground).
    """

    pos: tuple[float, float, float]
    vel: tuple[float, float, float]
    yaw: float
    thrust: float = 0.0
    tilt_rate: float = 0.0
    specific_force: float = G
    clearance: float = 0.0
    range_valid: bool = False


@dataclass
class Guidance:
    """The commander's output for the flight stack: a local NED velocity setpoint (m/s), a
    yaw setpoint (rad NED), whether the motors run (``armed``), whether PX4 commands no thrust
    and holds its integrators (``idle``: before the take-off ramp, or in flight with ground
    contact) and whether it flies (``flying``: thrust at least MPC_THR_MIN)."""

    vel: tuple[float, float, float]
    yaw: float
    armed: bool
    idle: bool = False
    flying: bool = True


@dataclass
class _Rtl:
    phase: str = "return"  # return -> land
    alt_z: float = 0.0     # NED z of the return altitude (m)


@dataclass
class Px4Commander:
    """PX4's mode, arming, failsafe, take-off and land-detector logic for one vehicle.

    ``params`` is the live parameter table (name -> (value, type)), shared with the MAVLink
    parameter protocol so that a PARAM_SET takes effect. ``home_amsl_m`` is the AMSL height
    (m) of the local origin, for RTL's messages.
    """

    params: dict[str, tuple[float, int]]
    t_boot: float
    home_amsl_m: float = 0.0
    mode: Mode = Mode.AUTO_LOITER
    armed: bool = False
    failsafe: bool = False
    landed: bool = True
    home: tuple[float, float, float] = (0.0, 0.0, 0.0)
    setpoint: OffboardSetpoint | None = None
    statustexts: list[tuple[int, str]] = field(default_factory=list)
    _t_armed: float = NAN
    _t_landed: float = NAN
    _took_off: bool = False
    _t_prev: float = NAN
    _dt: float = 0.0
    _ever_setpoint: bool = False
    _mode_after_disarm: Mode | None = None
    _hold: tuple[float, float, float] | None = None
    _hold_yaw: float = NAN
    _yaw_sp: float = NAN
    _takeoff_z: float = NAN
    _rtl: _Rtl = field(default_factory=_Rtl)
    _state: VehicleState | None = None
    _trajectory_vz: float = NAN

    def __post_init__(self):
        self.land_detector = LandDetector(self.params)
        self.takeoff_handling = TakeoffHandling()

    # ------------------------------------------------------------------ parameters
    def p(self, name: str) -> float:
        """The current value of parameter ``name``."""
        return self.params[name][0]

    # ------------------------------------------------------------------ heartbeat
    @property
    def base_mode(self) -> int:
        """HEARTBEAT.base_mode as PX4 derives it from its control-mode flags."""
        base = FLAG_CUSTOM | (FLAG_ARMED if self.armed else 0)
        if self.mode & 0xFF0000 == 4 << 16:
            base |= FLAG_AUTO | FLAG_GUIDED | FLAG_STABILIZE
        elif self.mode == Mode.OFFBOARD:
            base |= FLAG_STABILIZE if self._ever_setpoint else 0
        return base

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT.custom_mode (PX4 main/sub mode word)."""
        return int(self.mode)

    def system_status(self, t: float) -> int:
        """HEARTBEAT.system_status: ACTIVE/CRITICAL armed, STANDBY or UNINIT (pre-arm fails)."""
        if self.armed:
            return MAV_STATE_CRITICAL if self.failsafe else MAV_STATE_ACTIVE
        return MAV_STATE_STANDBY if self._prearm_ok(t) else MAV_STATE_UNINIT

    @property
    def landed_state(self) -> int:
        """EXTENDED_SYS_STATE.landed_state (MAV_LANDED_STATE)."""
        if self.landed:
            return LANDED_ON_GROUND
        if self.mode == Mode.AUTO_LAND or (self.mode == Mode.AUTO_RTL and self._rtl.phase == "land"):
            return LANDED_LANDING
        if self.mode == Mode.AUTO_TAKEOFF:
            return LANDED_TAKEOFF
        return LANDED_IN_AIR

    def pop_statustexts(self) -> list[tuple[int, str]]:
        """STATUSTEXTs (severity, text) produced since the last call."""
        out, self.statustexts = self.statustexts, []
        return out

    def _say(self, severity: int, text: str) -> None:
        self.statustexts.append((severity, text + "\t"))

    # ------------------------------------------------------------------ offboard signal
    def on_setpoint(self, sp: OffboardSetpoint) -> None:
        """A valid setpoint arrived: proof of life in any mode, executed only in OFFBOARD."""
        self.setpoint = sp
        self._ever_setpoint = True

    def _signal_lost(self, t: float) -> bool:
        """PX4's OffboardChecks: the signal is there while the last setpoint is younger than
        COM_OF_LOSS_T (so a stream must run faster than 1 / COM_OF_LOSS_T; PX4 asks for > 2 Hz)."""
        sp = self.setpoint
        return sp is None or t - sp.t > self.p("COM_OF_LOSS_T")

    def _prearm_ok(self, t: float) -> bool:
        return self.mode in FLOWN and not (self.mode == Mode.OFFBOARD and self._signal_lost(t))

    # ------------------------------------------------------------------ commands
    def set_mode(self, t: float, custom_mode: int) -> int:
        """The commander's result for a mode change to ``custom_mode`` (DO_SET_MODE or SET_MODE)."""
        try:
            target = Mode(custom_mode)
        except ValueError:
            return DENIED
        if target == self.mode and not self.failsafe:
            return ACCEPTED
        if target not in FLOWN or (self.armed and not self._can_run(t, target)):
            self._say(SEV_CRITICAL, f"Switching to {MODE_LABEL[target]} is currently not available")
            return TEMPORARILY_REJECTED
        self._enter(t, target)
        return ACCEPTED

    def _can_run(self, t: float, target: Mode) -> bool:
        return target != Mode.OFFBOARD or not self._signal_lost(t)

    def arm(self, t: float, force: bool = False) -> int:
        """MAV_CMD_COMPONENT_ARM_DISARM param1 = 1."""
        if self.armed:
            return ACCEPTED
        if not force and not self._prearm_ok(t):
            reason = "offboard signal lost" if self.mode == Mode.OFFBOARD else f"{MODE_LABEL[self.mode]} mode not available"
            self._say(SEV_CRITICAL, f"Arming denied: {reason}")
            return TEMPORARILY_REJECTED
        self.armed = True
        self._t_armed = t
        self._took_off = False
        if self._state is not None:
            self.home = self._state.pos
        self._say(SEV_INFO, "Armed by external command")
        return ACCEPTED

    def disarm(self, t: float, force: bool = False) -> int:
        """MAV_CMD_COMPONENT_ARM_DISARM param1 = 0 (``force``: param2 = 21196, even in the air)."""
        if not self.armed:
            return ACCEPTED
        if not force and not self.landed:
            self._say(SEV_CRITICAL, "Disarming denied: not landed")
            return TEMPORARILY_REJECTED
        self._disarm("Disarmed by external command")
        return ACCEPTED

    def land(self, t: float) -> int:
        """MAV_CMD_NAV_LAND: land at the current position."""
        if self.mode != Mode.AUTO_LAND:
            self._enter(t, Mode.AUTO_LAND)
            self._say(SEV_INFO, "Landing at current position")
        return ACCEPTED

    def takeoff(self, t: float, altitude_amsl_m: float = NAN) -> int:
        """MAV_CMD_NAV_TAKEOFF: climb to ``altitude_amsl_m`` (NaN: MIS_TAKEOFF_ALT above here)."""
        pos = self._state.pos if self._state is not None else self.home
        if math.isfinite(altitude_amsl_m):
            z = -(altitude_amsl_m - self.home_amsl_m)
        else:
            z = pos[2] - self.p("MIS_TAKEOFF_ALT")
        self._enter(t, Mode.AUTO_TAKEOFF)
        self._takeoff_z = min(z, pos[2] - 0.5)
        return ACCEPTED

    def return_to_launch(self, t: float) -> int:
        """MAV_CMD_NAV_RETURN_TO_LAUNCH."""
        self._enter(t, Mode.AUTO_RTL)
        return ACCEPTED

    def hold(self, t: float) -> int:
        """MAV_CMD_NAV_LOITER_UNLIM or DO_SET_MODE AUTO.LOITER."""
        self._enter(t, Mode.AUTO_LOITER)
        return ACCEPTED

    def _enter(self, t: float, target: Mode) -> None:
        previous = self.mode
        self.failsafe = False
        if target in TEMPORARY and previous not in TEMPORARY:
            self._mode_after_disarm = previous
        elif target not in TEMPORARY:
            self._mode_after_disarm = None
        self.mode = target
        state = self._state
        here = state.pos if state is not None else self.home
        self._hold, self._hold_yaw = here, state.yaw if state is not None else 0.0
        if target == Mode.AUTO_TAKEOFF:
            self._takeoff_z = here[2] - self.p("MIS_TAKEOFF_ALT")
        elif target == Mode.AUTO_RTL:
            self._start_rtl(here)

    def _start_rtl(self, here: tuple[float, float, float]) -> None:
        dist = math.hypot(here[0] - self.home[0], here[1] - self.home[1])
        cone = dist * math.tan(math.radians(self.p("RTL_CONE_ANG")))
        above = self.home[2] - here[2]
        return_alt = max(above, min(self.p("RTL_RETURN_ALT"), cone, self.p("RTL_DESCEND_ALT")))
        self._rtl = _Rtl("return", self.home[2] - return_alt)
        self._say(SEV_INFO, f"RTL: start return at {self.home_amsl_m - self.home[2] + return_alt:.0f} m "
                            f"({return_alt:.0f} m above destination)")

    def _disarm(self, text: str) -> None:
        self.armed = False
        self.failsafe = False
        self._say(SEV_INFO, text)
        if self._mode_after_disarm is not None:
            self.mode, self._mode_after_disarm = self._mode_after_disarm, None

    # ------------------------------------------------------------------ periodic update
    def update(self, t: float, state: VehicleState) -> Guidance:
        """Advance the commander to simulated time ``t`` and return what to fly."""
        dt = 0.0 if math.isnan(self._t_prev) else max(0.0, t - self._t_prev)
        self._t_prev, self._dt = t, dt
        self._state = state
        if self._hold is None:
            self._hold, self._hold_yaw = state.pos, state.yaw
        self._failsafe_checks(t, state)
        wanted = self._guidance(t, state)
        self._trajectory_vz = self._trajectory_descent(wanted)
        takeoff = self.takeoff_handling
        takeoff.update(t, self.armed, self.landed, self._want_takeoff(t, state, wanted), self.p("COM_SPOOLUP_TIME"))
        up = takeoff.up_limit(dt, self._speed_up(), -G / self.p("MPC_Z_VEL_P_ACC"), self.p("MPC_TKO_RAMP_T"))
        self._land(t, state)
        self._auto_disarm(t)
        return self._finish(wanted, up)

    def _failsafe_checks(self, t: float, state: VehicleState) -> None:
        if self.armed and self.mode == Mode.OFFBOARD and self._signal_lost(t - FAILSAFE_LATENCY_S):
            self._say(SEV_CRITICAL, "Failsafe activated")
            self._enter(t, Mode.AUTO_LAND if self.landed else OFFBOARD_LOSS_MODE.get(int(self.p("COM_OBL_RC_ACT")),
                                                                                     Mode.AUTO_RTL))
            self.failsafe = True

    def _guidance(self, t: float, state: VehicleState) -> Guidance:
        """The mode's velocity setpoint before the take-off limits (local NED, m/s)."""
        pos = state.pos
        hold = self._hold or pos
        xy_p, z_p = self.p("MPC_XY_P"), self.p("MPC_Z_P")
        if not self.armed:
            return Guidance((0.0, 0.0, 0.0), self._hold_yaw, False)
        if self.mode == Mode.OFFBOARD and self.setpoint is not None:
            return self._offboard(t, state)
        if self.mode == Mode.AUTO_TAKEOFF:
            vz = _clip(z_p * (self._takeoff_z - pos[2]), -self.p("MPC_TKO_SPEED"), self.p("MPC_Z_V_AUTO_DN"))
            if abs(pos[2] - self._takeoff_z) < TAKEOFF_REACHED_M and not self.landed:
                self._enter(t, Mode.AUTO_LOITER)
                self._hold = (hold[0], hold[1], self._takeoff_z)
            return Guidance((xy_p * (hold[0] - pos[0]), xy_p * (hold[1] - pos[1]), vz), self._hold_yaw, True)
        if self.mode == Mode.AUTO_LAND or (self.mode == Mode.AUTO_RTL and self._rtl.phase == "land"):
            return Guidance((xy_p * (hold[0] - pos[0]), xy_p * (hold[1] - pos[1]), self._land_speed(state)),
                            self._hold_yaw, True)
        if self.mode == Mode.AUTO_RTL:
            home = self.home
            dx, dy = home[0] - pos[0], home[1] - pos[1]
            if math.hypot(dx, dy) < RTL_ARRIVED_M:
                self._rtl.phase = "land"
                self._hold = (home[0], home[1], pos[2])
                self._say(SEV_INFO, "RTL: land at destination")
            vz = _clip(z_p * (self._rtl.alt_z - pos[2]), -self.p("MPC_Z_V_AUTO_UP"), self.p("MPC_Z_V_AUTO_DN"))
            return Guidance(_limit_xy(xy_p * dx, xy_p * dy, vz, self.p("MPC_XY_CRUISE")), self._hold_yaw, True)
        # AUTO.LOITER, and OFFBOARD before any setpoint: hold where the mode started
        if self.landed:
            return Guidance((0.0, 0.0, 0.0), self._hold_yaw, True)
        vz = _clip(z_p * (hold[2] - pos[2]), -self.p("MPC_Z_V_AUTO_UP"), self.p("MPC_Z_V_AUTO_DN"))
        return Guidance((xy_p * (hold[0] - pos[0]), xy_p * (hold[1] - pos[1]), vz), self._hold_yaw, True)

    def _offboard(self, t: float, state: VehicleState) -> Guidance:
        sp = self.setpoint
        assert sp is not None
        xy_p, z_p = self.p("MPC_XY_P"), self.p("MPC_Z_P")
        gains = (xy_p, xy_p, z_p)
        vel = []
        for axis in range(3):
            v = 0.0 if math.isnan(sp.vel[axis]) else sp.vel[axis]
            if not math.isnan(sp.pos[axis]):
                v += gains[axis] * (sp.pos[axis] - state.pos[axis])
            vel.append(v)
        if not math.isnan(sp.yaw):
            self._yaw_sp = sp.yaw
        elif not math.isnan(sp.yaw_rate):
            base = state.yaw if math.isnan(self._yaw_sp) else self._yaw_sp
            self._yaw_sp = _wrap(base + sp.yaw_rate * self._dt)
        elif math.isnan(self._yaw_sp):
            self._yaw_sp = state.yaw
        vx, vy, vz = _limit_xy(vel[0], vel[1], vel[2], self.p("MPC_XY_VEL_MAX"))
        vz = _clip(vz, -self.p("MPC_Z_VEL_MAX_UP"), self.p("MPC_Z_VEL_MAX_DN"))
        return Guidance((vx, vy, vz), self._yaw_sp, True)

    def _land_speed(self, state: VehicleState) -> float:
        if state.clearance < self.p("MPC_LAND_ALT3"):
            return self.p("MPC_LAND_CRWL")
        return self.p("MPC_LAND_SPEED")

    def _want_takeoff(self, t: float, state: VehicleState, wanted: Guidance) -> bool:
        """Does the mode ask for a climb (PX4: OFFBOARD any upward setpoint younger than 1 s, the AUTO
        flight tasks a climb faster than 0.3 m/s; never AUTO.LAND)?"""
        if not self.armed or self.mode == Mode.AUTO_LAND:
            return False
        if self.mode == Mode.OFFBOARD:
            sp = self.setpoint
            if sp is None or t - sp.t >= 1.0:
                return False
            return sp.vel[2] < 0.0 or sp.pos[2] < state.pos[2]  # NaN compares false
        return -wanted.vel[2] > AUTO_TAKEOFF_CLIMB_MPS

    def _speed_up(self) -> float:
        """The mode's upward speed limit (m/s) that the take-off ramp leads to."""
        if self.mode == Mode.OFFBOARD:
            return self.p("MPC_Z_VEL_MAX_UP")
        if self.mode == Mode.AUTO_TAKEOFF:
            return self.p("MPC_TKO_SPEED")
        return self.p("MPC_Z_V_AUTO_UP")

    def _trajectory_descent(self, wanted: Guidance) -> float:
        """The vertical speed of PX4's trajectory setpoint (m/s NED, NaN when the mode commands none)."""
        if not self.armed:
            return NAN
        if self.mode == Mode.OFFBOARD and self.setpoint is not None:
            return self.setpoint.vel[2]
        return wanted.vel[2]

    def _land(self, t: float, state: VehicleState) -> None:
        """Run the land detector on what PX4 sees; announce take-off and landing."""
        takeoff = self.takeoff_handling
        inputs = LandInputs(self.armed, state.thrust, state.vel, self._trajectory_vz, state.tilt_rate,
                            state.specific_force, state.clearance, state.range_valid,
                            takeoff.state == TakeoffState.RAMPUP, takeoff.flying_s(t))
        landed = self.land_detector.update(t, inputs)
        if landed == self.landed:
            return
        self.landed = landed
        if landed:
            self._t_landed = t
            if self.armed:
                self._say(SEV_INFO, "Landing detected")
            if self.mode == Mode.AUTO_TAKEOFF:
                self._takeoff_z = NAN
        else:
            self._took_off = self.armed
            if self.armed:
                self._say(SEV_INFO, "Takeoff detected")

    def _auto_disarm(self, t: float) -> None:
        if not self.armed or not self.landed:
            return
        if self._took_off and t - self._t_landed >= self.p("COM_DISARM_LAND"):
            self._disarm("Disarmed by landing")
        elif not self._took_off and t - self._t_armed >= self.p("COM_DISARM_PRFLT") > 0.0:
            self._disarm("Disarmed by auto preflight disarming")

    def _finish(self, g: Guidance, up: float) -> Guidance:
        """The setpoint PX4's position controller flies: the upward speed limited to ``up`` (m/s; the
        take-off ramp's), and no thrust while idle (before the ramp, or in flight with ground contact)."""
        if not self.armed:
            return Guidance((0.0, 0.0, 0.0), g.yaw, False, idle=True, flying=False)
        takeoff = self.takeoff_handling
        flying = takeoff.state == TakeoffState.FLIGHT
        idle = takeoff.idle or (flying and self.land_detector.ground_contact.state)
        vx, vy, vz = (0.0, 0.0, g.vel[2]) if idle else g.vel
        return Guidance((vx, vy, max(vz, -up)), g.yaw, True, idle=idle, flying=flying)


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def _limit_xy(vx: float, vy: float, vz: float, vmax: float) -> tuple[float, float, float]:
    speed = math.hypot(vx, vy)
    if speed > vmax > 0.0:
        scale = vmax / speed
        return vx * scale, vy * scale, vz
    return vx, vy, vz


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


class Px4VelocityResponse:
    """Shapes velocity setpoints so that the simulated PX4 PID loop trails like genuine PX4.

    Genuine PX4 (SIH) answers a horizontal velocity step with a fast first-order rise to about
    0.8 of the command (tau ~0.45 s after ~0.2 s) and then creeps towards the rest for many
    seconds (its weak integrator against drag); vertical steps overshoot less than a plain PID.
    The simulator's velocity PID on the Pelican has PX4's tau and delay but reaches the full
    command at once, so each axis gets ``f * v + (1 - f) * lowpass(v, tau)`` with
    (f, tau) = ``horizontal`` for x, y and ``vertical`` for z. DC gain stays 1, so position
    holds converge. Fitted with the probe's own step analysis (``px4_profile.analyse_step``)
    against ``px4-sih-profile.json``. Arrays (N, 3) with z vertical (ENU or NED).
    """

    def __init__(self, count: int, horizontal: tuple[float, float] = (0.7, 10.0),
                 vertical: tuple[float, float] = (0.9, 1.0)):
        self.fraction = np.array([horizontal[0], horizontal[0], vertical[0]])
        self.tau_s = np.array([horizontal[1], horizontal[1], vertical[1]])
        self._slow = np.zeros((count, 3))
        self._slow_fraction = 1.0 - self.fraction
        self._dt = math.nan

    def reset(self, mask) -> None:
        """Forget the slow part of the vehicles in ``mask`` (N,) bool (on arming and disarming)."""
        self._slow[mask] = 0.0

    def apply(self, velocity, dt: float):
        """The setpoints (N, 3) to fly for commanded ``velocity`` (N, 3), m/s, after ``dt`` s."""
        if dt != self._dt:
            self._dt, self._gain = dt, np.minimum(1.0, dt / self.tau_s)
        slow = self._slow
        change = velocity - slow
        change *= self._gain
        slow += change
        shaped = self.fraction * velocity
        shaped += self._slow_fraction * slow
        return shaped
