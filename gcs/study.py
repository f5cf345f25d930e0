"""``safeland study``: the comparison tables of docs/law.md, measured by running the closed loop.

- ``study law``: order 1 (the paper) against order 2 (lag-aware), kinematic and quadrotor
  dynamics, both scenarios.
- ``study robustness``: the order-2 law on the quadrotor with a wrong ``tau`` (the vehicle's
  lag half and twice the modelled one, by changing the paper velocity loop's ``Kv``), with added
  command latency, and with a radius margin.

Each row is one ``safeland simulate`` run (no plots); the table is printed as Markdown.
"""
from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from gcs.config import load_config
from gcs.harness import run_closed_loop

SCENARIOS = ("configs/scenario1.yaml", "configs/scenario2.yaml")


def _row(label: str, config_path: str, overrides: list[str], dynamics: str) -> str:
    config = load_config(config_path, overrides)
    with tempfile.TemporaryDirectory() as out:
        summary = run_closed_loop(config, Path(out), dynamics=dynamics, plots=False).summary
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


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("table", choices=["law", "robustness"], help="which table to measure")


def run(args: argparse.Namespace) -> int:
    rows = law_rows() if args.table == "law" else robustness_rows()
    print(HEADER)
    print("\n".join(rows))
    return 0
