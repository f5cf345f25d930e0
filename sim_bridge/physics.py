"""Rigid-body quadrotor physics for N vehicles at once (compiled, fixed step).

Frames: world ENU (x east, y north, z up); body FLU (x forward, y left, z up, thrust along
body +z). ``rotation[i]`` maps body to world vectors. SI units throughout.

Integration is semi-implicit Euler at a fixed step: rotor speeds (exact first-order lag),
then translational velocity and position, then body rates and the attitude, which is
advanced by the second-order truncation ``I + S + S^2/2`` of the exponential map of the new
body rates (``S = hat(W dt)``; orthogonal to ``|W dt|^4 / 4`` per step); a cheap polar
correction every ``orthonormalize_every`` steps removes the accumulated drift. Thrust, rotor
drag and moments act over a step with the rotor speeds' exact mean over it (under the lag,
towards the held command), not their end values, which would lead the forces by half a step:
with it a 5 ms step (the 200 Hz default) follows a velocity step within about 1 % of a 0.25 ms
step's response, as closely as a 2 ms step did with the end values.

The arithmetic is in :mod:`sim_bridge.flight_kernels` (numba); this class holds the state, in
place in preallocated arrays, and folds the airframe and the step into the kernels' constants.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim_bridge import flight_kernels

GRAVITY_MPS2 = 9.81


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
        Centre of mass (the feet, for contact purposes), world ENU, m (updated in place: assign
        into it, do not rebind it; the same for the other state arrays).
    velocity : ndarray, shape (N, 3)
        World ENU, m/s.
    rotation : ndarray, shape (N, 3, 3)
        Body-to-world rotation matrices.
    body_rates : ndarray, shape (N, 3)
        Angular velocity in the body frame, rad/s.
    rotor_speed : ndarray, shape (N, 4)
        Rotor speeds, rad/s, in the order of ``params.rotor_angles_deg``.
    """

    def __init__(self, count: int, params: PelicanParams | None = None, orthonormalize_every: int = 100):
        self.count = int(count)
        self.params = p = params or PelicanParams()
        self.position = np.zeros((count, 3))
        self.velocity = np.zeros((count, 3))
        self.rotation = np.tile(np.eye(3), (count, 1, 1))
        self.body_rates = np.zeros((count, 3))
        self.rotor_speed = np.zeros((count, 4))
        self._speed_cmd = np.zeros((count, 4))
        self._velocity_change = np.zeros((count, 3))
        self._steps = np.zeros(1, dtype=np.int64)  # steps taken, counted by the kernels
        self._scratch = np.zeros((3, 3, 3))
        allocation = p.allocation()
        self._mixer_t = (np.linalg.inv(allocation) / p.k_thrust).T.copy()
        self._allocation_t = (p.k_thrust * allocation).T.copy()
        self._inertia = np.array(p.inertia_kgm2, dtype=float)
        jx, jy, jz = self._inertia
        self._gyro = np.array([jy - jz, jz - jx, jx - jy]) / self._inertia
        self._max_speed_sq = p.max_rotor_speed_radps**2
        self._faster_up = p.motor_tau_up_s <= p.motor_tau_down_s
        self._orthonormalize_every = int(orthonormalize_every)
        self._dt = math.nan

    def _set_dt(self, dt: float) -> None:
        """Fold the step ``dt`` (s) into the kernels' constants (see :func:`flight_kernels._advance_vehicle`)."""
        p = self.params
        self._dt = dt
        closed_up, mean_up = self._lag_factors(dt, p.motor_tau_up_s)
        closed_down, mean_down = self._lag_factors(dt, p.motor_tau_down_s)
        self._coefficients = np.array([closed_up, mean_up, closed_down, mean_down, -p.rotor_drag * dt / p.mass_kg,
                                       -p.gravity_mps2 * dt, dt / math.sqrt(2.0), 1.0 / math.sqrt(2.0), dt])
        scale = np.concatenate([[dt / p.mass_kg], dt / self._inertia])
        self._rotor_response = self._allocation_t * scale  # [speed^2] -> [dv_z, dw_x, dw_y, dw_z]
        self._gyro_dt = self._gyro * dt
        self._kernel_arguments = (
            self._mixer_t, self._max_speed_sq, self._coefficients, self._rotor_response, self._gyro_dt,
            self._faster_up, self._orthonormalize_every, self._steps, self.position, self.velocity, self.rotation,
            self.body_rates, self.rotor_speed, self._speed_cmd, self._velocity_change, self._scratch)

    @staticmethod
    def _lag_factors(dt: float, tau: float) -> tuple[float, float]:
        """``1 - exp(-dt/tau)`` and ``1 - (tau/dt)(1 - exp(-dt/tau))``, the fractions of a rotor's
        gap to its command closed at the end of a step ``dt`` (s) and on average over it, lag ``tau`` (s)."""
        closed = -math.expm1(-dt / tau)
        return closed, 1.0 - tau * closed / dt

    def kernel_arguments(self, dt: float) -> tuple:
        """The mixer's and the bodies' arguments of :func:`flight_kernels.fly` for a step ``dt`` (s), from ``mixer_t`` on."""
        if dt != self._dt:
            self._set_dt(dt)
        return self._kernel_arguments

    @property
    def acceleration(self) -> np.ndarray:
        """Acceleration over the last step (N, 3), world ENU, m/s^2 (zero before the first step)."""
        if math.isnan(self._dt):
            return np.zeros((self.count, 3))
        return self._velocity_change / self._dt

    @property
    def thrust(self) -> np.ndarray:
        """Collective thrust the rotors produce now (N,), N."""
        return (self.rotor_speed * self.rotor_speed) @ self._allocation_t[:, 0]

    def rotor_speed_command(self, thrust_N: np.ndarray, moment_Nm: np.ndarray) -> np.ndarray:
        """Mixer: rotor speeds (N, 4), rad/s, that produce thrust (N,) in N and body moments (N, 3) in N m.

        Squared speeds are clipped to ``[0, max_rotor_speed^2]``, so saturated demands are not met.
        The result is also the command :meth:`advance` holds (a buffer overwritten by the next call).
        """
        thrust = np.ascontiguousarray(thrust_N, dtype=float).reshape(self.count)
        moment = np.ascontiguousarray(moment_Nm, dtype=float).reshape(self.count, 3)
        flight_kernels.mix(thrust, moment, self._mixer_t, self._max_speed_sq, self._speed_cmd)
        return self._speed_cmd

    def step(self, dt: float, thrust_N: np.ndarray, moment_Nm: np.ndarray) -> None:
        """Command thrust and body moments (:meth:`rotor_speed_command`), then :meth:`advance` by ``dt``.

        Parameters
        ----------
        dt : float
            Step, s.
        thrust_N : ndarray, shape (N,)
            Commanded collective thrust along body +z, N.
        moment_Nm : ndarray, shape (N, 3)
            Commanded body moments, N m.
        """
        self.rotor_speed_command(thrust_N, moment_Nm)
        self.advance(dt)

    def advance(self, dt: float) -> None:
        """Advance every vehicle by ``dt`` seconds towards the rotor speeds last commanded: rotor lag (end
        and mean speeds), thrust, drag and moments from the mean speeds, velocity and position, body rates
        (Euler's equations) and the rotation increment."""
        flight_kernels.advance(self.count, *self.kernel_arguments(dt)[2:])
