"""``safeland study robustness``: a cell's criteria, its CSV, and bad input."""
import csv
import subprocess
import sys

import pytest

from gcs.robustness import Cell, fly_cell, summary_row, write_cells
from gcs.scenarios import circle_swap_scenario


def _cell(**changes):
    values = dict(vehicle="kinematic", dead_time_s=0.0, fleet="f", separation_m=0.6, transit_m=0.97, dip_m=0.01,
                  landed=3, uavs=3, mean_landing_s=5.0, reference_mean_landing_s=6.0, reference_landed=3,
                  clearance_m=1.0)
    return Cell(**{**values, **changes})


@pytest.mark.parametrize("changes, passes", [
    ({}, True), ({"transit_m": None}, True), ({"separation_m": 0.499}, False), ({"transit_m": 0.949}, False),
    ({"dip_m": 0.021}, False), ({"landed": 2}, False)])
def test_a_cell_passes_only_when_every_criterion_holds(changes, passes):
    assert _cell(**changes).passes is passes


def test_summary_row_reports_the_worst_fleet_and_the_landing_cost(tmp_path):
    cells = [_cell(fleet="a"), _cell(fleet="b", separation_m=0.45, dip_m=0.03, transit_m=0.9, landed=2,
                                     mean_landing_s=7.0, reference_mean_landing_s=8.0)]
    row = summary_row(cells)
    assert "| 1/2 |" in row and "0.450 (b)" in row and "0.900 (b)" in row and "0.030 (b)" in row
    assert "| 5/6 | 6.0 | 6/6, 7.0 |" in row
    write_cells(tmp_path / "cells.csv", cells)
    rows = list(csv.DictReader((tmp_path / "cells.csv").open()))
    assert [r["passes"] for r in rows] == ["True", "False"] and rows[1]["transit_m"] == "0.9000"


def test_a_cell_flies_both_laws_on_the_fleet():
    """Two UAVs swapping ends 8 m apart, kinematic: the class law transits at its clearance, the reference law does not
    count (it flies at pad height far away, but no criterion of the reference law is asked)."""
    cell = fly_cell("kinematic", 0.0, circle_swap_scenario(2))
    assert cell.passes and cell.landed == cell.reference_landed == 2
    assert cell.transit_m >= 0.95 and cell.mean_landing_s is not None and cell.reference_mean_landing_s is not None


def test_bad_matrix_arguments_exit_2_in_one_line():
    done = subprocess.run([sys.executable, "-m", "gcs.cli", "study", "robustness", "--dead-time", "-1"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "Traceback" not in done.stderr + done.stdout
    assert len((done.stdout + done.stderr).strip().splitlines()) == 1


def test_the_fleets_are_the_matrix_and_seed_ranges_select_the_random_crossings():
    from gcs.robustness import fleets
    names = [config.name for config in fleets(range(1, 3))]
    assert names == ["scenario1", "scenario2", "random-10-seed1", "random-10-seed2", "circle-swap-10",
                     "abreast-convoy-5"]
    assert [config.name for config in fleets(range(6, 8), random_only=True)] == ["random-10-seed6", "random-10-seed7"]
