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
SI units; arrays shaped (N, 3).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim_bridge.physics import GRAVITY_MPS2, PelicanParams


def _cross(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (N, 3) arrays into ``out`` (cheaper than ``np.cross`` for small N)."""
    a0, a1, a2 = a[:, 0], a[:, 1], a[:, 2]
    b0, b1, b2 = b[:, 0], b[:, 1], b[:, 2]
    np.subtract(a1 * b2, a2 * b1, out=out[:, 0])
    np.subtract(a2 * b0, a0 * b2, out=out[:, 1])
    np.subtract(a0 * b1, a1 * b0, out=out[:, 2])
    return out


def _row_norm(a: np.ndarray) -> np.ndarray:
    """Euclidean norm of each row of an (N, 3) array."""
    return np.sqrt((a * a).sum(axis=1))


def heading_vectors(yaw_rad: np.ndarray) -> np.ndarray:
    """Horizontal unit vectors ``[cos psi, sin psi, 0]`` (N, 3), world ENU, for yaw angles (N,) in rad.

    Yaw is measured in ENU from east (x) towards north (y).
    """
    yaw = np.asarray(yaw_rad, dtype=float)
    return np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], axis=-1)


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

    def acceleration(self, velocity_sp: np.ndarray, velocity: np.ndarray, dt: float) -> np.ndarray:
        """Acceleration command (N, 3), m/s^2, world ENU, from setpoint and measured velocity (m/s)."""
        return (velocity_sp - velocity) * self.gain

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
        self.integral = np.zeros((count, 3))
        self._previous_velocity = np.zeros((count, 3))
        self._fresh = np.ones(count, dtype=bool)

    def reset(self, mask: np.ndarray) -> None:
        """Clear the integrators and the derivative history of the vehicles in ``mask`` (N,) bool."""
        self.integral[mask] = 0.0
        self._fresh[mask] = True

    def acceleration(self, velocity_sp: np.ndarray, velocity: np.ndarray, dt: float) -> np.ndarray:
        """Acceleration command (N, 3), m/s^2, world ENU, from setpoint and measured velocity (m/s); updates the integrators."""
        g = self.gains
        sp = velocity_sp.copy()
        speed_xy = np.hypot(sp[:, 0], sp[:, 1])
        sp[:, :2] *= np.minimum(1.0, g.xy_vel_max_mps / np.maximum(speed_xy, 1e-12))[:, None]
        np.clip(sp[:, 2], -g.z_vel_max_down_mps, g.z_vel_max_up_mps, out=sp[:, 2])
        error = sp - velocity

        self._previous_velocity[self._fresh] = velocity[self._fresh]
        self._fresh[:] = False
        velocity_dot = (velocity - self._previous_velocity) / dt
        self._previous_velocity[:] = velocity
        acc = self.p * error + self.integral - self.d * velocity_dot

        acc_z = acc[:, 2]
        saturated_z = ((acc_z >= self.acc_z_max) & (error[:, 2] > 0.0)) | ((acc_z <= self.acc_z_min) & (error[:, 2] < 0.0))
        np.clip(acc_z, self.acc_z_min, self.acc_z_max, out=acc_z)
        limit_xy = np.minimum(g.acc_xy_max_mps2, (self.gravity + acc_z) * self.tan_tilt)
        demanded_xy = acc[:, :2].copy()
        norm_xy = np.hypot(demanded_xy[:, 0], demanded_xy[:, 1])
        acc[:, :2] *= np.minimum(1.0, limit_xy / np.maximum(norm_xy, 1e-12))[:, None]

        error[:, :2] -= (2.0 / g.xy_p) * (demanded_xy - acc[:, :2])
        error[:, 2] = np.where(saturated_z, 0.0, error[:, 2])
        self.integral += self.i * error * dt
        np.clip(self.integral[:, 2], -self.gravity, self.gravity, out=self.integral[:, 2])
        return acc


@dataclass(frozen=True)
class AttitudeGains:
    """Gains of the geometric attitude controller, per body axis (x, y, z).

    Attributes
    ----------
    k_r : tuple of float
        Attitude-error gain, N m / rad (the paper's K1).
    k_w : tuple of float
        Angular-rate-error gain, N m s / rad (the paper's K2).
    """

    k_r: tuple[float, float, float] = (0.5, 0.5, 0.5)
    k_w: tuple[float, float, float] = (0.5, 0.5, 0.5)

    @classmethod
    def isotropic(cls, k1: float, k2: float) -> "AttitudeGains":
        """``K1 = k1 I``, ``K2 = k2 I`` (the form of ``sim.attitude_gains``)."""
        return cls((k1, k1, k1), (k2, k2, k2))


class GeometricAttitudeController:
    """Lee-Leok-McClamroch attitude control from an acceleration command, for N vehicles (z up).

    ``f_des = m (a_cmd + g e3)`` (its vertical part kept at least ``m * min_vertical_acc``
    so the vehicle never aims its thrust downwards), ``b3d = f_des/|f_des|``,
    ``b2d = b3d x b1c / |.|`` with ``b1c`` the yaw heading, ``Rd = [b2d x b3d, b2d, b3d]``,
    ``f = f_des . R e3``, ``e_R = 1/2 (Rd^T R - R^T Rd)^vee``, ``e_W = W`` (setpoint tracking,
    ``W_d = 0``), ``M = -K1 e_R - K2 e_W + W x J W``.

    Parameters
    ----------
    params : PelicanParams
        Airframe (mass, inertia, gravity).
    gains : AttitudeGains
        K1, K2 per body axis.
    min_vertical_acc_mps2 : float
        Lower bound on the vertical component of ``a_cmd + g e3``, m/s^2.
    """

    def __init__(self, params: PelicanParams | None = None, gains: AttitudeGains | None = None, min_vertical_acc_mps2: float = 0.1 * GRAVITY_MPS2):
        self.params = p = params or PelicanParams()
        self.gains = gains or AttitudeGains()
        self.k_r = np.array(self.gains.k_r, dtype=float)
        self.k_w = np.array(self.gains.k_w, dtype=float)
        self.min_vertical = min_vertical_acc_mps2
        jx, jy, jz = p.inertia_kgm2
        self._gyro = np.array([jz - jy, jx - jz, jy - jx])
        self._count = -1

    def _allocate(self, count: int) -> None:
        self._count = count
        self._desired = np.empty((count, 3, 3))
        self._b2 = np.empty((count, 3))

    def desired_rotation(self, acc_cmd: np.ndarray, heading: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Desired thrust vector (N, 3), N, world ENU, and desired rotation (N, 3, 3) body-to-world.

        Parameters
        ----------
        acc_cmd : ndarray, shape (N, 3)
            Acceleration command, world ENU, m/s^2 (gravity not included).
        heading : ndarray, shape (N, 3)
            Desired heading ``b1c``, horizontal unit vectors (see :func:`heading_vectors`).
        """
        count = acc_cmd.shape[0]
        if count != self._count:
            self._allocate(count)
        p = self.params
        force = acc_cmd.copy()
        force[:, 2] += p.gravity_mps2
        np.maximum(force[:, 2], self.min_vertical, out=force[:, 2])
        force *= p.mass_kg
        rd = self._desired
        b3 = rd[:, :, 2]
        np.divide(force, _row_norm(force)[:, None], out=b3)
        b2 = _cross(b3, heading, self._b2)
        b2 /= _row_norm(b2)[:, None]
        rd[:, :, 1] = b2
        _cross(b2, b3, rd[:, :, 0])
        return force, rd

    def control(self, acc_cmd: np.ndarray, heading: np.ndarray, rotation: np.ndarray, body_rates: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Collective thrust (N,), N, and body moments (N, 3), N m.

        Parameters
        ----------
        acc_cmd : ndarray, shape (N, 3)
            Acceleration command, world ENU, m/s^2.
        heading : ndarray, shape (N, 3)
            Desired heading ``b1c`` (see :func:`heading_vectors`).
        rotation : ndarray, shape (N, 3, 3)
            Current body-to-world rotations.
        body_rates : ndarray, shape (N, 3)
            Current body angular velocities, rad/s.
        """
        force, rd = self.desired_rotation(acc_cmd, heading)
        thrust = (force * rotation[:, :, 2]).sum(axis=1)
        q = rd.transpose(0, 2, 1) @ rotation
        q -= q.transpose(0, 2, 1)
        e_r = q[:, [2, 0, 1], [1, 2, 0]]
        e_r *= -0.5 * self.k_r
        moment = e_r - self.k_w * body_rates
        moment += body_rates[:, [1, 2, 0]] * body_rates[:, [2, 0, 1]] * self._gyro
        return thrust, moment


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
    speed = _row_norm(velocity)
    scale = np.minimum(1.0, np.asarray(vmax, dtype=float) / np.maximum(speed, 1e-12))
    return velocity * scale[:, None]
