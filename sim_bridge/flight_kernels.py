"""The compiled per-step arithmetic of the simulated quadrotors (numba), fleet-wide.

:class:`sim_bridge.physics.QuadrotorBodies` and :class:`sim_bridge.flight_stack.GeometricAttitudeController`
hold the state, one row per vehicle in the column layouts below, and fold their parameters into
the constant matrices these kernels take; the models, frames and units are documented there
(world ENU, body FLU, SI). :func:`fly` runs the attitude controller, the mixer and the rigid
bodies for several substeps in one call, the world's hot path.

It is one module because numba's cache keys a compiled function on its own source file only
(numba issue #1833): a cached kernel that inlined functions from another file would keep their
old code after they changed. The state travels in a few packed arrays and the products with
constant matrices are loops because numba's compile time grows with every argument and every
statement, and a cold cache compiles all of it when the simulator starts. No fastmath: the
kernels do the arithmetic of the numpy code they replaced, the same products of the same
matrices summed in index order (numpy's BLAS may sum in another order: the results agree to
about 1e-16 relative). ``_clip`` propagates NaN as numpy's ``minimum`` and ``maximum`` do.
"""
from __future__ import annotations

import math

from numba import njit

#: columns of a body's state row: position (m), velocity (m/s), rotation (row-major), [body rates
#: (rad/s), 1], rotor speeds and their command (rad/s), velocity change over the last step (m/s)
POSITION, VELOCITY, ROTATION, RATES, ROTOR_SPEED, SPEED_CMD, VELOCITY_CHANGE, BODY_COLUMNS = 0, 3, 6, 15, 19, 23, 27, 30
#: rows of the bodies' constants (20, 11): the rotor response (11 x 8), the rotation map (4 x 9),
#: the mixer (4 x 4, transposed), then the scalars
RESPONSE, ROTATION_MAP, MIXER, SCALARS, BODY_CONSTANT_SHAPE = 0, 11, 15, 19, (20, 11)
#: columns of the scalars row: rotor-gap fractions (closed at the end of the step, and on average
#: over it; speeding up, then slowing down), gravity's velocity change (m/s, along z), dt (s), the
#: squared rotor speed limit, 1.0 when the faster lag is the larger change (tau_up <= tau_down) else
#: 0.0, and the steps between the rotations' orthonormalizations
LAGS, GRAVITY_DT, DT, MAX_SPEED_SQ, PICK_MAX, ORTHONORMALIZE_EVERY = 0, 4, 5, 6, 7, 8
#: columns of a vehicle's command row: acceleration command (m/s^2, world ENU), armed gain (1 or 0),
#: wrench [collective thrust (N), body moments (N m)]
ACC_CMD, ARMED, WRENCH, COMMAND_COLUMNS = 0, 3, 4, 8
#: columns of the attitude controller's row: -hat(b1c) for the heading b1c = [cos psi_d, sin psi_d, 0]
#: (row-major), f_des / m (m/s^2), Rd^T (row-major)
HEADING_CROSS, FORCE, DESIRED_T, ATTITUDE_COLUMNS = 0, 9, 12, 21
#: rows of the attitude controller's constants (16, 3): the moment map (15 x 3), then gravity
#: (m/s^2), the least vertical f_des / m (m/s^2) and the mass (kg)
MOMENT_MAP, ATTITUDE_SCALARS, ATTITUDE_CONSTANT_SHAPE = 0, 15, (16, 3)
#: shape of the kernels' room for intermediate results
WORK_SHAPE = (5, 15)


@njit(no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _clip(x, low, high):
    """``max(min(x, high), low)``, NaN kept."""
    if x > high:
        x = high
    if x < low:
        x = low
    return x


@njit(no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _product(a, b, out):
    """``out = a @ b`` for 3 x 3 matrices given row-major as (9,) (``out`` distinct from both)."""
    for e in range(9):
        r, c = e - e % 3, e % 3
        out[e] = a[r] * b[c] + a[r + 1] * b[c + 3] + a[r + 2] * b[c + 6]


@njit(no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _mix_vehicle(command, constants, body):
    """The rotor speed command (rad/s) of one vehicle: the squares ``wrench @ mixer_t`` clipped to ``[0, max]``."""
    for j in range(4):
        square = 0.0
        for k in range(4):
            square += command[WRENCH + k] * constants[MIXER + k, j]
        body[SPEED_CMD + j] = math.sqrt(_clip(square, 0.0, constants[SCALARS, MAX_SPEED_SQ]))


@njit(cache=True)
def mix(commands, constants, bodies):
    """Rotor speed commands of every vehicle from the wrenches of ``commands`` (see :func:`_mix_vehicle`)."""
    for i in range(bodies.shape[0]):
        _mix_vehicle(commands[i], constants, bodies[i])


@njit(no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _advance_vehicle(body, constants, orthonormalize, work):
    """One step of one vehicle's state row (see :meth:`QuadrotorBodies.advance`), in place.

    ``work[0]`` (11,) takes [mean speed^2 (4), mean speed (4), W_y W_z, W_z W_x, W_x W_y] over the
    step, and ``work[0] @ response`` is [drag factor (twice), 0, body-z velocity change, body-rate
    change] (:meth:`QuadrotorBodies._set_dt`); ``[W, 1] @ rotation_map`` is ``(I + hat(W dt)) / sqrt 2``
    row-major. ``work[1:]`` is room.
    """
    features, output, half, increment, turned = work[0], work[1], work[2], work[3], work[4]
    scalars = constants[SCALARS]
    # rotor lag, exact over the step; the larger (or smaller) change picks the lag by the sign of the gap
    for j in range(4):
        change = body[SPEED_CMD + j] - body[ROTOR_SPEED + j]
        closed, mean = change * scalars[LAGS], change * scalars[LAGS + 1]
        if (closed < change * scalars[LAGS + 2]) == (scalars[PICK_MAX] > 0.0):
            closed, mean = change * scalars[LAGS + 2], change * scalars[LAGS + 3]
        features[j + 4] = body[ROTOR_SPEED + j] + mean
        features[j] = features[j + 4] * features[j + 4]
        body[ROTOR_SPEED + j] += closed
    for k in range(3):
        features[8 + k] = body[RATES + (k + 1) % 3] * body[RATES + (k + 2) % 3]
    for k in range(8):
        output[k] = 0.0
        for j in range(11):
            output[k] += features[j] * constants[RESPONSE + j, k]
    # velocity change R [drag (R^T v)_x, drag (R^T v)_y, thrust] plus gravity, position; rates by Euler's equations
    for k in range(3):
        half[k] = (body[VELOCITY] * body[ROTATION + k] + body[VELOCITY + 1] * body[ROTATION + 3 + k]
                   + body[VELOCITY + 2] * body[ROTATION + 6 + k]) * output[k] + output[k + 2]
    for k in range(3):
        change = body[ROTATION + 3 * k] * half[0] + body[ROTATION + 3 * k + 1] * half[1] + body[ROTATION + 3 * k + 2] * half[2]
        if k == 2:
            change += scalars[GRAVITY_DT]
        body[VELOCITY_CHANGE + k] = change
        body[VELOCITY + k] += change
        body[POSITION + k] += body[VELOCITY + k] * scalars[DT]
        body[RATES + k] += output[k + 5]
    # R <- R exp(S), exp(S) ~ I + S + S^2/2 = ((I + S)/sqrt 2)^2 + I/2 with S = hat(W dt)
    for e in range(9):
        half[e] = 0.0
        for k in range(4):
            half[e] += body[RATES + k] * constants[ROTATION_MAP + k, e]
    _product(half, half, increment)
    for e in range(0, 9, 4):
        increment[e] += 0.5
    rotation = body[ROTATION:ROTATION + 9]
    _product(rotation, increment, turned)
    if orthonormalize:
        # one polar (Newton) step R <- R (3 I - R^T R) / 2
        for e in range(9):
            a, b = e // 3, e % 3
            increment[e] = (1.5 if a == b else 0.0) - 0.5 * (
                turned[a] * turned[b] + turned[3 + a] * turned[3 + b] + turned[6 + a] * turned[6 + b])
        _product(turned, increment, rotation)
    else:
        for e in range(9):
            rotation[e] = turned[e]


@njit(no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _advance_all(bodies, constants, steps, work):
    """One step of every vehicle towards its held rotor speed command (see :func:`_advance_vehicle`).

    ``steps[0]`` counts the steps; the rotations are orthonormalized every ``ORTHONORMALIZE_EVERY`` steps.
    """
    steps[0] += 1
    orthonormalize = steps[0] % int(constants[SCALARS, ORTHONORMALIZE_EVERY]) == 0
    for i in range(bodies.shape[0]):
        _advance_vehicle(bodies[i], constants, orthonormalize, work)


@njit(cache=True)
def advance(bodies, constants, steps, work):
    """:func:`_advance_all`, from Python."""
    _advance_all(bodies, constants, steps, work)


@njit(no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _attitude_vehicle(command, controller, constants, body, features):
    """Geometric attitude control of one vehicle: its wrench into ``command``, ``f_des / m`` and ``Rd^T``
    into its ``controller`` row. ``features`` (15,) takes [Rd^T R (row-major), W, W_y W_z, W_z W_x,
    W_x W_y], whose product with the moment map is the moments."""
    force, desired, scalars = controller[FORCE:FORCE + 3], controller[DESIRED_T:DESIRED_T + 9], constants[ATTITUDE_SCALARS]
    for k in range(3):
        force[k] = command[ACC_CMD + k] + (scalars[0] if k == 2 else 0.0)
    force[2] = _clip(force[2], scalars[1], math.inf)
    # rows of Rd^T: (f x b1c) x f, f x b1c, f (all non-zero, as f_z > 0), then normalized
    for k in range(3):
        desired[3 + k] = (controller[HEADING_CROSS + 3 * k] * force[0] + controller[HEADING_CROSS + 3 * k + 1] * force[1]
                          + controller[HEADING_CROSS + 3 * k + 2] * force[2])
        desired[6 + k] = force[k]
    desired[0] = -desired[5] * force[1] + desired[4] * force[2]
    desired[1] = desired[5] * force[0] - desired[3] * force[2]
    desired[2] = -desired[4] * force[0] + desired[3] * force[1]
    norm = 0.0
    for r in range(0, 9, 3):
        norm = math.sqrt(desired[r] * desired[r] + desired[r + 1] * desired[r + 1] + desired[r + 2] * desired[r + 2])
        for c in range(3):
            desired[r + c] /= norm
    _product(desired, body[ROTATION:ROTATION + 9], features)
    for k in range(3):
        features[9 + k] = body[RATES + k]
        features[12 + k] = body[RATES + (k + 1) % 3] * body[RATES + (k + 2) % 3]
    # f_des . R e3 = |f_des| (Rd^T R)[2, 2]
    command[WRENCH] = features[8] * norm * scalars[2]
    for k in range(3):
        command[WRENCH + 1 + k] = 0.0
        for j in range(15):
            command[WRENCH + 1 + k] += features[j] * constants[MOMENT_MAP + j, k]


@njit(cache=True)
def attitude(commands, controllers, constants, bodies, work):
    """The wrench of every vehicle into ``commands`` (see :func:`_attitude_vehicle`)."""
    for i in range(bodies.shape[0]):
        _attitude_vehicle(commands[i], controllers[i], constants, bodies[i], work[0])


@njit(cache=True)
def fly(count, first_step, decimation, highest_surface, max_climb, surfaces_step,
        commands, controllers, attitude_constants, bodies, body_constants, steps, work):
    """Up to ``count`` world substeps from substep ``first_step``; returns the substeps taken.

    On every ``decimation``-th substep the attitude controller (:func:`_attitude_vehicle`), its
    wrench times the armed gain, and the mixer; then every body (:func:`_advance_all`). It stops after
    a substep that leaves a UAV lower than ``highest_surface`` (m) plus what a pad can have climbed
    since the surfaces were evaluated at ``surfaces_step`` (``max_climb`` m/s, 1 nm to spare),
    where the world must resolve contact (``-inf``: never).
    """
    for k in range(count):
        if (first_step + k) % decimation == 0:
            for i in range(bodies.shape[0]):
                command = commands[i]
                _attitude_vehicle(command, controllers[i], attitude_constants, bodies[i], work[0])
                for j in range(4):
                    command[WRENCH + j] *= command[ARMED]
                _mix_vehicle(command, body_constants, bodies[i])
        _advance_all(bodies, body_constants, steps, work)
        bound = highest_surface + max_climb * (first_step + k + 1 - surfaces_step) * body_constants[SCALARS, DT] + 1e-9
        for i in range(bodies.shape[0]):
            if not bodies[i, POSITION + 2] >= bound:
                return k + 1
    return count

