"""``safeland study robustness``: one law on every vehicle, dead time and fleet of a matrix, against a reference.

Vehicles: a kinematic one, the paper's velocity loop at ``Kv`` 1, 2 and 4, and the simulator's PX4
velocity loop. Dead times (``sim.command_latency_s``): 0, 0.1 and 0.2 s. Fleets: the paper's scenarios 1
and 2, ``safeland scenario random`` with 10 UAVs for seeds 1 to 20, 10 UAVs swapping across a circle
of radius 4 m and 5 abreast at 1.4 m/s landing in reverse order (:mod:`gcs.scenarios`). Every cell flies
the same law (:data:`CLASS_LAW` over each fleet's config) and, for the landing-time cost, the reference
(:data:`REFERENCE_LAW`), 30 s each.

A cell passes when its smallest separation (centre distance, monitored between ticks) is at least
:data:`SAFE_DISTANCE_M`, no UAV in transit flew lower than the clearance less :data:`TRANSIT_SLACK_M`
(``min_transit_height_m``), no UAV dipped more than :data:`DIP_LIMIT_M` below its landing boundary outside
the touchdown zone, and every UAV landed.
"""
from __future__ import annotations

import csv
import tempfile
from dataclasses import dataclass
from pathlib import Path

from gcs.config import Config, load_config, with_overrides
from gcs.inputs import bundled_config
from gcs.harness import run_closed_loop
from gcs.scenarios import abreast_convoy_scenario, circle_swap_scenario, random_scenario

VEHICLES: dict[str, tuple[str, list[str]]] = {
    "kinematic": ("kinematic", []),
    "paper loop Kv 1": ("quadrotor", ["sim.velocity_loop=paper", "sim.kv=1.0"]),
    "paper loop Kv 2": ("quadrotor", ["sim.velocity_loop=paper", "sim.kv=2.0"]),
    "paper loop Kv 4": ("quadrotor", ["sim.velocity_loop=paper", "sim.kv=4.0"]),
    "PX4 velocity loop": ("quadrotor", ["sim.velocity_loop=px4"]),
}
"""Each vehicle as ``(dynamics, overrides)``."""
DEAD_TIMES_S = (0.0, 0.1, 0.2)
CLASS_LAW = ["control.barrier.order=2", "control.barrier.landing_shape=bowl", "control.nominal_turn_deg=15",
             "control.barrier.tau_fast_ratio=1.0", "control.vehicle_class.tau_max_s=1.0"]
"""The law under test: the bowl, the passing turn, the vehicle class (one lag up to 1 s)."""
REFERENCE_LAW = ["control.barrier.order=2", "control.barrier.landing_shape=paper", "control.nominal_turn_deg=0",
                 "control.barrier.tau_fast_ratio=1.0", "control.vehicle_class.tau_max_s=null"]
"""The lag-aware law without the class: the paper's boundary, no passing turn, each UAV's own tau_s (the climb
band at its default)."""
DURATION_S = 30.0
SAFE_DISTANCE_M = 0.5
TRANSIT_SLACK_M = 0.05
DIP_LIMIT_M = 0.02


def fleets(seeds: range, random_only: bool = False) -> list[Config]:
    """The matrix's fleets: scenarios 1 and 2, random crossings of 10 for ``seeds``, the circle swap and the
    convoy (only the random crossings with ``random_only``)."""
    crossings = [random_scenario(10, seed, dynamics="quadrotor") for seed in seeds]
    if random_only:
        return crossings
    return ([load_config(bundled_config(name)) for name in ("scenario1", "scenario2")] + crossings
            + [circle_swap_scenario(10, radius_m=4.0), abreast_convoy_scenario(5)])


@dataclass(frozen=True)
class Cell:
    """One vehicle, dead time and fleet flown with the law under test and the reference law."""

    vehicle: str
    dead_time_s: float
    fleet: str
    separation_m: float
    transit_m: float | None  # lowest transit height above the pad, None when no UAV was in transit
    dip_m: float
    landed: int
    uavs: int
    mean_landing_s: float | None
    reference_mean_landing_s: float | None
    reference_landed: int
    clearance_m: float

    @property
    def passes(self) -> bool:
        """Every criterion of the module docstring holds."""
        return (self.separation_m >= SAFE_DISTANCE_M and self.dip_m <= DIP_LIMIT_M and self.landed == self.uavs
                and (self.transit_m is None or self.transit_m >= self.clearance_m - TRANSIT_SLACK_M))


def _fly(config: Config, overrides: list[str], dynamics: str) -> dict:
    with tempfile.TemporaryDirectory() as out:
        return run_closed_loop(with_overrides(config, overrides), Path(out), dynamics=dynamics,
                               duration_s=DURATION_S, plots=False).summary


def _mean_landing(summary: dict) -> float | None:
    times = [t for t in summary["landing_time_s"].values() if t is not None]
    return sum(times) / len(times) if times else None


def fly_cell(vehicle: str, dead_time_s: float, config: Config) -> Cell:
    """One :class:`Cell` (two closed-loop runs)."""
    dynamics, vehicle_overrides = VEHICLES[vehicle]
    common = vehicle_overrides + [f"sim.command_latency_s={dead_time_s}"]
    new = _fly(config, CLASS_LAW + common, dynamics)
    reference = _fly(config, REFERENCE_LAW + common, dynamics)
    heights = [v for v in new["min_transit_height_m"].values() if v is not None]
    dips = [v for v in new["max_landing_dip_m"].values() if v is not None]
    return Cell(vehicle=vehicle, dead_time_s=dead_time_s, fleet=config.name, separation_m=new["min_separation_m"],
                transit_m=min(heights) if heights else None, dip_m=max(dips) if dips else 0.0,
                landed=sum(new["landed"].values()), uavs=len(new["landed"]), mean_landing_s=_mean_landing(new),
                reference_mean_landing_s=_mean_landing(reference), reference_landed=sum(reference["landed"].values()),
                clearance_m=with_overrides(config, CLASS_LAW).control.barrier.clearance_m)


HEADER = ("| vehicle | dead time (s) | fleets passing | smallest separation (m) | lowest transit (m) | "
          "deepest dip (m) | UAVs landed | mean landing (s) | reference law: landed, mean landing (s) |\n"
          "|---|---|---|---|---|---|---|---|---|")


def _fmt(value: float | None, digits: int = 3) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def summary_row(cells: list[Cell]) -> str:
    """One Markdown row for the cells of one vehicle and dead time (worst case over the fleets)."""
    worst = min(cells, key=lambda c: c.separation_m)
    transits = [c for c in cells if c.transit_m is not None]
    lowest = min(transits, key=lambda c: c.transit_m) if transits else None
    deepest = max(cells, key=lambda c: c.dip_m)
    landed, uavs, reference_landed = (sum(c.landed for c in cells), sum(c.uavs for c in cells),
                                  sum(c.reference_landed for c in cells))
    new_times = [c.mean_landing_s for c in cells if c.mean_landing_s is not None]
    reference_times = [c.reference_mean_landing_s for c in cells if c.reference_mean_landing_s is not None]
    mean = sum(new_times) / len(new_times) if new_times else None
    reference_mean = sum(reference_times) / len(reference_times) if reference_times else None
    first = cells[0]
    return (f"| {first.vehicle} | {first.dead_time_s:g} | {sum(c.passes for c in cells)}/{len(cells)} | "
            f"{worst.separation_m:.3f} ({worst.fleet}) | "
            f"{_fmt(lowest.transit_m) + ' (' + lowest.fleet + ')' if lowest else '-'} | "
            f"{deepest.dip_m:.3f} ({deepest.fleet}) | {landed}/{uavs} | {_fmt(mean, 1)} | "
            f"{reference_landed}/{uavs}, {_fmt(reference_mean, 1)} |")


def write_cells(path: Path, cells: list[Cell]) -> None:
    """Every cell as one CSV row (the criteria's numbers, ``passes``)."""
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["vehicle", "dead_time_s", "fleet", "separation_m", "transit_m", "dip_m", "landed", "uavs",
                         "mean_landing_s", "reference_landed", "reference_mean_landing_s", "passes"])
        for c in cells:
            writer.writerow([c.vehicle, c.dead_time_s, c.fleet, f"{c.separation_m:.4f}", _fmt(c.transit_m, 4),
                             f"{c.dip_m:.4f}", c.landed, c.uavs, _fmt(c.mean_landing_s, 2), c.reference_landed,
                             _fmt(c.reference_mean_landing_s, 2), c.passes])


def run_matrix(configs: list[Config], vehicles: list[str], dead_times: list[float],
               out: Path | None) -> tuple[str, list[str], list[Cell]]:
    """Fly the matrix of ``configs`` (:func:`fleets`), print a row per vehicle and dead time as it completes
    (under :data:`HEADER`), write the cells to ``out`` as they come; ``(HEADER, rows, cells)``."""
    rows, cells = [], []
    print(HEADER, flush=True)
    for vehicle in vehicles:
        for dead_time in dead_times:
            group = [fly_cell(vehicle, dead_time, config) for config in configs]
            cells += group
            rows.append(summary_row(group))
            print(rows[-1], flush=True)
            if out is not None:
                write_cells(out, cells)
    return HEADER, rows, cells
