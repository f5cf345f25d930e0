"""The supervisor's mission machine and failsafes on the in-memory mocked link (no sockets)."""
import numpy as np
import pytest

from gcs.config import load_config
from gcs.links.base import CMD_ARM_DISARM, CMD_DO_SET_MODE, FORCE_DISARM
from gcs.links.mock import MockFleet
from gcs.supervisor.loop import Supervisor
from gcs.supervisor.mission import Phase
from gcs.supervisor.stale import stale_reach

DT = 0.02


def _supervisor(scenario="scenario2", *overrides, **fleet_options):
    config = load_config(f"configs/{scenario}.yaml", list(overrides))
    fleet = MockFleet(config, **fleet_options)
    return config, fleet, Supervisor(config, fleet, fleet)


def _run(supervisor, until=None, t0=0.0, t_max=40.0):
    t = t0
    while t < t_max and not supervisor.done and not (until and until(t)):
        supervisor.tick(t)
        t += DT
    return t


def _phases(supervisor):
    return [m.phase for m in supervisor.missions]


def test_every_uav_lands_and_disarms(scenario="scenario2"):
    _, fleet, supervisor = _supervisor(scenario)
    _run(supervisor)
    assert _phases(supervisor) == [Phase.LANDED] * 3
    assert supervisor.stats.min_separation_m >= 0.499
    assert not fleet.armed.any()
    visited = {(e[1], e[3]) for e in supervisor.events}
    for uav in (1, 2, 3):
        for phase in ("preflight", "stream", "offboard", "arm", "takeoff", "ready", "landing", "disarm", "landed"):
            assert (uav, phase) in visited, f"UAV {uav} never logged {phase}"


def test_law_switches_on_only_when_all_are_armed_in_offboard():
    _, fleet, supervisor = _supervisor()
    _run(supervisor, until=lambda t: supervisor.switch_on_time is not None)
    assert fleet.armed.all() and (fleet.custom_mode == 0x00060000).all()


def test_offboard_refusal_is_reported_with_px4_result_code_and_retries_are_bounded():
    config, fleet, supervisor = _supervisor()
    fleet.refuse(2, CMD_DO_SET_MODE, 1)
    _run(supervisor, t_max=30.0)
    failed = supervisor.missions[1]
    assert failed.phase is Phase.FAILED
    assert "TEMPORARILY_REJECTED (1)" in failed.reason
    attempts = [c for c in fleet.commands if c[1] == 2 and c[2] == CMD_DO_SET_MODE]
    assert len(attempts) == config.supervisor.command_attempts
    # UAV 2 stays on UGV 1, UAV 1's pad: UAV 1 must not land on it; UAV 3 lands where UAV 1 took off
    assert supervisor.missions[2].phase is Phase.LANDED
    assert supervisor.missions[0].phase is Phase.LANDING
    assert supervisor.stats.min_separation_m >= 0.499


def test_refused_disarm_falls_back_to_forced_disarm():
    """With PX4's own disarm after landing off (COM_DISARM_LAND <= 0) the supervisor disarms."""
    _, fleet, supervisor = _supervisor(params={"COM_DISARM_LAND": -1.0})
    t = _run(supervisor, until=lambda t: supervisor.missions[0].phase is Phase.LANDING)
    fleet.refuse(1, CMD_ARM_DISARM, 4, forced_too=False)
    _run(supervisor, until=lambda t: supervisor.missions[0].phase in (Phase.LANDED, Phase.FAILED), t0=t, t_max=60)
    disarms = [c for c in fleet.commands if c[1] == 1 and c[2] == CMD_ARM_DISARM and c[3][0] == 0.0]
    assert any(c[3][1] == FORCE_DISARM for c in disarms)
    assert supervisor.missions[0].phase is Phase.LANDED


def test_stale_uav_becomes_an_obstacle_with_a_growing_radius_then_holds_and_resumes():
    config, fleet, supervisor = _supervisor()
    t = _run(supervisor, until=lambda t: supervisor.switch_on_time is not None and t > supervisor.switch_on_time + 1.0)
    fleet.pause_telemetry(2)
    t_stale = t
    radii = []
    while t < t_stale + 1.5:
        supervisor.tick(t)
        states = [fleet.state(u) for u in (1, 2, 3)]
        radii.append(supervisor._snapshot(t, states, np.array([True, False, True]), supervisor._pads(t)).radius[1])
        t += DT
    sigma = config.control.sigma_mps
    state = fleet.state(2)
    reach = stale_reach(state, supervisor._last_setpoint[1])
    assert 0.0 < reach < sigma * 1.5, "PX4's Hold failsafe bounds how far it can be"
    grown = min(sigma * (t - DT - state.position_time), reach)
    assert radii[-1] > radii[0] and radii[-1] == pytest.approx(0.25 + supervisor.uncertainty[1] + grown, rel=1e-6)
    assert np.all(fleet.setpoint[1] == 0.0), "a stale UAV gets no command"
    fleet.pause_telemetry(2, False)
    t = _run(supervisor, until=lambda t: supervisor.missions[1].phase is Phase.RESUME, t0=t)
    assert supervisor.missions[1].phase is Phase.RESUME
    _run(supervisor, t0=t, t_max=t + 40)
    assert _phases(supervisor) == [Phase.LANDED] * 3


@pytest.mark.parametrize("fault", ["pause", "token"])
def test_stale_ugv_makes_its_uav_hold_above_the_last_known_pad(fault):
    config, fleet, supervisor = _supervisor()
    t = _run(supervisor, until=lambda t: supervisor.switch_on_time is not None and t > supervisor.switch_on_time + 0.5)
    (fleet.pause_ugv if fault == "pause" else fleet.drop_ugv_token)(1)  # UAV 1 lands on UGV 1
    start_pad = fleet.latest(1).position.copy()
    t_end = t + 6.0
    while t < t_end:
        supervisor.tick(t)
        t += DT
    last_pad = fleet.latest(1).position  # the last state received (frozen when paused)
    if fault == "pause":
        np.testing.assert_array_equal(last_pad, start_pad)
    states = [fleet.state(u) for u in (1, 2, 3)]
    snapshot = supervisor._snapshot(t, states, np.ones(3, dtype=bool), supervisor._pads(t))
    assert not snapshot.landing[0] and snapshot.landing[1:].all()
    np.testing.assert_allclose(snapshot.target_position[0], last_pad + [0, 0, config.supervisor.hold_height_m])
    assert supervisor.missions[0].phase is Phase.LANDING
    assert fleet.position[0, 2] > last_pad[2] + 0.5, "it does not descend onto a pad it cannot see"
    (fleet.pause_ugv if fault == "pause" else fleet.drop_ugv_token)(1, False)
    _run(supervisor, t0=t, t_max=t + 40)
    assert _phases(supervisor) == [Phase.LANDED] * 3


def test_hold_on_shutdown_goes_to_airborne_uavs_only():
    _, fleet, supervisor = _supervisor()
    _run(supervisor, until=lambda t: supervisor.missions[1].phase is Phase.LANDED)
    before = len(fleet.commands)
    held = supervisor.hold_airborne()
    sent = fleet.commands[before:]
    assert 2 not in held and set(held) == {c[1] for c in sent}
    assert all(c[2] == CMD_DO_SET_MODE and c[3][1:3] == (4.0, 3.0) for c in sent)


def test_no_unsafe_setpoint_reaches_the_link_when_telemetry_is_nan():
    _, fleet, supervisor = _supervisor()
    t = _run(supervisor, until=lambda t: supervisor.switch_on_time is not None and t > supervisor.switch_on_time + 0.5)
    fleet.pause_telemetry(3)
    fleet.state(3).position = np.array([np.nan, 0.0, 1.0])
    fleet.state(3).position_time = t
    for _ in range(10):
        supervisor.tick(t)  # MockFleet.send_velocity raises on a non-finite setpoint
        t += DT
    assert np.isfinite(fleet.setpoint).all()
    assert np.abs(fleet.setpoint).max() <= 2.0


def test_start_timeout_fails_a_uav_that_never_arms():
    _, fleet, supervisor = _supervisor("scenario2", "supervisor.start_timeout_s=5", "supervisor.command_attempts=10",
                                       "supervisor.command_timeout_s=2")
    fleet.refuse(3, CMD_ARM_DISARM, 1)
    _run(supervisor, t_max=30)
    assert supervisor.missions[2].phase is Phase.FAILED
    assert "start_timeout_s" in supervisor.missions[2].reason
    assert supervisor.missions[0].phase is Phase.LANDED


def test_a_uav_without_touchdown_within_the_landing_timeout_is_held_with_the_reason():
    config, fleet, supervisor = _supervisor("scenario2", "supervisor.landing_timeout_s=1.0")
    _run(supervisor, until=lambda t: supervisor.switch_on_time is not None)
    switch_on = supervisor.switch_on_time
    _run(supervisor, t0=switch_on, t_max=switch_on + 3.0)
    assert [m.phase for m in supervisor.missions] == [Phase.FAILED] * 3
    assert all(m.reason == "no touchdown within landing_timeout_s = 1 s" for m in supervisor.missions)
    holds = [(u, p) for _, u, c, p in fleet.commands if c == CMD_DO_SET_MODE and p[2] == 3.0]
    assert sorted(u for u, _ in holds) == [1, 2, 3], "each is commanded to AUTO.LOITER"


def test_the_landing_timeout_reason_says_how_long_the_ugv_state_was_stale():
    """A UAV that held above its pad for lack of UGV state says so when it times out; the others do not."""
    _, fleet, supervisor = _supervisor("scenario2", "supervisor.landing_timeout_s=2.0")
    _run(supervisor, until=lambda t: supervisor.switch_on_time is not None)
    switch_on = supervisor.switch_on_time
    t = _run(supervisor, t0=switch_on, t_max=switch_on + 0.5)
    fleet.pause_ugv(1)  # UAV 1 lands on UGV 1: stale after ugv_timeout_s = 0.5 s
    _run(supervisor, t0=t, t_max=switch_on + 3.0)
    stale = supervisor.missions[0].reason
    assert stale.startswith("no touchdown within landing_timeout_s = 2 s (its UGV's state stale for ")
    assert 0.8 <= float(stale.split("for ")[1].split(" s")[0]) <= 1.1  # stale from 1.0 s to the 2.0 s timeout
    assert supervisor.missions[1].reason == "no touchdown within landing_timeout_s = 2 s"


def test_every_log_is_on_disk_at_the_end_of_each_tick(tmp_path):
    """The recorder batches its writes, and the supervisor flushes them once a tick, after the setpoints."""
    from gcs.supervisor.recorder import RunRecorder

    config = load_config("configs/scenario2.yaml")
    fleet = MockFleet(config)
    supervisor = Supervisor(config, fleet, fleet, recorder=RunRecorder(tmp_path / "run", config))
    try:
        t = _run(supervisor, until=lambda t: supervisor.switch_on_time is not None)
        _run(supervisor, t0=t, t_max=t + 3 * DT)
        ticks = (tmp_path / "run" / "ticks.csv").read_text().splitlines()
        snapshots = (tmp_path / "run" / "snapshots.jsonl").read_text().splitlines()
        assert supervisor.stats.law_ticks >= 3
        assert len(ticks) == 1 + supervisor.stats.law_ticks * len(config.uavs)
        assert len(snapshots) == 1 + supervisor.stats.law_ticks
        assert (tmp_path / "run" / "events.jsonl").read_text().count("\n") == len(supervisor.events)
        stats = supervisor.stats
        assert len(stats.poll_seconds) == len(stats.tick_seconds) == len(stats.after_seconds) == stats.ticks
        assert len(stats.filter_seconds) == stats.law_ticks
    finally:
        supervisor.close(plots=False)


def test_tick_garbage_collects_by_hand_and_restores_the_collector():
    import gc

    from gcs.supervisor.garbage import FULL_EVERY, TickGarbage

    garbage = TickGarbage()
    assert gc.isenabled()
    garbage.start()
    try:
        assert not gc.isenabled() and gc.get_freeze_count() > 0
        cycle = []
        cycle.append(cycle)
        del cycle
        for _ in range(FULL_EVERY):
            garbage.collect()
        assert gc.get_count()[0] < 700
    finally:
        garbage.stop()
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_summary_counts_the_links_rejected_inputs(tmp_path):
    from gcs.supervisor.recorder import RunRecorder

    config = load_config("configs/scenario2.yaml")
    fleet = MockFleet(config)
    supervisor = Supervisor(config, fleet, fleet, recorder=RunRecorder(tmp_path / "run", config))
    t = _run(supervisor, until=lambda t: supervisor.switch_on_time is not None)
    _run(supervisor, t0=t, t_max=t + 0.2)
    fleet.state(2).dropped, fleet.rejected, fleet.received = 5, 2, 40
    fleet.rejections = {"time stamp too old": 2}
    summary = supervisor.close(plots=False)
    assert summary["inputs"] == {"uav_dropped": {"1": 0, "2": 5, "3": 0}, "ugv_received": 40, "ugv_rejected": 2,
                                 "ugv_rejected_why": {"time stamp too old": 2}, "setpoints_blocked": 0}


def test_a_vehicle_that_disarms_itself_before_take_off_is_armed_again_and_lands():
    """As PX4 does a moment after accepting the arm of a vehicle it has just landed (COM_DISARM_LAND)."""
    _, fleet, supervisor = _supervisor()
    _run(supervisor, until=lambda t: supervisor.missions[0].phase is Phase.TAKEOFF)
    fleet.armed[0] = False  # still on its carrier: it has not climbed
    t = _run(supervisor, until=lambda t: supervisor.missions[0].phase is not Phase.TAKEOFF, t0=fleet.time + DT)
    assert supervisor.missions[0].phase is Phase.ARM
    assert supervisor.missions[0].reason == "disarmed by the vehicle before take-off: arming again"
    _run(supervisor, t0=t)
    assert _phases(supervisor) == [Phase.LANDED] * 3


def test_a_vehicle_that_keeps_disarming_before_take_off_fails_with_the_reason():
    config, fleet, supervisor = _supervisor()
    t = 0.0
    for _ in range(config.supervisor.command_attempts + 1):
        t = _run(supervisor, until=lambda t: supervisor.missions[0].phase is Phase.TAKEOFF, t0=t)
        fleet.armed[0] = False
        t = _run(supervisor, until=lambda t: supervisor.missions[0].phase is not Phase.TAKEOFF, t0=t)
    assert supervisor.missions[0].phase is Phase.FAILED
    assert supervisor.missions[0].reason == (f"disarmed by the vehicle before take-off "
                                             f"{config.supervisor.command_attempts + 1} times")


# ----------------------------------------------------------------- PX4's own judgement
def test_take_off_is_confirmed_by_px4s_landed_state_not_by_a_drifting_estimate():
    """A vehicle that stays on the ground while its estimated altitude drifts up is not airborne:
    it is disarmed, failed with PX4's landed state, and stays an obstacle; the others land."""
    config, fleet, supervisor = _supervisor("scenario2", "supervisor.takeoff_timeout_s=6",
                                            "supervisor.landing_timeout_s=15")
    fleet.keep_on_ground(2)
    t = _run(supervisor, until=lambda t: supervisor.missions[1].phase is Phase.TAKEOFF)
    while supervisor.missions[1].phase is Phase.TAKEOFF and t < 20.0:
        fleet.estimate_offset[1, 2] = min(fleet.estimate_offset[1, 2] + 0.01, 1.5)  # drifts 1.5 m up
        supervisor.tick(t)
        t += DT
    mission = supervisor.missions[1]
    assert mission.phase in (Phase.DISARM, Phase.FAILED) and "not airborne within takeoff_timeout_s = 6 s" in mission.reason
    assert "PX4: ON_GROUND" in mission.reason
    fleet.estimate_offset[1] = 0.0  # what follows is about the others
    _run(supervisor, t0=t, t_max=60)
    assert mission.phase is Phase.FAILED and not fleet.armed[1]
    assert Phase.READY.value not in [e[3] for e in supervisor.events if e[1] == 2]
    # UAV 2 sits on UGV 1, UAV 1's pad: UAV 1 cannot land there; UAV 3 lands
    assert supervisor.missions[2].phase is Phase.LANDED and supervisor.missions[0].phase is Phase.FAILED
    assert supervisor.stats.min_separation_m >= 0.499


def test_touchdown_is_px4s_on_ground_over_the_pad_whatever_the_estimated_height():
    """Over its pad each estimate reads 0.3 m high, so the vehicles sit on their pads while their
    estimates say 0.3 m above: PX4's land detector (a commanded descent that meets the pad) decides,
    and PX4 disarms them."""
    config, fleet, supervisor = _supervisor()
    t = 0.0
    while t < 60.0 and not supervisor.done:
        offset = fleet.position - fleet.ugv_position[[config.ugv_index()[u.target_ugv] for u in config.uavs]]
        fleet.estimate_offset[:, 2] = np.where(np.hypot(offset[:, 0], offset[:, 1]) < 0.15, 0.3, 0.0)
        supervisor.tick(t)
        t += DT
    assert _phases(supervisor) == [Phase.LANDED] * 3
    assert not fleet.armed.any()
    assert all(not any(c[2] == CMD_ARM_DISARM and c[3][0] == 0.0 for c in fleet.commands if c[1] == u)
               for u in (1, 2, 3)), "PX4 disarmed them itself (COM_DISARM_LAND)"
    reasons = [e[4] for e in supervisor.events if e[3] == "disarm"]
    assert reasons == ["touchdown (PX4: ON_GROUND)"] * 3


def test_a_vehicle_px4_takes_over_is_reported_with_px4s_words_and_gets_no_more_setpoints():
    config, fleet, supervisor = _supervisor()
    t = _run(supervisor, until=lambda t: supervisor.switch_on_time is not None and t > supervisor.switch_on_time + 1.0)
    fleet.custom_mode[0] = 0x05040000  # AUTO.RTL
    fleet.say(1, 2, "Failsafe activated")
    t = _run(supervisor, until=lambda t: supervisor.missions[0].phase is Phase.FAILED, t0=t, t_max=t + 2)
    reason = supervisor.missions[0].reason
    assert reason == 'PX4 took it over in AUTO.RTL ("Failsafe activated")'
    sent, commands = fleet.setpoints_sent_to[0], len([c for c in fleet.commands if c[1] == 1])
    _run(supervisor, t0=t, t_max=t + 1.0)
    assert fleet.setpoints_sent_to[0] == sent, "no setpoint after PX4 took it"
    assert len([c for c in fleet.commands if c[1] == 1]) == commands, "PX4's failsafe is not overridden"
    states = [fleet.state(u) for u in (1, 2, 3)]
    snapshot = supervisor._snapshot(t, states, np.ones(3, dtype=bool), supervisor._pads(t))
    assert not snapshot.controlled[0], "it stays in the law as an obstacle only"


def test_a_vehicle_px4_disarms_off_its_pad_fails_with_where_it_is():
    config, fleet, supervisor = _supervisor()
    t = _run(supervisor, until=lambda t: supervisor.switch_on_time is not None and t > supervisor.switch_on_time + 1.0)
    fleet.armed[1] = False
    fleet.say(2, 6, "Disarmed by landing")
    _run(supervisor, until=lambda t: supervisor.missions[1].phase is Phase.FAILED, t0=t, t_max=t + 2)
    reason = supervisor.missions[1].reason
    assert reason.startswith("disarmed by PX4 ") and reason.endswith('m from its pad centre, ON_GROUND ("Disarmed by landing")')


@pytest.mark.parametrize("params, overrides, words", [
    ({"COM_OF_LOSS_T": 5.0}, [], "COM_OF_LOSS_T = 5 s"),
    ({"COM_OBL_RC_ACT": 3.0}, ["supervisor.px4_params={}"], "COM_OBL_RC_ACT = 3 (Return)"),
    ({"MPC_XY_VEL_MAX": 1.0}, [], "MPC_XY_VEL_MAX = 1 m/s: PX4 would clip"),
    ({}, ["control.touchdown.descent_speed_mps=0.3"], "slower than PX4's land detector needs"),
])
def test_preflight_refuses_a_vehicle_whose_parameters_make_flying_unsafe(params, overrides, words):
    _, fleet, supervisor = _supervisor("scenario2", *overrides, params=params)
    _run(supervisor, t_max=3.0)
    for mission in supervisor.missions:
        assert mission.phase is Phase.FAILED and mission.reason.startswith("pre-flight: ") and words in mission.reason
    assert not fleet.armed.any() and fleet.setpoints_sent == 0


def test_preflight_sets_px4_params_and_reads_them_back():
    config, fleet, supervisor = _supervisor()
    assert all(p["COM_OBL_RC_ACT"] == 0.0 for p in fleet.params)
    _run(supervisor, until=lambda t: supervisor.switch_on_time is not None)
    assert all(p["COM_OBL_RC_ACT"] == config.supervisor.px4_params["COM_OBL_RC_ACT"] == 5.0 for p in fleet.params)


def test_preflight_waits_for_px4s_checks_and_gives_px4s_reason_when_they_never_pass():
    _, fleet, supervisor = _supervisor("scenario2", "supervisor.preflight_timeout_s=2")
    fleet.state(1).prearm_ok = False
    fleet.say(1, 4, "Preflight Fail: heading estimate not stable")
    _run(supervisor, t_max=4.0)
    assert supervisor.missions[0].phase is Phase.FAILED
    assert supervisor.missions[0].reason == ('pre-flight: not ready to fly within 2 s: PX4\'s pre-arm checks do not pass '
                                             '(PX4: "Preflight Fail: heading estimate not stable")')
    assert [m.phase for m in supervisor.missions[1:]] != [Phase.FAILED] * 2


def test_a_vehicle_whose_checks_pass_late_still_flies():
    _, fleet, supervisor = _supervisor()
    fleet.state(1).prearm_ok = False
    t = _run(supervisor, t_max=3.0)
    assert supervisor.missions[0].phase is Phase.PREFLIGHT
    fleet.state(1).prearm_ok = True
    _run(supervisor, t0=t, t_max=60)
    assert _phases(supervisor) == [Phase.LANDED] * 3


def test_each_uav_radius_grows_by_its_position_uncertainty(tmp_path):
    """GPS vehicles: the floors of supervisor.uncertainty (PX4 under-reports); logged per tick."""
    import json

    from gcs.supervisor.recorder import RunRecorder

    overrides = [f"uavs.{k}.positioning=gps" for k in range(3)]
    config = load_config("configs/scenario2.yaml", overrides)
    fleet = MockFleet(config, accuracy_m=(0.3, 0.1))
    supervisor = Supervisor(config, fleet, fleet, recorder=RunRecorder(tmp_path / "run", config))
    try:
        t = _run(supervisor, until=lambda t: supervisor.switch_on_time is not None)
        _run(supervisor, t0=t, t_max=t + 0.5)
    finally:
        supervisor.close(plots=False)
    u = config.supervisor.uncertainty
    expected = np.hypot(max(u.scale * 0.3, u.gps_floor_m[0]), max(u.scale * 0.1, u.gps_floor_m[1]))
    last = json.loads((tmp_path / "run" / "snapshots.jsonl").read_text().splitlines()[-1])
    np.testing.assert_allclose(last["position_uncertainty_m"], [expected] * 3)
    assert min(last["radius"]) >= 0.25 + expected
