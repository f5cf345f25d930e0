"""The simulated world: every UAV and UGV of a config, advanced together on a fixed grid.

Frames and units: world ENU (x east, y north, z up), metres, seconds, SI throughout; arrays
are (N, 3) for the N UAVs and (M, 3) for the M UGVs, in config order. ``t`` is simulated
time with ``t = 0`` at controller switch-on; the world starts at ``config.sim.start_time_s``.

Dynamics (``config.sim.dynamics`` unless overridden):

- ``"kinematic"``: an armed UAV moves exactly at its velocity setpoint (``p' = u``, the
  model of the paper's proofs) and faces its yaw setpoint.
- ``"quadrotor"``: velocity loop (``config.sim.velocity_loop``: ``"paper"`` or ``"px4"``)
  -> geometric attitude control -> mixer and motors -> rigid body (:mod:`sim_bridge.physics`).

A disarmed UAV has its motors off; in the air it falls. The attitude controller runs at
``flight_stack_hz`` (default 250 Hz, PX4's attitude rate) on the physics grid (so every
substep at the default 200 Hz physics, whose 5 ms step is as close as that grid comes), the
velocity loop at ``velocity_loop_hz`` (default 100 Hz, PX4's position-control rate) on the
attitude controller's steps. With ``ground_handling="resting"`` (the offline harness) a UAV's
velocity-loop integrators are held at zero while it rests on a surface; with ``"px4"`` (the
MAVLink simulator) PX4's take-off handling decides instead (:meth:`World.set_takeoff_phase`), and
the velocity loop tracks the *estimated* velocity, truth plus :meth:`World.set_velocity_error`,
as PX4's controller flies on its EKF2's estimate.

Contact: the ground is the plane ``z = 0``; each UGV's pad is a horizontal disc of radius
``pad_radius_m`` at its pad-centre height. A UAV is a point (its feet) for contact. When it
crosses a surface from above it stops on it (inelastic) and is then carried kinematically:
position = surface + fixed horizontal offset, velocity = surface velocity, level attitude,
no body rates. It lifts off as soon as it can: in ``quadrotor`` mode when armed and its
rotor thrust (along body z, vertical while resting) exceeds its weight plus the pad's
vertical acceleration by more than 0.5 % (a margin over the rotor-lag ripple of a hover), in
``kinematic`` mode when armed and its vertical setpoint is upward relative to the surface. Pads are only their top
surface: a UAV that enters a pad's disc sideways below its top is not stopped by it.

The quadrotor substeps run compiled (:mod:`sim_bridge.flight_kernels`), a velocity-loop period
per call while every UAV flies. While every UAV rests disarmed with its rotors stopped there is
nothing to integrate (the surfaces carry them), which lets the kernel compile in the background
when numba's cache is cold: a simulator serves at once, and the first substep that needs the
kernel waits for it.
"""
from __future__ import annotations

import dataclasses
import logging
import math
import threading

import numpy as np

from gcs.config import Config
from sim_bridge import flight_kernels
from sim_bridge.flight_stack import (
    AttitudeGains,
    GeometricAttitudeController,
    PaperVelocityLoop,
    Px4VelocityGains,
    Px4VelocityLoop,
)
from sim_bridge.physics import PelicanParams, QuadrotorBodies
from sim_bridge.ugv import UgvFleet

log = logging.getLogger(__name__)

GROUND = -1
AIRBORNE = -2
_LIFT_MARGIN = 5e-3  # relative thrust margin over weight needed to leave a surface (rotor-lag ripple)
_CROSSING_TOLERANCE_M = 1e-6


def _yaw_rotations(yaw_rad: np.ndarray) -> np.ndarray:
    """Rotations (K, 3, 3) about world z by yaw angles (K,), rad."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    r = np.zeros((len(yaw_rad), 3, 3))
    r[:, 0, 0], r[:, 0, 1], r[:, 1, 0], r[:, 1, 1], r[:, 2, 2] = c, -s, s, c, 1.0
    return r


def _rows(indices: np.ndarray) -> slice | np.ndarray:
    """Non-negative ``indices`` as a slice when consecutive and ascending (basic indexing is cheaper), else as they are."""
    if indices.size and indices[0] >= 0 and indices[-1] - indices[0] == indices.size - 1 and (np.diff(indices) == 1).all():
        return slice(int(indices[0]), int(indices[-1]) + 1)
    return indices


def rotation_to_quaternion(rotation: np.ndarray) -> np.ndarray:
    """Unit quaternions (K, 4) as w, x, y, z with w >= 0 from rotation matrices (K, 3, 3).

    Shepperd's method: each row uses the largest of |w|, |x|, |y|, |z| as the pivot.
    """
    r = rotation
    trace = r[:, 0, 0] + r[:, 1, 1] + r[:, 2, 2]
    pivots = np.stack([trace, r[:, 0, 0], r[:, 1, 1], r[:, 2, 2]], axis=1)
    choice = np.argmax(pivots, axis=1)
    d21, d02, d10 = r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0], r[:, 1, 0] - r[:, 0, 1]
    s01, s02, s12 = r[:, 0, 1] + r[:, 1, 0], r[:, 0, 2] + r[:, 2, 0], r[:, 1, 2] + r[:, 2, 1]
    candidates = np.stack(
        [
            np.stack([1.0 + trace, d21, d02, d10], axis=1),
            np.stack([d21, 1.0 + 2.0 * r[:, 0, 0] - trace, s01, s02], axis=1),
            np.stack([d02, s01, 1.0 + 2.0 * r[:, 1, 1] - trace, s12], axis=1),
            np.stack([d10, s02, s12, 1.0 + 2.0 * r[:, 2, 2] - trace], axis=1),
        ]
    )
    q = candidates[choice, np.arange(len(r))]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q * np.where(q[:, :1] < 0.0, -1.0, 1.0)


class World:
    """All UAVs and UGVs of a scenario, stepped together at ``config.sim.physics_hz``.

    Parameters
    ----------
    config : gcs.config.Config
        The scenario.
    dynamics : {"kinematic", "quadrotor"}, optional
        Overrides ``config.sim.dynamics``.
    velocity_loop : {"paper", "px4"}, optional
        Overrides ``config.sim.velocity_loop`` (quadrotor dynamics only).
    params : PelicanParams, optional
        Airframe of every UAV (default: the Pelican).
    px4_gains : Px4VelocityGains, optional
        Gains of the ``"px4"`` velocity loop.
    attitude_gains : AttitudeGains, optional
        Overrides ``config.sim.attitude_gains`` (K1, K2) with per-axis gains.
    flight_stack_hz : float
        Rate of the attitude controller, Hz: it runs every ``round(physics_hz / flight_stack_hz)``-th
        substep (at least every one) and its output is held in between, as PX4's attitude loop
        runs at about 250 Hz.
    velocity_loop_hz : float
        Rate of the velocity loop, Hz: it runs on every ``round(attitude rate / velocity_loop_hz)``-th
        attitude step (at least every one), its acceleration command held in between, as PX4's
        ``mc_pos_control`` runs on each EKF2 local position, at 100 Hz.
    ground_handling : {"resting", "px4"}
        Who holds the velocity loop's integrators on the ground (see the module docstring).
    thrust_efficiency : float
        Thrust the rotors produce per thrust the attitude controller asks for: below 1 the
        vehicle hovers above the flight stack's hover thrust, as genuine PX4 on SIH does (it
        needs 0.52 where MPC_THR_HOVER says 0.5), and its integrator makes up the rest.

    Attributes
    ----------
    dt : float
        Physics step, s.
    """

    def __init__(
        self,
        config: Config,
        dynamics: str | None = None,
        velocity_loop: str | None = None,
        params: PelicanParams | None = None,
        px4_gains: Px4VelocityGains | None = None,
        attitude_gains: AttitudeGains | None = None,
        flight_stack_hz: float = 250.0,
        velocity_loop_hz: float = 100.0,
        ground_handling: str = "resting",
        thrust_efficiency: float = 1.0,
    ):
        sim = config.sim
        self.config = config
        self.dynamics = dynamics or sim.dynamics
        self.velocity_loop = velocity_loop or sim.velocity_loop
        if self.dynamics not in ("kinematic", "quadrotor"):
            raise ValueError(f"dynamics must be 'kinematic' or 'quadrotor', got {self.dynamics!r}")
        if self.velocity_loop not in ("paper", "px4"):
            raise ValueError(f"velocity_loop must be 'paper' or 'px4', got {self.velocity_loop!r}")
        if ground_handling not in ("resting", "px4") or (ground_handling == "px4" and self.velocity_loop != "px4"):
            raise ValueError(f"ground_handling must be 'resting', or 'px4' with the px4 velocity loop, got {ground_handling!r}")
        self._reset_resting = ground_handling == "resting"
        self.params = params or PelicanParams()
        self.dt = 1.0 / sim.physics_hz
        self._decimation = max(1, round(sim.physics_hz / flight_stack_hz))
        self._velocity_every = max(1, round(sim.physics_hz / self._decimation / velocity_loop_hz))
        self._velocity_dt = self._velocity_every * self._decimation * self.dt
        self.start_time_s = sim.start_time_s
        self.n_uav, self.n_ugv = len(config.uavs), len(config.ugvs)
        n, m = self.n_uav, self.n_ugv

        self.fleet = UgvFleet(config.ugvs, sim.start_time_s)
        # Surfaces: rows 0..M-1 are the pads, the last row (index -1 == GROUND) is the ground.
        self._surface_p = np.zeros((m + 1, 3))
        self._surface_v = np.zeros((m + 1, 3))
        self._surface_a = np.zeros((m + 1, 3))
        self._pads = (self._surface_p[:m], self._surface_v[:m], self._surface_a[:m])  # views of the pad rows
        self.fleet.evaluate_into(self.start_time_s, *self._pads)
        self._pad_radius_sq = self.fleet.pad_radius**2
        # the surfaces are evaluated lazily (_refresh_surfaces): at substep _surfaces_step, when the
        # highest was _highest_surface; between evaluations no pad climbs faster than _max_climb
        self._surfaces_step = 0
        self._highest_surface = max(self._surface_p[:, 2].tolist())
        self._max_climb = self.fleet.max_climb_mps

        self.bodies = QuadrotorBodies(n, self.params)
        if self.velocity_loop == "paper":
            self._velocity_loop: PaperVelocityLoop | Px4VelocityLoop = PaperVelocityLoop(sim.kv, self.params.mass_kg)
        else:
            self._velocity_loop = Px4VelocityLoop(n, px4_gains, self.params.gravity_mps2)
        gains = attitude_gains or AttitudeGains(tuple(sim.attitude.k_r), tuple(sim.attitude.k_w))
        controller_params = dataclasses.replace(self.params, mass_kg=self.params.mass_kg * thrust_efficiency)
        self._attitude = GeometricAttitudeController(n, controller_params, gains)

        self._armed = np.zeros(n, dtype=bool)
        # per UAV in the kernels' layout: acceleration command, armed gain, the attitude controller's last wrench
        self._commands = np.zeros((n, flight_kernels.COMMAND_COLUMNS))
        self._acc_cmd = self._commands[:, flight_kernels.ACC_CMD:flight_kernels.ACC_CMD + 3]
        self._armed_gain = self._commands[:, flight_kernels.ARMED]
        self._thrust_cmd = self._commands[:, flight_kernels.WRENCH]
        self._moment_cmd = self._commands[:, flight_kernels.WRENCH + 1:flight_kernels.WRENCH + 4]
        self._velocity_sp = np.zeros((n, 3))
        self._velocity_error = np.zeros((n, 3))
        self._estimated_velocity = np.zeros((n, 3))
        self._has_velocity_error = False
        self._yaw_sp = np.zeros(n)
        self._contact = np.full(n, AIRBORNE, dtype=int)
        self._offset = np.zeros((n, 3))
        self._rest_rotation = np.tile(np.eye(3), (n, 1, 1))
        self._impact_speed = np.full(n, np.nan)
        self._kinematic_acceleration = np.zeros((n, 3))
        self._thrust_per_speed_sq = np.full(4, self.params.k_thrust)
        self._lift_weight = self.params.mass_kg * (1.0 + _LIFT_MARGIN)
        self._resting_changed()
        self._steps = 0
        self._requested_s = 0.0
        self._place_initial(config)
        if self.dynamics == "quadrotor":
            self.bodies.kernel_arguments(self.dt)  # its constants, before the thread reads them
            # numba compiles the kernel on first use (seconds on a cold cache): from now on, in the
            # background; a substep that needs it first waits for it (numba's compiler lock)
            self._compilation = threading.Thread(target=self._fly, args=(0,), name="flight kernel compilation", daemon=True)
            self._compilation.start()

    def wait_for_kernel(self) -> None:
        """Return once the compiled substep kernel is ready: loaded from numba's cache (a fraction of a
        second) or compiled (seconds, on a cold cache). Stepping waits for it anyway where it needs it;
        this is for timing the steps alone."""
        if self.dynamics == "quadrotor":
            self._compilation.join()

    def _place_initial(self, config: Config) -> None:
        """UAVs on their ``start_on_ugv`` pads, else at ``start``: resting there if on a pad's top or the ground."""
        ugv_index = config.ugv_index()
        m = self.n_ugv
        pads = self._surface_p[:m]
        for k, uav in enumerate(config.uavs):
            if uav.start_on_ugv is not None:
                self.bodies.position[k] = pads[ugv_index[uav.start_on_ugv]]
                self._attach(np.array([k]), np.array([ugv_index[uav.start_on_ugv]]))
                continue
            p = np.array(uav.start, dtype=float)
            self.bodies.position[k] = p
            on_pad = (((pads[:, :2] - p[:2]) ** 2).sum(axis=1) <= self._pad_radius_sq) & (np.abs(pads[:, 2] - p[2]) <= 1e-6)
            if on_pad.any():
                self._attach(np.array([k]), np.array([int(np.flatnonzero(on_pad)[0])]))
            elif p[2] <= 1e-6:
                self._attach(np.array([k]), np.array([GROUND]))
        self._impact_speed[self._contact != AIRBORNE] = 0.0

    # ------------------------------------------------------------------ commands

    def _mask(self, selection: int | np.ndarray | list) -> np.ndarray:
        selection = np.asarray(selection)
        if selection.dtype == bool:
            if selection.shape != (self.n_uav,):
                raise ValueError(f"a mask must have shape ({self.n_uav},), got {selection.shape}")
            return selection.copy()
        mask = np.zeros(self.n_uav, dtype=bool)
        mask[selection] = True
        return mask

    def arm(self, mask_or_index: int | np.ndarray | list) -> None:
        """Switch on the motors of the selected UAVs (index, indices or (N,) bool mask)."""
        mask = self._mask(mask_or_index) & ~self._armed
        self._armed |= mask
        self._armed_changed()
        self._velocity_loop.reset(mask)
        if self.dynamics == "kinematic":
            self.bodies.rotation[mask] = _yaw_rotations(self._yaw_sp[mask])

    def disarm(self, mask_or_index: int | np.ndarray | list) -> None:
        """Switch off the motors of the selected UAVs (index, indices or (N,) bool mask)."""
        mask = self._mask(mask_or_index) & self._armed
        self._armed &= ~mask
        self._armed_changed()
        self._velocity_loop.reset(mask)
        self._thrust_cmd[mask] = 0.0
        self._moment_cmd[mask] = 0.0
        self.bodies.rotor_speed_command(self._thrust_cmd, self._moment_cmd)

    def _armed_changed(self) -> None:
        self._armed_gain[:] = self._armed
        self._resting_changed()

    @property
    def armed(self) -> np.ndarray:
        """Which UAVs have their motors on (N,), bool; read-only (use :meth:`arm` and :meth:`disarm`)."""
        view = self._armed.view()
        view.flags.writeable = False
        return view

    def set_velocity_setpoints(self, velocity_enu: np.ndarray, yaw_rad: np.ndarray) -> None:
        """Hold new velocity (N, 3), m/s world ENU, and yaw (N,), rad from east towards north, setpoints."""
        velocity = np.asarray(velocity_enu, dtype=float)
        yaw = np.asarray(yaw_rad, dtype=float)
        if velocity.shape != (self.n_uav, 3) or yaw.shape != (self.n_uav,):
            raise ValueError(f"expected velocity ({self.n_uav}, 3) and yaw ({self.n_uav},), got {velocity.shape} and {yaw.shape}")
        self._velocity_sp[:] = velocity
        self._velocity_loop.set_setpoint(self._velocity_sp)
        self._set_yaw(yaw)

    def set_velocity_setpoint(self, index: int, velocity_enu: np.ndarray, yaw_rad: float) -> None:
        """Hold new setpoints for UAV ``index`` only: velocity (3,), m/s world ENU, and yaw, rad."""
        self._velocity_sp[index] = velocity_enu
        self._velocity_loop.set_setpoint(self._velocity_sp)
        yaw = self._yaw_sp.copy()
        yaw[index] = yaw_rad
        self._set_yaw(yaw)

    def set_velocity_error(self, error_enu: np.ndarray) -> None:
        """The estimate's velocity error (N, 3), m/s world ENU: the velocity loop tracks truth plus it."""
        self._velocity_error[:] = error_enu
        self._has_velocity_error = True

    def set_takeoff_phase(self, idle: np.ndarray, flying: np.ndarray) -> None:
        """PX4's take-off handling per UAV (``ground_handling="px4"``): see
        :meth:`sim_bridge.flight_stack.Px4VelocityLoop.set_takeoff_phase`."""
        self._velocity_loop.set_takeoff_phase(idle, flying)

    @property
    def acceleration_command(self) -> np.ndarray:
        """The velocity loop's last acceleration command (N, 3), m/s^2 world ENU (gravity not included)."""
        return self._acc_cmd.copy()

    def _set_yaw(self, yaw: np.ndarray) -> None:
        self._yaw_sp[:] = yaw
        if self.dynamics == "kinematic":
            self.bodies.rotation[self._armed] = _yaw_rotations(yaw[self._armed])
        else:
            self._attitude.set_yaw(yaw)

    # ------------------------------------------------------------------ time

    @property
    def t(self) -> float:
        """Simulated time, s (``t = 0`` at controller switch-on)."""
        return self.start_time_s + self._steps * self.dt

    def step(self, duration_s: float) -> int:
        """Advance by ``duration_s`` seconds on the fixed physics grid; return the substeps taken.

        The world takes the whole substeps that fit; the remainder carries over to the next
        call, so repeated calls with any durations keep ``t`` on the grid and in step with the
        total requested time (to within one substep).
        """
        if duration_s < 0.0:
            raise ValueError(f"duration must be non-negative, got {duration_s}")
        self._requested_s += duration_s
        target = math.floor(self._requested_s / self.dt + 1e-6)
        count = target - self._steps
        if self.dynamics == "quadrotor":
            self._substeps_quadrotor(count)
        else:
            for _ in range(count):
                self._substep_kinematic()
        return count

    def _substeps_quadrotor(self, count: int) -> None:
        """``count`` substeps of the flight stack and the bodies, compiled (:func:`flight_kernels.fly`): up to a
        velocity-loop period in one call while every UAV flies, one substep at a time while one rests, none
        while every UAV rests disarmed with its rotors stopped."""
        b, period = self.bodies, self._decimation * self._velocity_every
        while count > 0:
            phase = self._steps % period
            if phase == 0:
                if self._rest_armed and self.velocity_loop == "px4" and self._reset_resting:
                    self._velocity_loop.reset(self._resting)
                velocity = b.velocity
                if self._has_velocity_error:
                    velocity = np.add(velocity, self._velocity_error, self._estimated_velocity)
                self._acc_cmd[:] = self._velocity_loop.track(velocity, self._velocity_dt)
            resting = self._rest_index.size > 0
            span = 1 if resting else min(count, period - phase)
            if resting and self._rest_index.size == self.n_uav and not self._rest_armed and not b.spinning():
                b.rest(span, self.dt)  # every UAV disarmed, carried, its rotors stopped: nothing to integrate
                taken = span
            else:
                taken = self._fly(span)
            self._steps += taken
            count -= taken
            self._resolve_contact()

    def _fly(self, count: int) -> int:
        """Up to ``count`` substeps of the compiled flight stack and bodies (:func:`flight_kernels.fly`); the
        substeps taken (it stops early where a UAV may touch a surface). ``count = 0`` compiles it."""
        floor = -math.inf if self._rest_index.size else self._highest_surface
        return flight_kernels.fly(count, self._steps, self._decimation, floor, self._max_climb, self._surfaces_step,
                                  self._commands, *self._attitude.kernel_arguments,
                                  *self.bodies.kernel_arguments(self.dt))

    def _substep_kinematic(self) -> None:
        b = self.bodies
        falling = b.velocity.copy()
        falling[:, 2] -= self.params.gravity_mps2 * self.dt
        velocity = np.where(self._armed[:, None], self._velocity_sp, falling)
        np.subtract(velocity, b.velocity, out=self._kinematic_acceleration)
        self._kinematic_acceleration /= self.dt
        b.velocity[:] = velocity
        b.position += velocity * self.dt
        self._steps += 1
        self._resolve_contact()

    def _refresh_surfaces(self) -> None:
        """Evaluate the pads at the current substep, unless done already (every reader calls this first)."""
        if self._surfaces_step != self._steps:
            self.fleet.evaluate_into(self.t, *self._pads, refresh_constant=False)
            self._surfaces_step = self._steps
            self._highest_surface = max(self._surface_p[:, 2].tolist())

    def _highest_surface_bound(self) -> float:
        """An upper bound (m) on the highest surface now, without evaluating the pads (1 nm to spare for rounding)."""
        return self._highest_surface + self._max_climb * (self._steps - self._surfaces_step) * self.dt + 1e-9

    # ------------------------------------------------------------------ contact

    def _lifting(self) -> np.ndarray:
        """Which resting UAVs (positions in the resting index) leave their surface this substep."""
        rows, surface = self._rest_rows, self._rest_surface_rows
        if self.dynamics == "kinematic":
            return self._armed[rows] & (self._velocity_sp[rows, 2] > self._surface_v[surface, 2])
        speed = self.bodies.rotor_speed[rows]
        thrust = (speed * speed) @ self._thrust_per_speed_sq
        return self._armed[rows] & (thrust > self._lift_weight * (self.params.gravity_mps2 + self._surface_a[surface, 2]))

    def _resolve_contact(self) -> None:
        """Carry or release the resting UAVs, then stop the airborne ones that crossed a surface.

        Both integrators advance positions with the new velocity (``p += v dt``), so the
        height a UAV had before the substep is ``z - v_z dt``; a pad's is ``z - v_z dt`` to
        second order in ``dt``.
        """
        if self._rest_index.size:
            self._refresh_surfaces()
            if self._rest_armed:
                lifting = self._lifting()
                if lifting.any():
                    self._contact[self._rest_index[lifting]] = AIRBORNE
                    self._resting_changed()
            self._carry()
        z = self.bodies.position[:, 2]
        # builtin max / min of short lists: cheaper than numpy's reductions at these sizes
        if self._rest_index.size:
            if not (self._airborne & (z < self._highest_surface)).any():
                return
        else:
            lowest = min(z.tolist())
            if lowest >= self._highest_surface_bound():
                return  # every UAV above every surface: the pads need no evaluating
            self._refresh_surfaces()
            if lowest >= self._highest_surface:
                return
        airborne = self._airborne
        m = self.n_ugv
        p = self.bodies.position
        pad_p = self._surface_p[:m]
        z_before = z - self.bodies.velocity[:, 2] * self.dt
        pad_z_before = pad_p[:, 2] - self._surface_v[:m, 2] * self.dt
        d_sq = (p[:, None, 0] - pad_p[None, :, 0]) ** 2 + (p[:, None, 1] - pad_p[None, :, 1]) ** 2
        hit = (
            airborne[:, None]
            & (d_sq <= self._pad_radius_sq)
            & (z_before[:, None] - pad_z_before[None, :] >= -_CROSSING_TOLERANCE_M)
            & (z[:, None] < pad_p[None, :, 2])
        )
        on_pad = hit.any(axis=1)
        pad = np.argmax(np.where(hit, pad_p[None, :, 2], -np.inf), axis=1)
        on_ground = airborne & ~on_pad & (z < 0.0)
        index = np.concatenate([np.flatnonzero(on_pad), np.flatnonzero(on_ground)])
        surface = np.concatenate([pad[on_pad], np.full(int(on_ground.sum()), GROUND)])
        self._attach(index, surface)

    def _attach(self, index: np.ndarray, surface: np.ndarray) -> None:
        """Put UAVs (indices) onto surfaces (pad indices or GROUND) where they are, and stop them there."""
        if index.size == 0:
            return
        b = self.bodies
        self._impact_speed[index] = b.velocity[index, 2] - self._surface_v[surface, 2]
        self._contact[index] = surface
        self._offset[index, :2] = b.position[index, :2] - self._surface_p[surface, :2]
        self._offset[index, 2] = 0.0
        heading = b.rotation[index, :, 0]
        self._rest_rotation[index] = _yaw_rotations(np.arctan2(heading[:, 1], heading[:, 0]))
        self._resting_changed()
        self._carry()
        for k, s in zip(index, surface):
            log.debug("t=%.3f UAV index %d touched %s", self.t, k, "the ground" if s == GROUND else f"pad of UGV index {s}")

    def _resting_changed(self) -> None:
        """Rebuild the cached index of the resting UAVs after a touchdown, a lift-off or (dis)arming."""
        self._airborne = self._contact == AIRBORNE
        self._resting = ~self._airborne
        self._rest_index = np.flatnonzero(self._resting)
        # rows of the resting UAVs and of their surfaces (slices when consecutive, as when each rests on its own pad)
        self._rest_rows, self._rest_surface_rows = _rows(self._rest_index), _rows(self._contact[self._rest_index])
        self._rest_offset = self._offset[self._rest_index]
        self._rest_rotations = self._rest_rotation[self._rest_index]
        self._rest_armed = bool(self._armed[self._rest_index].any())

    def _carry(self) -> None:
        """Move the resting UAVs with their surfaces."""
        b, rows, surface = self.bodies, self._rest_rows, self._rest_surface_rows
        b.position[rows] = self._surface_p[surface] + self._rest_offset
        b.velocity[rows] = self._surface_v[surface]
        if self.dynamics == "quadrotor":
            b.rotation[rows] = self._rest_rotations
            b.body_rates[rows] = 0.0

    def touchdowns(self, ugv_index: np.ndarray, max_radius_m: float, max_rel_vz_mps: float) -> tuple[np.ndarray, np.ndarray]:
        """Which UAVs have touched down on given pads, and their horizontal distances to them.

        Parameters
        ----------
        ugv_index : ndarray, shape (N,), int
            For each UAV, the array index of the UGV whose pad to test.
        max_radius_m : float
            Largest horizontal distance from the pad centre that counts, m.
        max_rel_vz_mps : float
            Largest vertical speed relative to the pad at the moment of contact, m/s.

        Returns
        -------
        landed : ndarray, shape (N,), bool
            Resting on that pad, within the radius, and it touched down gently enough.
        distance : ndarray, shape (N,)
            Horizontal distance from the UAV to that pad's centre, m (whatever the contact).
        """
        ugv_index = np.asarray(ugv_index, dtype=int)
        self._refresh_surfaces()
        delta = self.bodies.position[:, :2] - self._surface_p[ugv_index, :2]
        distance = np.hypot(delta[:, 0], delta[:, 1])
        landed = (self._contact == ugv_index) & (distance <= max_radius_m) & (np.abs(self._impact_speed) <= max_rel_vz_mps)
        return landed, distance

    def touchdown(self, i_uav: int, ugv_index: int, max_radius_m: float, max_rel_vz_mps: float) -> tuple[bool, float]:
        """:meth:`touchdowns` for one UAV (array index) and one UGV (array index): (landed, distance in m)."""
        target = np.full(self.n_uav, ugv_index, dtype=int)
        landed, distance = self.touchdowns(target, max_radius_m, max_rel_vz_mps)
        return bool(landed[i_uav]), float(distance[i_uav])

    # ------------------------------------------------------------------ read-outs

    @property
    def uav_position(self) -> np.ndarray:
        """UAV positions (N, 3), world ENU, m."""
        return self.bodies.position.copy()

    @property
    def uav_velocity(self) -> np.ndarray:
        """UAV velocities (N, 3), world ENU, m/s."""
        return self.bodies.velocity.copy()

    @property
    def uav_acceleration(self) -> np.ndarray:
        """UAV accelerations over the last substep (N, 3), world ENU, m/s^2 (a resting UAV's is its surface's)."""
        acc = self._kinematic_acceleration.copy() if self.dynamics == "kinematic" else self.bodies.acceleration
        resting = self._contact != AIRBORNE
        self._refresh_surfaces()
        acc[resting] = self._surface_a[self._contact[resting]]
        return acc

    @property
    def uav_rotation(self) -> np.ndarray:
        """Body (FLU) to world (ENU) rotation matrices (N, 3, 3)."""
        return self.bodies.rotation.copy()

    @property
    def uav_quaternion(self) -> np.ndarray:
        """Body (FLU) to world (ENU) attitude quaternions (N, 4) as w, x, y, z."""
        return rotation_to_quaternion(self.bodies.rotation)

    @property
    def uav_body_rates(self) -> np.ndarray:
        """Body angular velocities (N, 3), body FLU, rad/s."""
        return self.bodies.body_rates.copy()

    @property
    def thrust_N(self) -> np.ndarray:
        """Collective rotor thrust (N,), N (kinematic dynamics: the weight while armed, else 0)."""
        if self.dynamics == "kinematic":
            return self._armed_gain * self.params.hover_thrust_N
        return self.bodies.thrust.copy()

    @property
    def contact(self) -> np.ndarray:
        """Per UAV (N,): index of the UGV whose pad it rests on, -1 on the ground, -2 airborne."""
        return self._contact.copy()

    @property
    def impact_speed_mps(self) -> np.ndarray:
        """Vertical velocity relative to the surface at the last touchdown (N,), m/s (negative down); NaN if none yet."""
        return self._impact_speed.copy()

    @property
    def ugv_position(self) -> np.ndarray:
        """Pad centres (M, 3) on the pads' top surfaces, world ENU, m."""
        self._refresh_surfaces()
        return self._surface_p[: self.n_ugv].copy()

    @property
    def ugv_velocity(self) -> np.ndarray:
        """Pad-centre velocities (M, 3), world ENU, m/s."""
        self._refresh_surfaces()
        return self._surface_v[: self.n_ugv].copy()

    @property
    def ugv_acceleration(self) -> np.ndarray:
        """Pad-centre accelerations (M, 3), world ENU, m/s^2."""
        self._refresh_surfaces()
        return self._surface_a[: self.n_ugv].copy()
