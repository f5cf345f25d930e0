"""The simulated world: hover, fall, velocity response, kinematic exactness, contact with pads."""
import math

import numpy as np
import pytest

from gcs.config import SimConfig, parse_config
from sim_bridge.server import ROTORS_ATTITUDE_GAINS, SIM_VELOCITY_GAINS
from sim_bridge.world import AIRBORNE, GROUND, World, rotation_to_quaternion

G = 9.81


def _config(uavs: list[dict], ugvs: list[dict] | None = None, **sim) -> object:
    """A scenario; UAVs without a given target get their own far-away pad (ids 100 + UAV id)."""
    ugvs = list(ugvs or [])
    for uav in uavs:
        if "target_ugv" not in uav:
            uav["target_ugv"] = 100 + uav["id"]
            ugvs.append({"id": 100 + uav["id"], "start": [50.0 + 2.0 * uav["id"], 50.0, 0.1]})
    return parse_config({"ugvs": ugvs, "uavs": uavs, "sim": sim})


def _uav(uav_id: int = 1, target: int | None = None, **where) -> dict:
    return {"id": uav_id, **({"target_ugv": target} if target is not None else {}), **where}


def _hold(world: World, velocity, yaw=0.0) -> None:
    n = world.n_uav
    world.set_velocity_setpoints(np.tile(np.asarray(velocity, dtype=float), (n, 1)), np.full(n, yaw))


def test_armed_uav_commanded_zero_velocity_hovers_at_weight():
    world = World(_config([_uav(start=[0.0, 0.0, 2.0])]))
    world.arm(0)
    world.step(3.0)  # motors spin up from rest, the velocity loop catches the dip
    before = world.uav_position
    world.step(2.0)
    np.testing.assert_allclose(world.uav_position, before, atol=1e-3)
    np.testing.assert_allclose(world.uav_velocity, 0.0, atol=1e-4)
    assert world.thrust_N[0] == pytest.approx(G, rel=0.01)
    assert world.contact[0] == AIRBORNE


def test_disarmed_uav_in_the_air_falls_freely():
    world = World(_config([_uav(start=[0.0, 0.0, 10.0])]))
    world.step(1.0)
    assert 10.0 - world.uav_position[0, 2] == pytest.approx(G / 2, rel=0.01)
    assert world.uav_velocity[0, 2] == pytest.approx(-G, rel=0.01)


def test_fall_stops_on_the_ground_and_never_goes_below():
    world = World(_config([_uav(start=[0.0, 0.0, 3.0])]))
    lowest = math.inf
    for _ in range(150):
        world.step(0.01)
        lowest = min(lowest, world.uav_position[0, 2])
    assert lowest >= 0.0
    assert world.contact[0] == GROUND
    np.testing.assert_allclose(world.uav_velocity, 0.0)
    assert world.impact_speed_mps[0] == pytest.approx(-math.sqrt(2 * G * 3.0), rel=0.02)


def test_paper_velocity_loop_is_first_order_with_tau_m_over_kv():
    world = World(_config([_uav(start=[0.0, 0.0, 2.0])], velocity_loop="paper", kv=2.0))
    world.arm(0)
    world.step(1.5)
    _hold(world, [0.0, 0.0, 1.0])
    t0 = world.t
    times, speeds = [], []
    for _ in range(100):
        world.step(0.02)
        times.append(world.t - t0)
        speeds.append(world.uav_velocity[0, 2])
    times, speeds = np.array(times), np.array(speeds)
    # least squares on log(1 - v/v_sp) = -t/tau over the rise
    rising = speeds < 0.95
    tau = -np.sum(times[rising] ** 2) / np.sum(times[rising] * np.log(1.0 - speeds[rising]))
    assert tau == pytest.approx(0.5, rel=0.15)
    # the motors and the 250 Hz flight stack add about 15 ms of delay at the start
    np.testing.assert_allclose(speeds, 1.0 - np.exp(-times / tau), atol=0.05)


def test_attitude_follows_a_yaw_setpoint_in_the_world():
    world = World(_config([_uav(start=[0.0, 0.0, 2.0])], attitude={"k_r": [1.0, 1.0, 0.2], "k_w": [0.22, 0.22, 0.1]}))
    world.arm(0)
    _hold(world, [0.0, 0.0, 0.0], yaw=1.0)
    world.step(6.0)
    r = world.uav_rotation[0]
    assert math.atan2(r[1, 0], r[0, 0]) == pytest.approx(1.0, abs=0.01)
    q = world.uav_quaternion[0]
    assert q[0] == pytest.approx(math.cos(0.5), abs=0.01)
    assert q[3] == pytest.approx(math.sin(0.5), abs=0.01)


def test_kinematic_mode_moves_exactly_at_the_setpoint():
    world = World(_config([_uav(1, start=[0.0, 0.0, 1.0]), _uav(2, start=[3.0, 0.0, 1.0])], dynamics="kinematic"))
    world.arm([0, 1])
    u1 = np.array([[0.5, -0.2, 0.3], [0.0, 1.0, 0.0]])
    world.set_velocity_setpoints(u1, np.zeros(2))
    world.step(0.37)
    t1 = world.t
    np.testing.assert_allclose(world.uav_position, [[0, 0, 1], [3, 0, 1]] + u1 * t1, atol=1e-12)
    np.testing.assert_allclose(world.uav_velocity, u1)
    u2 = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 0.5]])
    world.set_velocity_setpoints(u2, np.zeros(2))
    world.step(1.0)
    np.testing.assert_allclose(world.uav_position, [[0, 0, 1], [3, 0, 1]] + u1 * t1 + u2 * (world.t - t1), atol=1e-12)


def _step_response(physics_hz: float) -> np.ndarray:
    """Velocities (300, 3) of the MAVLink simulator's PX4 chain, flight stack at 200 Hz, every 10 ms through
    a 2 m/s step east, a 1 m/s climb and a 1 m/s descent."""
    world = World(_config([_uav(start=[0.0, 0.0, 2.0])], physics_hz=physics_hz), velocity_loop="px4",
                  px4_gains=SIM_VELOCITY_GAINS, attitude_gains=ROTORS_ATTITUDE_GAINS, flight_stack_hz=200.0)
    world.arm(0)
    velocities = []
    for k in range(300):
        t = 0.01 * k
        setpoint = [0.0, 0.0, 0.0] if t < 0.5 else [2.0, 0.0, 0.0] if t < 1.5 else [0.0, 0.0, 1.0] if t < 2.2 else [0.0, 0.0, -1.0]
        world.set_velocity_setpoints(np.array([setpoint]), np.array([0.0 if t < 0.5 else 1.0]))
        world.step(0.01)
        velocities.append(world.uav_velocity[0])
    return np.array(velocities)


def test_default_physics_step_follows_a_fine_step_within_half_a_percent():
    """The default 5 ms step against a 0.25 ms one (same controllers): within 1 cm/s of a 2 m/s step
    (the rotor forces at the end of each step instead of their mean would be 2.2 cm/s off)."""
    assert SimConfig().physics_hz == 200.0
    difference = np.abs(_step_response(200.0) - _step_response(4000.0)).max()
    assert difference < 0.01


@pytest.mark.parametrize("physics_hz, attitude_every", [(200.0, 1), (400.0, 2)])
def test_velocity_loop_runs_at_px4_position_control_rate_and_attitude_at_250_hz_at_most(monkeypatch, physics_hz,
                                                                                       attitude_every):
    """100 velocity-loop steps per simulated second; the attitude controller's output is new on every
    substep at the default 200 Hz physics, on every second one (held in between) at 400 Hz."""
    world = World(_config([_uav(start=[0.0, 0.0, 2.0])], physics_hz=physics_hz), velocity_loop="px4")
    calls = {"velocity": 0}

    def counted(method):
        def call(*args):
            calls["velocity"] += 1
            return method(*args)
        return call

    monkeypatch.setattr(world._velocity_loop, "track", counted(world._velocity_loop.track))
    world.arm(0)
    _hold(world, [2.0, 0.0, 0.0])
    commands = []
    for _ in range(round(physics_hz)):
        world.step(1.0 / physics_hz)
        commands.append((float(world._thrust_cmd[0]), *world._moment_cmd[0].tolist()))
    assert calls == {"velocity": 100}
    new = [later != earlier for earlier, later in zip(commands, commands[1:])]
    assert new == [(k + 1) % attitude_every == 0 for k in range(len(new))]


def test_steps_stay_on_the_fixed_grid_with_a_remainder():
    world = World(_config([_uav(start=[0.0, 0.0, 1.0])], dynamics="kinematic", physics_hz=500.0, start_time_s=-1.0))
    taken = sum(world.step(0.0013) for _ in range(1000))
    assert taken == math.floor(1.3 / 0.002 + 1e-9)
    assert world.t == pytest.approx(-1.0 + taken * 0.002, abs=1e-12)
    assert world.t <= -1.0 + 1.3 + 1e-12


@pytest.mark.parametrize("dynamics", ["kinematic", "quadrotor"])
def test_never_sinks_through_a_pad(dynamics):
    pad = {"id": 1, "start": [0.0, 0.0, 0.4], "pad_radius_m": 0.3}
    world = World(_config([_uav(1, target=1, start=[0.1, 0.0, 2.0]), _uav(2, target=2, start=[1.0, 0.0, 2.0])],
                          [pad, {"id": 2, "start": [5.0, 0.0, 0.1]}], dynamics=dynamics))
    world.arm([0, 1])
    _hold(world, [0.0, 0.0, -3.0])
    lowest = np.full(2, math.inf)
    for _ in range(120):
        world.step(0.01)
        lowest = np.minimum(lowest, world.uav_position[:, 2])
    assert lowest[0] >= 0.4  # above the pad
    assert lowest[1] >= 0.0  # beside it: down to the ground
    np.testing.assert_array_equal(world.contact, [0, GROUND])


def test_resting_uav_is_carried_by_a_moving_pad():
    ugv = {"id": 1, "start": [0.0, 2.0, 0.1], "motion": {"kind": "sinusoid", "c": [0.2, 0, 0], "a": [0, 0.2, 0], "w": [0, 0.5, 0]}}
    world = World(_config([_uav(1, target=1, start_on_ugv=1)], [ugv], start_time_s=-3.0))
    for _ in range(30):
        world.step(0.1)
        np.testing.assert_allclose(world.uav_position, world.ugv_position, atol=1e-12)
        np.testing.assert_allclose(world.uav_velocity, world.ugv_velocity, atol=1e-12)
        assert world.contact[0] == 0
    assert world.t == pytest.approx(0.0, abs=1e-9)
    world.arm(0)
    _hold(world, [0.0, 0.0, 0.0])
    world.step(1.0)  # armed, no upward command: still carried
    assert world.contact[0] == 0
    np.testing.assert_allclose(world.uav_position, world.ugv_position, atol=1e-12)
    _hold(world, [0.0, 0.0, 1.0])
    world.step(1.0)
    assert world.contact[0] == AIRBORNE
    assert world.uav_position[0, 2] - world.ugv_position[0, 2] > 0.4


def test_touchdown_on_a_moving_pad_is_detected_and_then_carried():
    ugv = {"id": 1, "start": [0.0, 0.0, 0.1], "motion": {"kind": "constant", "velocity": [0.3, 0.0, 0.0]}}
    world = World(_config([_uav(1, target=1, start=[0.0, 0.0, 0.8])], [ugv]))
    world.arm(0)
    for _ in range(300):
        rel = world.ugv_position[0] - world.uav_position[0]
        command = world.ugv_velocity[0] + 2.0 * rel
        command[2] = -0.3
        world.set_velocity_setpoints(command[None], np.zeros(1))
        world.step(0.02)
        if world.contact[0] == 0:
            break
    landed, distance = world.touchdowns(np.array([0]), max_radius_m=0.1, max_rel_vz_mps=0.5)
    assert landed[0] and distance[0] < 0.1
    assert world.touchdown(0, 0, 0.1, 0.5) == (True, pytest.approx(distance[0]))
    assert world.impact_speed_mps[0] == pytest.approx(-0.3, abs=0.05)
    assert world.touchdown(0, 0, 0.1, 0.1)[0] is False  # too hard for a 0.1 m/s limit
    world.disarm(0)
    world.step(1.0)
    assert world.contact[0] == 0
    np.testing.assert_allclose(world.uav_velocity, world.ugv_velocity, atol=1e-12)


def test_disarmed_uav_starting_on_a_pad_or_the_ground_rests():
    ugv = {"id": 1, "start": [1.0, 1.0, 0.2]}
    world = World(_config([_uav(1, target=1, start=[1.1, 1.0, 0.2]), _uav(2, start=[-1.0, 0.0, 0.0])], [ugv]))
    np.testing.assert_array_equal(world.contact, [0, GROUND])
    world.step(0.5)
    np.testing.assert_allclose(world.uav_position, [[1.1, 1.0, 0.2], [-1.0, 0.0, 0.0]])
    assert not world.armed.any()
    with pytest.raises(ValueError):
        world.armed[0] = True


def test_px4_loop_lifts_off_at_once_after_resting_with_a_downward_command():
    world = World(_config([_uav(1, target=1, start_on_ugv=1)], [{"id": 1, "start": [0.0, 0.0, 0.1]}], velocity_loop="px4"))
    world.arm(0)
    _hold(world, [0.0, 0.0, -0.3])
    world.step(4.0)  # PX4 holds its integrators while landed: nothing winds up
    assert world.contact[0] == 0
    _hold(world, [0.0, 0.0, 0.5])
    world.step(0.5)
    assert world.contact[0] == AIRBORNE
    assert world.uav_position[0, 2] - world.ugv_position[0, 2] > 0.05


def test_quaternion_read_out_matches_the_rotation_matrices():
    rng = np.random.default_rng(3)
    q = rng.normal(size=(200, 4))
    q[:4] = [[0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.6, 0.0, 0.8], [1.0, 0.0, 0.0, 0.0]]  # 180 deg turns
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q *= np.where(q[:, :1] < 0.0, -1.0, 1.0)
    w, x, y, z = q.T
    rotation = np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=1),
    ], axis=1)
    back = rotation_to_quaternion(rotation)
    # q and -q are the same rotation (w = 0 rows may come back with either sign)
    np.testing.assert_allclose(np.abs(np.sum(back * q, axis=1)), 1.0, atol=1e-12)
