"""``safeland replay``: re-run the safety filter on a logged run and compare the setpoints.

Two inputs:

``safeland replay RUN_DIR``
    A run folder with ``config.yaml`` (the exact config the run used; ``--config`` replaces
    it), ``snapshots.jsonl`` (what the law saw and what was sent) and ``ticks.csv``. Every
    logged snapshot goes through ``SafetyFilter.from_config(config).step`` again, in order,
    and the result is compared with the velocity setpoint that was sent. The law is a pure
    function of the snapshot, so the difference should be float rounding (0 or ~1e-15 m/s);
    anything larger means the setpoint sent was not the law's answer to that snapshot (a
    different config or code, or the supervisor overrode the command). ``replay.json`` gets
    ``ticks``, ``max_setpoint_diff`` (m/s, over every tick, UAV and axis), its per-UAV values,
    where it happened and ``status_mismatches`` (ticks x UAVs whose status differs). The plots
    are redrawn from ``ticks.csv`` (with the run's ``summary.json``, or one recomputed without
    touchdowns). A ``flight.tlog`` in the folder is summarised as below.

``safeland replay FILE.tlog``
    A MAVLink log alone (``--config``, or the ``config.yaml`` beside it, gives the system ids
    and the geodetic origin). Rebuilt, per UAV: its GLOBAL_POSITION_INT stream in world ENU and
    the SET_POSITION_TARGET_LOCAL_NED setpoints sent to it; per UGV (rover system ``100 + id``
    unless configured): its GLOBAL_POSITION_INT stream, if the log holds one. Not rebuilt: the
    snapshots the law saw (radii, flags, pad extrapolation) are not in a tlog, so nothing is
    compared with the law. ``replay.json`` lists the counts and the largest commanded speed;
    ``ugv_source`` is ``null`` when the log holds no UGV positions.

Exit status 0 on success, 2 on a missing file or a bad config (the message names the file).
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pymap3d

from gcs.config import Config, ConfigError, load_config
from gcs.control.filter import SafetyFilter
from gcs.control.snapshot import Snapshot
from gcs.logs.snapshots import read_snapshot_header, read_snapshots
from gcs.logs.ticks import read_ticks
from gcs.logs.tlog import read_tlog
from gcs.report.plots import plot_run
from gcs.report.summary import json_safe, summarize

logger = logging.getLogger(__name__)

CONFIG_FILE = "config.yaml"
SNAPSHOTS_FILE = "snapshots.jsonl"
TICKS_FILE = "ticks.csv"
SUMMARY_FILE = "summary.json"
TLOG_FILE = "flight.tlog"
REPLAY_FILE = "replay.json"

ROVER_SYSID_BASE = 100
"""A UGV's MAVLink system id is ``100 + id`` unless ``ugvs[k].mavlink.system_id`` says otherwise."""
MAV_FRAME_LOCAL_NED = 1
VELOCITY_IGNORE_BITS = 8 | 16 | 32
"""SET_POSITION_TARGET_LOCAL_NED type_mask bits that mark vx, vy, vz as ignored."""


class ReplayInputError(Exception):
    """A missing or unreadable input file; the message names it."""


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


def replay_run(run_dir: Path, config: Config, out_dir: Path | None = None, plots: bool = True) -> dict[str, object]:
    """Replay a run folder (see the module docstring); write and return ``replay.json``'s content.

    Raises
    ------
    ReplayInputError : a needed file is missing or malformed.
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
        raise ReplayInputError(str(error)) from None
    result = replay_setpoints(config, header.uav_ids, _reader_errors_as_input(read_snapshots(snapshots_path)),
                              str(snapshots_path))
    report: dict[str, object] = {"source": "run_dir", "run_dir": str(run_dir), **result.as_json()}
    if plots:
        report.update(_redraw_plots(run_dir, ticks_path, config, out))
    tlog_path = run_dir / TLOG_FILE
    if tlog_path.is_file():
        report["tlog"] = tlog_report(rebuild_from_tlog(tlog_path, config), tlog_path)
    _write_json(out / REPLAY_FILE, report)
    return report


def _reader_errors_as_input(records: Iterator[tuple[Snapshot, np.ndarray, list[str]]]
                            ) -> Iterator[tuple[Snapshot, np.ndarray, list[str]]]:
    """``records`` with the reader's ``ValueError`` (malformed line, names it) as :class:`ReplayInputError`."""
    try:
        yield from records
    except ValueError as error:
        raise ReplayInputError(str(error)) from None


def _redraw_plots(run_dir: Path, ticks_path: Path, config: Config, out: Path) -> dict[str, object]:
    try:
        table = read_ticks(ticks_path)
    except ValueError as error:
        raise ReplayInputError(str(error)) from None
    summary_path = run_dir / SUMMARY_FILE
    if summary_path.is_file():
        try:
            summary = json.loads(summary_path.read_text(encoding="utf-8"))
        except json.JSONDecodeError as error:
            raise ReplayInputError(f"{summary_path}: not valid JSON: {error}") from None
        source = str(summary_path)
    else:
        summary = summarize(table, config, {})
        source = "recomputed from ticks.csv without touchdowns"
    paths = plot_run(table, config, summary, out)
    return {"plots": [str(p) for p in paths], "plot_summary": source}


# ---------------------------------------------------------------------- tlog
@dataclass(frozen=True)
class PositionStream:
    """One vehicle's GLOBAL_POSITION_INT messages (K of them) in world ENU.

    t : (K,) record time stamps, s since the Unix epoch. position : (K, 3) m, from lat, lon and
    ``alt`` (AMSL, not ``relative_alt``) around the config's origin. velocity : (K, 3) m/s.
    """

    system_id: int
    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray


@dataclass(frozen=True)
class SetpointStream:
    """The SET_POSITION_TARGET_LOCAL_NED messages addressed to one UAV.

    count : all of them. t : (V,) Unix s, velocity : (V, 3) world ENU m/s, of the V that command
    a velocity in MAV_FRAME_LOCAL_NED (velocity bits not ignored).
    """

    system_id: int
    count: int
    t: np.ndarray
    velocity: np.ndarray


@dataclass(frozen=True)
class TlogRebuild:
    """What a tlog alone tells about a run: per UAV id and per UGV id, nothing invented."""

    uav_positions: dict[int, PositionStream]
    uav_setpoints: dict[int, SetpointStream]
    ugv_positions: dict[int, PositionStream]
    skipped: dict[str, int] = field(default_factory=dict)


@dataclass
class _Collect:
    t: list[float] = field(default_factory=list)
    rows: list[tuple[float, ...]] = field(default_factory=list)
    count: int = 0


def uav_system_ids(config: Config) -> dict[int, int]:
    """MAVLink system id per UAV id: ``uavs[k].mavlink.system_id``, else the UAV id."""
    return {u.id: u.mavlink.system_id or u.id for u in config.uavs}


def ugv_system_ids(config: Config) -> dict[int, int]:
    """MAVLink system id per UGV id: ``ugvs[k].mavlink.system_id``, else ``100 + id``."""
    return {g.id: g.mavlink.system_id or ROVER_SYSID_BASE + g.id for g in config.ugvs}


def rebuild_from_tlog(path: Path, config: Config) -> TlogRebuild:
    """Rebuild per-vehicle positions and the UAV setpoints from a tlog (see :class:`TlogRebuild`).

    Raises
    ------
    ReplayInputError : when ``path`` is not a file.
    """
    uav_sysid = uav_system_ids(config)
    ugv_sysid = ugv_system_ids(config)
    positions: dict[int, _Collect] = {s: _Collect() for s in (*uav_sysid.values(), *ugv_sysid.values())}
    setpoints: dict[int, _Collect] = {s: _Collect() for s in uav_sysid.values()}
    skipped: Counter = Counter()
    try:
        messages = read_tlog(path, skipped)
    except FileNotFoundError as error:
        raise ReplayInputError(str(error)) from None
    for t, msg in messages:
        kind = msg.get_type()
        if kind == "GLOBAL_POSITION_INT" and msg.get_srcSystem() in positions:
            stream = positions[msg.get_srcSystem()]
            stream.t.append(t)
            stream.rows.append((msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3, msg.vy * 1e-2, msg.vx * 1e-2,
                                -msg.vz * 1e-2))
        elif kind == "SET_POSITION_TARGET_LOCAL_NED" and msg.target_system in setpoints:
            stream = setpoints[msg.target_system]
            stream.count += 1
            if msg.coordinate_frame == MAV_FRAME_LOCAL_NED and not msg.type_mask & VELOCITY_IGNORE_BITS:
                stream.t.append(t)
                stream.rows.append((msg.vy, msg.vx, -msg.vz))
    origin = config.origin
    enu = {s: _to_enu(s, c, (origin.lat_deg, origin.lon_deg, origin.alt_m)) for s, c in positions.items()}
    return TlogRebuild(
        uav_positions={u: enu[s] for u, s in uav_sysid.items()},
        uav_setpoints={u: SetpointStream(system_id=s, count=setpoints[s].count, t=np.array(setpoints[s].t),
                                         velocity=np.array(setpoints[s].rows, dtype=float).reshape(-1, 3))
                       for u, s in uav_sysid.items()},
        ugv_positions={g: enu[s] for g, s in ugv_sysid.items() if enu[s].t.size},
        skipped=dict(skipped),
    )


def _to_enu(system_id: int, collected: _Collect, origin: tuple[float, float, float]) -> PositionStream:
    rows = np.array(collected.rows, dtype=float).reshape(-1, 6)
    e, n, u = pymap3d.geodetic2enu(rows[:, 0], rows[:, 1], rows[:, 2], *origin)
    return PositionStream(system_id=system_id, t=np.array(collected.t), position=np.column_stack((e, n, u)),
                          velocity=rows[:, 3:6])


def tlog_report(rebuild: TlogRebuild, path: Path) -> dict[str, object]:
    """The JSON summary of a :class:`TlogRebuild` (counts, times, largest commanded speed)."""
    uavs: dict[str, object] = {}
    for uav, stream in rebuild.uav_positions.items():
        sent = rebuild.uav_setpoints[uav]
        speed = np.linalg.norm(sent.velocity, axis=1)
        uavs[str(uav)] = {
            "system_id": stream.system_id,
            "position_samples": int(stream.t.size),
            "first_unix_s": float(stream.t[0]) if stream.t.size else None,
            "last_unix_s": float(stream.t[-1]) if stream.t.size else None,
            "setpoints": sent.count,
            "velocity_setpoints": int(sent.t.size),
            "max_commanded_speed_mps": float(speed.max()) if speed.size else None,
        }
    return {
        "tlog": str(path),
        "rebuilt": "per UAV: GLOBAL_POSITION_INT (world ENU from lat, lon, alt AMSL) and the "
                   "SET_POSITION_TARGET_LOCAL_NED setpoints addressed to it; per UGV: GLOBAL_POSITION_INT if logged",
        "not_rebuilt": "the snapshots the law saw and its statuses are not in a tlog: setpoints are not "
                       "compared with the law",
        "uavs": uavs,
        "ugv_source": "tlog" if rebuild.ugv_positions else None,
        "ugvs": {str(g): {"system_id": s.system_id, "position_samples": int(s.t.size)}
                 for g, s in rebuild.ugv_positions.items()},
        "skipped_messages": rebuild.skipped,
    }


# ---------------------------------------------------------------------- output
def _required(path: Path, what: str) -> Path:
    if not path.is_file():
        raise ReplayInputError(f"{path}: missing ({what})")
    return path


def _write_json(path: Path, report: dict[str, object]) -> None:
    """Write ``report`` as strict JSON, atomically (a reader never sees half a file)."""
    partial = path.with_name(path.name + ".partial")
    partial.write_text(json.dumps(json_safe(report), indent=2, allow_nan=False) + "\n", encoding="utf-8")
    os.replace(partial, path)
    logger.info("replay written to %s", path)


# ---------------------------------------------------------------------- command line
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("source", type=Path, metavar="RUN_DIR|TLOG",
                        help=f"a run folder ({CONFIG_FILE}, {SNAPSHOTS_FILE}, {TICKS_FILE}) or a .tlog file")
    parser.add_argument("--config", type=Path, metavar="FILE",
                        help=f"config to replay with (default: the {CONFIG_FILE} of the run folder or beside the tlog)")
    parser.add_argument("--out", type=Path, metavar="DIR",
                        help=f"where {REPLAY_FILE} and the plots go (default: the run folder or the tlog's folder)")
    parser.add_argument("--no-plots", action="store_true", help="do not redraw the plots (ticks.csv is then not needed)")


def run(args: argparse.Namespace) -> int:
    try:
        return _run(args)
    except ReplayInputError as error:
        print(f"safeland replay: {error}", file=sys.stderr)
        return 2


def _run(args: argparse.Namespace) -> int:
    source: Path = args.source
    if source.is_dir():
        config = load_config(args.config or _required(source / CONFIG_FILE, "the run's config; or give --config"))
        report = replay_run(source, config, args.out, plots=not args.no_plots)
        out = args.out or source
        print(f"safeland replay: {report['ticks']} ticks, max setpoint diff {_diff_text(report['max_setpoint_diff'])}"
              f" m/s, {report['status_mismatches']} status mismatches -> {out / REPLAY_FILE}")
        return 0
    if source.is_file():
        config = load_config(args.config or _required(source.parent / CONFIG_FILE, "the config; or give --config"))
        out = args.out or source.parent
        out.mkdir(parents=True, exist_ok=True)
        report = {"source": "tlog", **tlog_report(rebuild_from_tlog(source, config), source)}
        _write_json(out / REPLAY_FILE, report)
        setpoints = ", ".join(f"UAV {u}: {v['setpoints']}" for u, v in report["uavs"].items())
        print(f"safeland replay: tlog only, setpoints {setpoints}; UGV source {report['ugv_source']} -> {out / REPLAY_FILE}")
        return 0
    raise ReplayInputError(f"{source}: no such run folder or tlog file")


def _diff_text(diff: float | None) -> str:
    return "-" if diff is None else f"{diff:.3g}"
