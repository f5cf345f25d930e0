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
        fk = flight_kernels
        # one row per vehicle in the kernels' layout; the attributes are views of it
        self.state = np.zeros((count, fk.BODY_COLUMNS))
        self.position = self.state[:, fk.POSITION:fk.POSITION + 3]
        self.velocity = self.state[:, fk.VELOCITY:fk.VELOCITY + 3]
        self.rotation = self.state[:, fk.ROTATION:fk.ROTATION + 9].reshape(count, 3, 3)
        self.rotation[:] = np.eye(3)
        self.body_rates = self.state[:, fk.RATES:fk.RATES + 3]
        self.state[:, fk.RATES + 3] = 1.0
        self.rotor_speed = self.state[:, fk.ROTOR_SPEED:fk.ROTOR_SPEED + 4]
        self._velocity_change = self.state[:, fk.VELOCITY_CHANGE:fk.VELOCITY_CHANGE + 3]
        self._commands = np.zeros((count, fk.COMMAND_COLUMNS))  # the mixer's input
        self._steps = np.zeros(1, dtype=np.int64)  # steps taken, counted by the kernel
        self._work = np.zeros(fk.WORK_SHAPE)
        allocation = p.allocation()
        # the kernels' constants: rotor response, rotation map (both set with the step), mixer, scalars
        self._constants = np.zeros(fk.BODY_CONSTANT_SHAPE)
        self._response = self._constants[fk.RESPONSE:fk.RESPONSE + 11, :8]
        self._rotation_map = self._constants[fk.ROTATION_MAP:fk.ROTATION_MAP + 4, :9]
        self._mixer_t = self._constants[fk.MIXER:fk.MIXER + 4, :4]
        self._mixer_t[:] = (np.linalg.inv(allocation) / p.k_thrust).T
        self._allocation_t = (p.k_thrust * allocation).T.copy()
        self._inertia = np.array(p.inertia_kgm2, dtype=float)
        jx, jy, jz = self._inertia
        self._gyro = np.array([jy - jz, jz - jx, jx - jy]) / self._inertia
        # the scalars (_set_dt fills in those of the step); tau_up <= tau_down: the faster lag has the
        # larger fractions of the gap, so the larger change applies
        self._scalars = self._constants[fk.SCALARS]
        self._scalars[fk.MAX_SPEED_SQ] = p.max_rotor_speed_radps**2
        self._scalars[fk.PICK_MAX] = float(p.motor_tau_up_s <= p.motor_tau_down_s)
        self._scalars[fk.ORTHONORMALIZE_EVERY] = int(orthonormalize_every)
        self._dt = math.nan
        self._kernel_arguments = (self.state, self._constants, self._steps, self._work)

    def _set_dt(self, dt: float) -> None:
        """Fold the step into the kernels' constants (:func:`flight_kernels._advance_vehicle`).

        ``rotor @ _response`` is, over one step, the drag factor (-, per unit body velocity),
        the velocity change along body z (m/s) and the body-rate change (rad/s) from the
        moments and the gyroscopic terms.
        """
        p, fk = self.params, flight_kernels
        # fractions of the gap to the command: closed at the end of the step, and on average over it
        self._scalars[fk.LAGS:fk.LAGS + 4] = self._lag_factors(dt, p.motor_tau_up_s) + self._lag_factors(dt, p.motor_tau_down_s)
        self._scalars[fk.GRAVITY_DT], self._scalars[fk.DT] = -p.gravity_mps2 * dt, dt
        scale = np.concatenate([[dt / p.mass_kg], dt / self._inertia])
        response = self._allocation_t * scale  # [speed^2] -> [dv_z, dw_x, dw_y, dw_z]
        self._response[:4, 4:] = response
        self._response[4:8, 0:2] = -p.rotor_drag * dt / p.mass_kg
        self._response[8:, 5:] = np.diag(self._gyro * dt)
        # [W, 1] -> (I + hat(W dt)) / sqrt 2, row-major: hat(w).reshape(9) == w @ hat_map
        hat_map = np.zeros((3, 9))
        hat_map[2, 1], hat_map[1, 2], hat_map[0, 5] = -1.0, 1.0, -1.0
        hat_map[2, 3], hat_map[1, 6], hat_map[0, 7] = 1.0, -1.0, 1.0
        self._rotation_map[:3], self._rotation_map[3] = hat_map * dt, np.eye(3).reshape(9)
        self._rotation_map /= math.sqrt(2.0)
        self._dt = dt

    def kernel_arguments(self, dt: float) -> tuple:
        """The bodies' arguments of :func:`flight_kernels.fly` (``bodies`` to ``work``) for a step ``dt`` (s)."""
        if dt != self._dt:
            self._set_dt(dt)
        return self._kernel_arguments

    @staticmethod
    def _lag_factors(dt: float, tau: float) -> tuple[float, float]:
        """``1 - exp(-dt/tau)`` and ``1 - (tau/dt)(1 - exp(-dt/tau))``, the fractions of a rotor's
        gap to its command closed at the end of a step ``dt`` (s) and on average over it, lag ``tau`` (s)."""
        closed = -math.expm1(-dt / tau)
        return closed, 1.0 - tau * closed / dt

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
        fk, commands = flight_kernels, self._commands
        commands[:, fk.WRENCH] = thrust_N
        commands[:, fk.WRENCH + 1:fk.WRENCH + 4] = moment_Nm
        flight_kernels.mix(commands, self._constants, self.state)
        return self.state[:, fk.SPEED_CMD:fk.SPEED_CMD + 4]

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

    def spinning(self) -> bool:
        """Whether any rotor turns or is commanded to."""
        fk = flight_kernels
        return bool(self.state[:, fk.ROTOR_SPEED:fk.SPEED_CMD + 4].any())

    def rest(self, count: int, dt: float) -> None:
        """Count ``count`` steps of ``dt`` (s) in which every vehicle rests with its rotors stopped: what
        :meth:`advance` would change there is only its fall under gravity, which the surfaces that carry
        the vehicles undo (the velocity change stays what the step's gravity gives)."""
        self._steps[0] += count
        self._velocity_change[:] = (0.0, 0.0, -self.params.gravity_mps2 * dt)
        if dt != self._dt:
            self._set_dt(dt)

    def advance(self, dt: float) -> None:
        """Advance every vehicle by ``dt`` seconds towards the rotor speeds last commanded: rotor lag (end
        and mean speeds), thrust, drag and moments from the mean speeds, velocity and position, body rates
        (Euler's equations) and the rotation increment."""
        flight_kernels.advance(*self.kernel_arguments(dt))
