"""The supervisor against genuine PX4 SITL (SIH: PX4's own EKF2, commander, land detector), judged
on SIH's ground truth, never on the estimates the supervisor flew on.

Three vehicles boot 4 m apart east-west on flat ground; UAV 1 and UAV 3 swap ends through UAV 2's
column while UAV 2 takes off and lands back where it stood. Skipped only when genuine PX4 is not
on the machine (``shared/px4-sitl`` beside the repository, or ``SAFELAND_PX4_SITL``).
"""
import json
import threading
import time

import numpy as np
import pytest

from support.px4_flight import ON_GROUND_M, ORIGIN, Verdict, fly, homes, px4_scenario, write_verdict
from support.px4_mocap import TruthMocap
from support.px4_sitl import OFFBOARD_REMOTE_PORT_BASE, Px4Fleet, px4_sitl_dir
from support.udp_relay import CuttableRelay

pytestmark = [pytest.mark.slow, pytest.mark.skipif(px4_sitl_dir() is None, reason="genuine PX4 SITL not found "
                                                   "(shared/px4-sitl beside the repository, or SAFELAND_PX4_SITL)")]

HOMES_EAST_M = [0.0, 4.0, 8.0]
SWAP_PADS_EAST_M = [8.0, 4.0, 0.0]
#: GPS alone: PX4's horizontal estimate error reaches 0.6-0.7 m, so a pad is hit within this (m)
GPS_TOUCHDOWN_M = 0.8
#: under motion capture a pad is hit within this (m) at first ground contact: PX4's estimate lags the
#: vehicle by 3-5 cm through the relay (motion capture -> Zenoh -> supervisor -> ODOMETRY), the touchdown
#: zone is 5 cm wide, and a UAV drifts a few centimetres in its last 0.3 m of descent (measured worst
#: per flight 0.09-0.13 m over four flights with this approach)
EXTERNAL_VISION_TOUCHDOWN_M = 0.2
SEPARATION_M = 0.5
CLEARANCE_FLOOR_M = 0.2


#: PX4's custom_mode of AUTO.LOITER (Hold): main mode 4 (AUTO), sub mode 3 (LOITER)
PX4_HOLD = (3 << 24) | (4 << 16)
#: the lost UAV's link is cut once it is truly this high (m): PX4 flies on with its last setpoint for
#: COM_OF_LOSS_T before it holds, and a GPS estimate may read it 1 m higher than it is
CUT_HEIGHT_M = 1.0
#: pads moving north (m/s, world ENU)
PAD_VELOCITY = (0.0, 0.3, 0.0)


def _fly(tmp_path, config, relay_uav: int | None = None, positioning: str = "gps", **fly_options):
    """Fly ``config`` on three fresh PX4 instances; ``relay_uav``: that UAV's link goes through a
    :class:`CuttableRelay`, handed to ``on_start(supervisor, run_dir, relay, fleet)``; under
    ``external_vision`` the instances fuse the test bed's motion capture (SIH's truth)."""
    with Px4Fleet(homes(HOMES_EAST_M), tmp_path / "px4", origin=ORIGIN, positioning=positioning) as fleet:
        if positioning == "external_vision":
            mocap = TruthMocap(fleet, {inst.system_id: f"uav{k + 1}" for k, inst in enumerate(fleet.instances)})
            try:
                config["mocap"] = {"connect": [mocap.endpoint]}
                flight = fly(tmp_path, fleet, config, **fly_options)
            finally:
                mocap.close()
        elif relay_uav is None:
            flight = fly(tmp_path, fleet, config, **fly_options)
        else:
            relay = CuttableRelay(OFFBOARD_REMOTE_PORT_BASE + fleet.instances[relay_uav - 1].index)
            on_start = fly_options.pop("on_start")
            try:
                flight = fly(tmp_path, fleet, config, urls={relay_uav: relay.url},
                             on_start=lambda supervisor, run_dir: on_start(supervisor, run_dir, relay, fleet),
                             **fly_options)
            finally:
                relay.close()
    try:
        verdict = Verdict.of(flight)
        write_verdict(tmp_path, flight, verdict)
    finally:
        flight.pads.close()
    print(verdict.line())
    return flight, verdict


def _assert_landed_safely(flight, verdict, touchdown_m):
    assert flight.status == 0, f"supervisor exit {flight.status}, phases {flight.phases}:\n{flight.stderr}"
    assert flight.phases == {1: "landed", 2: "landed", 3: "landed"}
    assert all(verdict.took_off.values()) and len(verdict.took_off) == 3, verdict.took_off
    assert verdict.min_separation_m >= SEPARATION_M, verdict.line()
    assert sorted(verdict.touchdown_error_m) == [1, 2, 3], verdict.line()
    assert max(verdict.touchdown_error_m.values()) <= touchdown_m, verdict.line()
    assert min(verdict.lowest_far_from_pad_m.values()) >= CLEARANCE_FLOOR_M, verdict.line()


def test_three_gps_vehicles_swap_ends_and_land_on_static_pads(tmp_path):
    flight, verdict = _fly(tmp_path, px4_scenario(HOMES_EAST_M, SWAP_PADS_EAST_M))
    _assert_landed_safely(flight, verdict, GPS_TOUCHDOWN_M)


def test_three_external_vision_vehicles_swap_ends_and_land_within_20_cm(tmp_path):
    config = px4_scenario(HOMES_EAST_M, SWAP_PADS_EAST_M, positioning="external_vision")
    flight, verdict = _fly(tmp_path, config, positioning="external_vision")
    _assert_landed_safely(flight, verdict, EXTERNAL_VISION_TOUCHDOWN_M)


def test_three_gps_vehicles_swap_ends_and_touch_down_on_pads_moving_at_0_3_mps(tmp_path):
    """Judged on truth up to each UAV's first ground contact: SIH's ground does not move with a pad, so
    a UAV that touched down on its moving pad stays behind while the pad drives on, and PX4 (its
    velocity loop fighting the ground) may report ON_GROUND late or not at all. The supervisor's own
    verdict after contact is therefore not asserted here (docs/px4.md)."""
    flight, verdict = _fly(tmp_path, px4_scenario(HOMES_EAST_M, SWAP_PADS_EAST_M, pad_velocity=PAD_VELOCITY))
    assert all(verdict.took_off.values()) and len(verdict.took_off) == 3, verdict.took_off
    assert verdict.min_separation_m >= SEPARATION_M, verdict.line()
    assert sorted(verdict.touchdown_error_m) == [1, 2, 3], verdict.line()
    assert max(verdict.touchdown_error_m.values()) <= GPS_TOUCHDOWN_M, verdict.line()
    assert min(verdict.lowest_far_from_pad_m.values()) >= CLEARANCE_FLOOR_M, verdict.line()


def test_three_gps_vehicles_land_through_the_mavsdk_backend(tmp_path):
    flight, verdict = _fly(tmp_path, px4_scenario(HOMES_EAST_M, SWAP_PADS_EAST_M, link="mavsdk"))
    _assert_landed_safely(flight, verdict, GPS_TOUCHDOWN_M)


def _when_landing_starts(run_dir, uav: int, timeout_s: float) -> bool:
    """Wait until the supervisor's events say ``uav`` entered its landing phase."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        path = run_dir / "events.jsonl"
        if path.exists():
            for line in path.read_text().splitlines():
                try:
                    event = json.loads(line)
                except ValueError:
                    continue
                if event.get("uav") == uav and event.get("to") == "landing":
                    return True
        time.sleep(0.1)
    return False


def test_a_vehicle_whose_link_is_lost_is_held_by_px4_and_avoided_as_a_stale_obstacle(tmp_path):
    """UAV 2's link is cut once it is landing and truly at least 1 m up (it hovers over its pad, slow): PX4's offboard-loss
    failsafe holds it (COM_OBL_RC_ACT 5, set by the supervisor), the supervisor keeps it in the law
    as a stale obstacle, UAVs 1 and 3 swap past it and land; UAV 2 is reported failed."""
    lost = 2
    cut_at = []

    def cut_during_landing(_supervisor, run_dir, relay, fleet):
        track = fleet.truth.tracks[fleet.instances[lost - 1].system_id]

        def watch():
            if not _when_landing_starts(run_dir, lost, 60.0):
                return
            deadline = time.monotonic() + 20.0
            while time.monotonic() < deadline and not (track.position and track.position[-1][2] >= CUT_HEIGHT_M):
                time.sleep(0.02)
            relay.cut()
            cut_at.append((time.monotonic(), track.position[-1][2] if track.position else None))
        threading.Thread(target=watch, daemon=True).start()

    flight, verdict = _fly(tmp_path, px4_scenario(HOMES_EAST_M, SWAP_PADS_EAST_M), relay_uav=lost,
                           on_start=cut_during_landing)
    assert cut_at, "UAV 2 never started landing: the link was not cut"
    assert cut_at[0][1] is not None and cut_at[0][1] >= CUT_HEIGHT_M, f"cut at a true height of {cut_at[0][1]} m"
    cut_at = [cut_at[0][0]]
    assert flight.phases == {1: "landed", 2: "failed", 3: "landed"}, flight.stderr
    assert flight.status == 1
    held = [t for t, armed, mode in flight.modes[lost] if t > cut_at[0] and armed and mode == PX4_HOLD]
    assert held and held[0] - cut_at[0] < 3.0, "PX4 did not take the lost vehicle into Hold within 3 s"
    t, position, _ = flight.truth[lost]
    after = (t > cut_at[0] + 3.0) & (t < cut_at[0] + 20.0)
    assert np.any(after) and position[after, 2].min() > ON_GROUND_M, "the lost vehicle did not hold in the air"
    assert verdict.min_separation_m >= SEPARATION_M, verdict.line()
    assert max(verdict.touchdown_error_m[i] for i in (1, 3)) <= GPS_TOUCHDOWN_M, verdict.line()
    assert min(verdict.lowest_far_from_pad_m[i] for i in (1, 3)) >= CLEARANCE_FLOOR_M, verdict.line()
