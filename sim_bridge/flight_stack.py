"""Flight-stack controllers of the simulated vehicles, vectorized over N UAVs.

The chain a PX4 vehicle runs on board, as the simulator emulates it: a velocity loop turns a
velocity setpoint into an acceleration command, and a geometric attitude controller (Lee,
Leok, McClamroch 2010) turns the acceleration command and a yaw setpoint into a collective
thrust and body moments for the mixer. Two velocity loops are offered:

- :class:`PaperVelocityLoop`, the paper's ``tau_p = Kv (u - p') + m g e3``: the acceleration
  command is ``(Kv/m)(v_sp - v)``, gravity being compensated by the attitude controller.
- :class:`Px4VelocityLoop`, PX4's velocity PID (``PositionControl.cpp``) with its default
  gains, setpoint limits, tilt and horizontal acceleration limits and anti-windup.

Frames: world ENU (z up) for velocities and accelerations, body FLU for moments and rates.
SI units; arrays shaped (N, 3). As in :mod:`sim_bridge.physics`, the attitude controller's
arithmetic is compiled (:mod:`sim_bridge.flight_kernels`); the PX4 loop, which runs once per
MAVLink tick, is numpy, in place on preallocated buffers with outputs passed positionally (cheaper
per call than ``out=``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim_bridge import flight_kernels
from sim_bridge.physics import GRAVITY_MPS2, PelicanParams


class PaperVelocityLoop:
    """The paper's proportional velocity loop: ``acc_cmd = (Kv/m) (v_sp - v)``.

    Parameters
    ----------
    kv_Nspm : float
        Velocity gain Kv, N s/m (the paper's 2).
    mass_kg : float
        Vehicle mass, kg; the closed loop is first order with ``tau = m / Kv``.
    """

    def __init__(self, kv_Nspm: float = 2.0, mass_kg: float = 1.0):
        self.gain = kv_Nspm / mass_kg
        self._setpoint: np.ndarray | float = 0.0  # none held yet: hover

    def acceleration(self, velocity_sp: np.ndarray, velocity: np.ndarray, dt: float) -> np.ndarray:
        """Acceleration command (N, 3), m/s^2, world ENU, from setpoint and measured velocity (m/s)."""
        self.set_setpoint(velocity_sp)
        return self.track(velocity, dt)

    def set_setpoint(self, velocity_sp: np.ndarray) -> None:
        """Hold the velocity setpoints (N, 3), m/s, world ENU, that :meth:`track` follows."""
        self._setpoint = np.array(velocity_sp, dtype=float)

    def track(self, velocity: np.ndarray, dt: float) -> np.ndarray:
        """Acceleration command (N, 3), m/s^2, towards the held setpoints from the measured velocity (m/s)."""
        return (self._setpoint - velocity) * self.gain

    def reset(self, mask: np.ndarray) -> None:
        """No state to reset (the loop is memoryless)."""


@dataclass(frozen=True)
class Px4VelocityGains:
    """PX4 multicopter velocity-control parameters (``mc_pos_control`` defaults).

    Attributes
    ----------
    xy_p, xy_i, xy_d : float
        MPC_XY_VEL_P_ACC (1/s), MPC_XY_VEL_I_ACC (1/s^2), MPC_XY_VEL_D_ACC (-).
    z_p, z_i, z_d : float
        MPC_Z_VEL_P_ACC, MPC_Z_VEL_I_ACC, MPC_Z_VEL_D_ACC.
    xy_vel_max_mps, z_vel_max_up_mps, z_vel_max_down_mps : float
        Setpoint limits MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP, MPC_Z_VEL_MAX_DN, m/s.
    tilt_max_deg : float
        MPC_TILTMAX_AIR, deg: bounds the horizontal acceleration by ``(g + a_z) tan(tilt)``.
    acc_xy_max_mps2 : float
        Horizontal acceleration limit (MPC_ACC_HOR_MAX), m/s^2.
    thr_hover, thr_min, thr_max : float
        MPC_THR_HOVER, MPC_THR_MIN, MPC_THR_MAX (fractions of full thrust); they bound the
        vertical acceleration to ``g (thr_min/thr_hover - 1) .. g (thr_max/thr_hover - 1)``.
    """

    xy_p: float = 1.8
    xy_i: float = 0.4
    xy_d: float = 0.2
    z_p: float = 4.0
    z_i: float = 2.0
    z_d: float = 0.0
    xy_vel_max_mps: float = 12.0
    z_vel_max_up_mps: float = 3.0
    z_vel_max_down_mps: float = 1.5
    tilt_max_deg: float = 45.0
    acc_xy_max_mps2: float = 5.0
    thr_hover: float = 0.5
    thr_min: float = 0.12
    thr_max: float = 1.0


class Px4VelocityLoop:
    """PX4's velocity PID with acceleration limits and anti-windup, for N vehicles.

    ``acc = P e + I int(e) - D dv/dt`` per axis with ``e = v_sp - v`` (setpoint clipped to the
    velocity limits). The vertical command is clipped to the thrust range and its integrator
    stops while saturated in the direction of the error (and stays within +-g); the horizontal
    command is clipped to the tilt and acceleration limits and its integrator is fed back the
    clipped excess (PX4's tracking anti-windup, gain 2/P).

    Parameters
    ----------
    count : int
        Number of vehicles N.
    gains : Px4VelocityGains
        Controller parameters.
    gravity_mps2 : float
        Gravitational acceleration, m/s^2.
    """

    def __init__(self, count: int, gains: Px4VelocityGains | None = None, gravity_mps2: float = GRAVITY_MPS2):
        self.gains = g = gains or Px4VelocityGains()
        self.gravity = gravity_mps2
        self.p = np.array([g.xy_p, g.xy_p, g.z_p])
        self.i = np.array([g.xy_i, g.xy_i, g.z_i])
        self.d = np.array([g.xy_d, g.xy_d, g.z_d])
        self.acc_z_min = gravity_mps2 * (g.thr_min / g.thr_hover - 1.0)
        self.acc_z_max = gravity_mps2 * (g.thr_max / g.thr_hover - 1.0)
        self.tan_tilt = math.tan(math.radians(g.tilt_max_deg))
        inf = math.inf
        # per-axis bounds (x, y unbounded here: their limits act on the horizontal norm)
        self._sp_low, self._sp_high = np.array([-inf, -inf, -g.z_vel_max_down_mps]), np.array([inf, inf, g.z_vel_max_up_mps])
        self._acc_low = np.tile([-inf, -inf, self.acc_z_min], (count, 1))
        self._acc_high = np.array([inf, inf, self.acc_z_max])
        self._idle = np.zeros(count, dtype=bool)
        self._any_idle = False
        self._integral_low, self._integral_high = np.array([-inf, -inf, -gravity_mps2]), np.array([inf, inf, gravity_mps2])
        # tracking anti-windup gain per axis (none on z, whose integrator stops instead) and the
        # threshold on excess * error below which an axis keeps integrating (always for x, y)
        self._windup_gain = np.array([2.0 / g.xy_p, 2.0 / g.xy_p, 0.0])
        self._windup_threshold = np.array([inf, inf, 0.0])
        self.integral = np.zeros((count, 3))
        self._previous_velocity = np.zeros((count, 3))
        self._fresh = np.ones(count, dtype=bool)
        self._any_fresh = True
        self._dt = math.nan
        self._setpoint = np.zeros((count, 3))
        self._error = np.zeros((count, 3))
        self._windup = np.zeros((count, 3))
        self._integrating = np.zeros((count, 3), dtype=bool)
        self._acc = np.zeros((count, 3))
        self._acc_x, self._acc_y, self._acc_z = self._acc[:, 0], self._acc[:, 1], self._acc[:, 2]
        self._acc_xy = self._acc[:, :2]
        self._limit_xy = np.zeros(count)
        self._norm_xy = np.zeros(count)
        self._limit_column = self._limit_xy[:, None]
        self._demanded = np.zeros((count, 3))
        self._change = np.zeros((count, 3))

    def reset(self, mask: np.ndarray) -> None:
        """Clear the integrators and the derivative history of the vehicles in ``mask`` (N,) bool."""
        self.integral[mask] = 0.0
        self._fresh |= mask
        self._any_fresh = bool(self._fresh.any())

    def set_takeoff_phase(self, idle: np.ndarray, flying: np.ndarray) -> None:
        """PX4's take-off handling per vehicle ((N,) bool each): ``idle`` vehicles get the least thrust
        and their integrators held at zero (PX4 before its take-off ramp, or in flight with ground
        contact); only ``flying`` ones keep MPC_THR_MIN, the others may go down to zero thrust."""
        self._acc_low[:, 2] = np.where(flying, self.acc_z_min, -self.gravity)
        self._idle[:] = idle
        self._any_idle = bool(idle.any())

    def acceleration(self, velocity_sp: np.ndarray, velocity: np.ndarray, dt: float) -> np.ndarray:
        """Acceleration command (N, 3), m/s^2, world ENU, from setpoint and measured velocity (m/s); updates the integrators.

        :meth:`set_setpoint` then :meth:`track`; the result is a buffer overwritten by the next call.
        """
        self.set_setpoint(velocity_sp)
        return self.track(velocity, dt)

    def set_setpoint(self, velocity_sp: np.ndarray) -> None:
        """Hold velocity setpoints (N, 3), m/s, world ENU, clipped to the velocity limits, for :meth:`track`."""
        g = self.gains
        sp = np.minimum(velocity_sp, self._sp_high, out=self._setpoint)
        np.maximum(sp, self._sp_low, out=sp)
        speed_xy = np.hypot(sp[:, 0], sp[:, 1])
        if max(speed_xy.tolist()) > g.xy_vel_max_mps:  # builtin max: cheaper than numpy's at these sizes
            sp[:, :2] *= np.minimum(1.0, g.xy_vel_max_mps / speed_xy)[:, None]

    def track(self, velocity: np.ndarray, dt: float) -> np.ndarray:
        """Acceleration command (N, 3), m/s^2, world ENU, towards the held setpoints from the measured
        velocity (m/s), ``dt`` s after the previous call; updates the integrators.

        The result is a buffer overwritten by the next call.
        """
        if dt != self._dt:
            self._dt, self._d_per_dt, self._i_dt = dt, self.d / dt, self.i * dt
        error = np.subtract(self._setpoint, velocity, self._error)
        acc, demanded = self._acc, self._demanded
        self._pid(error, velocity, out=demanded)
        self._saturate(demanded, out=acc)
        if self._any_idle:
            idle = self._idle
            acc[idle, :2] = 0.0
            acc[idle, 2] = self._acc_low[idle, 2]
            demanded[idle] = acc[idle]
            error[idle] = 0.0
            self.integral[idle] = 0.0

        # anti-windup: x, y integrate the error less the clipped excess (zero when unclipped),
        # z stops integrating while saturated in the direction of its error
        excess = np.subtract(demanded, acc, demanded)
        error -= np.multiply(self._windup_gain, excess, self._windup)
        excess *= error
        error *= np.less_equal(excess, self._windup_threshold, self._integrating)
        error *= self._i_dt
        integral = self.integral
        integral += error
        np.minimum(integral, self._integral_high, out=integral)
        np.maximum(integral, self._integral_low, out=integral)
        return acc

    def _pid(self, error: np.ndarray, velocity: np.ndarray, out: np.ndarray) -> None:
        """``P e + I - D dv/dt`` into ``out`` (N, 3), m/s^2; remembers the velocity for the next derivative."""
        previous = self._previous_velocity
        if self._any_fresh:
            previous[self._fresh] = velocity[self._fresh]
            self._fresh[:] = False
            self._any_fresh = False
        change = np.subtract(velocity, previous, self._change)
        previous[...] = velocity
        np.multiply(self.p, error, out)
        out += self.integral
        change *= self._d_per_dt
        out -= change

    def _saturate(self, demanded: np.ndarray, out: np.ndarray) -> None:
        """Clip the vertical command to the thrust range, then the horizontal one to the tilt and acceleration limits."""
        np.minimum(demanded, self._acc_high, out=out)
        np.maximum(out, self._acc_low, out=out)
        limit_xy = np.add(self._acc_z, self.gravity, self._limit_xy)
        limit_xy *= self.tan_tilt
        np.minimum(limit_xy, self.gains.acc_xy_max_mps2, out=limit_xy)
        norm_xy = np.hypot(self._acc_x, self._acc_y, self._norm_xy)
        np.maximum(norm_xy, 1e-12, out=norm_xy)
        np.divide(limit_xy, norm_xy, limit_xy)
        np.minimum(limit_xy, 1.0, out=limit_xy)
        self._acc_xy *= self._limit_column


@dataclass(frozen=True)
class AttitudeGains:
    """Gains of the geometric attitude controller, per body axis (x, y, z).

    The defaults are the RotorS Pelican's (as ``gcs.config.AttitudeGainsConfig``); the paper's
    are ``K1 = K2 = 0.5 I``.

    Attributes
    ----------
    k_r : tuple of float
        Attitude-error gain K1, N m / rad.
    k_w : tuple of float
        Angular-rate-error gain K2, N m s / rad.
    """

    k_r: tuple[float, float, float] = (1.0, 1.0, 0.035)
    k_w: tuple[float, float, float] = (0.22, 0.22, 0.01)


class GeometricAttitudeController:
    """Lee-Leok-McClamroch attitude control from an acceleration command, for N vehicles (z up).

    ``f_des = m (a_cmd + g e3)`` (its vertical part kept at least ``m * min_vertical_acc``
    so the vehicle never aims its thrust downwards), ``b3d = f_des/|f_des|``,
    ``b2d = b3d x b1c / |.|`` with ``b1c = [cos psi_d, sin psi_d, 0]``,
    ``Rd = [b2d x b3d, b2d, b3d]``, ``f = f_des . R e3``,
    ``e_R = 1/2 (Rd^T R - R^T Rd)^vee``, ``e_W = W`` (setpoint tracking, ``W_d = 0``),
    ``M = -K1 e_R - K2 e_W + W x J W``.

    The yaw setpoints are held (:meth:`set_yaw`) until changed.

    Parameters
    ----------
    count : int
        Number of vehicles N.
    params : PelicanParams
        Airframe (mass, inertia, gravity).
    gains : AttitudeGains
        K1, K2 per body axis.
    min_vertical_acc_mps2 : float
        Lower bound on the vertical component of ``a_cmd + g e3``, m/s^2.
    """

    def __init__(
        self,
        count: int,
        params: PelicanParams | None = None,
        gains: AttitudeGains | None = None,
        min_vertical_acc_mps2: float = 0.1 * GRAVITY_MPS2,
    ):
        self.params = p = params or PelicanParams()
        self.gains = gains or AttitudeGains()
        self.min_vertical = min_vertical_acc_mps2
        fk = flight_kernels
        self._constants = np.zeros(fk.ATTITUDE_CONSTANT_SHAPE)  # the moment map, gravity, least f_z / m, mass
        self._constants[fk.MOMENT_MAP:fk.MOMENT_MAP + 15] = self._moment_matrix(p, self.gains)
        self._constants[fk.ATTITUDE_SCALARS] = p.gravity_mps2, self.min_vertical, p.mass_kg
        # one row per vehicle in the kernels' layout: -hat(b1c), f_des / m, Rd^T
        self.state = np.zeros((count, fk.ATTITUDE_COLUMNS))
        self._force = self.state[:, fk.FORCE:fk.FORCE + 3]
        self._desired_t = self.state[:, fk.DESIRED_T:fk.DESIRED_T + 9].reshape(count, 3, 3)
        self._work = np.zeros(fk.WORK_SHAPE)
        # control()'s inputs and outputs in the kernels' layouts (the world passes its own to fly)
        self._commands = np.zeros((count, fk.COMMAND_COLUMNS))
        self._bodies = np.zeros((count, fk.BODY_COLUMNS))
        self._thrust, self._moment = self._commands[:, fk.WRENCH], self._commands[:, fk.WRENCH + 1:fk.WRENCH + 4]
        #: the controller's arguments of flight_kernels.fly (controllers, attitude_constants)
        self.kernel_arguments = (self.state, self._constants)
        self._yaw_values: list[float] | None = None
        self.set_yaw(np.zeros(count))

    @staticmethod
    def _moment_matrix(p: PelicanParams, gains: AttitudeGains) -> np.ndarray:
        """(15, 3) map from the features [Rd^T R (9, row-major), W (3), W_y W_z, W_z W_x, W_x W_y] to
        ``M = -K1 e_R - K2 W + W x J W``, N m.

        ``e_R = (P - P^T)^vee / 2`` with ``P = Rd^T R``: ``e_R = (P21 - P12, P02 - P20, P10 - P01) / 2``;
        ``(W x J W)_i = (J_k - J_j) W_j W_k`` for the cyclic (i, j, k).
        """
        k_r, k_w = np.array(gains.k_r, dtype=float), np.array(gains.k_w, dtype=float)
        jx, jy, jz = p.inertia_kgm2
        matrix = np.zeros((15, 3))
        for axis, (plus, minus) in enumerate(((7, 5), (2, 6), (3, 1))):
            matrix[plus, axis], matrix[minus, axis] = -0.5 * k_r[axis], 0.5 * k_r[axis]
        matrix[9:12] = np.diag(-k_w)
        matrix[12:15] = np.diag([jz - jy, jx - jz, jy - jx])
        return matrix

    def set_yaw(self, yaw_rad: np.ndarray) -> None:
        """Hold yaw setpoints (N,), rad, measured in ENU from east (x) towards north (y)."""
        yaw = np.array(yaw_rad, dtype=float)
        values = yaw.tolist()
        if values == self._yaw_values:
            return  # held already (most calls: setpoints arrive every tick, headings rarely change)
        self.yaw, self._yaw_values = yaw, values
        # -hat(b1c) for b1c = [c, s, 0]: rows [0, 0, -s], [0, 0, c], [s, -c, 0]
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        cross = self.state[:, flight_kernels.HEADING_CROSS:flight_kernels.HEADING_CROSS + 9]
        cross[:, 5], cross[:, 6] = c, s
        np.negative(s, cross[:, 2])
        np.negative(c, cross[:, 7])

    def desired_rotation(self, acc_cmd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Desired specific thrust vector (N, 3), m/s^2 world ENU, and desired rotations (N, 3, 3) body-to-world.

        Parameters
        ----------
        acc_cmd : ndarray, shape (N, 3)
            Acceleration command, world ENU, m/s^2 (gravity not included).

        Returns
        -------
        specific_force : ndarray, shape (N, 3)
            ``f_des / m``; a buffer overwritten by the next call.
        desired : ndarray, shape (N, 3, 3)
            ``Rd``, a transposed view of a buffer overwritten by the next call.
        """
        count = len(self.state)
        self.control(acc_cmd, np.tile(np.eye(3), (count, 1, 1)), np.zeros((count, 3)))
        return self._force, self._desired_t.transpose(0, 2, 1)

    def control(self, acc_cmd: np.ndarray, rotation: np.ndarray, body_rates: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Collective thrust (N,), N, and body moments (N, 3), N m, for the held yaw setpoints.

        Both are buffers overwritten by the next call.

        Parameters
        ----------
        acc_cmd : ndarray, shape (N, 3)
            Acceleration command, world ENU, m/s^2.
        rotation : ndarray, shape (N, 3, 3)
            Current body-to-world rotations.
        body_rates : ndarray, shape (N, 3)
            Current body angular velocities, rad/s.
        """
        fk, bodies = flight_kernels, self._bodies
        self._commands[:, fk.ACC_CMD:fk.ACC_CMD + 3] = acc_cmd
        bodies[:, fk.ROTATION:fk.ROTATION + 9] = np.reshape(rotation, (-1, 9))
        bodies[:, fk.RATES:fk.RATES + 3] = body_rates
        flight_kernels.attitude(self._commands, self.state, self._constants, bodies, self._work)
        return self._thrust, self._moment


def velocity_for_position(p_sp: np.ndarray, p: np.ndarray, kp: float | np.ndarray, vmax: float | np.ndarray) -> np.ndarray:
    """Velocity setpoints (N, 3), m/s, that hold or fly to positions: ``kp (p_sp - p)`` saturated in norm.

    Parameters
    ----------
    p_sp, p : ndarray, shape (N, 3)
        Target and current positions, world ENU, m.
    kp : float or ndarray, shape (N,)
        Position gain, 1/s.
    vmax : float or ndarray, shape (N,)
        Speed limit, m/s (applied to the norm of the 3-D velocity).
    """
    velocity = np.asarray(kp, dtype=float)[..., None] * (np.asarray(p_sp, dtype=float) - p)
    speed = np.linalg.norm(velocity, axis=1)
    scale = np.minimum(1.0, np.asarray(vmax, dtype=float) / np.maximum(speed, 1e-12))
    return velocity * scale[:, None]
