"""The ``safeland`` command: one entry point, one subcommand per job.

Each subcommand lives in its own module that exposes ``add_arguments(parser)`` and
``run(args) -> int``; this file only wires them, importing just the module of the subcommand
that runs. Every bad input ends the same way: one line on stderr that names it, exit status 2
(a bad argument, a :class:`~gcs.config.ConfigError` naming the file and field, an
:class:`~gcs.inputs.InputError`, an unusable signing key). An unexpected exception, a bug,
is one line too, exit status 1; ``-vv`` adds its traceback.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import re
import signal
import sys

from gcs import __version__
from gcs.config import ConfigError, SigningKeyError
from gcs.inputs import BAD_INPUT, InputError

log = logging.getLogger(__name__)

# subcommand name -> (module, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "simulate": ("gcs.harness", "closed loop in one process (no network): law + physics, writes ticks.csv, summary.json, plots"),
    "sim": ("sim_bridge.server", "run the PX4-compatible MAVLink simulator (UAVs) and the UGVs on Zenoh"),
    "supervise": ("gcs.supervisor.main", "land the configured UAVs on their UGVs over MAVLink"),
    "demo": ("gcs.demo", "simulator + supervisor on loopback as separate processes, live view"),
    "replay": ("gcs.logs.replay", "re-run the law on a run folder, or audit any MAVLink log (.tlog)"),
    "identify": ("gcs.identify", "fit each UAV's velocity-loop time constant tau from a step response"),
    "study": ("gcs.study", "measure the law and robustness tables of docs/law.md (many simulate runs)"),
    "scenario": ("gcs.scenarios", "generate scenario configs (random fleets)"),
    "bench": ("gcs.bench", "benchmarks: filter, sim, supervisor"),
    "campaign": ("gcs.campaign", "Monte Carlo fault campaign over the full MAVLink and Zenoh loop"),
    "router": ("gcs.router", "a Zenoh router that authenticates every session and guards the UGV key space"),
}

BUG = 1
INTERRUPTED = 130


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line on stderr (exit status 2), help in plain text."""

    def error(self, message: str) -> None:
        self.exit(BAD_INPUT, f"{self.prog}: {one_line(message)} (see {self.prog} --help)\n")


_ROLE = re.compile(r":[a-z]+:`(~?)([^`<]+?)(?:\s*<[^>]*>)?`")


def plain_text(docstring: str) -> str:
    """A reST docstring as plain text for ``--help``: roles and literals lose their markup.

    ``:class:`~gcs.x.Name``` becomes ``Name``, ``:mod:`gcs.x``` ``gcs.x``, a role with
    ``text <target>`` its text; double and single back-quotes are dropped.
    """
    text = _ROLE.sub(lambda m: m.group(2).split(".")[-1] if m.group(1) else m.group(2), docstring)
    return re.sub(r"`([^`]*)`", r"\1", text.replace("``", ""))


def one_line(message: object) -> str:
    """``message`` on one line: its lines stripped and joined with ``; ``."""
    return "; ".join(line.strip() for line in str(message).splitlines() if line.strip())


def build_parser(command: str | None) -> Parser:
    """The top-level parser; only the module of ``command`` is imported (start-up stays fast)."""
    parser = Parser(
        prog="safeland",
        description="SafeLand: land several PX4 multicopters on their moving UGVs with a CBF-QP safety filter.",
    )
    parser.add_argument("--version", action="version", version=f"safeland {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True, parser_class=Parser)
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        if name != command:
            sub.add_parser(name, help=help_text)
            continue
        module = importlib.import_module(module_name)
        subparser = sub.add_parser(name, help=help_text, description=plain_text((module.__doc__ or help_text).strip()),
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
        subparser.add_argument("-v", "--verbose", dest="verbose_after_command", action="count", default=0,
                               help="more log output (-vv for debug)")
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
    command = _command(argv)
    verbosity = 0
    previous = signal.signal(signal.SIGTERM, _interrupt)  # SIGTERM leaves through the same cleanup as Ctrl-C
    try:
        try:
            args = build_parser(command).parse_args(argv)
        except SystemExit as done:  # --help, --version, or a bad argument (already printed)
            return int(done.code or 0)
        verbosity = args.verbose + args.verbose_after_command
        logging.basicConfig(level=logging.WARNING - 10 * min(verbosity, 2),
                            format="%(asctime)s %(levelname)s %(name)s: %(message)s")
        return int(args._run(args) or 0)
    except (ConfigError, InputError, SigningKeyError) as error:
        print(f"safeland {command}: {one_line(error)}", file=sys.stderr)
        return BAD_INPUT
    except KeyboardInterrupt:
        return INTERRUPTED
    except Exception as error:  # a bug: no traceback for the user unless asked for
        log.debug("traceback", exc_info=True)
        print(f"safeland {command}: internal error, {type(error).__name__}: {one_line(error)}"
              + ("" if verbosity >= 2 else " (-vv shows the traceback)"), file=sys.stderr)
        return BUG
    finally:
        signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
