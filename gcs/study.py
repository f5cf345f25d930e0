"""``safeland study``: the comparison tables of docs/law.md and docs/lag-class.md, measured by running the
closed loop.

- ``study law``: order 1 (the paper) against order 2 (lag-aware), kinematic and quadrotor
  dynamics, both scenarios.
- ``study lag``: the order-2 law on the quadrotor with a wrong ``tau`` (the vehicle's
  lag half and twice the modelled one, by changing the paper velocity loop's ``Kv``), with added
  command latency, and with a radius margin.
- ``study approach``: the paper's landing boundary against the bowl (``control.barrier.landing_shape``),
  order 2 on the quadrotor, on both scenarios, two UAVs swapping ends 8 m apart, ten swapping across a
  circle of radius 4 m and a convoy of five abreast landing in reverse order
  (:mod:`gcs.scenarios`).
- ``study robustness``: the law for a vehicle class on a matrix of vehicles, dead times and fleets,
  against the reference law (:mod:`gcs.robustness`).

Each row is one ``safeland simulate`` run (no figures; a robustness row is many); the table is printed
as Markdown, and written with ``--out FILE`` (Markdown) and ``--json FILE`` (the rows' numbers, with
the command, date and version that measured them). Scenarios are the shipped ``scenario1`` and
``scenario2``. A run that fails (a UAV not landed, a pair too close) is a row like any other:
the tables are there to show those.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
from datetime import datetime, timezone
from pathlib import Path

from gcs import __version__
from gcs.config import Config, load_config, with_overrides
from gcs.harness import run_closed_loop
from gcs.inputs import InputError, bundled_config, output_file
from gcs.robustness import DEAD_TIMES_S, VEHICLES, fleets, run_matrix
from gcs.scenarios import abreast_convoy_scenario, circle_swap_scenario

SCENARIOS = ("scenario1", "scenario2")


def _summary(config: Config, dynamics: str) -> dict:
    with tempfile.TemporaryDirectory() as out:
        return run_closed_loop(config, Path(out), dynamics=dynamics, plots=False).summary


def _row(label: str, scenario: str, overrides: list[str], dynamics: str) -> dict:
    """One simulate run of the shipped ``scenario`` with ``overrides``, as a table row's numbers."""
    summary = _summary(load_config(bundled_config(scenario), overrides), dynamics)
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


def lag_rows() -> list[dict]:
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


APPROACH_HEADER = ("| landing shape | scenario | smallest separation (m) | lowest transit height (m) | "
                   "deepest dip below boundary (m) | landed | last landing (s) | fallback ticks |\n"
                   "|---|---|---|---|---|---|---|---|")


def approach_scenarios() -> list[Config]:
    """The fleets of ``study approach``: the paper's two, and three whose UAVs cross far from their pads."""
    return [load_config(bundled_config(scenario)) for scenario in SCENARIOS] + [
        circle_swap_scenario(2), circle_swap_scenario(10), abreast_convoy_scenario(5)]


def approach_row(shape: str, config: Config) -> dict:
    """One ``study approach`` row: ``config`` flown with the landing ``shape`` (order 2, quadrotor).

    The lowest transit height is the lowest any UAV flew above its pad while farther than the cone
    radius plus 0.5 m from it, after reaching its boundary (``min_transit_height_m`` of the summary;
    None when no UAV was in transit then).
    """
    summary = _summary(with_overrides(config, [f"control.barrier.landing_shape={shape}", "control.barrier.order=2"]),
                       "quadrotor")
    heights = [v for v in summary["min_transit_height_m"].values() if v is not None]
    dips = [v for v in summary["max_landing_dip_m"].values() if v is not None]
    times = [t for t in summary["landing_time_s"].values() if t is not None]
    return {"landing_shape": shape, "scenario": config.name, "min_separation_m": summary["min_separation_m"],
            "min_transit_height_m": min(heights) if heights else None, "max_landing_dip_m": max(dips) if dips else 0.0,
            "landed": len(times), "uavs": len(summary["landed"]), "last_landing_s": max(times) if times else None,
            "fallback_ticks": sum(summary["qp"].get("fallback_ticks", {}).values())}


def approach_markdown_row(row: dict) -> str:
    """An :func:`approach_row` as one line of the Markdown table under :data:`APPROACH_HEADER`."""
    lowest, last = row["min_transit_height_m"], row["last_landing_s"]
    return (f"| {row['landing_shape']} | {row['scenario']} | {row['min_separation_m']:.3f} | "
            f"{'-' if lowest is None else f'{lowest:.3f}'} | {row['max_landing_dip_m']:.3f} | "
            f"{row['landed']}/{row['uavs']} | {'-' if last is None else f'{last:.1f}'} | {row['fallback_ticks']} |")


def approach_rows() -> list[dict]:
    return [approach_row(shape, config) for config in approach_scenarios() for shape in ("paper", "bowl")]


TABLES = {"law": (HEADER, law_rows, markdown_row), "lag": (HEADER, lag_rows, markdown_row),
          "approach": (APPROACH_HEADER, approach_rows, approach_markdown_row)}


def _seed_range(text: str) -> range:
    """``N`` (seeds 1..N) or ``A-B`` (seeds A..B), non-negative integers."""
    first, _, last = text.partition("-")
    try:
        low, high = (1, int(first)) if not last else (int(first), int(last))
    except ValueError:
        raise InputError(f"--seeds: expected N or A-B, got {text!r}") from None
    if low < 0 or high < low - 1:
        raise InputError(f"--seeds: expected N >= 0 or 0 <= A <= B, got {text!r}")
    return range(low, high + 1)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("table", choices=[*TABLES, "robustness"], help="which table to measure")
    parser.add_argument("--out", type=output_file, metavar="FILE", help="also write the Markdown table here")
    parser.add_argument("--json", type=output_file, metavar="FILE", help="also write the rows as JSON")
    matrix = parser.add_argument_group("robustness")
    matrix.add_argument("--seeds", type=_seed_range, default=range(1, 21), metavar="N|A-B",
                        help="random crossings of 10 UAVs with seeds 1..N or A..B (default 1-20)")
    matrix.add_argument("--random-only", action="store_true", help="only the random crossings")
    matrix.add_argument("--vehicle", action="append", choices=list(VEHICLES), metavar="NAME",
                        help=f"only this vehicle (repeatable; default all: {', '.join(VEHICLES)})")
    matrix.add_argument("--dead-time", action="append", type=float, metavar="S",
                        help="only this dead time, s (repeatable; default 0, 0.1, 0.2)")
    matrix.add_argument("--cells", type=output_file, metavar="CSV", help="write every cell to this CSV file")


def run(args: argparse.Namespace) -> int:
    if args.table == "robustness":
        if any(not 0.0 <= d <= 1.0 for d in args.dead_time or []):
            raise InputError("--dead-time must be in [0, 1] s")
        header, lines, cells = run_matrix(fleets(args.seeds, args.random_only), args.vehicle or list(VEHICLES),
                                          args.dead_time or list(DEAD_TIMES_S), args.cells)
        rows = [dataclasses.asdict(cell) for cell in cells]
    else:
        header, measure, markdown = TABLES[args.table]
        rows = measure()
        lines = [markdown(row) for row in rows]
        print(header + "\n" + "\n".join(lines))
    table = header + "\n" + "\n".join(lines) + "\n"
    if args.out is not None:
        args.out.write_text(table)
    if args.json is not None:
        measured = {"command": "safeland " + " ".join(sys.argv[1:]), "version": __version__,
                    "date": datetime.now(timezone.utc).isoformat(timespec="seconds")}
        args.json.write_text(json.dumps({"table": args.table, **measured, "rows": rows}, indent=2) + "\n")
    return 0
