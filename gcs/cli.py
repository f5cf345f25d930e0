"""The ``safeland`` command: one entry point, one subcommand per job.

Each subcommand lives in its own module that exposes ``add_arguments(parser)`` and
``run(args) -> int``; this file only wires them, importing just the module of the subcommand
that runs. A :class:`~gcs.config.ConfigError` from any
subcommand is printed (file and field) and exits with status 2.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import signal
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
    "study": ("gcs.study", "measure the law and robustness tables of docs/law.md (many simulate runs)"),
    "scenario": ("gcs.scenarios", "generate scenario configs (random fleets)"),
    "bench": ("gcs.bench", "benchmarks: filter, sim, supervisor"),
    "campaign": ("gcs.campaign", "Monte Carlo fault campaign over the full MAVLink and Zenoh loop"),
    "router": ("gcs.router", "a Zenoh router that authenticates every session and guards the UGV key space"),
}


def build_parser(command: str | None) -> argparse.ArgumentParser:
    """The top-level parser; only the module of ``command`` is imported (start-up stays fast)."""
    parser = argparse.ArgumentParser(
        prog="safeland",
        description="SafeLand: land several PX4 multicopters on their moving UGVs with a CBF-QP safety filter.",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        if name != command:
            sub.add_parser(name, help=help_text)
            continue
        module = importlib.import_module(module_name)
        subparser = sub.add_parser(name, help=help_text, description=(module.__doc__ or help_text).strip(),
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
        module.add_arguments(subparser)
        subparser.set_defaults(_run=module.run)
    return parser


def _command(argv: list[str]) -> str | None:
    """The subcommand named on the command line (the first word that is one), if any."""
    return next((word for word in argv if word in SUBCOMMANDS), None)


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    """Parse the command line and run one subcommand; returns the exit status."""
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser(_command(argv))
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    previous = signal.signal(signal.SIGTERM, _interrupt)  # SIGTERM leaves through the same cleanup as Ctrl-C
    try:
        return int(args._run(args) or 0)
    except ConfigError as error:
        print(f"safeland {args.command}: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    finally:
        signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
