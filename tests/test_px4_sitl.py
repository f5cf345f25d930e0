"""The supervisor against genuine PX4 SITL (SIH: PX4's own EKF2, commander, land detector), judged
on SIH's ground truth, never on the estimates the supervisor flew on.

Three vehicles boot 4 m apart east-west on flat ground; UAV 1 and UAV 3 swap ends through UAV 2's
column while UAV 2 takes off and lands back where it stood. Skipped only when genuine PX4 is not
on the machine (``shared/px4-sitl`` beside the repository, or ``SAFELAND_PX4_SITL``).
"""
import pytest

from support.px4_flight import Verdict, fly, homes, px4_scenario, write_verdict
from support.px4_sitl import Px4Fleet, px4_sitl_dir

pytestmark = [pytest.mark.slow, pytest.mark.skipif(px4_sitl_dir() is None, reason="genuine PX4 SITL not found "
                                                   "(shared/px4-sitl beside the repository, or SAFELAND_PX4_SITL)")]

HOMES_EAST_M = [0.0, 4.0, 8.0]
SWAP_PADS_EAST_M = [8.0, 4.0, 0.0]
#: GPS alone: PX4's horizontal estimate error reaches 0.6-0.7 m, so a pad is hit within this (m)
GPS_TOUCHDOWN_M = 0.8
SEPARATION_M = 0.5
CLEARANCE_FLOOR_M = 0.2


def _fly(tmp_path, config):
    with Px4Fleet(homes(HOMES_EAST_M), tmp_path / "px4", origin=(47.397742, 8.545594, 488.0)) as fleet:
        flight = fly(tmp_path, fleet, config)
    try:
        verdict = Verdict.of(flight)
    finally:
        flight.pads.close()  # an open Zenoh session keeps the test process from exiting
    write_verdict(tmp_path, flight, verdict)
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
