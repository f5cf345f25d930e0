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
SI units; arrays shaped (N, 3). As in :mod:`sim_bridge.physics`, the per-step arithmetic of the
PX4 loop and the attitude controller is compiled (:mod:`sim_bridge.flight_kernels`) and works in
place on preallocated buffers; the classes hold the state and fold the gains into constants.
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
        self.acc_z_min = gravity_mps2 * (g.thr_min / g.thr_hover - 1.0)
        self.acc_z_max = gravity_mps2 * (g.thr_max / g.thr_hover - 1.0)
        self.tan_tilt = math.tan(math.radians(g.tilt_max_deg))
        inf = math.inf
        # per axis (rows of flight_kernels.px4_velocity's axis constants): P, I dt and D / dt (set with
        # dt); the bounds of the setpoint, the command and the integrator (x, y unbounded here: their
        # limits act on the horizontal norm); the tracking anti-windup gain (none on z, whose
        # integrator stops instead) and the threshold on excess * error below which an axis keeps
        # integrating (always for x, y)
        self._axis = np.array([
            [g.xy_p, g.xy_p, g.z_p], [g.xy_i, g.xy_i, g.z_i], [g.xy_d, g.xy_d, g.z_d],
            [-inf, -inf, -g.z_vel_max_down_mps], [inf, inf, g.z_vel_max_up_mps],
            [-inf, -inf, self.acc_z_min], [inf, inf, self.acc_z_max],
            [-inf, -inf, -gravity_mps2], [inf, inf, gravity_mps2],
            [2.0 / g.xy_p, 2.0 / g.xy_p, 0.0], [inf, inf, 0.0]])
        self.p, self.i, self.d = self._axis[0].copy(), self._axis[1].copy(), self._axis[2].copy()
        self._limits = np.array([g.xy_vel_max_mps, gravity_mps2, self.tan_tilt, g.acc_xy_max_mps2])
        self.integral = np.zeros((count, 3))
        self._previous_velocity = np.zeros((count, 3))
        self._fresh = np.ones(count, dtype=bool)
        self._dt = math.nan
        self._setpoint = np.zeros((count, 3))
        self._acc = np.zeros((count, 3))

    def reset(self, mask: np.ndarray) -> None:
        """Clear the integrators and the derivative history of the vehicles in ``mask`` (N,) bool."""
        self.integral[mask] = 0.0
        self._fresh |= mask

    def acceleration(self, velocity_sp: np.ndarray, velocity: np.ndarray, dt: float) -> np.ndarray:
        """Acceleration command (N, 3), m/s^2, world ENU, from setpoint and measured velocity (m/s); updates the integrators.

        :meth:`set_setpoint` then :meth:`track`; the result is a buffer overwritten by the next call.
        """
        self.set_setpoint(velocity_sp)
        return self.track(velocity, dt)

    def set_setpoint(self, velocity_sp: np.ndarray) -> None:
        """Hold velocity setpoints (N, 3), m/s, world ENU, for :meth:`track` (which clips them to the velocity limits)."""
        self._setpoint[...] = velocity_sp

    def track(self, velocity: np.ndarray, dt: float) -> np.ndarray:
        """Acceleration command (N, 3), m/s^2, world ENU, towards the held setpoints from the measured
        velocity (m/s), ``dt`` s after the previous call; updates the integrators.

        The result is a buffer overwritten by the next call.
        """
        if dt != self._dt:
            self._dt = dt
            self._axis[1], self._axis[2] = self.i * dt, self.d / dt
        flight_kernels.px4_velocity(self._setpoint, velocity, self.integral, self._previous_velocity, self._fresh,
                                    self._axis, self._limits, self._acc)
        return self._acc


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
        jx, jy, jz = p.inertia_kgm2
        # rows K1 / 2, -K2 and the inertia differences of W x J W: (W x J W)_i = (J_k - J_j) W_j W_k, (i, j, k) cyclic
        self._moment_gains = np.array([0.5 * np.array(self.gains.k_r, dtype=float), -np.array(self.gains.k_w, dtype=float),
                                       [jz - jy, jx - jz, jy - jx]])
        self._heading = np.zeros((count, 2))  # cos and sin of the yaw setpoints
        self._force = np.zeros((count, 3))
        self._desired_t = np.zeros((count, 3, 3))  # Rd^T
        self._thrust = np.zeros(count)
        self._moment = np.zeros((count, 3))
        # the controller's arguments of flight_kernels.fly (heading to desired_t)
        self.kernel_arguments = (self._heading, p.gravity_mps2, self.min_vertical, p.mass_kg, self._moment_gains,
                                 self._force, self._desired_t)
        self._yaw_values: list[float] | None = None
        self.set_yaw(np.zeros(count))

    def set_yaw(self, yaw_rad: np.ndarray) -> None:
        """Hold yaw setpoints (N,), rad, measured in ENU from east (x) towards north (y)."""
        yaw = np.array(yaw_rad, dtype=float)
        values = yaw.tolist()
        if values == self._yaw_values:
            return  # held already (most calls: setpoints arrive every tick, headings rarely change)
        self.yaw, self._yaw_values = yaw, values
        np.cos(yaw, self._heading[:, 0])
        np.sin(yaw, self._heading[:, 1])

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
        count = len(self._thrust)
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
        p = self.params
        flight_kernels.attitude(np.ascontiguousarray(acc_cmd, dtype=float), self._heading, rotation, body_rates,
                                p.gravity_mps2, self.min_vertical, p.mass_kg, self._moment_gains,
                                self._force, self._desired_t, self._thrust, self._moment)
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
