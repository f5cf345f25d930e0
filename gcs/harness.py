"""``safeland simulate``: the closed loop in one process, no network.

The control law (:mod:`gcs.control`) and the simulated fleet (:class:`sim_bridge.world.World`)
are coupled directly: at every control tick (``control.rate_hz``) the harness builds a
snapshot from the simulated state, runs the filter, and hands the setpoints to the simulated
flight stacks (optionally ``sim.command_latency_s`` later). The UGVs move from
``sim.start_time_s``; the controller, and ``ticks.csv``, start at ``t = 0``.

Touchdown: a UAV that rests on its own target pad (physical contact, inside the pad) is
disarmed and from then on is an obstacle that the others avoid. Separation is monitored
five times per control tick, per pair.

The run folder (``--out``) gets ``config.yaml`` (the config as flown, overrides applied),
``snapshots.jsonl`` (what the law saw and commanded at each tick: ``safeland replay`` re-runs
it), ``ticks.csv``, ``summary.json`` and the figures.

Exit status: 0 when every UAV landed and no pair came closer than the sum of their
``radius_m``; 1 otherwise, with one line per failure on stderr; 2 on a bad input. A warning
goes to stderr when the law's barrier order does not fit ``--dynamics``.
"""
from __future__ import annotations

import argparse
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gcs.config import Config, dump_config, load_config
from gcs.control.filter import SafetyFilter
from gcs.control.snapshot import Command, Snapshot
from gcs.inputs import config_file, output_folder, positive_float
from gcs.logs.snapshots import SnapshotLog
from gcs.logs.ticks import TicksWriter, read_ticks
from gcs.report.plots import FIGURE_FORMATS, plot_run
from gcs.report.summary import summarize, write_summary
from gcs.report.verdict import FAILED, model_mismatch, run_failures
from sim_bridge.world import World

MONITOR_SUBSTEPS = 5
SNAPSHOT_BATCH_S = 1.0
"""Snapshot log lines wait at most this long (wall clock, s) before they are written."""


@dataclass
class RunResult:
    """What one closed-loop run produced."""

    summary: dict
    out_dir: Path
    plots: list[Path] = field(default_factory=list)


@dataclass
class _Touchdowns:
    time_s: dict[int, float] = field(default_factory=dict)
    error_m: dict[int, float] = field(default_factory=dict)

    def as_summary_input(self, uav_ids: list[int]) -> dict[int, tuple[float, float] | None]:
        return {u: ((self.time_s[u], self.error_m[u]) if u in self.time_s else None) for u in uav_ids}


class ClosedLoop:
    """The offline harness: one :class:`SafetyFilter` flying one :class:`World`."""

    def __init__(self, config: Config, dynamics: str | None = None):
        self.config = config
        self.world = World(config, dynamics=dynamics)
        self.filter = SafetyFilter.from_config(config)
        ugv_index = config.ugv_index()
        self.target = np.array([ugv_index[u.target_ugv] for u in config.uavs])
        self.uav_ids = [u.id for u in config.uavs]
        self.radius = np.array([u.radius_m for u in config.uavs])
        self.pad_radius = np.array([g.pad_radius_m for g in config.ugvs])[self.target]
        self.landed = np.zeros(len(config.uavs), dtype=bool)
        self.in_touchdown = np.zeros(len(config.uavs), dtype=bool)
        self.touchdowns = _Touchdowns()
        self._pair_i, self._pair_j = np.triu_indices(len(config.uavs), 1)
        self.pair_min_distance = np.full(self._pair_i.size, np.inf)
        self.step_times: list[float] = []
        self.solve_times: list[float] = []
        self.max_violation = 0.0
        self.not_ok_ticks = 0
        self.fallback_ticks: dict[str, int] = {}
        self._pending: deque[tuple[float, np.ndarray]] = deque()

    def snapshot(self) -> Snapshot:
        """The exact simulated state as the law sees it (no noise, no delay)."""
        w = self.world
        return Snapshot(
            t=w.t, position=w.uav_position.copy(), velocity=w.uav_velocity.copy(),
            pad_position=w.ugv_position[self.target], pad_velocity=w.ugv_velocity[self.target],
            pad_acceleration=w.ugv_acceleration[self.target], radius=self.radius, controlled=~self.landed,
            landing=np.ones_like(self.landed), target_position=w.ugv_position[self.target],
            target_velocity=w.ugv_velocity[self.target], touchdown=self.in_touchdown.copy(),
        )

    def ride_until_switch_on(self) -> None:
        """Let the UGVs carry the (disarmed) UAVs from ``sim.start_time_s`` to ``t = 0``."""
        if self.world.t < 0.0:
            self.world.step(-self.world.t)

    @property
    def min_separation(self) -> float:
        """The smallest centre distance of any pair so far, m (inf for one UAV)."""
        return float(self.pair_min_distance.min(initial=np.inf))

    def pair_minima(self) -> dict[str, float]:
        """Per pair ``"i-j"`` (UAV ids), the smallest centre distance so far, m."""
        return {f"{self.uav_ids[i]}-{self.uav_ids[j]}": float(d)
                for i, j, d in zip(self._pair_i, self._pair_j, self.pair_min_distance)}

    def tick(self, writer: TicksWriter | None, snapshots: SnapshotLog | None = None) -> Command:
        """One control tick: snapshot, filter, setpoints, physics until the next tick."""
        snap = self.snapshot()
        start = time.perf_counter()
        command = self.filter.step(snap)
        self.step_times.append(time.perf_counter() - start)
        self.solve_times.append(command.solve_time_s)
        self._account(command)
        self.in_touchdown = command.in_touchdown_zone & ~self.landed
        statuses = command.status_names()
        if writer is not None:
            writer.write_tick(snap.t, self.uav_ids, snap.position, snap.velocity, snap.pad_position,
                              snap.pad_velocity, command.nominal, command.velocity, command.h_landing, statuses)
        if snapshots is not None:
            snapshots.write(snap, command.velocity, statuses)
        self._send(snap.t, command.velocity)
        dt = 1.0 / self.config.control.rate_hz
        for _ in range(MONITOR_SUBSTEPS):
            self.world.step(dt / MONITOR_SUBSTEPS)
            self._apply_due_setpoints()
            self._monitor_separation()
        self._detect_touchdowns()
        return command

    def _send(self, t: float, velocity: np.ndarray) -> None:
        latency = self.config.sim.command_latency_s
        self._pending.append((t + latency, velocity))
        self._apply_due_setpoints()

    def _apply_due_setpoints(self) -> None:
        while self._pending and self._pending[0][0] <= self.world.t + 1e-9:
            _, velocity = self._pending.popleft()
            self.world.set_velocity_setpoints(np.where(self.landed[:, None], 0.0, velocity), np.zeros(len(velocity)))

    def _account(self, command: Command) -> None:
        self.max_violation = max(self.max_violation, command.max_violation)
        fallbacks = command.fallbacks(~self.landed)
        self.not_ok_ticks += int(bool(fallbacks))
        for name in fallbacks:
            self.fallback_ticks[name] = self.fallback_ticks.get(name, 0) + 1

    def _monitor_separation(self) -> None:
        if self._pair_i.size:
            p = self.world.uav_position
            np.minimum(self.pair_min_distance, np.linalg.norm(p[self._pair_i] - p[self._pair_j], axis=1),
                       out=self.pair_min_distance)

    def _detect_touchdowns(self) -> None:
        w = self.world
        pads = w.ugv_position[self.target]
        offset = np.hypot(*(w.uav_position[:, :2] - pads[:, :2]).T)
        on_own_pad = (w.contact == self.target) & (offset <= self.pad_radius) & ~self.landed
        for k in np.flatnonzero(on_own_pad):
            uav = self.uav_ids[k]
            self.touchdowns.time_s[uav] = float(w.t)
            self.touchdowns.error_m[uav] = float(offset[k])
            self.landed[k] = True
            w.disarm(k)

    def qp_stats(self) -> dict:
        times = np.array(self.step_times) * 1e6
        solves = np.array(self.solve_times) * 1e6
        return {
            "ticks": len(self.step_times),
            "not_ok": self.not_ok_ticks,
            "median_solve_us": float(np.median(solves)) if solves.size else None,
            "median_tick_us": float(np.median(times)) if times.size else None,
            "max_violation": self.max_violation,
            "fallback_ticks": dict(self.fallback_ticks),
            "solver": self.filter.backend.name,
            "order": self.filter.gains.order,
        }


def run_closed_loop(config: Config, out_dir: Path, dynamics: str | None = None, duration_s: float | None = None,
                    progress: bool = False, plots: bool = True, figure_format: str = "png") -> RunResult:
    """Fly ``config`` from switch-on for ``duration_s`` (default ``sim.duration_s``; at least one tick).

    Writes ``config.yaml``, ``snapshots.jsonl``, ``ticks.csv``, ``summary.json`` and (with
    ``plots``) the figures, as ``figure_format`` files, into ``out_dir``.
    """
    loop = ClosedLoop(config, dynamics=dynamics)
    loop.ride_until_switch_on()
    loop.world.arm(np.arange(len(config.uavs)))
    duration = config.sim.duration_s if duration_s is None else duration_s
    n_ticks = max(1, int(round(duration * config.control.rate_hz)))
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "config.yaml").write_text(dump_config(config))
    ticks_path = out_dir / "ticks.csv"
    with (TicksWriter(ticks_path) as writer,
          SnapshotLog(out_dir / "snapshots.jsonl", loop.uav_ids, max_delay_s=SNAPSHOT_BATCH_S) as snapshots,
          _progress(progress, n_ticks, config.name) as advance):
        for _ in range(n_ticks):
            loop.tick(writer, snapshots)
            advance()
    table = read_ticks(ticks_path)
    summary = summarize(table, config, loop.touchdowns.as_summary_input(loop.uav_ids),
                        min_separation_m=loop.min_separation, qp_stats=loop.qp_stats(),
                        pair_min_distance_m=loop.pair_minima())
    summary["dynamics"] = dynamics or config.sim.dynamics
    write_summary(out_dir / "summary.json", summary)
    result = RunResult(summary=summary, out_dir=out_dir)
    if plots:
        result.plots = plot_run(table, config, summary, out_dir, figure_format=figure_format)
    return result


class _progress:
    """A rich progress bar (or nothing) whose ``__enter__`` returns an ``advance()`` callable."""

    def __init__(self, enabled: bool, total: int, label: str):
        self.enabled, self.total, self.label = enabled, total, label
        self._bar = None

    def __enter__(self):
        if not self.enabled:
            return lambda: None
        from rich.progress import Progress

        self._bar = Progress(transient=True)
        self._bar.start()
        task = self._bar.add_task(f"simulating {self.label}", total=self.total)
        return lambda: self._bar.advance(task)

    def __exit__(self, *exc) -> None:
        if self._bar is not None:
            self._bar.stop()


# ---------------------------------------------------------------------- command line
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("config", type=config_file,
                        help="scenario: a YAML file or the name of a shipped one (scenario1, scenario2, ...)")
    parser.add_argument("--dynamics", choices=["kinematic", "quadrotor"], help="override sim.dynamics")
    parser.add_argument("--duration", type=positive_float, metavar="S",
                        help="seconds from switch-on (default sim.duration_s)")
    parser.add_argument("--out", type=output_folder, metavar="DIR",
                        help="output folder (default runs/simulate-<name>-<dynamics>)")
    parser.add_argument("--set", action="append", default=[], metavar="PATH=VALUE",
                        help="override a config field, e.g. --set control.barrier.order=1 (repeatable)")
    parser.add_argument("--no-plots", action="store_true", help="skip the figures")
    parser.add_argument("--format", choices=FIGURE_FORMATS, default="png", help="figure file format (default png)")


def run(args: argparse.Namespace) -> int:
    config = load_config(args.config, args.set)
    dynamics = args.dynamics or config.sim.dynamics
    out_dir = args.out or output_folder(str(Path("runs") / f"simulate-{config.name}-{dynamics}"))
    mismatch = model_mismatch(config, dynamics)
    if mismatch:
        print(f"safeland simulate: warning: {mismatch}", file=sys.stderr)
    result = run_closed_loop(config, out_dir, dynamics=dynamics, duration_s=args.duration, progress=True,
                             plots=not args.no_plots, figure_format=args.format)
    _print_summary(result)
    failures = run_failures(result.summary, config)
    for failure in failures:
        print(f"safeland simulate: FAILED: {failure}", file=sys.stderr)
    return FAILED if failures else 0


def _print_summary(result: RunResult) -> None:
    from rich.console import Console
    from rich.table import Table

    s = result.summary
    table = Table(title=f"safeland simulate -> {result.out_dir}")
    for column in ("UAV", "landed", "landing time (s)", "touchdown error (m)", "deepest dip below boundary (m)"):
        table.add_column(column)
    for uav, landed in s["landed"].items():
        t = s["landing_time_s"].get(uav)
        err = s["touchdown_error_m"].get(uav)
        dip = s.get("max_landing_dip_m", {}).get(uav)
        table.add_row(str(uav), "yes" if landed else "NO", "-" if t is None else f"{t:.2f}",
                      "-" if err is None else f"{err:.3f}", "-" if dip is None else f"{dip:.4f}")
    console = Console()
    console.print(table)
    qp = s["qp"]
    separation = s["min_separation_m"]
    console.print(f"smallest separation {'-' if separation is None else f'{separation:.4f}'} m; QP ticks "
                  f"{qp['ticks']}, not ok {qp['not_ok']}, median tick {qp['median_tick_us']:.0f} us, "
                  f"max violation {qp['max_violation']:.1e}")
