"""The genuine-PX4 test bed's flights (tests/test_px4_sitl.py) flown on ``safeland sim``: the same
scenario, supervisor and truth verdict, with the simulator's PX4 estimate errors (GPS), take-off
handling and land detector in place of PX4 SITL. What fails on genuine PX4 fails here too, in
seconds of CPU instead of a PX4 fleet; docs/simulator.md compares their figures side by side."""
import pytest

from support.px4_flight import Verdict, px4_scenario, write_verdict
from support.sim_flight import fly_sim
from test_px4_sitl import GPS_TOUCHDOWN_M, HOMES_EAST_M, SWAP_PADS_EAST_M, _assert_landed_safely

pytestmark = pytest.mark.slow


def test_three_gps_vehicles_swap_ends_and_land_on_static_pads_on_the_simulator(tmp_path):
    flight = fly_sim(tmp_path, px4_scenario(HOMES_EAST_M, SWAP_PADS_EAST_M))
    try:
        verdict = Verdict.of(flight)
    finally:
        flight.pads.close()  # an open Zenoh session keeps the test process from exiting
    write_verdict(tmp_path, flight, verdict)
    print(verdict.line())
    _assert_landed_safely(flight, verdict, GPS_TOUCHDOWN_M)
