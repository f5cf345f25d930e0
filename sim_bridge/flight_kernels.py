"""The compiled per-step arithmetic of the simulated quadrotors (numba), fleet-wide.

:class:`sim_bridge.physics.QuadrotorBodies`, :class:`sim_bridge.flight_stack.Px4VelocityLoop` and
:class:`sim_bridge.flight_stack.GeometricAttitudeController` hold the state and fold their
parameters into the constants these kernels take; the models, frames and units are documented
there (world ENU, body FLU, SI). :func:`fly` runs the attitude controller, the mixer and the rigid
bodies for several substeps in one call, the world's hot path.

All of it is in one module because numba's cache keys a compiled function on its own source
file only (numba issue #1833): a cached kernel that inlined functions from another file would
keep their old code after they changed. No fastmath: the kernels do the arithmetic of the numpy
code they replaced, operation for operation (sums of products in index order, where numpy's
products may have summed in another order: the results agree to about 1e-16 relative). The
``_minimum`` / ``_maximum`` helpers propagate NaN as numpy's do.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def _minimum(a: float, b: float) -> float:
    return a if a < b or a != a else b


@njit(cache=True)
def _maximum(a: float, b: float) -> float:
    return a if a > b or a != a else b


@njit(cache=True)
def _mix_vehicle(i, thrust, mx, my, mz, mixer_t, max_speed_sq, speed_cmd):
    """Rotor speed command of vehicle ``i`` (rad/s) into ``speed_cmd[i]``: ``[thrust, moments] @ mixer_t``
    gives the squared speeds, clipped to ``[0, max_speed_sq]``."""
    for j in range(4):
        square = thrust * mixer_t[0, j] + mx * mixer_t[1, j] + my * mixer_t[2, j] + mz * mixer_t[3, j]
        speed_cmd[i, j] = math.sqrt(_minimum(_maximum(square, 0.0), max_speed_sq))


@njit(cache=True)
def mix(thrust, moment, mixer_t, max_speed_sq, speed_cmd):
    """Rotor speed commands (N, 4), rad/s, into ``speed_cmd`` for thrusts (N,), N, and body moments (N, 3), N m."""
    for i in range(thrust.shape[0]):
        _mix_vehicle(i, thrust[i], moment[i, 0], moment[i, 1], moment[i, 2], mixer_t, max_speed_sq, speed_cmd)


@njit(cache=True)
def _entry(a, b, r, c):
    """``(a @ b)[r, c]`` for 3 x 3 matrices, summed in index order."""
    return a[r, 0] * b[0, c] + a[r, 1] * b[1, c] + a[r, 2] * b[2, c]


@njit(cache=True)
def _product(a, b, out):
    """``out = a @ b`` for 3 x 3 matrices."""
    for r in range(3):
        for c in range(3):
            out[r, c] = _entry(a, b, r, c)


@njit(cache=True)
def _advance_vehicle(i, coefficients, rotor_response, gyro_dt, faster_up, orthonormalize,
                     position, velocity, rotation, body_rates, rotor_speed, speed_cmd, velocity_change, scratch):
    """One step of vehicle ``i`` (see :meth:`QuadrotorBodies.advance`), in place.

    ``coefficients``: the step ``dt`` folded in (:meth:`QuadrotorBodies._set_dt`): fractions of the
    rotor-speed gap closed at the end of the step and on average over it, speeding up and slowing
    down; the rotor-drag factor per rotor speed (1/(rad/s)); the gravity velocity change (m/s);
    ``dt / sqrt 2`` and ``1 / sqrt 2`` (the rotation increment's scales); ``dt`` (s).
    ``rotor_response[j]``: body-z velocity change (m/s) and body-rate changes (rad/s) per squared
    speed of rotor j over the step; ``gyro_dt``: the gyroscopic rate changes per rate product.
    ``faster_up``: the rotors speed up faster than they slow down (tau_up <= tau_down).
    """
    closed_up, mean_up, closed_down, mean_down = coefficients[0], coefficients[1], coefficients[2], coefficients[3]
    drag_dt, gravity_dt, rate_scale, identity_scale, dt = (coefficients[4], coefficients[5], coefficients[6],
                                                          coefficients[7], coefficients[8])
    # rotor lag, exact over the step; forces from the mean speeds over it
    dv_z = dw_x = dw_y = dw_z = drag = 0.0
    for j in range(4):
        change = speed_cmd[i, j] - rotor_speed[i, j]
        if faster_up:
            closed = _maximum(change * closed_up, change * closed_down)
            mean = _maximum(change * mean_up, change * mean_down)
        else:
            closed = _minimum(change * closed_up, change * closed_down)
            mean = _minimum(change * mean_up, change * mean_down)
        mean_speed = rotor_speed[i, j] + mean
        rotor_speed[i, j] += closed
        square = mean_speed * mean_speed
        dv_z += square * rotor_response[j, 0]
        dw_x += square * rotor_response[j, 1]
        dw_y += square * rotor_response[j, 2]
        dw_z += square * rotor_response[j, 3]
        drag += mean_speed * drag_dt
    w_x, w_y, w_z = body_rates[i, 0], body_rates[i, 1], body_rates[i, 2]
    dw_x += w_y * w_z * gyro_dt[0]
    dw_y += w_z * w_x * gyro_dt[1]
    dw_z += w_x * w_y * gyro_dt[2]

    # velocity change R [drag (R^T v)_x, drag (R^T v)_y, thrust] plus gravity, then the position
    r = rotation[i]
    v_x, v_y, v_z = velocity[i, 0], velocity[i, 1], velocity[i, 2]
    body_x = (v_x * r[0, 0] + v_y * r[1, 0] + v_z * r[2, 0]) * drag
    body_y = (v_x * r[0, 1] + v_y * r[1, 1] + v_z * r[2, 1]) * drag
    for k in range(3):
        dv = r[k, 0] * body_x + r[k, 1] * body_y + r[k, 2] * dv_z
        if k == 2:
            dv += gravity_dt
        velocity_change[i, k] = dv
        velocity[i, k] += dv
        position[i, k] += velocity[i, k] * dt

    # Euler's equations, then R <- R exp(S) with exp(S) ~ ((I + S)/sqrt 2)^2 + I/2, S = hat(W dt)
    w_x += dw_x
    w_y += dw_y
    w_z += dw_z
    body_rates[i, 0], body_rates[i, 1], body_rates[i, 2] = w_x, w_y, w_z
    half, increment, turned = scratch[0], scratch[1], scratch[2]
    a_x, a_y, a_z = w_x * rate_scale, w_y * rate_scale, w_z * rate_scale
    half[0, 0], half[0, 1], half[0, 2] = identity_scale, -a_z, a_y
    half[1, 0], half[1, 1], half[1, 2] = a_z, identity_scale, -a_x
    half[2, 0], half[2, 1], half[2, 2] = -a_y, a_x, identity_scale
    _product(half, half, increment)
    for k in range(3):
        increment[k, k] += 0.5
    _product(r, increment, turned)
    if orthonormalize:
        # one polar (Newton) step R <- R (3 I - R^T R) / 2
        for a in range(3):
            for b in range(3):
                gram = turned[0, a] * turned[0, b] + turned[1, a] * turned[1, b] + turned[2, a] * turned[2, b]
                increment[a, b] = (1.5 if a == b else 0.0) - 0.5 * gram
        _product(turned, increment, r)
    else:
        r[:, :] = turned


@njit(cache=True)
def advance(count, coefficients, rotor_response, gyro_dt, faster_up, orthonormalize_every, steps,
            position, velocity, rotation, body_rates, rotor_speed, speed_cmd, velocity_change, scratch):
    """One step of every vehicle towards the held rotor speed commands (see :func:`_advance_vehicle`);
    ``steps[0]`` counts the steps taken, the rotations are orthonormalized every ``orthonormalize_every``."""
    steps[0] += 1
    orthonormalize = steps[0] % orthonormalize_every == 0
    for i in range(count):
        _advance_vehicle(i, coefficients, rotor_response, gyro_dt, faster_up, orthonormalize,
                         position, velocity, rotation, body_rates, rotor_speed, speed_cmd, velocity_change, scratch)


@njit(cache=True)
def _attitude_vehicle(i, acc_cmd, heading, rotation, body_rates, gravity, min_vertical, mass, moment_gains,
                      force, desired_t):
    """Geometric attitude control of vehicle ``i``: (thrust N, moments N m); its ``f_des / m`` into
    ``force[i]`` and ``Rd^T`` into ``desired_t[i]``.

    ``heading[i]``: cos and sin of the yaw setpoint; ``moment_gains``: rows ``K1 / 2``, ``-K2`` and
    the inertia differences ``(Jz - Jy, Jx - Jz, Jy - Jx)`` of the gyroscopic term.
    """
    f_x, f_y = acc_cmd[i, 0] + 0.0, acc_cmd[i, 1] + 0.0
    f_z = _maximum(acc_cmd[i, 2] + gravity, min_vertical)
    c, s = heading[i, 0], heading[i, 1]
    d = desired_t[i]
    # rows of Rd^T before normalization: (f x b1c) x f, f x b1c, f (b1c = [c, s, 0])
    d[1, 0], d[1, 1], d[1, 2] = -s * f_z, c * f_z, s * f_x - c * f_y
    d[0, 0] = -d[1, 2] * f_y + d[1, 1] * f_z
    d[0, 1] = d[1, 2] * f_x - d[1, 0] * f_z
    d[0, 2] = d[1, 0] * f_y - d[1, 1] * f_x
    d[2, 0], d[2, 1], d[2, 2] = f_x, f_y, f_z
    force[i, 0], force[i, 1], force[i, 2] = f_x, f_y, f_z
    norm = 0.0
    for k in range(3):
        norm = math.sqrt(d[k, 0] * d[k, 0] + d[k, 1] * d[k, 1] + d[k, 2] * d[k, 2])
        d[k, 0] /= norm
        d[k, 1] /= norm
        d[k, 2] /= norm
    r = rotation[i]
    # f_des . R e3 = |f_des| (Rd^T R)[2, 2]; M = -K1 (P - P^T)^vee / 2 - K2 W + W x J W with P = Rd^T R
    thrust = _entry(d, r, 2, 2) * norm * mass
    w_x, w_y, w_z = body_rates[i, 0], body_rates[i, 1], body_rates[i, 2]
    half_k, minus_k, inertia = moment_gains[0], moment_gains[1], moment_gains[2]
    m_x = _entry(d, r, 1, 2) * half_k[0] + _entry(d, r, 2, 1) * -half_k[0] + w_x * minus_k[0] + w_y * w_z * inertia[0]
    m_y = _entry(d, r, 0, 2) * -half_k[1] + _entry(d, r, 2, 0) * half_k[1] + w_y * minus_k[1] + w_z * w_x * inertia[1]
    m_z = _entry(d, r, 0, 1) * half_k[2] + _entry(d, r, 1, 0) * -half_k[2] + w_z * minus_k[2] + w_x * w_y * inertia[2]
    return thrust, m_x, m_y, m_z


@njit(cache=True)
def attitude(acc_cmd, heading, rotation, body_rates, gravity, min_vertical, mass, moment_gains,
             force, desired_t, thrust, moment):
    """Thrusts (N,), N, and body moments (N, 3), N m, into ``thrust`` and ``moment`` (see :func:`_attitude_vehicle`)."""
    for i in range(thrust.shape[0]):
        thrust[i], moment[i, 0], moment[i, 1], moment[i, 2] = _attitude_vehicle(
            i, acc_cmd, heading, rotation, body_rates, gravity, min_vertical, mass, moment_gains, force, desired_t)


@njit(cache=True)
def fly(count, first_step, decimation, highest_surface, max_climb, surfaces_step, dt,
        acc_cmd, armed_gain, thrust_cmd, moment_cmd,
        heading, gravity, min_vertical, mass, moment_gains, force, desired_t,
        mixer_t, max_speed_sq, coefficients, rotor_response, gyro_dt, faster_up, orthonormalize_every, steps,
        position, velocity, rotation, body_rates, rotor_speed, speed_cmd, velocity_change, scratch):
    """Up to ``count`` world substeps from substep ``first_step``: the attitude controller on every
    ``decimation``-th (its thrust and moments times ``armed_gain`` into ``thrust_cmd``, ``moment_cmd`` and
    through the mixer), then every body; returns the substeps taken.

    It stops after a substep that leaves a UAV lower than ``highest_surface`` (m) plus what a pad can
    have climbed since the surfaces were evaluated at ``surfaces_step`` (``max_climb`` m/s, 1 nm to
    spare), where the world must resolve contact (``-inf``: never).
    """
    n = thrust_cmd.shape[0]
    for k in range(count):
        if (first_step + k) % decimation == 0:
            for i in range(n):
                thrust, m_x, m_y, m_z = _attitude_vehicle(i, acc_cmd, heading, rotation, body_rates, gravity,
                                                          min_vertical, mass, moment_gains, force, desired_t)
                gain = armed_gain[i]
                thrust_cmd[i], moment_cmd[i, 0], moment_cmd[i, 1], moment_cmd[i, 2] = (
                    thrust * gain, m_x * gain, m_y * gain, m_z * gain)
                _mix_vehicle(i, thrust_cmd[i], moment_cmd[i, 0], moment_cmd[i, 1], moment_cmd[i, 2],
                             mixer_t, max_speed_sq, speed_cmd)
        advance(n, coefficients, rotor_response, gyro_dt, faster_up, orthonormalize_every, steps,
                position, velocity, rotation, body_rates, rotor_speed, speed_cmd, velocity_change, scratch)
        bound = highest_surface + max_climb * (first_step + k + 1 - surfaces_step) * dt + 1e-9
        for i in range(n):
            if not position[i, 2] >= bound:
                return k + 1
    return count


@njit(cache=True)
def px4_velocity(setpoint, velocity, integral, previous_velocity, fresh, axis_constants, limits, acc):
    """PX4's velocity PID (see :class:`Px4VelocityLoop`) for every vehicle: the acceleration command (m/s^2) into ``acc``.

    ``axis_constants`` rows, per axis x, y, z: P (1/s), I dt (1/s), D / dt (1/s), setpoint bounds low and
    high (m/s), acceleration bounds low and high (m/s^2), integrator bounds low and high (m/s^2),
    anti-windup gain (s) and the threshold on excess * error below which the axis integrates.
    ``limits``: MPC_XY_VEL_MAX (m/s), gravity (m/s^2), tan of the tilt limit, the horizontal
    acceleration limit (m/s^2). A vehicle marked ``fresh`` takes its velocity as the previous one.
    """
    p, i_dt, d_dt = axis_constants[0], axis_constants[1], axis_constants[2]
    sp_low, sp_high, acc_low, acc_high = axis_constants[3], axis_constants[4], axis_constants[5], axis_constants[6]
    integral_low, integral_high = axis_constants[7], axis_constants[8]
    windup_gain, windup_threshold = axis_constants[9], axis_constants[10]
    xy_vel_max, gravity, tan_tilt, acc_xy_max = limits[0], limits[1], limits[2], limits[3]
    sp, demanded, error = np.zeros(3), np.zeros(3), np.zeros(3)
    for i in range(acc.shape[0]):
        for k in range(3):
            sp[k] = _maximum(_minimum(setpoint[i, k], sp_high[k]), sp_low[k])
        speed_xy = math.hypot(sp[0], sp[1])
        if speed_xy > xy_vel_max:
            scale = xy_vel_max / speed_xy
            sp[0] *= scale
            sp[1] *= scale
        if fresh[i]:
            previous_velocity[i, :] = velocity[i]
            fresh[i] = False
        for k in range(3):
            v = velocity[i, k]
            error[k] = sp[k] - v
            demanded[k] = p[k] * error[k] + integral[i, k] - (v - previous_velocity[i, k]) * d_dt[k]
            previous_velocity[i, k] = v
            acc[i, k] = _maximum(_minimum(demanded[k], acc_high[k]), acc_low[k])
        # the horizontal command within the tilt and acceleration limits
        limit_xy = _minimum((acc[i, 2] + gravity) * tan_tilt, acc_xy_max)
        scale = _minimum(limit_xy / _maximum(math.hypot(acc[i, 0], acc[i, 1]), 1e-12), 1.0)
        acc[i, 0] *= scale
        acc[i, 1] *= scale
        # anti-windup: x, y integrate the error less the clipped excess, z stops while saturated along its error
        for k in range(3):
            excess = demanded[k] - acc[i, k]
            e = error[k] - windup_gain[k] * excess
            if not excess * e <= windup_threshold[k]:
                e *= 0.0
            integral[i, k] = _maximum(_minimum(integral[i, k] + e * i_dt[k], integral_high[k]), integral_low[k])
