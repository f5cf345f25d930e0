"""The PX4 mode machine (sim_bridge.px4_modes), driven by hand: no sockets, no physics."""
from __future__ import annotations

import numpy as np

from sim_bridge.px4_modes import (
    ACCEPTED,
    LANDED_IN_AIR,
    LANDED_LANDING,
    LANDED_ON_GROUND,
    TEMPORARILY_REJECTED,
    Mode,
    OffboardSetpoint,
    Px4Commander,
    Px4VelocityResponse,
    VehicleState,
    default_params,
)
from sim_bridge.land_detector import TakeoffState

NAN = float("nan")
#: on the ground, motors idle (PX4's range finder reads nothing valid there)
GROUND = VehicleState((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, thrust=0.0)
#: on the ground, throttled up (a take-off ramp before lift-off)
SPINNING = VehicleState((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, thrust=0.3)
AIR = VehicleState((0.0, 0.0, -3.0), (0.0, 0.0, 0.0), 0.0, thrust=0.5, clearance=3.0, range_valid=True)


def commander() -> Px4Commander:
    return Px4Commander(default_params(1), t_boot=0.0, home_amsl_m=488.0)


def velocity_sp(t: float, vz: float = 0.0) -> OffboardSetpoint:
    return OffboardSetpoint(t, (NAN, NAN, NAN), (0.0, 0.0, vz))


def run(c: Px4Commander, t0: float, t1: float, state: VehicleState, stream: float | None = None, dt: float = 0.01):
    """Update from t0 to t1; with ``stream`` set, a 20 Hz velocity setpoint stream of that vz."""
    t = t0
    g = None
    k = 0
    while t < t1 - 1e-9:
        if stream is not None and k % 5 == 0:
            c.on_setpoint(velocity_sp(t, stream))
        g = c.update(t, state)
        t += dt
        k += 1
    return t, g


def fly(c: Px4Commander) -> float:
    """Arm in OFFBOARD, take off (the thrust rising on the ground clears landed) and be in the air."""
    t, _ = run(c, 0.0, 1.5, GROUND, stream=0.0)
    assert c.set_mode(t, Mode.OFFBOARD) == ACCEPTED
    assert c.arm(t) == ACCEPTED
    t, _ = run(c, t, t + 1.5, GROUND, stream=-1.0)
    t, _ = run(c, t, t + 1.5, SPINNING, stream=-1.0)
    assert not c.landed
    t, _ = run(c, t, t + 1.0, AIR, stream=0.0)
    return t


def test_boot_heartbeat_is_px4_auto_loiter_standby():
    c = commander()
    c.update(0.0, GROUND)
    assert (c.base_mode, c.custom_mode, c.system_status(0.0)) == (29, 0x03040000, 3)
    assert c.landed_state == LANDED_ON_GROUND


def test_offboard_on_ground_without_stream_is_accepted_and_fails_prearm():
    c = commander()
    c.update(0.0, GROUND)
    assert c.set_mode(0.1, Mode.OFFBOARD) == ACCEPTED
    assert (c.base_mode, c.custom_mode, c.system_status(0.2)) == (1, 0x00060000, 0)
    assert c.arm(0.3) == TEMPORARILY_REJECTED
    c.set_mode(0.4, Mode.AUTO_LOITER)
    assert (c.base_mode, c.system_status(0.5)) == (29, 3)


def test_offboard_after_stream_sets_stabilize_flag():
    c = commander()
    t, _ = run(c, 0.0, 1.5, GROUND, stream=0.0)
    assert c.set_mode(t, Mode.OFFBOARD) == ACCEPTED
    assert (c.base_mode, c.system_status(t)) == (17, 3)
    assert c.arm(t) == ACCEPTED
    assert (c.base_mode, c.system_status(t)) == (145, 4)


def test_takeoff_idles_through_spoolup_then_ramps_the_upward_limit():
    c = commander()
    t, _ = run(c, 0.0, 1.5, GROUND, stream=0.0)
    c.set_mode(t, Mode.OFFBOARD)
    c.arm(t)
    _, g = run(c, t, t + 0.5, GROUND, stream=-1.0)
    assert g.idle and not g.flying and g.vel[2] > 2.0  # spooling up: no thrust, the limit pushes down
    t, g = run(c, t + 0.5, t + 1.5, GROUND, stream=-1.0)
    assert c.takeoff_handling.state == TakeoffState.RAMPUP and not g.idle and not g.flying
    assert -2.45 < -g.vel[2] < 0.0  # the upward limit part way from -g / MPC_Z_VEL_P_ACC to MPC_Z_VEL_MAX_UP
    _, g = run(c, t, t + 3.0, AIR, stream=-1.0)
    assert g.flying and g.vel[2] == -1.0


def test_in_air_as_soon_as_the_thrust_rises_while_still_on_the_ground():
    """Genuine PX4: "Takeoff detected" and IN_AIR ~2 s after arming, seconds before lift-off."""
    c = commander()
    t, _ = run(c, 0.0, 1.5, GROUND, stream=0.0)
    c.set_mode(t, Mode.OFFBOARD)
    c.arm(t)
    t, _ = run(c, t, t + 1.5, GROUND, stream=-1.0)
    assert c.landed
    assert "Armed by external command\t" in [s for _, s in c.pop_statustexts()]
    run(c, t, t + 0.05, SPINNING, stream=-1.0)
    assert not c.landed and c.landed_state == LANDED_IN_AIR
    assert "Takeoff detected\t" in [s for _, s in c.pop_statustexts()]


def test_ramp_restarts_when_landed_again_before_lifting():
    c = commander()
    t, _ = run(c, 0.0, 1.5, GROUND, stream=0.0)
    c.set_mode(t, Mode.OFFBOARD)
    c.arm(t)
    t, _ = run(c, t, t + 5.0, GROUND, stream=-1.0)  # the thrust never rose: still landed, the ramp done
    assert c.landed and c.takeoff_handling.state == TakeoffState.RAMPUP and c.takeoff_handling.progress < 0.5


def test_offboard_loss_in_air_is_failsafe_rtl_after_com_of_loss_t():
    c = commander()
    t = fly(c)
    c.pop_statustexts()
    last = t - 0.01  # the last setpoint went out in the final tick of fly()
    t_fail = None
    while t < last + 2.0:
        c.update(t, AIR)
        if c.mode == Mode.AUTO_RTL and t_fail is None:
            t_fail = t
        t += 0.01
    assert t_fail is not None and 1.03 <= t_fail - c.setpoint.t <= 1.10  # genuine PX4: 1.03..1.10 s
    assert (c.base_mode, c.system_status(t), c.custom_mode) == (157, 5, 0x05040000)
    texts = [s for _, s in c.pop_statustexts()]
    assert texts[0] == "Failsafe activated\t" and texts[1].startswith("RTL: start return at")


def test_offboard_in_air_needs_a_stream_and_regains_with_one():
    c = commander()
    t = fly(c)
    t, _ = run(c, t, t + 3.0, AIR)  # stream lost -> RTL
    assert c.set_mode(t, Mode.OFFBOARD) == TEMPORARILY_REJECTED
    assert "Switching to Offboard is currently not available\t" in [s for _, s in c.pop_statustexts()]
    assert c.mode == Mode.AUTO_RTL and c.system_status(t) == 5
    t, _ = run(c, t, t + 1.5, AIR, stream=0.0)
    assert c.set_mode(t, Mode.OFFBOARD) == ACCEPTED
    assert (c.base_mode, c.system_status(t)) == (145, 4)


def test_offboard_in_air_needs_a_setpoint_younger_than_com_of_loss_t():
    c = commander()
    t = fly(c)
    c.set_mode(t, Mode.AUTO_LOITER)
    c.on_setpoint(velocity_sp(t))  # one setpoint, as MAVSDK's set_velocity_ned() before start()
    c.update(t + 0.1, AIR)
    assert c.set_mode(t + 0.1, Mode.OFFBOARD) == ACCEPTED
    c.set_mode(t + 0.2, Mode.AUTO_LOITER)
    run(c, t + 0.2, t + 1.3, AIR)
    assert c.set_mode(t + 1.3, Mode.OFFBOARD) == TEMPORARILY_REJECTED


def test_land_detects_touchdown_in_three_stages_disarms_and_restores_mode_before_land():
    c = commander()
    t = fly(c)
    assert c.land(t) == ACCEPTED
    assert c.landed_state == LANDED_LANDING and c.base_mode == 157
    _, g = run(c, t, t + 1.0, AIR)
    assert g.vel[2] == c.p("MPC_LAND_SPEED")
    low = VehicleState((0.0, 0.0, -0.5), (0.0, 0.0, 0.3), 0.0, thrust=0.45, clearance=0.5, range_valid=True)
    _, g = run(c, t + 1.0, t + 1.1, low)
    assert g.vel[2] == c.p("MPC_LAND_CRWL")
    t_contact = t + 1.1
    touched = VehicleState((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, thrust=0.1)  # the descent setpoint cut the thrust
    t, _ = run(c, t_contact, t_contact + 0.95, touched)
    assert not c.land_detector.ground_contact.state  # LNDMC_TRIG_TIME / 3, three times as long without a valid range
    t, g = run(c, t, t + 0.1, touched)
    assert c.land_detector.ground_contact.state and g.idle  # ground contact in flight: no thrust
    t, _ = run(c, t, t + 1.9, touched)
    assert not c.landed
    t, _ = run(c, t, t + 0.1, touched)
    assert c.landed and c.armed
    t, _ = run(c, t, t + 2.1, touched)
    assert not c.armed
    texts = [s for _, s in c.pop_statustexts()]
    assert "Landing detected\t" in texts and texts[-1] == "Disarmed by landing\t"
    assert (c.custom_mode, c.base_mode, c.system_status(t)) == (0x00060000, 17, 0)


def test_resting_still_with_thrust_up_is_not_landed():
    """PX4 judges from thrust: a vehicle standing on the ground with its thrust up stays IN_AIR."""
    c = commander()
    t = fly(c)
    standing = VehicleState((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, thrust=0.45)
    run(c, t, t + 20.0, standing, stream=0.0)
    assert not c.landed and c.armed


def test_gentle_descent_setpoint_on_the_ground_is_never_landed():
    """Ground contact needs a commanded descent of at least 1.1 LNDMC_Z_VEL_MAX (0.275 m/s), even with low thrust."""
    c = commander()
    t = fly(c)
    low = VehicleState((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, thrust=0.15)
    run(c, t, t + 15.0, low, stream=0.15)
    assert not c.landed and c.armed


def test_commanded_into_the_ground_in_offboard_lands_and_disarms_where_it_is():
    c = commander()
    t = fly(c)
    low = VehicleState((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, thrust=0.1)
    t, _ = run(c, t, t + 3.1, low, stream=0.5)
    assert c.landed and c.mode == Mode.OFFBOARD
    run(c, t, t + 2.1, low, stream=0.5)
    assert not c.armed
    texts = [s for _, s in c.pop_statustexts()]
    assert "Landing detected\t" in texts and texts[-1] == "Disarmed by landing\t"


def test_land_detector_judges_the_vehicles_own_horizontal_speed():
    """A pad moving at 0.5 m/s lands (under LNDMC_XY_VEL_MAX 1.5 m/s); at 2 m/s it never does."""
    for speed, lands in ((0.5, True), (2.0, False)):
        c = commander()
        t = fly(c)
        c.land(t)
        pad = VehicleState((0.0, 0.0, -1.0), (speed, 0.0, 0.0), 0.0, thrust=0.1)
        run(c, t, t + 3.1, pad)
        assert c.landed == lands


def test_disarm_in_air_needs_force():
    c = commander()
    t = fly(c)
    assert c.disarm(t) == TEMPORARILY_REJECTED and c.armed
    assert c.disarm(t, force=True) == ACCEPTED and not c.armed


def test_preflight_auto_disarm_without_takeoff():
    c = commander()
    c.update(0.0, GROUND)
    c.arm(0.0)
    run(c, 0.0, 10.05, GROUND)
    assert not c.armed
    assert c.pop_statustexts()[-1][1] == "Disarmed by auto preflight disarming\t"


def test_unflown_modes_are_refused():
    c = commander()
    c.update(0.0, GROUND)
    assert c.set_mode(0.0, Mode.POSCTL) == TEMPORARILY_REJECTED
    assert c.mode == Mode.AUTO_LOITER


def test_takeoff_command_climbs_to_mis_takeoff_alt_then_holds():
    c = commander()
    c.update(0.0, GROUND)
    assert c.arm(0.0) == ACCEPTED
    assert c.takeoff(0.1) == ACCEPTED and c.mode == Mode.AUTO_TAKEOFF
    t, g = run(c, 0.1, 2.0, GROUND)
    assert g.vel[2] > 0.0  # spool-up and early ramp: still pressed down
    at_alt = VehicleState((0.0, 0.0, -2.45), (0.0, 0.0, 0.0), 0.0, thrust=0.5, clearance=2.45, range_valid=True)
    run(c, t, t + 2.0, at_alt)
    assert c.mode == Mode.AUTO_LOITER


def test_params_use_px4_defaults_and_types():
    p = default_params(7)
    assert p["COM_OF_LOSS_T"] == (1.0, 9) and p["NAV_RCL_ACT"] == (2.0, 6) and p["MAV_SYS_ID"] == (7.0, 6)


def test_velocity_response_keeps_dc_gain_and_lags_horizontally():
    shaper = Px4VelocityResponse(1)
    v = np.array([[1.0, 0.0, -0.5]])
    first = shaper.apply(v, 0.01)
    assert 0.69 < first[0, 0] < 0.71 and abs(first[0, 2] + 0.45) < 0.01
    for _ in range(20000):
        out = shaper.apply(v, 0.01)
    assert np.allclose(out, v, atol=1e-6)
    assert np.isfinite(out).all()
