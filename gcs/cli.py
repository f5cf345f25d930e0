"""The ``safeland`` command: one entry point, one subcommand per job.

Each subcommand lives in its own module that exposes ``add_arguments(parser)`` and
``run(args) -> int``; this file only wires them. A :class:`~gcs.config.ConfigError` from any
subcommand is printed (file and field) and exits with status 2.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import sys

from gcs.config import ConfigError

# subcommand name -> (module, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "simulate": ("gcs.harness", "closed loop in one process (no network): law + physics, writes ticks.csv, summary.json, plots"),
    "sim": ("sim_bridge.server", "run the PX4-compatible MAVLink simulator (UAVs) and the UGVs on Zenoh"),
    "supervise": ("gcs.supervisor.main", "land the configured UAVs on their UGVs over MAVLink"),
    "demo": ("gcs.demo", "simulator + supervisor on loopback as separate processes, live view"),
    "replay": ("gcs.logs.replay", "re-run the filter on a logged run and compare setpoints"),
    "identify": ("gcs.identify", "fit each UAV's velocity-loop time constant tau from a step response"),
    "study": ("gcs.study", "measure the README's law and robustness tables (many simulate runs)"),
    "scenario": ("gcs.scenarios", "generate scenario configs (random fleets)"),
    "bench": ("gcs.bench", "benchmarks: filter, sim, supervisor"),
    "campaign": ("gcs.campaign", "Monte Carlo fault campaign over the full MAVLink and Zenoh loop"),
}


def build_parser(available: dict[str, object]) -> argparse.ArgumentParser:
    """The top-level parser with one subparser per importable subcommand module."""
    parser = argparse.ArgumentParser(
        prog="safeland",
        description="SafeLand: land several PX4 multicopters on their moving UGVs with a CBF-QP safety filter.",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, module in available.items():
        _, help_text = SUBCOMMANDS[name]
        doc = (module.__doc__ or help_text).strip()
        subparser = sub.add_parser(name, help=help_text, description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
        module.add_arguments(subparser)
        subparser.set_defaults(_run=module.run)
    return parser


def _available_subcommands() -> dict[str, object]:
    modules: dict[str, object] = {}
    for name, (module_name, _) in SUBCOMMANDS.items():
        try:
            modules[name] = importlib.import_module(module_name)
        except ModuleNotFoundError as error:
            if error.name != module_name:
                raise
    return modules


def main(argv: list[str] | None = None) -> int:
    """Parse the command line and run one subcommand; returns the exit status."""
    parser = build_parser(_available_subcommands())
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        return int(args._run(args) or 0)
    except ConfigError as error:
        print(f"safeland {args.command}: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
