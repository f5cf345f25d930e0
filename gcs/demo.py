"""``safeland demo [CONFIG]``: the bundled simulator and the supervisor, on loopback, live.

Starts ``safeland sim CONFIG`` and ``safeland supervise CONFIG`` as two separate processes (UAVs
over MAVLink/UDP, UGVs over Zenoh, both on 127.0.0.1), both ``--speed K`` times faster than
real time, and shows a live view of the supervisor's run folder: per UAV its phase, distance to
its pad and ``h_l``, and the smallest separation so far. CONFIG defaults to the shipped
``scenario2-px4`` (the paper's scenario 2 with PX4's velocity-loop lag).

Exit status: the supervisor's (``safeland supervise --help``): 0 once every UAV has landed and
disarmed and no pair came closer than the sum of their radii; 1 with each reason on stderr
otherwise; 2 on a bad input, or when the simulator did not start (its last words on stderr).
The run folder holds ``flight.tlog``, ``ugv_states.jsonl``, ``ticks.csv``, ``summary.json``,
``snapshots.jsonl``, ``events.jsonl`` and the figures; ``safeland replay DIR`` re-runs the law
on it.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from datetime import datetime
from pathlib import Path

import numpy as np

from gcs.config import dump_config, load_config
from gcs.inputs import BAD_INPUT, InputError, config_file, existing_file, output_folder, positive_float
from gcs.report.verdict import separation_failures

DEFAULT_CONFIG = "scenario2-px4"
SIM_READY_TIMEOUT_S = 15.0


class RunFolderView:
    """Reads a growing run folder (events.jsonl, ticks.csv) for the live view."""

    def __init__(self, run_dir: Path, uav_ids: list[int]):
        self.run_dir = run_dir
        self.uav_ids = uav_ids
        self.phase = {u: "starting" for u in uav_ids}
        self.reason = {u: "" for u in uav_ids}
        self.distance = {u: float("nan") for u in uav_ids}
        self.h_landing = {u: float("nan") for u in uav_ids}
        self.t = float("nan")
        self.min_separation = float("inf")
        self._offsets = {"events.jsonl": 0, "ticks.csv": 0}
        self._tick_rows: dict[int, np.ndarray] = {}

    def _new_lines(self, name: str) -> list[str]:
        path = self.run_dir / name
        if not path.exists():
            return []
        with open(path, encoding="utf-8") as handle:
            handle.seek(self._offsets[name])
            text = handle.read()
        complete = text[: text.rfind("\n") + 1]
        self._offsets[name] += len(complete.encode("utf-8"))
        return complete.splitlines()

    def refresh(self) -> None:
        for line in self._new_lines("events.jsonl"):
            event = json.loads(line)
            self.phase[event["uav"]] = event["to"]
            self.reason[event["uav"]] = event["reason"]
        for line in self._new_lines("ticks.csv"):
            if line.startswith("t,"):
                continue
            fields = line.split(",")
            uav = int(fields[1])
            self.t = float(fields[0])
            values = np.array([float(x) for x in fields[2:21]])
            self._tick_rows[uav] = values
            self.distance[uav] = float(np.linalg.norm(values[0:3] - values[6:9]))
            self.h_landing[uav] = float(values[18])
            if len(self._tick_rows) == len(self.uav_ids) and uav == self.uav_ids[-1]:
                positions = np.array([self._tick_rows[u][0:3] for u in self.uav_ids])
                i, j = np.triu_indices(len(self.uav_ids), 1)
                if i.size:
                    self.min_separation = min(self.min_separation,
                                              float(np.min(np.linalg.norm(positions[i] - positions[j], axis=1))))

    def table(self):
        from rich.table import Table

        table = Table(title=f"safeland demo  t = {self.t:6.2f} s   smallest separation so far "
                            f"{self.min_separation:.3f} m")
        for column in ("UAV", "phase", "distance to pad (m)", "h_l (m)"):
            table.add_column(column, justify="right")
        for u in self.uav_ids:
            phase = self.phase[u] + (f" ({self.reason[u]})" if self.phase[u] == "failed" else "")
            table.add_row(str(u), phase, f"{self.distance[u]:.3f}", f"{self.h_landing[u]:+.3f}")
        return table


class SimulatorDidNotStart(Exception):
    """The simulator exited or was not ready in time; the message holds its last line."""


def _wait_for_ready(process: subprocess.Popen, timeout_s: float) -> None:
    """Block until the simulator prints its ``ready`` line (or fail with the last line it printed)."""
    deadline = time.monotonic() + timeout_s
    seen = ["(nothing)"]
    while time.monotonic() < deadline:
        line = process.stdout.readline()
        if not line:
            if process.poll() is not None:
                raise SimulatorDidNotStart(f"the simulator exited ({process.returncode}): {seen[-1].strip()}")
            continue
        seen.append(line)
        if line.startswith("ready"):
            return
    raise SimulatorDidNotStart(f"the simulator was not ready within {timeout_s:.0f} s: {seen[-1].strip()}")


def _stop(process: subprocess.Popen | None, timeout_s: float = 5.0) -> None:
    if process is None or process.poll() is not None:
        return
    process.send_signal(signal.SIGTERM)
    try:
        process.wait(timeout_s)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait(timeout_s)


def run_demo(config_path: Path, run_dir: Path, speed: float, live: bool, extra: list[str],
             timeout_s: float, faults: str | None = None, quiet: bool = False,
             stop: threading.Event | None = None) -> int:
    """Simulator + supervisor as two processes; returns the supervisor's exit status.

    Setting ``stop`` (from another thread) ends the run as Ctrl-C would: the supervisor gets
    SIGTERM (it commands every airborne UAV to hold and closes its logs), then the simulator.
    """
    config = load_config(config_path, extra)
    uav_ids = [u.id for u in config.uavs]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    command = [sys.executable, "-m", "gcs.cli"]
    sim = supervisor = None
    view = RunFolderView(run_dir, uav_ids)
    with tempfile.TemporaryDirectory() as scratch:
        effective = Path(scratch) / "config.yaml"  # both processes read the same, overrides applied
        effective.write_text(dump_config(config))
        try:
            sim = subprocess.Popen(command + ["sim", str(effective), "--speed", str(speed), "--gcs-port", "0"]
                                   + (["--faults", faults] if faults else []),
                                   stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
            _wait_for_ready(sim, SIM_READY_TIMEOUT_S)
            supervisor = subprocess.Popen(command + ["supervise", str(effective), "--out", str(run_dir), "--speed",
                                                     str(speed), "--duration", str(timeout_s * speed)],
                                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
            status = _watch(supervisor, view, live, timeout_s, stop or threading.Event())
            _, err = supervisor.communicate(timeout=30)
            view.refresh()
        finally:
            _stop(supervisor)
            _stop(sim)
    summary_path = run_dir / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    if not quiet:
        _report(status, view, summary, separation_failures(summary, config), run_dir, err)
    return status


def _watch(supervisor: subprocess.Popen, view: RunFolderView, live: bool, timeout_s: float,
           stop: threading.Event) -> int:
    """Wait for the supervisor's exit status (3 after the timeout, 130 when ``stop`` is set)."""
    deadline = time.monotonic() + timeout_s + 30.0

    def running() -> bool:
        return supervisor.poll() is None and time.monotonic() < deadline and not stop.is_set()

    if live:
        from rich.live import Live

        with Live(view.table(), refresh_per_second=4, transient=False) as screen:
            while running():
                time.sleep(0.25)
                view.refresh()
                screen.update(view.table())
    else:
        while running():
            time.sleep(0.25)
    if supervisor.poll() is None:
        supervisor.send_signal(signal.SIGTERM)
        supervisor.wait(30)
        return 130 if stop.is_set() else 3
    return supervisor.returncode


def _report(status: int, view: RunFolderView, summary: dict, too_close: list[str], run_dir: Path,
            stderr: str) -> None:
    if summary:
        separation = summary["min_separation_m"]
        print(f"smallest separation {_number(separation, 3)} m; landing times (s) "
              f"{_per_uav(summary['landing_time_s'], 2)}; touchdown errors (m) "
              f"{_per_uav(summary['touchdown_error_m'], 3)}")
    if status == 0:
        print(f"all UAVs landed and disarmed. run folder: {run_dir}")
        return
    reasons = [f"UAV {u} {view.phase[u]}" + (f": {view.reason[u]}" if view.reason[u] else "")
               for u in view.uav_ids if view.phase[u] != "landed"]
    if status == BAD_INPUT or not reasons + too_close:
        reasons = stderr.strip().splitlines()[-1:]  # the supervisor's own line says what stopped it
    print(f"safeland demo: FAILED (supervisor exit {status}): " + "; ".join(reasons + too_close), file=sys.stderr)
    print(f"run folder: {run_dir}", file=sys.stderr)


def _number(value: float | None, decimals: int) -> str:
    """``value`` with ``decimals`` decimals, ``-`` when there is none (a UAV that did not land)."""
    return "-" if value is None else f"{value:.{decimals}f}"


def _per_uav(values: dict[str, float | None], decimals: int) -> str:
    """``UAV 1 5.84, UAV 2 -`` from a summary's per-UAV mapping."""
    return ", ".join(f"UAV {uav} {_number(value, decimals)}" for uav, value in values.items())


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("config", type=config_file, nargs="?", default=DEFAULT_CONFIG,
                        help=f"scenario: a YAML file or the name of a shipped one (default {DEFAULT_CONFIG})")
    parser.add_argument("--out", type=output_folder, metavar="DIR", help="run folder (default: a new runs/demo-<time>)")
    parser.add_argument("--speed", type=positive_float, default=1.0,
                        help="simulated seconds per wall second (default 1)")
    parser.add_argument("--timeout", type=positive_float, default=60.0, help="give up after this many wall seconds")
    parser.add_argument("--no-live", action="store_true", help="no live view (for scripts and CI)")
    parser.add_argument("--signing-key", type=existing_file, metavar="FILE",
                        help="MAVLink 2 signing key for both processes")
    parser.add_argument("--set", action="append", default=[], metavar="PATH=VALUE", help="override a config field")


def run(args: argparse.Namespace) -> int:
    run_dir = args.out or Path("runs") / f"demo-{datetime.now():%Y%m%d-%H%M%S}"
    if run_dir.exists() and any(run_dir.iterdir()):
        raise InputError(f"{run_dir} already holds a run; choose another --out")
    if args.out is None:
        print(f"run folder: {run_dir}")
    extra = list(args.set) + ([f"mavlink.signing.key_file={args.signing_key.resolve()}"] if args.signing_key else [])
    try:
        return run_demo(args.config, run_dir, args.speed, live=not args.no_live and sys.stdout.isatty(),
                        extra=extra, timeout_s=args.timeout)
    except SimulatorDidNotStart as error:
        raise InputError(str(error)) from None
