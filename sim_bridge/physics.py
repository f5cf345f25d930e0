"""Rigid-body quadrotor physics for N vehicles at once (numpy, fixed step).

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

The step is bound by numpy's per-call overhead (the arrays are tiny), so it works in place on
preallocated buffers and their prebuilt views, and passes outputs positionally
(``np.add(a, b, out)``: the ``out=`` keyword costs some 10 % more per call at these sizes;
``np.minimum`` and ``np.maximum`` keep the keyword, their positional form is deprecated).
Products of 2-D arrays use ``a.dot(b, out)``, about half the per-call cost of ``np.matmul``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

GRAVITY_MPS2 = 9.81

# hat(w).reshape(9) == w @ HAT_MAP for w of shape (3,): the skew matrix as a linear map.
HAT_MAP = np.zeros((3, 9))
HAT_MAP[2, 1], HAT_MAP[1, 2], HAT_MAP[0, 5] = -1.0, 1.0, -1.0
HAT_MAP[2, 3], HAT_MAP[1, 6], HAT_MAP[0, 7] = 1.0, -1.0, 1.0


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
        Centre of mass (the feet, for contact purposes), world ENU, m (a view: assign into it,
        do not rebind it).
    velocity : ndarray, shape (N, 3)
        World ENU, m/s (a view: assign into it).
    rotation : ndarray, shape (N, 3, 3)
        Body-to-world rotation matrices.
    body_rates : ndarray, shape (N, 3)
        Angular velocity in the body frame, rad/s (a view: assign into it).
    rotor_speed : ndarray, shape (N, 4)
        Rotor speeds, rad/s, in the order of ``params.rotor_angles_deg`` (a view: assign into it).
    """

    def __init__(self, count: int, params: PelicanParams | None = None, orthonormalize_every: int = 100):
        self.count = int(count)
        self.params = p = params or PelicanParams()
        self.position = np.zeros((count, 3))
        self.velocity = np.zeros((count, 3))
        self._velocity_row = self.velocity[:, None, :]
        self._position_change = np.zeros((count, 3))
        self.rotation = np.tile(np.eye(3), (count, 1, 1))
        # body rates [W_x, W_y, W_z, W_x, W_y, 1]: columns 1..3 times columns 2..4 are
        # (W_y W_z, W_z W_x, W_x W_y), and one product with _rotation_map gives (I + hat(W dt)) / sqrt(2)
        self._rates = np.zeros((count, 6))
        self._rates[:, 5] = 1.0
        self.body_rates = self._rates[:, :3]
        self._rates_copy, self._rates_source = self._rates[:, 3:5], self._rates[:, 0:2]
        self._rates_next, self._rates_after = self._rates[:, 1:4], self._rates[:, 2:5]
        # rotor features [mean speed^2, mean speed, W_y W_z, W_z W_x, W_x W_y] over a step: one
        # product gives thrust, drag and the body-rate change (moments and gyroscopic terms)
        self._rotor = np.zeros((count, 11))
        self.rotor_speed = np.zeros((count, 4))
        self._mean_speed_sq, self._mean_speed = self._rotor[:, :4], self._rotor[:, 4:8]
        self._rate_products = self._rotor[:, 8:]
        allocation = p.allocation()
        self._mixer_t = (np.linalg.inv(allocation) / p.k_thrust).T.copy()
        self._allocation_t = (p.k_thrust * allocation).T.copy()
        self._inertia = np.array(p.inertia_kgm2, dtype=float)
        jx, jy, jz = self._inertia
        self._gyro = np.array([jy - jz, jz - jx, jx - jy]) / self._inertia
        self._max_speed_sq = p.max_rotor_speed_radps**2
        # tau_up <= tau_down: the faster lag has the larger factors (both the step's and the mean's
        # fraction of the gap), so max(c lag_up, c lag_down) picks by the sign of c
        self._pick_lag = np.maximum if p.motor_tau_up_s <= p.motor_tau_down_s else np.minimum
        self._orthonormalize_every = int(orthonormalize_every)
        self._steps = 0
        self._dt = math.nan
        self._wrench = np.zeros((count, 4))
        self._speed_cmd = np.zeros((count, 4))
        self._change = np.zeros((count, 4))
        # [speed change over the step, mean speed over it less the start speed]: for speeding up, slowing down, the pick
        self._lag_steps = np.zeros((3, 2, count, 4))
        # per-step response [drag, drag, 0, 0, dv_z body, dw_x, dw_y, dw_z] (see _set_dt): as rows
        # (N, 1, 3), [drag, drag, 0] scales the body velocity and [0, 0, dv_z] adds the thrust
        self._output = np.zeros((count, 8))
        self._drag_scale = self._output[:, None, 0:3]
        self._thrust_add = self._output[:, None, 2:5]
        self._thrust_dv = self._output[:, 4]
        self._rates_dw = self._output[:, 5:8]
        self._body_v = np.zeros((count, 1, 3))  # velocity in body FLU, a row per vehicle
        self._body_v_column = self._body_v.reshape(count, 3, 1)
        self._velocity_change = np.zeros((count, 3))
        self._velocity_change_column = self._velocity_change.reshape(count, 3, 1)
        self._half_identity = 0.5 * np.eye(3)
        self._half_step_flat = np.zeros((count, 9))
        self._half_step = self._half_step_flat.reshape(count, 3, 3)
        self._increment = np.zeros((count, 3, 3))

    def _set_dt(self, dt: float) -> None:
        """Fold the step into the constant matrices.

        ``_rotor @ _response`` is, over one step, the drag factor (-, per unit body velocity),
        the velocity change along body z (m/s) and the body-rate change (rad/s) from the
        moments and the gyroscopic terms.
        """
        p = self.params
        self._dt = dt
        # fractions of the gap to the command: closed at the end of the step, and on average over it
        self._lag_up = self._lag_factors(dt, p.motor_tau_up_s)
        self._lag_down = self._lag_factors(dt, p.motor_tau_down_s)
        scale = np.concatenate([[dt / p.mass_kg], dt / self._inertia])
        response = self._allocation_t * scale  # [speed^2] -> [dv_z, dw_x, dw_y, dw_z]
        self._response = np.zeros((11, 8))
        self._response[:4, 4:] = response
        self._response[4:8, 0:2] = -p.rotor_drag * dt / p.mass_kg
        self._response[8:, 5:] = np.diag(self._gyro * dt)
        self._gravity_dt = np.array([0.0, 0.0, -p.gravity_mps2 * dt])
        rotation_map = np.zeros((6, 9))
        rotation_map[:3], rotation_map[5] = HAT_MAP * dt, np.eye(3).reshape(9)
        self._rotation_map = rotation_map / math.sqrt(2.0)

    @staticmethod
    def _lag_factors(dt: float, tau: float) -> np.ndarray:
        """(2, 1, 1): ``1 - exp(-dt/tau)`` and ``1 - (tau/dt)(1 - exp(-dt/tau))``, the fractions of a rotor's
        gap to its command closed at the end of a step ``dt`` (s) and on average over it, lag ``tau`` (s)."""
        closed = -math.expm1(-dt / tau)
        return np.array([closed, 1.0 - tau * closed / dt]).reshape(2, 1, 1)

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
        wrench = self._wrench
        wrench[:, 0] = thrust_N
        wrench[:, 1:] = moment_Nm
        speed_sq = wrench.dot(self._mixer_t, self._speed_cmd)
        np.maximum(speed_sq, 0.0, out=speed_sq)
        np.minimum(speed_sq, self._max_speed_sq, out=speed_sq)
        return np.sqrt(speed_sq, speed_sq)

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
        """Advance every vehicle by ``dt`` seconds towards the rotor speeds last commanded.

        About 20 numpy calls whatever N: rotor lag (end and mean speeds); one product for
        thrust, drag and the body-rate change; the velocity change ``R [drag R^T v, thrust]``
        plus gravity; the rotation increment.
        """
        if dt != self._dt:
            self._set_dt(dt)
        speed, change, (up, down, picked) = self.rotor_speed, self._change, self._lag_steps
        np.subtract(self._speed_cmd, speed, change)
        np.multiply(change, self._lag_up, up)
        np.multiply(change, self._lag_down, down)
        self._pick_lag(up, down, out=picked)
        np.add(speed, picked[1], self._mean_speed)
        speed += picked[0]
        np.multiply(self._mean_speed, self._mean_speed, self._mean_speed_sq)
        self._rates_copy[...] = self._rates_source
        np.multiply(self._rates_next, self._rates_after, self._rate_products)  # (W_y W_z, W_z W_x, W_x W_y)
        self._rotor.dot(self._response, self._output)

        # velocity change: thrust along body z, rotor drag on the body-x/y velocity, gravity
        rotation, v, dv = self.rotation, self.velocity, self._velocity_change
        body = np.matmul(self._velocity_row, rotation, self._body_v)
        body *= self._drag_scale
        body += self._thrust_add
        np.matmul(rotation, self._body_v_column, self._velocity_change_column)
        dv += self._gravity_dt
        v += dv
        self.position += np.multiply(v, dt, self._position_change)

        # Euler's equations, then exp(S) ~ I + S + S^2/2 = ((I + S)/sqrt 2)^2 + I/2 with S = hat(W dt)
        self.body_rates += self._rates_dw
        self._rates.dot(self._rotation_map, self._half_step_flat)
        increment = np.matmul(self._half_step, self._half_step, self._increment)
        increment += self._half_identity
        self.rotation = rotation @ increment
        self._steps += 1
        if self._steps % self._orthonormalize_every == 0:
            self.orthonormalize()

    def orthonormalize(self) -> None:
        """One polar (Newton) step R <- R (3 I - R^T R) / 2 on every rotation matrix."""
        r = self.rotation
        self.rotation = r @ (3.0 * self._half_identity - 0.5 * (r.transpose(0, 2, 1) @ r))
