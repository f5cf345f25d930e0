"""An in-memory fleet for unit tests of the supervisor: no sockets, no threads.

:class:`MockFleet` is both a :class:`~gcs.links.base.UavLink` and a
:class:`~gcs.links.base.UgvSource`. Each UAV follows its velocity setpoint through a
first-order lag ``v' = (u - v) / tau`` per axis (world ENU; by default the config's
``tau_s``, the model the lag-aware law assumes; ``tau_s`` sets another) and obeys a small subset
of PX4's rules, enough to exercise the mission machine:

- parameters: PX4's defaults of the ones pre-flight reads (:data:`PX4_DEFAULTS`), readable and
  settable; pre-arm checks pass, a 3D GPS fix, estimator accuracies ``accuracy_m``;
- DO_SET_MODE OFFBOARD is ACCEPTED on the ground or with a setpoint stream (newest setpoint
  younger than 0.5 s), else TEMPORARILY_REJECTED; arming is accepted; a plain disarm in the air
  is DENIED, the forced one (21196) accepted;
- after COM_OF_LOSS_T without setpoints in OFFBOARD in the air, PX4's offboard-loss failsafe:
  COM_OBL_RC_ACT Hold (5) hovers in AUTO.LOITER, Land (4) descends in AUTO.LAND, anything else
  hovers in AUTO.RTL, with "Failsafe activated";
- a UAV rests where it stands (its start pad, or the ground) until armed in OFFBOARD with a climb
  setpoint faster than :data:`TAKEOFF_CLIMB_MPS`; a UAV that reaches a pad's surface is carried by
  it, one that reaches the ground stops there;
- PX4's land detector: ON_GROUND once a UAV that flew rests on a surface while commanded down at
  least 0.9 MPC_LAND_SPEED for :data:`LAND_DETECT_S`, then "Disarmed by landing" COM_DISARM_LAND
  later; IN_AIR from the lift-off until then.

UGVs move at constant velocity or along their sinusoids.

Faults for failsafe tests: :meth:`pause_telemetry` (UAV positions stop arriving),
:meth:`pause_ugv` (UGV states stop arriving), :meth:`drop_ugv_token` (liveliness lost),
:meth:`refuse` (a command is answered with a given result code), :meth:`keep_on_ground` (the
vehicle does not lift off, as PX4 at a too gentle climb), ``estimate_offset`` (N, 3: added to the
reported positions, an estimate error, m) and :meth:`say` (a STATUSTEXT from the vehicle).
"""
from __future__ import annotations

import time

import numpy as np

from gcs.config import Config
from gcs.control.filter import uav_tau
from gcs.links.base import (CMD_ARM_DISARM, CMD_DO_SET_MODE, FORCE_DISARM, LANDED_STATE_IN_AIR,
                            LANDED_STATE_ON_GROUND, CommandAck, UgvObservation, VehicleState)

OFFBOARD, LOITER, RTL, LAND = 0x00060000, 0x03040000, 0x05040000, 0x06040000
#: PX4 v1.17's defaults of the parameters the supervisor reads
PX4_DEFAULTS = {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 0.0, "COM_DISARM_LAND": 2.0, "MPC_XY_VEL_MAX": 12.0,
                "MPC_Z_VEL_MAX_UP": 3.0, "MPC_Z_VEL_MAX_DN": 1.5, "MPC_LAND_SPEED": 0.7, "MPC_ACC_HOR": 3.0}
#: PX4 leaves the ground for a climb setpoint faster than this (m/s)
TAKEOFF_CLIMB_MPS = 0.3
#: resting while commanded down this long (s) -> ON_GROUND (PX4: three stages of LNDMC_TRIG_TIME / 3)
LAND_DETECT_S = 1.0
SEVERITY_CRITICAL, SEVERITY_INFO = 2, 6
STEP_S = 0.005


class MockFleet:
    """Simulated UAVs and UGVs of ``config`` behind the link interfaces (see the module docstring)."""

    def __init__(self, config: Config, tau_s: float | None = None, start_time: float = 0.0,
                 params: dict[str, float] | None = None, accuracy_m: tuple[float, float] = (0.02, 0.02)):
        self.config = config
        self.tau = uav_tau(config) if tau_s is None else np.full((len(config.uavs), 3), tau_s)
        ugv_index = config.ugv_index()
        self.ugv_ids = [g.id for g in config.ugvs]
        self.ugv_position = np.array([g.start for g in config.ugvs], dtype=float)
        self._motions = [g.motion for g in config.ugvs]
        self.ugv_velocity = self._ugv_velocities(start_time)
        self.pad_radius = np.array([g.pad_radius_m for g in config.ugvs])
        self.uav_ids = [u.id for u in config.uavs]
        n = len(self.uav_ids)
        start = [ugv_index[u.start_on_ugv] if u.start_on_ugv is not None else -1 for u in config.uavs]
        self.position = np.array([self.ugv_position[s] if s >= 0 else u.start for s, u in zip(start, config.uavs)],
                                 dtype=float)
        self.velocity = np.zeros_like(self.position)
        self.carrier = np.array(start)
        self.grounded = self.carrier < 0
        self.flew = np.zeros(n, dtype=bool)
        self.landed = np.zeros(n, dtype=bool)
        self._descending_since = np.full(n, np.nan)
        self._landed_at = np.full(n, np.nan)
        self.setpoint = np.zeros_like(self.position)
        self.setpoint_time = np.full(n, -np.inf)
        self.armed = np.zeros(n, dtype=bool)
        self.custom_mode = np.full(n, LOITER)
        self.time = start_time
        self.params = [dict(PX4_DEFAULTS, **(params or {})) for _ in range(n)]
        self._states = {u.id: VehicleState(uav_id=u.id, system_id=u.id) for u in config.uavs}
        for state in self._states.values():
            state.prearm_ok, state.gps_fix_type = True, 3
            state.horizontal_accuracy_m, state.vertical_accuracy_m = accuracy_m
        self._said: list[tuple[int, int, str]] = []
        self._telemetry_paused: set[int] = set()
        self._ugv_paused: set[int] = set()
        self._ugv_gone: set[int] = set()
        self._refusals: dict[tuple[int, int], int] = {}
        self._latest_ugv: dict[int, UgvObservation] = {}
        self.commands: list[tuple[float, int, int, tuple[float, ...]]] = []
        self.odometry: list[tuple[float, int, object]] = []
        """``(now, uav_id, pose)`` of every motion-capture pose relayed to the UAVs"""
        self.received = self.rejected = 0  # UGV states (the mock never rejects one)
        self.rejections: dict[str, int] = {}
        self.setpoints_sent = 0
        self.setpoints_sent_to = np.zeros(n, dtype=int)
        self.estimate_offset = np.zeros((n, 3))
        self._kept_down = np.zeros(n, dtype=bool)

    # ----------------------------------------------------------------- faults
    def pause_telemetry(self, uav_id: int, paused: bool = True) -> None:
        (self._telemetry_paused.add if paused else self._telemetry_paused.discard)(uav_id)

    def pause_ugv(self, ugv_id: int, paused: bool = True) -> None:
        (self._ugv_paused.add if paused else self._ugv_paused.discard)(ugv_id)

    def drop_ugv_token(self, ugv_id: int, gone: bool = True) -> None:
        (self._ugv_gone.add if gone else self._ugv_gone.discard)(ugv_id)

    def keep_on_ground(self, uav_id: int, kept: bool = True) -> None:
        """The vehicle spools up but does not leave the ground (PX4 at a too gentle climb setpoint)."""
        self._kept_down[self.uav_ids.index(uav_id)] = kept

    def say(self, uav_id: int, severity: int, text: str) -> None:
        """A STATUSTEXT from the vehicle, delivered at the next poll."""
        self._say(self.uav_ids.index(uav_id), severity, text)

    def refuse(self, uav_id: int, command: int, result: int, forced_too: bool = True) -> None:
        """Answer ``command`` from now on with ``result`` (e.g. 1 TEMPORARILY_REJECTED).

        With ``forced_too=False`` a forced disarm (param2 = 21196) is still executed.
        """
        self._refusals[(uav_id, command)] = (result, forced_too)

    # ----------------------------------------------------------------- physics
    def _ugv_velocities(self, t: float) -> np.ndarray:
        """UGV velocities at mock time ``t``: constant or per-axis sinusoid motions (m/s, ENU)."""
        out = np.zeros((len(self._motions), 3))
        for k, motion in enumerate(self._motions):
            if motion.kind == "constant":
                out[k] = motion.velocity
            elif motion.kind == "sinusoid":
                out[k] = np.array(motion.c) + np.array(motion.a) * np.cos(np.array(motion.w) * t + np.array(motion.phi))
            else:
                raise ValueError("MockFleet moves UGVs at constant velocity or along sinusoids only")
        return out

    def _advance(self, now: float) -> None:
        steps = max(0, int(np.ceil((now - self.time) / STEP_S)))
        dt = (now - self.time) / steps if steps else 0.0
        for _ in range(steps):
            self.time += dt
            self.ugv_velocity = self._ugv_velocities(self.time)
            self.ugv_position += self.ugv_velocity * dt
            self._failsafe()
            resting = (self.carrier >= 0) | self.grounded
            offboard = self.armed & (self.custom_mode == OFFBOARD)
            lift = offboard & resting & ~self.landed & ~self._kept_down & (self.setpoint[:, 2] > TAKEOFF_CLIMB_MPS)
            self.carrier[lift], self.grounded[lift], self.flew[lift] = -1, False, True
            resting &= ~lift
            command = np.where(offboard[:, None], self.setpoint, 0.0)
            command[self.custom_mode == LAND, 2] = -self.params[0]["MPC_LAND_SPEED"]
            flying = self.armed & ~resting
            self.velocity = np.where(flying[:, None], self.velocity + (command - self.velocity) * dt / self.tau, 0.0)
            self.position += self.velocity * dt
            self._touch_surfaces()
            riding = self.carrier >= 0
            self.position[riding] += self.ugv_velocity[self.carrier[riding]] * dt
            self.velocity[riding] = self.ugv_velocity[self.carrier[riding]]
            self._detect_landing(command)

    def _failsafe(self) -> None:
        """PX4's offboard-loss failsafe for UAVs in OFFBOARD in the air without a recent setpoint."""
        for k in range(len(self.uav_ids)):
            stale = self.time - self.setpoint_time[k] > self.params[k]["COM_OF_LOSS_T"]
            if self.custom_mode[k] == OFFBOARD and self.armed[k] and stale and self.flew[k] and not self.landed[k]:
                action = int(self.params[k]["COM_OBL_RC_ACT"])
                self.custom_mode[k] = {5: LOITER, 4: LAND}.get(action, RTL)
                self._say(k, SEVERITY_CRITICAL, "Failsafe activated")

    def _touch_surfaces(self) -> None:
        for k in np.flatnonzero((self.carrier < 0) & ~self.grounded):
            offset = self.position[k] - self.ugv_position
            on = (np.hypot(offset[:, 0], offset[:, 1]) <= self.pad_radius) & (offset[:, 2] <= 0.0)
            if on.any():
                pad = int(np.argmax(on))
                self.position[k, 2] = self.ugv_position[pad, 2]
                if self.velocity[k, 2] - self.ugv_velocity[pad, 2] < 0.0:
                    self.carrier[k] = pad
            elif self.position[k, 2] <= 0.0:
                self.position[k, 2] = 0.0
                self.velocity[k] = 0.0
                self.grounded[k] = True

    def _detect_landing(self, command: np.ndarray) -> None:
        """PX4's land detector (see the module docstring), then its disarm after landing."""
        resting = (self.carrier >= 0) | self.grounded
        for k in range(len(self.uav_ids)):
            land_speed = self.params[k]["MPC_LAND_SPEED"]
            pushing_down = command[k, 2] <= -0.9 * land_speed
            if not (self.armed[k] and self.flew[k] and resting[k] and pushing_down) or self.landed[k]:
                self._descending_since[k] = np.nan if not self.landed[k] else self._descending_since[k]
            elif np.isnan(self._descending_since[k]):
                self._descending_since[k] = self.time
            elif self.time - self._descending_since[k] >= LAND_DETECT_S:
                self.landed[k], self._landed_at[k] = True, self.time
                self._say(k, SEVERITY_INFO, "Landing detected")
            disarm_after = self.params[k]["COM_DISARM_LAND"]
            if self.landed[k] and self.armed[k] and 0 < disarm_after <= self.time - self._landed_at[k]:
                self.armed[k] = False
                self._say(k, SEVERITY_INFO, "Disarmed by landing")

    def _say(self, k: int, severity: int, text: str) -> None:
        self._said.append((k, severity, text))

    # ----------------------------------------------------------------- UavLink
    def poll(self, now: float) -> None:
        self._advance(now)
        for k, uav_id in enumerate(self.uav_ids):
            state = self._states[uav_id]
            state.heartbeat_time = now
            state.armed = bool(self.armed[k])
            state.custom_mode = int(self.custom_mode[k])
            airborne = self.armed[k] and self.flew[k] and not self.landed[k]
            state.landed_state = LANDED_STATE_IN_AIR if airborne else LANDED_STATE_ON_GROUND
            if uav_id not in self._telemetry_paused:
                state.position, state.velocity = self.position[k] + self.estimate_offset[k], self.velocity[k].copy()
                state.position_time = now
        for k, severity, text in self._said:
            self._states[self.uav_ids[k]].statustexts.append((now, severity, text))
        self._said.clear()
        for k, ugv_id in enumerate(self.ugv_ids):
            if ugv_id not in self._ugv_paused:
                self._latest_ugv[ugv_id] = UgvObservation(ugv_id, self.ugv_position[k].copy(),
                                                          self.ugv_velocity[k].copy(), now)

    def wait(self, timeout_s: float) -> None:
        """Sleep ``timeout_s`` (s): the fleet moves at :meth:`poll`."""
        time.sleep(max(timeout_s, 0.0))

    def after_setpoints(self, now: float) -> None:
        """Nothing to do: the mock has no wire and no log."""

    def state(self, uav_id: int) -> VehicleState:
        return self._states[uav_id]

    def send_velocity(self, uav_id: int, velocity_enu: np.ndarray, yaw_enu_rad: float, now: float) -> None:
        k = self.uav_ids.index(uav_id)
        if not np.isfinite(velocity_enu).all():
            raise AssertionError(f"non-finite setpoint for UAV {uav_id}: {velocity_enu}")
        self.setpoint[k] = velocity_enu
        self.setpoint_time[k] = now
        self.setpoints_sent += 1
        self.setpoints_sent_to[k] += 1

    def send_odometry(self, uav_id: int, pose, now: float) -> None:
        """Kept in :attr:`odometry` as ``(now, uav_id, pose)``; the mock's positions stay its own."""
        self.odometry.append((now, uav_id, pose))

    def send_command(self, uav_id: int, command: int, params: tuple[float, ...], now: float) -> None:
        k = self.uav_ids.index(uav_id)
        self.commands.append((now, uav_id, command, tuple(params)))
        refusal = self._refusals.get((uav_id, command))
        forced = len(params) > 1 and params[1] == FORCE_DISARM
        if refusal is not None and (refusal[1] or not forced):
            result = refusal[0]
        else:
            result = self._execute(k, command, params, now)
        self._states[uav_id].acks.append(CommandAck(command=command, result=result, time=now))

    def request_params(self, uav_id: int, names: list[str], now: float) -> None:
        k = self.uav_ids.index(uav_id)
        state = self._states[uav_id]
        state.params.update({name: self.params[k][name] for name in names if name in self.params[k]})

    def set_param(self, uav_id: int, name: str, value: float, now: float) -> None:
        k = self.uav_ids.index(uav_id)
        if name in self.params[k]:
            self.params[k][name] = float(value)
            self._states[uav_id].params[name] = float(value)

    def _execute(self, k: int, command: int, params: tuple[float, ...], now: float) -> int:
        if command == CMD_DO_SET_MODE:
            main, sub = int(params[1]), int(params[2])
            mode = (sub << 24) | (main << 16)
            streaming = now - self.setpoint_time[k] < 0.5
            if mode == OFFBOARD and not (self.carrier[k] >= 0 or streaming):
                return 1
            self.custom_mode[k] = mode
            return 0
        if command == CMD_ARM_DISARM:
            if params[0] >= 0.5:
                if not self.armed[k]:
                    self.armed[k], self.flew[k], self.landed[k] = True, False, False
                return 0
            resting = self.carrier[k] >= 0 or self.grounded[k]
            if not resting and params[1] != FORCE_DISARM:
                return 2
            self.armed[k] = False
            return 0
        return 3

    # ----------------------------------------------------------------- UgvSource
    def latest(self, ugv_id: int) -> UgvObservation | None:
        return self._latest_ugv.get(ugv_id)

    def alive(self, ugv_id: int) -> bool:
        return ugv_id not in self._ugv_gone

    def close(self) -> None:
        return None
