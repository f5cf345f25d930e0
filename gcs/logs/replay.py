"""``safeland replay``: re-run the law on a run folder, or audit any MAVLink log.

Two inputs:

``safeland replay RUN_DIR``
    A run folder of ``safeland simulate``, ``supervise`` or ``demo``: ``config.yaml`` (the exact
    config the run used; ``--config`` replaces it), ``snapshots.jsonl`` (what the law saw and what
    was sent) and ``ticks.csv``. Every logged snapshot goes through
    ``SafetyFilter.from_config(config).step`` again, in order, and the result is compared with the
    velocity setpoint that was sent. The law is a pure function of the snapshot, so the difference
    should be float rounding (0 or ~1e-15 m/s); anything larger means the setpoint sent was not
    the law's answer to that snapshot (a different config or code, or the supervisor overrode the
    command). ``replay.json`` gets ``ticks``, ``max_setpoint_diff`` (m/s, over every tick, UAV and
    axis), its per-UAV values, where it happened and ``status_mismatches`` (ticks x UAVs whose
    status differs). The figures are redrawn from ``ticks.csv`` (with the run's ``summary.json``,
    or one recomputed without touchdowns). A ``flight.tlog`` in the folder is audited as below,
    under ``tlog`` (its figures named ``log_*``).

``safeland replay FILE.tlog``
    Any MAVLink log in MAVProxy's tlog format (written by SafeLand, MAVProxy, QGroundControl or
    any client), no SafeLand config needed (:mod:`gcs.logs.audit`): the vehicles from their
    HEARTBEATs, their trajectories in one world ENU frame (origin ``--origin LAT,LON,ALT``, else
    the first HOME_POSITION, else the first position), their mode, arming and landed state over
    time, the smallest separation of every pair of aircraft with when and who, the setpoints sent
    to each. ``--radius R`` (default 0.25 m) sets the distance a pair must keep, ``2R``. With
    ``--shadow CONFIG`` the law of CONFIG runs on the logged states (:mod:`gcs.logs.shadow`):
    where the logged commands broke a row and what SafeLand would have commanded; the config's
    origin and radii are then used. ``replay.json`` and the figures go to ``--out`` (default: a
    folder ``<name>-replay`` beside the log).

Exit status 0 when the replay or the audit is written, 2 on a missing, unreadable or foreign
input (a folder that is no run folder, a file that holds no MAVLink record), a bad config, or
a config that does not fit the log (the message names the file).
"""
from __future__ import annotations

import argparse
import json
import logging
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gcs.config import Config, ConfigError, load_config
from gcs.control.filter import SafetyFilter
from gcs.control.snapshot import Snapshot
from gcs.inputs import InputError, config_file, output_folder, positive_float
from gcs.logs.audit import audit_report, read_log, separations
from gcs.logs.shadow import run_shadow, shadow_report
from gcs.logs.snapshots import read_snapshot_header, read_snapshots
from gcs.logs.ticks import read_ticks
from gcs.report.audit_figures import plot_audit
from gcs.report.plots import FIGURE_FORMATS, plot_run
from gcs.report.summary import json_safe, summarize

logger = logging.getLogger(__name__)

CONFIG_FILE = "config.yaml"
SNAPSHOTS_FILE = "snapshots.jsonl"
TICKS_FILE = "ticks.csv"
SUMMARY_FILE = "summary.json"
TLOG_FILE = "flight.tlog"
REPLAY_FILE = "replay.json"
DEFAULT_RADIUS_M = 0.25
"""An aircraft's safety radius in a log audit without a config: SafeLand's default ``radius_m``."""


# ---------------------------------------------------------------------- run folder
@dataclass(frozen=True)
class SetpointReplay:
    """The law re-run on a snapshot log, compared with the setpoints that were sent.

    Attributes
    ----------
    uav_ids : config ids, in the log's row order.
    ticks : snapshots replayed.
    max_setpoint_diff : largest ``|u_replayed - u_sent|`` over ticks, UAVs and axes, m/s
        (``None`` without ticks).
    max_setpoint_diff_per_uav : the same per UAV id, m/s.
    max_setpoint_diff_at : ``{"t": s since switch-on, "uav": id}`` of the largest difference.
    status_mismatches : (tick, UAV) entries whose replayed status name differs from the logged one.
    status_mismatches_per_uav : the same per UAV id.
    non_finite_sent : (tick, UAV) entries whose sent setpoint holds a NaN or infinity; each counts
        as an infinite difference (written ``null`` in JSON, which allows no infinity).
    """

    uav_ids: list[int]
    ticks: int
    max_setpoint_diff: float | None
    max_setpoint_diff_per_uav: dict[int, float | None]
    max_setpoint_diff_at: dict[str, float | int] | None
    status_mismatches: int
    status_mismatches_per_uav: dict[int, int]
    non_finite_sent: int

    def as_json(self) -> dict[str, object]:
        return {
            "uav_ids": self.uav_ids,
            "ticks": self.ticks,
            "max_setpoint_diff": self.max_setpoint_diff,
            "max_setpoint_diff_per_uav": {str(u): d for u, d in self.max_setpoint_diff_per_uav.items()},
            "max_setpoint_diff_at": self.max_setpoint_diff_at,
            "status_mismatches": self.status_mismatches,
            "status_mismatches_per_uav": {str(u): c for u, c in self.status_mismatches_per_uav.items()},
            "non_finite_sent": self.non_finite_sent,
        }


def replay_setpoints(config: Config, uav_ids: list[int], records: Iterable[tuple[Snapshot, np.ndarray, list[str]]],
                     source: str = "snapshot log") -> SetpointReplay:
    """Re-run ``SafetyFilter.from_config(config)`` on every logged tick, in order.

    Parameters
    ----------
    config : the config the run used.
    uav_ids : the log's UAV ids (its header), which must equal the config's, in order.
    records : ``(snapshot, velocity sent (N, 3) m/s ENU, status names)`` per tick, as
        :func:`~gcs.logs.snapshots.read_snapshots` yields them.
    source : names the log in errors (its path).

    Raises
    ------
    ConfigError : when the config's UAVs are not the log's.
    """
    config_ids = [u.id for u in config.uavs]
    if config_ids != list(uav_ids):
        raise ConfigError(f"{source}: the logged UAVs {list(uav_ids)} are not the UAVs {config_ids} of config "
                          f"{config.name!r}")
    law = SafetyFilter.from_config(config)
    n = len(config_ids)
    worst = np.zeros(n)
    mismatches = np.zeros(n, dtype=int)
    ticks = 0
    non_finite = 0
    worst_at: dict[str, float | int] | None = None
    overall = -1.0
    for snapshot, sent, statuses in records:
        command = law.step(snapshot)
        finite = np.isfinite(sent).all(axis=1)
        non_finite += int(np.count_nonzero(~finite))
        diff = np.where(finite, np.max(np.abs(command.velocity - sent), axis=1), np.inf)
        k = int(np.argmax(diff))
        if diff[k] > overall:
            overall = float(diff[k])
            worst_at = {"t": float(snapshot.t), "uav": config_ids[k]}
        np.maximum(worst, diff, out=worst)
        mismatches += np.array([a != b for a, b in zip(command.status_names(), statuses)], dtype=int)
        ticks += 1
    return SetpointReplay(
        uav_ids=config_ids, ticks=ticks,
        max_setpoint_diff=overall if ticks else None,
        max_setpoint_diff_per_uav={u: (float(worst[k]) if ticks else None) for k, u in enumerate(config_ids)},
        max_setpoint_diff_at=worst_at,
        status_mismatches=int(mismatches.sum()),
        status_mismatches_per_uav={u: int(mismatches[k]) for k, u in enumerate(config_ids)},
        non_finite_sent=non_finite,
    )


def replay_run(run_dir: Path, config: Config, out_dir: Path | None = None, plots: bool = True,
               figure_format: str = "png") -> dict[str, object]:
    """Replay a run folder (see the module docstring); write and return ``replay.json``'s content.

    Raises
    ------
    InputError : a needed file is missing or malformed.
    ConfigError : the config does not fit the log.
    """
    out = run_dir if out_dir is None else out_dir
    out.mkdir(parents=True, exist_ok=True)
    snapshots_path = _required(run_dir / SNAPSHOTS_FILE, "the snapshot log")
    ticks_path = run_dir / TICKS_FILE
    if plots:
        _required(ticks_path, "the ticks log the plots are drawn from")
    try:
        header = read_snapshot_header(snapshots_path)
    except ValueError as error:
        raise InputError(str(error)) from None
    result = replay_setpoints(config, header.uav_ids, _reader_errors_as_input(read_snapshots(snapshots_path)),
                              str(snapshots_path))
    report: dict[str, object] = {"source": "run_dir", "run_dir": str(run_dir), **result.as_json()}
    if plots:
        report.update(_redraw_plots(run_dir, ticks_path, config, out, figure_format))
    tlog_path = run_dir / TLOG_FILE
    if tlog_path.is_file():
        radius = max(u.radius_m for u in config.uavs)
        report["tlog"] = audit_log(tlog_path, out, _origin_of(config), "the run's config", 2.0 * radius,
                                   plots=plots, figure_format=figure_format)
    _write_json(out / REPLAY_FILE, report)
    return report


def _reader_errors_as_input(records: Iterator[tuple[Snapshot, np.ndarray, list[str]]]
                            ) -> Iterator[tuple[Snapshot, np.ndarray, list[str]]]:
    """``records`` with the reader's ``ValueError`` (malformed line, names it) as :class:`InputError`."""
    try:
        yield from records
    except ValueError as error:
        raise InputError(str(error)) from None


def _redraw_plots(run_dir: Path, ticks_path: Path, config: Config, out: Path, figure_format: str) -> dict[str, object]:
    try:
        table = read_ticks(ticks_path)
    except ValueError as error:
        raise InputError(str(error)) from None
    summary_path = run_dir / SUMMARY_FILE
    if summary_path.is_file():
        try:
            summary = json.loads(summary_path.read_text(encoding="utf-8"))
        except json.JSONDecodeError as error:
            raise InputError(f"{summary_path}: not valid JSON: {error}") from None
        source = str(summary_path)
    else:
        summary = summarize(table, config, {})
        source = "recomputed from ticks.csv without touchdowns"
    paths = plot_run(table, config, summary, out, figure_format=figure_format)
    return {"plots": [str(p) for p in paths], "plot_summary": source}


# ---------------------------------------------------------------------- any MAVLink log
def audit_log(path: Path, out: Path, origin: tuple[float, float, float] | None, origin_source: str,
              required_m: float, shadow_config: Config | None = None, plots: bool = True,
              figure_format: str = "png") -> dict[str, object]:
    """Audit the tlog ``path`` (:mod:`gcs.logs.audit`), run the shadow law of ``shadow_config`` on it
    when given (:mod:`gcs.logs.shadow`), draw the figures into ``out``; returns the report."""
    audit = read_log(path, origin, origin_source)
    separation = separations(audit)
    report = audit_report(audit, separation, required_m)
    shadow = None
    if shadow_config is not None:
        shadow = run_shadow(audit, shadow_config)
        report["shadow"] = {"config": shadow_config.name, **shadow_report(shadow)}
    if plots:
        report["plots"] = [str(p) for p in plot_audit(audit, separation, required_m, out, shadow, figure_format)]
    return report


def _origin_of(config: Config) -> tuple[float, float, float]:
    return config.origin.lat_deg, config.origin.lon_deg, config.origin.alt_m


def _required(path: Path, what: str) -> Path:
    if not path.is_file():
        raise InputError(f"{path}: missing ({what})")
    return path


def _write_json(path: Path, report: dict[str, object]) -> None:
    """Write ``report`` as strict JSON, atomically (a reader never sees half a file)."""
    partial = path.with_name(path.name + ".partial")
    partial.write_text(json.dumps(json_safe(report), indent=2, allow_nan=False) + "\n", encoding="utf-8")
    os.replace(partial, path)
    logger.info("replay written to %s", path)


# ---------------------------------------------------------------------- command line
def origin_argument(text: str) -> tuple[float, float, float]:
    """``type=`` of ``--origin``: ``LAT,LON,ALT`` in degrees and metres AMSL."""
    words = text.split(",")
    try:
        lat, lon, alt = (float(w) for w in words)
    except ValueError:
        raise InputError(f"{text!r}: expected LAT,LON,ALT (degrees, degrees, metres), e.g. 47.397742,8.545594,488")
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0 and np.isfinite(alt)):
        raise InputError(f"{text!r}: latitude within +-90, longitude within +-180, a finite altitude")
    return lat, lon, alt


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("source", type=Path, metavar="RUN_DIR|TLOG",
                        help=f"a run folder ({CONFIG_FILE}, {SNAPSHOTS_FILE}, {TICKS_FILE}) or any MAVLink .tlog")
    parser.add_argument("--config", type=config_file, metavar="FILE",
                        help=f"run folder: the config to replay with (default: its {CONFIG_FILE})")
    parser.add_argument("--shadow", type=config_file, metavar="CONFIG",
                        help="tlog: run this config's law on the logged states (its UAVs matched by MAVLink system id)")
    parser.add_argument("--origin", type=origin_argument, metavar="LAT,LON,ALT",
                        help="tlog: the world frame's origin (default: the shadow config's, else the log's first "
                             "HOME_POSITION)")
    parser.add_argument("--radius", type=positive_float, default=DEFAULT_RADIUS_M, metavar="M",
                        help=f"tlog: each aircraft's safety radius; pairs must keep 2 x M (default {DEFAULT_RADIUS_M}; "
                             "with --shadow the config's radii)")
    parser.add_argument("--out", type=output_folder, metavar="DIR",
                        help=f"where {REPLAY_FILE} and the figures go (default: the run folder, or <name>-replay "
                             "beside the tlog)")
    parser.add_argument("--no-plots", action="store_true", help="no figures (a run folder's ticks.csv is then not needed)")
    parser.add_argument("--format", choices=FIGURE_FORMATS, default="png", help="figure file format (default png)")


def run(args: argparse.Namespace) -> int:
    source: Path = args.source
    if source.is_dir():
        return _replay_folder(args, source)
    if source.is_file():
        return _audit_file(args, source)
    raise InputError(f"{source}: no such run folder or tlog file")


def _replay_folder(args: argparse.Namespace, source: Path) -> int:
    if not (source / SNAPSHOTS_FILE).is_file():
        raise InputError(f"{source}: not a SafeLand run folder (no {SNAPSHOTS_FILE}, the law's inputs at every tick); "
                         "a MAVLink log is replayed as a file")
    if args.shadow is not None or args.origin is not None:
        raise InputError("--shadow and --origin are for a tlog; a run folder is replayed with its own config")
    config = load_config(args.config or _required(source / CONFIG_FILE, "the run's config; or give --config"))
    report = replay_run(source, config, args.out, plots=not args.no_plots, figure_format=args.format)
    out = args.out or source
    print(f"safeland replay: {report['ticks']} ticks, max setpoint diff {_diff_text(report['max_setpoint_diff'])}"
          f" m/s, {report['status_mismatches']} status mismatches -> {out / REPLAY_FILE}")
    return 0


def _audit_file(args: argparse.Namespace, source: Path) -> int:
    if args.config is not None:
        raise InputError("--config is for a run folder; a tlog takes --shadow CONFIG")
    shadow = load_config(args.shadow) if args.shadow is not None else None
    origin, origin_source = (args.origin, "--origin") if args.origin is not None else (
        (_origin_of(shadow), "the shadow config") if shadow is not None else (None, ""))
    required = 2.0 * (max(u.radius_m for u in shadow.uavs) if shadow is not None else args.radius)
    out = args.out or source.with_name(f"{source.stem}-replay")
    out.mkdir(parents=True, exist_ok=True)
    report = {"source": "tlog", **audit_log(source, out, origin, origin_source, required, shadow, not args.no_plots,
                                            args.format)}
    _write_json(out / REPLAY_FILE, report)
    print(_audit_line(report) + f" -> {out / REPLAY_FILE}")
    return 0


def _audit_line(report: dict) -> str:
    """One line about an audit: its vehicles, the closest pair, the shadow's broken rows."""
    vehicles = ", ".join(f"{sid} ({v['type'].lower()}, {v['positions']} positions, {v['setpoints']['count']} setpoints)"
                         for sid, v in report["vehicles"].items())
    closest = report["separation"]["closest"]
    line = f"safeland replay: {report['duration_s']:.1f} s, vehicles {vehicles}"
    if closest is not None:
        side = "BELOW" if closest["below_required"] else "above"
        line += (f"; closest systems {closest['pair'][0]}-{closest['pair'][1]} {closest['min_m']:.3f} m at "
                 f"{closest['t_s']:.1f} s ({side} {report['separation']['required_m']:.2f} m)")
    if "shadow" in report:
        broken = ", ".join(f"UAV {u} {v['ticks_breaking_a_row']}" for u, v in report["shadow"]["uavs"].items())
        line += f"; shadow law: ticks whose logged command broke a row: {broken}"
    return line


def _diff_text(diff: float | None) -> str:
    return "-" if diff is None else f"{diff:.3g}"
