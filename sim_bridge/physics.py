"""Rigid-body quadrotor physics for N vehicles at once (numpy, fixed step).

Frames: world ENU (x east, y north, z up); body FLU (x forward, y left, z up, thrust along
body +z). ``rotation[i]`` maps body to world vectors. SI units throughout.

Integration is semi-implicit Euler at a fixed step: rotor speeds (exact first-order lag),
then translational velocity and position, then body rates and the attitude, which is
advanced with the exact exponential map of the new body rates (Rodrigues), so it stays a
rotation to rounding; a cheap polar correction every ``orthonormalize_every`` steps removes
the accumulated rounding.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

GRAVITY_MPS2 = 9.81

# hat(w).reshape(9) == w @ _HAT for w of shape (3,): the skew matrix as a linear map.
_HAT = np.zeros((3, 9))
_HAT[2, 1], _HAT[1, 2], _HAT[0, 5] = -1.0, 1.0, -1.0
_HAT[2, 3], _HAT[1, 6], _HAT[0, 7] = 1.0, -1.0, 1.0


@dataclass(frozen=True)
class PelicanParams:
    """The AscTec Pelican of RotorS (``pelican.xacro``), a plausible, not identified, airframe.

    Attributes
    ----------
    mass_kg : float
        Total mass, kg.
    inertia_kgm2 : tuple of float
        Principal moments of inertia (Ixx, Iyy, Izz) about body FLU axes, kg m^2.
    arm_length_m : float
        Distance from the centre of mass to each rotor axis, m.
    rotor_angles_deg : tuple of float
        Azimuth of each rotor arm from body +x towards +y, deg ("+" layout: front, left, back, right).
    rotor_ccw : tuple of bool
        Spin direction seen from above: the front and back rotors turn clockwise, left and right
        counter-clockwise. A clockwise rotor yaws the body counter-clockwise (+z) and vice versa.
    k_thrust : float
        Thrust per squared rotor speed, N s^2 / rad^2 (F = k w^2).
    k_moment_m : float
        Yaw drag moment per unit thrust, m (|Mz| = k_moment F).
    max_rotor_speed_radps : float
        Rotor speed limit, rad/s.
    motor_tau_up_s, motor_tau_down_s : float
        First-order rotor-speed time constants when speeding up and slowing down, s.
    rotor_drag : float
        Rotor drag coefficient, N s^2 / (rad m): each rotor adds ``-|w| rotor_drag v_perp``, with
        ``v_perp`` the velocity perpendicular to the rotor axis (body z).
    gravity_mps2 : float
        Gravitational acceleration, m/s^2 (acts along world -z).
    """

    mass_kg: float = 1.0
    inertia_kgm2: tuple[float, float, float] = (0.01, 0.01, 0.02)
    arm_length_m: float = 0.21
    rotor_angles_deg: tuple[float, float, float, float] = (0.0, 90.0, 180.0, -90.0)
    rotor_ccw: tuple[bool, bool, bool, bool] = (False, True, False, True)
    k_thrust: float = 9.9865e-6
    k_moment_m: float = 0.016
    max_rotor_speed_radps: float = 838.0
    motor_tau_up_s: float = 0.0125
    motor_tau_down_s: float = 0.025
    rotor_drag: float = 8.06428e-5
    gravity_mps2: float = GRAVITY_MPS2

    @property
    def hover_thrust_N(self) -> float:
        """Collective thrust that balances gravity, N."""
        return self.mass_kg * self.gravity_mps2

    @property
    def max_thrust_N(self) -> float:
        """Collective thrust with every rotor at its speed limit, N."""
        return 4.0 * self.k_thrust * self.max_rotor_speed_radps**2

    def allocation(self) -> np.ndarray:
        """Matrix (4, 4) from rotor thrusts (N) to [collective thrust (N), body moments (N m)]."""
        angles = np.radians(self.rotor_angles_deg)
        arm = self.arm_length_m
        yaw_sign = np.where(self.rotor_ccw, -1.0, 1.0)
        return np.vstack([np.ones(4), arm * np.sin(angles), -arm * np.cos(angles), yaw_sign * self.k_moment_m])


class QuadrotorBodies:
    """N quadrotors integrated together, state held as arrays.

    Parameters
    ----------
    count : int
        Number of vehicles N.
    params : PelicanParams
        Airframe shared by all vehicles.
    orthonormalize_every : int
        Steps between the polar corrections of the rotation matrices.

    Attributes
    ----------
    position : ndarray, shape (N, 3)
        Centre of mass (the feet, for contact purposes), world ENU, m.
    velocity : ndarray, shape (N, 3)
        World ENU, m/s.
    acceleration : ndarray, shape (N, 3)
        Acceleration of the last step, world ENU, m/s^2 (zero before the first step).
    rotation : ndarray, shape (N, 3, 3)
        Body-to-world rotation matrices.
    body_rates : ndarray, shape (N, 3)
        Angular velocity in the body frame, rad/s.
    rotor_speed : ndarray, shape (N, 4)
        Rotor speeds, rad/s, in the order of ``params.rotor_angles_deg``.
    thrust : ndarray, shape (N,)
        Collective thrust the rotors produce now, N.
    """

    def __init__(self, count: int, params: PelicanParams | None = None, orthonormalize_every: int = 200):
        self.count = int(count)
        self.params = params or PelicanParams()
        p = self.params
        self.position = np.zeros((count, 3))
        self.velocity = np.zeros((count, 3))
        self.acceleration = np.zeros((count, 3))
        self.rotation = np.tile(np.eye(3), (count, 1, 1))
        self.body_rates = np.zeros((count, 3))
        self.rotor_speed = np.zeros((count, 4))
        self.thrust = np.zeros(count)
        self._allocation_t = p.allocation().T.copy()
        self._mixer_t = (np.linalg.inv(p.allocation()) / p.k_thrust).T.copy()
        self._inertia = np.array(p.inertia_kgm2, dtype=float)
        jx, jy, jz = self._inertia
        self._gyro = np.array([jy - jz, jz - jx, jx - jy]) / self._inertia
        self._max_speed_sq = p.max_rotor_speed_radps**2
        self._orthonormalize_every = int(orthonormalize_every)
        self._steps = 0
        self._dt = -1.0
        self._lag_up = self._lag_down = 0.0
        self._wrench = np.zeros((count, 4))
        self._identity = np.eye(3)

    def _set_dt(self, dt: float) -> None:
        self._dt = dt
        self._lag_up = -np.expm1(-dt / self.params.motor_tau_up_s)
        self._lag_down = -np.expm1(-dt / self.params.motor_tau_down_s)

    def rotor_speed_command(self, thrust_N: np.ndarray, moment_Nm: np.ndarray) -> np.ndarray:
        """Mixer: rotor speeds (N, 4), rad/s, that produce thrust (N,) in N and body moments (N, 3) in N m.

        Squared speeds are clipped to ``[0, max_rotor_speed^2]``, so saturated demands are not met.
        """
        self._wrench[:, 0] = thrust_N
        self._wrench[:, 1:] = moment_Nm
        speed_sq = self._wrench @ self._mixer_t
        np.clip(speed_sq, 0.0, self._max_speed_sq, out=speed_sq)
        return np.sqrt(speed_sq, out=speed_sq)

    def step(self, dt: float, thrust_N: np.ndarray, moment_Nm: np.ndarray) -> None:
        """Advance every vehicle by ``dt`` seconds under commanded thrust and body moments.

        Parameters
        ----------
        dt : float
            Step, s.
        thrust_N : ndarray, shape (N,)
            Commanded collective thrust along body +z, N.
        moment_Nm : ndarray, shape (N, 3)
            Commanded body moments, N m.
        """
        if dt != self._dt:
            self._set_dt(dt)
        p = self.params
        speed_cmd = self.rotor_speed_command(thrust_N, moment_Nm)
        speed = self.rotor_speed
        speed_cmd -= speed
        speed += np.where(speed_cmd > 0.0, self._lag_up, self._lag_down) * speed_cmd

        wrench = (p.k_thrust * speed * speed) @ self._allocation_t
        self.thrust = wrench[:, 0]
        b3 = self.rotation[:, :, 2]
        v = self.velocity
        along = (v * b3).sum(axis=1)
        drag = (-p.rotor_drag / p.mass_kg) * speed.sum(axis=1)
        acc = (self.thrust / p.mass_kg - drag * along)[:, None] * b3 + drag[:, None] * v
        acc[:, 2] -= p.gravity_mps2
        self.acceleration = acc
        v += acc * dt
        self.position += v * dt

        w = self.body_rates
        gyroscopic = w[:, [1, 2, 0]]
        gyroscopic *= w[:, [2, 0, 1]]
        gyroscopic *= self._gyro
        w += (wrench[:, 1:] / self._inertia + gyroscopic) * dt

        self._rotate(w * dt)
        self._steps += 1
        if self._steps % self._orthonormalize_every == 0:
            self.orthonormalize()

    def _rotate(self, angle: np.ndarray) -> None:
        """Right-multiply the rotations by exp(hat(angle)) for body-frame rotation vectors (N, 3), rad."""
        theta_sq = (angle * angle).sum(axis=1)
        a = 1.0 - theta_sq * (1.0 / 6.0 - theta_sq / 120.0)
        b = 0.5 - theta_sq * (1.0 / 24.0 - theta_sq / 720.0)
        skew = (angle @ _HAT).reshape(-1, 3, 3)
        increment = skew @ skew
        increment *= b[:, None, None]
        skew *= a[:, None, None]
        increment += skew
        increment += self._identity
        self.rotation = self.rotation @ increment

    def orthonormalize(self) -> None:
        """One polar (Newton) step R <- R (3 I - R^T R) / 2 on every rotation matrix."""
        r = self.rotation
        self.rotation = r @ (1.5 * self._identity - 0.5 * (r.transpose(0, 2, 1) @ r))
