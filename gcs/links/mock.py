"""An in-memory fleet for unit tests of the supervisor: no sockets, no threads.

:class:`MockFleet` is both a :class:`~gcs.links.base.UavLink` and a
:class:`~gcs.links.base.UgvSource`. Each UAV follows its velocity setpoint through a
first-order lag ``v' = (u - v) / tau`` per axis (world ENU; by default the config's
``tau_s``, the model the lag-aware law assumes) and obeys a small subset of PX4's rules,
enough to exercise the mission machine: DO_SET_MODE OFFBOARD is ACCEPTED on the ground or with a
setpoint stream (newest setpoint younger than 0.5 s), else TEMPORARILY_REJECTED; arming is
accepted; a plain disarm in the air is DENIED, the forced one (21196) accepted; after
``COM_OF_LOSS_T = 1 s`` without setpoints in OFFBOARD it switches to AUTO.RTL and hovers.
UAVs rest on their start pad until armed in OFFBOARD with a setpoint that is not downward and
differs from the pad's velocity; a UAV that
reaches a pad's surface is carried by it. UGVs move at constant velocity or along their
sinusoids.

Faults for failsafe tests: :meth:`pause_telemetry` (UAV positions stop arriving),
:meth:`pause_ugv` (UGV states stop arriving), :meth:`drop_ugv_token` (liveliness lost),
:meth:`refuse` (a command is answered with a given result code).
"""
from __future__ import annotations

import time

import numpy as np

from gcs.config import Config
from gcs.control.filter import uav_tau
from gcs.links.base import (CMD_ARM_DISARM, CMD_DO_SET_MODE, FORCE_DISARM, CommandAck, UgvObservation,
                            VehicleState)

OFFBOARD, LOITER, RTL = 0x00060000, 0x03040000, 0x05040000
ON_GROUND, IN_AIR = 1, 2


class MockFleet:
    """Simulated UAVs and UGVs of ``config`` behind the link interfaces (see the module docstring)."""

    def __init__(self, config: Config, tau_s: float | None = None, start_time: float = 0.0):
        self.config = config
        self.tau = uav_tau(config) if tau_s is None else np.full((len(config.uavs), 3), tau_s)
        ugv_index = config.ugv_index()
        self.ugv_ids = [g.id for g in config.ugvs]
        self.ugv_position = np.array([g.start for g in config.ugvs], dtype=float)
        self._motions = [g.motion for g in config.ugvs]
        self.ugv_velocity = self._ugv_velocities(start_time)
        self.pad_radius = np.array([g.pad_radius_m for g in config.ugvs])
        self.uav_ids = [u.id for u in config.uavs]
        start = [ugv_index[u.start_on_ugv] if u.start_on_ugv is not None else -1 for u in config.uavs]
        self.position = np.array([self.ugv_position[s] if s >= 0 else u.start for s, u in zip(start, config.uavs)],
                                 dtype=float)
        self.velocity = np.zeros_like(self.position)
        self.carrier = np.array(start)
        self.setpoint = np.zeros_like(self.position)
        self.setpoint_time = np.full(len(self.uav_ids), -np.inf)
        self.armed = np.zeros(len(self.uav_ids), dtype=bool)
        self.custom_mode = np.full(len(self.uav_ids), LOITER)
        self.time = start_time
        self._states = {u.id: VehicleState(uav_id=u.id, system_id=u.id) for u in config.uavs}
        self._telemetry_paused: set[int] = set()
        self._ugv_paused: set[int] = set()
        self._ugv_gone: set[int] = set()
        self._refusals: dict[tuple[int, int], int] = {}
        self._latest_ugv: dict[int, UgvObservation] = {}
        self.commands: list[tuple[float, int, int, tuple[float, ...]]] = []
        self.received = self.rejected = 0  # UGV states (the mock never rejects one)
        self.rejections: dict[str, int] = {}
        self.setpoints_sent = 0
        self.setpoints_refused = 0  # the mock raises on a non-finite setpoint instead

    # ----------------------------------------------------------------- faults
    def pause_telemetry(self, uav_id: int, paused: bool = True) -> None:
        (self._telemetry_paused.add if paused else self._telemetry_paused.discard)(uav_id)

    def pause_ugv(self, ugv_id: int, paused: bool = True) -> None:
        (self._ugv_paused.add if paused else self._ugv_paused.discard)(ugv_id)

    def drop_ugv_token(self, ugv_id: int, gone: bool = True) -> None:
        (self._ugv_gone.add if gone else self._ugv_gone.discard)(ugv_id)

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
        steps = max(0, int(np.ceil((now - self.time) / 0.005)))
        dt = (now - self.time) / steps if steps else 0.0
        for _ in range(steps):
            self.time += dt
            self.ugv_velocity = self._ugv_velocities(self.time)
            self.ugv_position += self.ugv_velocity * dt
            stale = self.time - self.setpoint_time > 1.0
            lost = (self.custom_mode == OFFBOARD) & self.armed & stale & (self.carrier < 0)
            self.custom_mode[lost] = RTL
            flying = self.armed & (self.custom_mode == OFFBOARD) & (self.carrier < 0)
            command = np.where(flying[:, None], self.setpoint, 0.0)
            self.velocity = np.where(flying[:, None], self.velocity + (command - self.velocity) * dt / self.tau,
                                     0.0)
            carried = self.ugv_velocity[np.maximum(self.carrier, 0)]
            lift = (self.armed & (self.custom_mode == OFFBOARD) & (self.carrier >= 0) & (self.setpoint[:, 2] >= 0.0)
                    & (np.linalg.norm(self.setpoint - carried, axis=1) > 0.05))
            self.carrier[lift] = -1
            self.position += self.velocity * dt
            self._land_on_pads()
            riding = self.carrier >= 0
            self.position[riding] += self.ugv_velocity[self.carrier[riding]] * dt
            self.velocity[riding] = self.ugv_velocity[self.carrier[riding]]

    def _land_on_pads(self) -> None:
        for k in np.flatnonzero(self.carrier < 0):
            offset = self.position[k] - self.ugv_position
            on = (np.hypot(offset[:, 0], offset[:, 1]) <= self.pad_radius) & (offset[:, 2] <= 0.0)
            if on.any():
                pad = int(np.argmax(on))
                self.position[k, 2] = self.ugv_position[pad, 2]
                if self.velocity[k, 2] - self.ugv_velocity[pad, 2] < 0.0:
                    self.carrier[k] = pad
            elif self.position[k, 2] < 0.0:
                self.position[k, 2] = 0.0

    # ----------------------------------------------------------------- UavLink
    def poll(self, now: float) -> None:
        self._advance(now)
        for k, uav_id in enumerate(self.uav_ids):
            state = self._states[uav_id]
            state.heartbeat_time = now
            state.armed = bool(self.armed[k])
            state.custom_mode = int(self.custom_mode[k])
            state.landed_state = ON_GROUND if self.carrier[k] >= 0 else IN_AIR
            if uav_id not in self._telemetry_paused:
                state.position, state.velocity = self.position[k].copy(), self.velocity[k].copy()
                state.position_time = now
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
                self.armed[k] = True
                return 0
            if self.carrier[k] < 0 and params[1] != FORCE_DISARM:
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
