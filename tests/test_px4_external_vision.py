"""The supervisor against genuine PX4 SITL under motion capture (external vision), judged on SIH's
ground truth.

The PX4 instances boot with EKF2 on external vision only (no GPS); the test bed's motion capture
publishes SIH's truth on the mocap key space, the supervisor relays it to each vehicle as
ODOMETRY and flies on LOCAL_POSITION_NED. Three vehicles boot 4 m apart east-west; UAV 1 and
UAV 3 swap ends through UAV 2's column while UAV 2 lands back where it stood, on static pads at
ground level. Skipped only when genuine PX4 is not on the machine.
"""
import pytest

from support.px4_flight import ORIGIN, Verdict, fly, homes, px4_scenario, write_verdict
from support.px4_mocap import TruthMocap
from support.px4_sitl import Px4Fleet, px4_sitl_dir

pytestmark = [pytest.mark.slow, pytest.mark.skipif(px4_sitl_dir() is None, reason="genuine PX4 SITL not found "
                                                   "(shared/px4-sitl beside the repository, or SAFELAND_PX4_SITL)")]

HOMES_EAST_M = [0.0, 4.0, 8.0]
SWAP_PADS_EAST_M = [8.0, 4.0, 0.0]
#: under motion capture PX4's estimate is within centimetres: a pad is hit within this (m)
EXTERNAL_VISION_TOUCHDOWN_M = 0.1
SEPARATION_M = 0.5


def test_three_external_vision_vehicles_swap_ends_and_land_within_a_decimetre(tmp_path):
    config = px4_scenario(HOMES_EAST_M, SWAP_PADS_EAST_M, positioning="external_vision")
    with Px4Fleet(homes(HOMES_EAST_M), tmp_path / "px4", origin=ORIGIN, positioning="external_vision") as fleet:
        mocap = TruthMocap(fleet, {inst.system_id: f"uav{k + 1}" for k, inst in enumerate(fleet.instances)})
        try:
            config["mocap"] = {"connect": [mocap.endpoint]}
            flight = fly(tmp_path, fleet, config)
        finally:
            mocap.close()
    try:
        verdict = Verdict.of(flight)
    finally:
        flight.pads.close()
    write_verdict(tmp_path, flight, verdict)
    print(verdict.line(), "; poses published", mocap.published, "; supervisor's mocap", flight.summary().get(
        "inputs", {}).get("mocap"))
    assert flight.status == 0, f"supervisor exit {flight.status}, phases {flight.phases}:\n{flight.stderr}"
    assert flight.phases == {1: "landed", 2: "landed", 3: "landed"}
    assert all(verdict.took_off.values()) and len(verdict.took_off) == 3, verdict.took_off
    assert verdict.min_separation_m >= SEPARATION_M, verdict.line()
    assert sorted(verdict.touchdown_error_m) == [1, 2, 3], verdict.line()
    assert max(verdict.touchdown_error_m.values()) <= EXTERNAL_VISION_TOUCHDOWN_M, verdict.line()
