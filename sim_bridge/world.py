"""The simulated world: every UAV and UGV of a config, advanced together on a fixed grid.

Frames and units: world ENU (x east, y north, z up), metres, seconds, SI throughout; arrays
are (N, 3) for the N UAVs and (M, 3) for the M UGVs, in config order. ``t`` is simulated
time with ``t = 0`` at controller switch-on; the world starts at ``config.sim.start_time_s``.

Dynamics (``config.sim.dynamics`` unless overridden):

- ``"kinematic"``: an armed UAV moves exactly at its velocity setpoint (``p' = u``, the
  model of the paper's proofs) and faces its yaw setpoint.
- ``"quadrotor"``: velocity loop (``config.sim.velocity_loop``: ``"paper"`` or ``"px4"``)
  -> geometric attitude control -> mixer and motors -> rigid body (:mod:`sim_bridge.physics`).

A disarmed UAV has its motors off; in the air it falls.

Contact: the ground is the plane ``z = 0``; each UGV's pad is a horizontal disc of radius
``pad_radius_m`` at its pad-centre height. A UAV is a point (its feet) for contact. When it
crosses a surface from above it stops on it (inelastic) and is then carried kinematically:
position = surface + fixed horizontal offset, velocity = surface velocity, level attitude,
no body rates. It lifts off as soon as it can: in ``quadrotor`` mode when armed and its rotor
thrust exceeds its weight plus the pad's vertical acceleration, in ``kinematic`` mode when
armed and its vertical setpoint is upward relative to the surface. Pads are only their top
surface: a UAV that enters a pad's disc sideways below its top is not stopped by it.
"""
from __future__ import annotations

import logging
import math

import numpy as np

from gcs.config import Config
from sim_bridge.flight_stack import (
    AttitudeGains,
    GeometricAttitudeController,
    PaperVelocityLoop,
    Px4VelocityGains,
    Px4VelocityLoop,
    heading_vectors,
)
from sim_bridge.physics import PelicanParams, QuadrotorBodies
from sim_bridge.ugv import UgvFleet

log = logging.getLogger(__name__)

GROUND = -1
AIRBORNE = -2
_LIFT_MARGIN = 1e-6  # relative thrust margin over weight needed to leave a surface
_CROSSING_TOLERANCE_M = 1e-9


def _yaw_rotations(yaw_rad: np.ndarray) -> np.ndarray:
    """Rotations (K, 3, 3) about world z by yaw angles (K,), rad."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    r = np.zeros((len(yaw_rad), 3, 3))
    r[:, 0, 0], r[:, 0, 1], r[:, 1, 0], r[:, 1, 1], r[:, 2, 2] = c, -s, s, c, 1.0
    return r


def rotation_to_quaternion(rotation: np.ndarray) -> np.ndarray:
    """Unit quaternions (K, 4) as w, x, y, z with w >= 0 from rotation matrices (K, 3, 3)."""
    r = rotation
    r00, r11, r22 = r[:, 0, 0], r[:, 1, 1], r[:, 2, 2]
    q = 0.5 * np.sqrt(np.maximum(0.0, np.stack([1 + r00 + r11 + r22, 1 + r00 - r11 - r22, 1 - r00 + r11 - r22, 1 - r00 - r11 + r22], axis=1)))
    q[:, 1] = np.copysign(q[:, 1], r[:, 2, 1] - r[:, 1, 2])
    q[:, 2] = np.copysign(q[:, 2], r[:, 0, 2] - r[:, 2, 0])
    q[:, 3] = np.copysign(q[:, 3], r[:, 1, 0] - r[:, 0, 1])
    return q / np.linalg.norm(q, axis=1, keepdims=True)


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

    Attributes
    ----------
    armed : ndarray, shape (N,), bool
        Which UAVs have their motors on (change it with :meth:`arm` and :meth:`disarm`).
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
    ):
        sim = config.sim
        self.config = config
        self.dynamics = dynamics or sim.dynamics
        self.velocity_loop = velocity_loop or sim.velocity_loop
        if self.dynamics not in ("kinematic", "quadrotor"):
            raise ValueError(f"dynamics must be 'kinematic' or 'quadrotor', got {self.dynamics!r}")
        if self.velocity_loop not in ("paper", "px4"):
            raise ValueError(f"velocity_loop must be 'paper' or 'px4', got {self.velocity_loop!r}")
        self.params = params or PelicanParams()
        self.dt = 1.0 / sim.physics_hz
        self.start_time_s = sim.start_time_s
        self.n_uav, self.n_ugv = len(config.uavs), len(config.ugvs)
        n, m = self.n_uav, self.n_ugv

        self.fleet = UgvFleet(config.ugvs, sim.start_time_s)
        # Surfaces: rows 0..M-1 are the pads, the last row (index -1 == GROUND) is the ground.
        self._surface_p = np.zeros((m + 1, 3))
        self._surface_v = np.zeros((m + 1, 3))
        self._surface_a = np.zeros((m + 1, 3))
        self.fleet.evaluate_into(self.start_time_s, self._surface_p[:m], self._surface_v[:m], self._surface_a[:m])
        self._pad_radius_sq = self.fleet.pad_radius**2

        self.bodies = QuadrotorBodies(n, self.params)
        if self.velocity_loop == "paper":
            self._velocity_loop: PaperVelocityLoop | Px4VelocityLoop = PaperVelocityLoop(sim.kv, self.params.mass_kg)
        else:
            self._velocity_loop = Px4VelocityLoop(n, px4_gains, self.params.gravity_mps2)
        gains = attitude_gains or AttitudeGains.isotropic(*sim.attitude_gains)
        self._attitude = GeometricAttitudeController(self.params, gains)

        self.armed = np.zeros(n, dtype=bool)
        self._armed_gain = np.zeros(n)
        self._velocity_sp = np.zeros((n, 3))
        self._yaw_sp = np.zeros(n)
        self._heading = heading_vectors(self._yaw_sp)
        self._yaw_rotation = _yaw_rotations(self._yaw_sp)
        self._contact = np.full(n, AIRBORNE, dtype=int)
        self._offset = np.zeros((n, 3))
        self._rest_rotation = np.tile(np.eye(3), (n, 1, 1))
        self._impact_speed = np.full(n, np.nan)
        self._steps = 0
        self._requested_s = 0.0
        self._place_initial(config)

    def _place_initial(self, config: Config) -> None:
        ugv_index = config.ugv_index()
        position = self.bodies.position
        for k, uav in enumerate(config.uavs):
            if uav.start_on_ugv is not None:
                position[k] = self._surface_p[ugv_index[uav.start_on_ugv]]
            else:
                position[k] = uav.start
        m = self.n_ugv
        d_sq = ((position[:, None, :2] - self._surface_p[None, :m, :2]) ** 2).sum(axis=2)
        on_pad = (d_sq <= self._pad_radius_sq) & (np.abs(position[:, None, 2] - self._surface_p[None, :m, 2]) <= 1e-6)
        for k, uav in enumerate(config.uavs):
            if uav.start_on_ugv is not None:
                self._attach(np.array([k]), np.array([ugv_index[uav.start_on_ugv]]))
            elif on_pad[k].any():
                self._attach(np.array([k]), np.array([int(np.argmax(np.where(on_pad[k], self._surface_p[:m, 2], -np.inf)))]))
            elif position[k, 2] <= 1e-6:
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
        mask = self._mask(mask_or_index) & ~self.armed
        self.armed |= mask
        self._armed_gain = self.armed.astype(float)
        self._velocity_loop.reset(mask)
        if self.dynamics == "kinematic":
            self.bodies.rotation[mask] = self._yaw_rotation[mask]

    def disarm(self, mask_or_index: int | np.ndarray | list) -> None:
        """Switch off the motors of the selected UAVs (index, indices or (N,) bool mask)."""
        mask = self._mask(mask_or_index) & self.armed
        self.armed &= ~mask
        self._armed_gain = self.armed.astype(float)
        self._velocity_loop.reset(mask)

    def set_velocity_setpoints(self, velocity_enu: np.ndarray, yaw_rad: np.ndarray) -> None:
        """Hold new velocity (N, 3), m/s world ENU, and yaw (N,), rad from east towards north, setpoints."""
        velocity = np.asarray(velocity_enu, dtype=float)
        yaw = np.asarray(yaw_rad, dtype=float)
        if velocity.shape != (self.n_uav, 3) or yaw.shape != (self.n_uav,):
            raise ValueError(f"expected velocity ({self.n_uav}, 3) and yaw ({self.n_uav},), got {velocity.shape} and {yaw.shape}")
        self._velocity_sp[:] = velocity
        self._set_yaw(yaw)

    def set_velocity_setpoint(self, index: int, velocity_enu: np.ndarray, yaw_rad: float) -> None:
        """Hold new setpoints for UAV ``index`` only: velocity (3,), m/s world ENU, and yaw, rad."""
        self._velocity_sp[index] = velocity_enu
        yaw = self._yaw_sp.copy()
        yaw[index] = yaw_rad
        self._set_yaw(yaw)

    def _set_yaw(self, yaw: np.ndarray) -> None:
        self._yaw_sp[:] = yaw
        self._heading = heading_vectors(yaw)
        self._yaw_rotation = _yaw_rotations(yaw)
        if self.dynamics == "kinematic":
            self.bodies.rotation[self.armed] = self._yaw_rotation[self.armed]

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
        substep = self._substep_quadrotor if self.dynamics == "quadrotor" else self._substep_kinematic
        for _ in range(count):
            substep()
        return count

    def _substep_quadrotor(self) -> None:
        b = self.bodies
        z_before = b.position[:, 2].copy()
        pad_z_before = self._surface_p[:, 2].copy()
        acc_cmd = self._velocity_loop.acceleration(self._velocity_sp, b.velocity, self.dt)
        thrust, moment = self._attitude.control(acc_cmd, self._heading, b.rotation, b.body_rates)
        thrust *= self._armed_gain
        moment *= self._armed_gain[:, None]
        b.step(self.dt, thrust, moment)
        self._steps += 1
        self._advance_surfaces()
        self._resolve_contact(z_before, pad_z_before)

    def _substep_kinematic(self) -> None:
        b = self.bodies
        z_before = b.position[:, 2].copy()
        pad_z_before = self._surface_p[:, 2].copy()
        falling = b.velocity.copy()
        falling[:, 2] -= self.params.gravity_mps2 * self.dt
        velocity = np.where(self.armed[:, None], self._velocity_sp, falling)
        np.subtract(velocity, b.velocity, out=b.acceleration)
        b.acceleration /= self.dt
        b.velocity[:] = velocity
        b.position += velocity * self.dt
        self._steps += 1
        self._advance_surfaces()
        self._resolve_contact(z_before, pad_z_before)

    def _advance_surfaces(self) -> None:
        m = self.n_ugv
        self.fleet.evaluate_into(self.t, self._surface_p[:m], self._surface_v[:m], self._surface_a[:m])

    # ------------------------------------------------------------------ contact

    def _lifting(self, index: np.ndarray) -> np.ndarray:
        """Which resting UAVs (indices) leave their surface this substep."""
        surface = self._contact[index]
        if self.dynamics == "kinematic":
            return self.armed[index] & (self._velocity_sp[index, 2] > self._surface_v[surface, 2])
        weight = self.params.mass_kg * (self.params.gravity_mps2 + self._surface_a[surface, 2])
        lift = self.bodies.thrust[index] * self.bodies.rotation[index, 2, 2]
        return self.armed[index] & (lift > weight * (1.0 + _LIFT_MARGIN))

    def _resolve_contact(self, z_before: np.ndarray, pad_z_before: np.ndarray) -> None:
        resting = np.flatnonzero(self._contact != AIRBORNE)
        if resting.size:
            lifting = self._lifting(resting)
            self._contact[resting[lifting]] = AIRBORNE
            self._carry(resting[~lifting])
        z = self.bodies.position[:, 2]
        airborne = self._contact == AIRBORNE
        if not (airborne & (z < max(self._surface_p[:, 2].max(), 0.0))).any():
            return
        m = self.n_ugv
        p = self.bodies.position
        pad_p = self._surface_p[:m]
        d_sq = (p[:, None, 0] - pad_p[None, :, 0]) ** 2 + (p[:, None, 1] - pad_p[None, :, 1]) ** 2
        hit = (
            airborne[:, None]
            & (d_sq <= self._pad_radius_sq)
            & (z_before[:, None] - pad_z_before[None, :m] >= -_CROSSING_TOLERANCE_M)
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
        self._carry(index)
        for k, s in zip(index, surface):
            log.debug("t=%.3f UAV index %d touched %s", self.t, k, "the ground" if s == GROUND else f"pad of UGV index {s}")

    def _carry(self, index: np.ndarray) -> None:
        """Move resting UAVs (indices) with their surfaces."""
        if index.size == 0:
            return
        b = self.bodies
        surface = self._contact[index]
        b.position[index] = self._surface_p[surface] + self._offset[index]
        b.velocity[index] = self._surface_v[surface]
        b.acceleration[index] = self._surface_a[surface]
        if self.dynamics == "quadrotor":
            b.rotation[index] = self._rest_rotation[index]
            b.body_rates[index] = 0.0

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
        """UAV accelerations over the last substep (N, 3), world ENU, m/s^2 (gravity included)."""
        return self.bodies.acceleration.copy()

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
        return self._surface_p[: self.n_ugv].copy()

    @property
    def ugv_velocity(self) -> np.ndarray:
        """Pad-centre velocities (M, 3), world ENU, m/s."""
        return self._surface_v[: self.n_ugv].copy()

    @property
    def ugv_acceleration(self) -> np.ndarray:
        """Pad-centre accelerations (M, 3), world ENU, m/s^2."""
        return self._surface_a[: self.n_ugv].copy()
