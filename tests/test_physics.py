"""Rigid-body physics and the flight-stack controllers, without the world around them."""
import math

import numpy as np
import pytest

from sim_bridge.flight_stack import (
    AttitudeGains,
    GeometricAttitudeController,
    PaperVelocityLoop,
    Px4VelocityGains,
    Px4VelocityLoop,
    velocity_for_position,
)
from sim_bridge.physics import PelicanParams, QuadrotorBodies

P = PelicanParams()
G = P.gravity_mps2
DT = 0.002


def _hovering(count: int = 1) -> QuadrotorBodies:
    bodies = QuadrotorBodies(count)
    bodies.rotor_speed[:] = math.sqrt(P.hover_thrust_N / (4 * P.k_thrust))
    return bodies


def _yaw(rotation: np.ndarray) -> np.ndarray:
    return np.arctan2(rotation[:, 1, 0], rotation[:, 0, 0])


def test_pelican_numbers():
    assert P.max_thrust_N == pytest.approx(4 * 9.9865e-6 * 838.0**2)
    assert P.max_thrust_N / P.hover_thrust_N == pytest.approx(2.86, abs=0.01)
    allocation = P.allocation()
    np.testing.assert_allclose(allocation[0], 1.0)
    # front rotor pitches nose up (-My), left rotor rolls right side down (+Mx), CW front yaws +z
    np.testing.assert_allclose(allocation[1:, 0], [0.0, -0.21, 0.016], atol=1e-15)
    np.testing.assert_allclose(allocation[1:, 1], [0.21, 0.0, -0.016], atol=1e-15)


def test_mixer_inverts_the_allocation_until_saturation():
    bodies = QuadrotorBodies(2)
    thrust = np.array([9.81, 40.0])
    moment = np.array([[0.05, -0.03, 0.01], [0.0, 0.0, 0.0]])
    speed = bodies.rotor_speed_command(thrust, moment)
    wrench = (P.k_thrust * speed[0] ** 2) @ P.allocation().T
    np.testing.assert_allclose(wrench, [9.81, 0.05, -0.03, 0.01], rtol=1e-12)
    np.testing.assert_allclose(speed[1], P.max_rotor_speed_radps)


def test_hover_thrust_balances_gravity():
    bodies = _hovering(3)
    bodies.position[:, 2] = 5.0
    for _ in range(1000):
        bodies.step(DT, np.full(3, P.hover_thrust_N), np.zeros((3, 3)))
    np.testing.assert_allclose(bodies.thrust, 9.81, rtol=1e-9)
    np.testing.assert_allclose(bodies.position[:, 2], 5.0, atol=1e-9)
    np.testing.assert_allclose(bodies.acceleration, 0.0, atol=1e-9)


def test_free_fall_with_motors_off():
    bodies = QuadrotorBodies(1)
    bodies.position[0, 2] = 20.0
    for _ in range(500):
        bodies.step(DT, np.zeros(1), np.zeros((1, 3)))
    drop = 20.0 - bodies.position[0, 2]
    assert drop == pytest.approx(G / 2, rel=0.01)
    assert bodies.velocity[0, 2] == pytest.approx(-G, rel=1e-9)


@pytest.mark.parametrize("up", [True, False])
def test_motor_lag_is_first_order_with_separate_constants(up):
    bodies = QuadrotorBodies(1)
    low, high = 300.0, 600.0
    bodies.rotor_speed[:] = low if up else high
    target = (high if up else low) ** 2 * 4 * P.k_thrust
    tau = P.motor_tau_up_s if up else P.motor_tau_down_s
    for _ in range(round(tau / DT)):
        bodies.step(DT, np.array([target]), np.zeros((1, 3)))
    start, end = (low, high) if up else (high, low)
    expected = end + (start - end) * math.exp(-round(tau / DT) * DT / tau)
    np.testing.assert_allclose(bodies.rotor_speed, expected, rtol=1e-9)


def test_rotor_thrust_acts_with_the_mean_speed_over_each_step():
    """A spin-up over 50 ms in 5 ms steps: the climb speed is the exact integral of k w(t)^2 / m - g
    to 1 % (the speeds' end values, a step ahead of the lag, would give 34 % too much)."""
    bodies = QuadrotorBodies(1)
    start, command, dt, steps = 300.0, 600.0, 0.005, 10
    bodies.rotor_speed[:] = start
    for _ in range(steps):
        bodies.step(dt, np.array([4 * P.k_thrust * command**2]), np.zeros((1, 3)))
    span, tau, gap = dt * steps, P.motor_tau_up_s, command - start
    # w(t) = command - gap exp(-t / tau), squared and integrated over the span
    integral = (command**2 * span - 2 * command * gap * tau * -math.expm1(-span / tau)
                + gap**2 * tau / 2 * -math.expm1(-2 * span / tau))
    expected = 4 * P.k_thrust * integral / P.mass_kg - G * span
    assert bodies.velocity[0, 2] == pytest.approx(expected, rel=0.01)


@pytest.mark.parametrize("up", [True, False])
def test_motor_lag_with_a_slower_spin_up_than_spin_down(up):
    params = PelicanParams(motor_tau_up_s=0.03, motor_tau_down_s=0.01)
    bodies = QuadrotorBodies(1, params)
    low, high = 300.0, 600.0
    bodies.rotor_speed[:] = low if up else high
    target = (high if up else low) ** 2 * 4 * params.k_thrust
    tau = params.motor_tau_up_s if up else params.motor_tau_down_s
    steps = round(tau / DT)
    for _ in range(steps):
        bodies.step(DT, np.array([target]), np.zeros((1, 3)))
    start, end = (low, high) if up else (high, low)
    np.testing.assert_allclose(bodies.rotor_speed, end + (start - end) * math.exp(-steps * DT / tau), rtol=1e-9)


def test_body_moment_gives_euler_angular_acceleration():
    bodies = QuadrotorBodies(1)
    thrust, moment = np.array([P.hover_thrust_N]), np.array([[0.02, -0.01, 0.004]])
    bodies.rotor_speed[:] = bodies.rotor_speed_command(thrust, moment)
    bodies.step(DT, thrust, moment)
    np.testing.assert_allclose(bodies.body_rates[0], moment[0] / np.array(P.inertia_kgm2) * DT, rtol=1e-9)


def test_gyroscopic_coupling_follows_euler_equations():
    bodies = _hovering()
    bodies.body_rates[0] = [1.0, 2.0, 0.0]
    bodies.step(DT, np.array([P.hover_thrust_N]), np.zeros((1, 3)))
    jx, jy, jz = P.inertia_kgm2
    # J w' = -w x J w: only the z rate changes, by (Jx - Jy) wx wy / Jz = 0 for the symmetric Pelican
    np.testing.assert_allclose(bodies.body_rates[0], [1.0, 2.0, (jx - jy) * 2.0 / jz * DT], atol=1e-15)
    bodies.body_rates[0] = [0.0, 2.0, 3.0]
    bodies.step(DT, np.array([P.hover_thrust_N]), np.zeros((1, 3)))
    np.testing.assert_allclose(bodies.body_rates[0, 0], (jy - jz) * 6.0 / jx * DT, rtol=1e-9)


def test_torque_free_spin_about_z_keeps_a_rotation_and_integrates_yaw():
    bodies = _hovering()
    bodies.body_rates[0] = [0.0, 0.0, 2.0]
    for _ in range(1000):
        bodies.step(DT, np.array([P.hover_thrust_N]), np.zeros((1, 3)))
    r = bodies.rotation[0]
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)
    # the second-order exponential map loses |w dt|^3 / 6 rad per step: 1e-5 rad here
    assert _yaw(bodies.rotation)[0] == pytest.approx(math.remainder(2.0 * 2.0, 2 * math.pi), abs=3e-5)


def test_tumbling_body_stays_orthonormal():
    bodies = QuadrotorBodies(1)
    bodies.body_rates[0] = [3.0, -2.0, 1.5]
    for _ in range(2000):
        bodies.step(DT, np.zeros(1), np.zeros((1, 3)))
    r = bodies.rotation[0]
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-6)


def test_rotor_drag_opposes_horizontal_velocity():
    bodies = _hovering()
    bodies.velocity[0] = [2.0, 0.0, 0.0]
    bodies.step(DT, np.array([P.hover_thrust_N]), np.zeros((1, 3)))
    speed_sum = 4 * math.sqrt(P.hover_thrust_N / (4 * P.k_thrust))
    expected = -P.rotor_drag * speed_sum * 2.0 / P.mass_kg
    np.testing.assert_allclose(bodies.acceleration[0], [expected, 0.0, 0.0], atol=1e-9)


def _fly_attitude(controller: GeometricAttitudeController, acc_cmd: np.ndarray, seconds: float) -> tuple[QuadrotorBodies, list]:
    bodies = _hovering(len(acc_cmd))
    history = []
    for _ in range(round(seconds / DT)):
        thrust, moment = controller.control(acc_cmd, bodies.rotation, bodies.body_rates)
        bodies.step(DT, thrust, moment)
        history.append(bodies.rotation.copy())
    return bodies, history


def test_desired_rotation_aligns_thrust_and_heading():
    controller = GeometricAttitudeController(2)
    controller.set_yaw(np.array([0.3, -2.0]))
    acc = np.array([[1.0, -2.0, 0.5], [0.0, 0.0, 0.0]])
    force, desired = controller.desired_rotation(acc)
    for k in range(2):
        r = desired[k]
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(r[:, 2], (acc[k] + [0, 0, G]) / np.linalg.norm(acc[k] + [0, 0, G]), atol=1e-12)
    np.testing.assert_allclose(_yaw(desired[1:]), [-2.0], atol=1e-12)
    np.testing.assert_allclose(force, acc + [0, 0, G])


def test_tilt_step_converges_without_overshoot_on_rotors_gains():
    controller = GeometricAttitudeController(1)
    acc_cmd = np.array([[G * math.tan(math.radians(20.0)), 0.0, 0.0]])
    _, history = _fly_attitude(controller, acc_cmd, 1.5)
    tilt = np.degrees(np.array([math.acos(min(1.0, r[0, 2, 2])) for r in history]))
    assert tilt[round(0.8 / DT)] == pytest.approx(20.0, abs=0.5)
    assert tilt[-1] == pytest.approx(20.0, abs=0.05)
    assert tilt.max() < 20.0 * 1.05
    # tilting towards +x (pitch forward) needs body z to lean to +x
    assert history[-1][0, 0, 2] > 0.3


def test_yaw_step_converges_with_bounded_overshoot():
    controller = GeometricAttitudeController(1, gains=AttitudeGains((1.0, 1.0, 0.2), (0.22, 0.22, 0.1)))
    controller.set_yaw(np.array([1.0]))
    _, history = _fly_attitude(controller, np.zeros((1, 3)), 4.0)
    yaw = np.array([_yaw(r)[0] for r in history])
    assert yaw[-1] == pytest.approx(1.0, abs=0.01)
    assert yaw.max() < 1.05


def test_paper_velocity_loop_is_proportional():
    loop = PaperVelocityLoop(kv_Nspm=2.0, mass_kg=1.0)
    acc = loop.acceleration(np.array([[1.0, 0.0, -0.5]]), np.array([[0.5, 0.0, 0.0]]), DT)
    np.testing.assert_allclose(acc, [[1.0, 0.0, -1.0]])


def test_px4_loop_integrator_removes_a_constant_disturbance():
    loop = Px4VelocityLoop(1)
    v = np.zeros((1, 3))
    disturbance = np.array([[-0.3, 0.2, -0.5]])
    for _ in range(round(40.0 / 0.01)):
        acc = loop.acceleration(np.zeros((1, 3)), v, 0.01)
        v = v + (acc + disturbance) * 0.01
    np.testing.assert_allclose(v, 0.0, atol=1e-3)
    np.testing.assert_allclose(loop.integral, -disturbance, atol=1e-3)


def test_px4_loop_limits_tilt_and_velocity_setpoints():
    gains = Px4VelocityGains()
    loop = Px4VelocityLoop(1, gains)
    acc = loop.acceleration(np.array([[30.0, 0.0, 10.0]]), np.zeros((1, 3)), 0.004)
    # vertical setpoint clipped to 3 m/s -> P 4 * 3 = 12, clipped to g (thr_max / thr_hover - 1)
    assert acc[0, 2] == pytest.approx(G)
    horizontal = np.hypot(acc[0, 0], acc[0, 1])
    assert horizontal <= min(gains.acc_xy_max_mps2, 2 * G * math.tan(math.radians(45.0))) + 1e-12
    assert loop.integral[0, 2] == 0.0  # saturated upward with upward error: no integration


def test_px4_anti_windup_bounds_overshoot_after_saturation():
    loop = Px4VelocityLoop(1)
    v = np.zeros((1, 3))
    peak = 0.0
    for _ in range(round(15.0 / 0.01)):
        acc = loop.acceleration(np.array([[10.0, 0.0, 0.0]]), v, 0.01)
        v = v + acc * 0.01
        peak = max(peak, v[0, 0])
    assert v[0, 0] == pytest.approx(10.0, abs=0.05)
    assert peak < 10.0 * 1.1


def test_velocity_for_position_is_proportional_and_saturated():
    p = np.zeros((2, 3))
    target = np.array([[0.1, 0.0, 0.0], [10.0, 0.0, 0.0]])
    v = velocity_for_position(target, p, kp=2.0, vmax=1.0)
    np.testing.assert_allclose(v, [[0.2, 0.0, 0.0], [1.0, 0.0, 0.0]])
    np.testing.assert_allclose(velocity_for_position(p, p, 2.0, 1.0), 0.0)
