"""``safeland study``: the comparison tables of docs/law.md, measured by running the closed loop.

- ``study law``: order 1 (the paper) against order 2 (lag-aware), kinematic and quadrotor
  dynamics, both scenarios.
- ``study robustness``: the order-2 law on the quadrotor with a wrong ``tau`` (the vehicle's
  lag half and twice the modelled one, by changing the paper velocity loop's ``Kv``), with added
  command latency, and with a radius margin.

Each row is one ``safeland simulate`` run (no figures); the table is printed as Markdown, and
written with ``--out FILE`` (Markdown) and ``--json FILE`` (the rows' numbers, with the command,
date and version that measured them). Scenarios are the shipped ``scenario1`` and
``scenario2``. A run that fails (a UAV not landed, a pair too close) is a row like any other:
the tables are there to show those.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
from datetime import datetime, timezone
from pathlib import Path

from gcs import __version__
from gcs.config import load_config
from gcs.harness import run_closed_loop
from gcs.inputs import bundled_config, output_file

SCENARIOS = ("scenario1", "scenario2")


def _row(label: str, scenario: str, overrides: list[str], dynamics: str) -> dict:
    """One simulate run of the shipped ``scenario`` with ``overrides``, as a table row's numbers."""
    config = load_config(bundled_config(scenario), overrides)
    with tempfile.TemporaryDirectory() as out:
        summary = run_closed_loop(config, Path(out), dynamics=dynamics, plots=False).summary
    dips = [v for v in summary["max_landing_dip_m"].values() if v is not None]
    errors = [v for v in summary["touchdown_error_m"].values() if v is not None]
    return {
        "run": label, "scenario": scenario, "overrides": overrides, "dynamics": dynamics,
        "min_separation_m": summary["min_separation_m"],
        "max_landing_dip_m": max(dips) if dips else 0.0,
        "landing_times_s": list(summary["landing_time_s"].values()),
        "worst_touchdown_error_m": max(errors) if errors else None,
        "fallback_ticks": sum(summary["qp"].get("fallback_ticks", {}).values()),
    }


def markdown_row(row: dict) -> str:
    """A :func:`_row` as one line of the Markdown table under :data:`HEADER`."""
    times = ", ".join("-" if t is None else f"{t:.1f}" for t in row["landing_times_s"])
    error = row["worst_touchdown_error_m"]
    return (f"| {row['run']} | {row['scenario']} | {row['min_separation_m']:.3f} | {row['max_landing_dip_m']:.3f} | "
            f"{times} | {'-' if error is None else f'{error:.3f}'} | {row['fallback_ticks']} |")


HEADER = ("| run | scenario | smallest separation (m) | deepest dip below boundary (m) | landing times (s) | "
          "worst touchdown error (m) | fallback ticks |\n|---|---|---|---|---|---|---|")


def law_rows() -> list[dict]:
    rows = []
    for dynamics in ("kinematic", "quadrotor"):
        for order in (1, 2):
            for scenario in SCENARIOS:
                rows.append(_row(f"order {order}, {dynamics}", scenario, [f"control.barrier.order={order}"], dynamics))
    return rows


def robustness_rows() -> list[dict]:
    cases = [
        ("order 2, true lag = model", []),
        ("order 2, true lag half (Kv 4)", ["sim.kv=4.0"]),
        ("order 2, true lag twice (Kv 1)", ["sim.kv=1.0"]),
        ("order 2, true lag twice, radius margin 0.1 m", ["sim.kv=1.0", "control.barrier.radius_margin_m=0.1"]),
        ("order 2, 0.1 s command latency", ["sim.command_latency_s=0.1"]),
        ("order 2, 0.2 s command latency", ["sim.command_latency_s=0.2"]),
        ("order 1, 0.1 s command latency", ["sim.command_latency_s=0.1", "control.barrier.order=1"]),
    ]
    return [_row(label, scenario, overrides, "quadrotor") for label, overrides in cases for scenario in SCENARIOS]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("table", choices=["law", "robustness"], help="which table to measure")
    parser.add_argument("--out", type=output_file, metavar="FILE", help="also write the Markdown table here")
    parser.add_argument("--json", type=output_file, metavar="FILE", help="also write the rows as JSON")


def run(args: argparse.Namespace) -> int:
    rows = law_rows() if args.table == "law" else robustness_rows()
    table = HEADER + "\n" + "\n".join(markdown_row(row) for row in rows) + "\n"
    print(table, end="")
    if args.out is not None:
        args.out.write_text(table)
    if args.json is not None:
        measured = {"command": "safeland " + " ".join(sys.argv[1:]), "version": __version__,
                    "date": datetime.now(timezone.utc).isoformat(timespec="seconds")}
        args.json.write_text(json.dumps({"table": args.table, **measured, "rows": rows}, indent=2) + "\n")
    return 0
