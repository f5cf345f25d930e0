"""``safeland study``: the comparison tables of docs/law.md, measured by running the closed loop.

- ``study law``: order 1 (the paper) against order 2 (lag-aware), kinematic and quadrotor
  dynamics, both scenarios.
- ``study robustness``: the order-2 law on the quadrotor with a wrong ``tau`` (the vehicle's
  lag half and twice the modelled one, by changing the paper velocity loop's ``Kv``), with added
  command latency, and with a radius margin.
- ``study approach``: the paper's landing boundary against the bowl (``control.barrier.landing_shape``),
  order 2 on the quadrotor, on both scenarios, two UAVs swapping ends 8 m apart, ten swapping across a
  circle of radius 4 m and a convoy of five abreast landing in reverse order
  (:mod:`gcs.scenarios`).

Each row is one ``safeland simulate`` run (no plots); the table is printed as Markdown.
"""
from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from gcs.config import Config, load_config, with_overrides
from gcs.harness import run_closed_loop
from gcs.scenarios import abreast_convoy_scenario, circle_swap_scenario

SCENARIOS = ("configs/scenario1.yaml", "configs/scenario2.yaml")


def _summary(config: Config, dynamics: str) -> dict:
    with tempfile.TemporaryDirectory() as out:
        return run_closed_loop(config, Path(out), dynamics=dynamics, plots=False).summary


def _row(label: str, config_path: str, overrides: list[str], dynamics: str) -> str:
    summary = _summary(load_config(config_path, overrides), dynamics)
    landed = summary["landing_time_s"]
    dips = [v for v in summary["max_landing_dip_m"].values() if v is not None]
    errors = [v for v in summary["touchdown_error_m"].values() if v is not None]
    times = ", ".join("-" if t is None else f"{t:.1f}" for t in landed.values())
    fallback = sum(summary["qp"].get("fallback_ticks", {}).values())
    worst_error = f"{max(errors):.3f}" if errors else "-"
    return (f"| {label} | {Path(config_path).stem} | {summary['min_separation_m']:.3f} | "
            f"{max(dips) if dips else 0.0:.3f} | {times} | {worst_error} | {fallback} |")


HEADER = ("| run | scenario | smallest separation (m) | deepest dip below boundary (m) | landing times (s) | "
          "worst touchdown error (m) | fallback ticks |\n|---|---|---|---|---|---|---|")


def law_rows() -> list[str]:
    rows = []
    for dynamics in ("kinematic", "quadrotor"):
        for order in (1, 2):
            for path in SCENARIOS:
                rows.append(_row(f"order {order}, {dynamics}", path, [f"control.barrier.order={order}"], dynamics))
    return rows


def robustness_rows() -> list[str]:
    cases = [
        ("order 2, true lag = model", []),
        ("order 2, true lag half (Kv 4)", ["sim.kv=4.0"]),
        ("order 2, true lag twice (Kv 1)", ["sim.kv=1.0"]),
        ("order 2, true lag twice, radius margin 0.1 m", ["sim.kv=1.0", "control.barrier.radius_margin_m=0.1"]),
        ("order 2, 0.1 s command latency", ["sim.command_latency_s=0.1"]),
        ("order 2, 0.2 s command latency", ["sim.command_latency_s=0.2"]),
        ("order 1, 0.1 s command latency", ["sim.command_latency_s=0.1", "control.barrier.order=1"]),
    ]
    return [_row(label, path, overrides, "quadrotor") for label, overrides in cases for path in SCENARIOS]


APPROACH_HEADER = ("| landing shape | scenario | smallest separation (m) | lowest transit height (m) | "
                   "deepest dip below boundary (m) | landed | last landing (s) | fallback ticks |\n"
                   "|---|---|---|---|---|---|---|---|")


def approach_scenarios() -> list[Config]:
    """The fleets of ``study approach``: the paper's two, and three whose UAVs cross far from their pads."""
    return [load_config(path) for path in SCENARIOS] + [
        circle_swap_scenario(2), circle_swap_scenario(10), abreast_convoy_scenario(5)]


def approach_row(shape: str, config: Config) -> str:
    """One ``study approach`` row: ``config`` flown with the landing ``shape`` (order 2, quadrotor).

    The lowest transit height is the lowest any UAV flew above its pad while farther than the cone
    radius plus 0.5 m from it, after reaching its boundary (``min_transit_height_m`` of the summary;
    ``-`` when no UAV was in transit then).
    """
    summary = _summary(with_overrides(config, [f"control.barrier.landing_shape={shape}", "control.barrier.order=2"]),
                       "quadrotor")
    heights = [v for v in summary["min_transit_height_m"].values() if v is not None]
    dips = [v for v in summary["max_landing_dip_m"].values() if v is not None]
    times = [t for t in summary["landing_time_s"].values() if t is not None]
    fallback = sum(summary["qp"].get("fallback_ticks", {}).values())
    lowest = f"{min(heights):.3f}" if heights else "-"
    last = f"{max(times):.1f}" if times else "-"
    return (f"| {shape} | {config.name} | {summary['min_separation_m']:.3f} | {lowest} | "
            f"{max(dips) if dips else 0.0:.3f} | {len(times)}/{len(summary['landed'])} | {last} | {fallback} |")


def approach_rows() -> list[str]:
    return [approach_row(shape, config) for config in approach_scenarios() for shape in ("paper", "bowl")]


TABLES = {"law": (HEADER, law_rows), "robustness": (HEADER, robustness_rows),
          "approach": (APPROACH_HEADER, approach_rows)}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("table", choices=sorted(TABLES), help="which table to measure")


def run(args: argparse.Namespace) -> int:
    header, rows = TABLES[args.table]
    print(header)
    for row in rows():
        print(row, flush=True)
    return 0
