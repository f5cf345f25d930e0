"""The run folder of a live supervision: everything needed to review and replay a flight.

Files (each appended and flushed as it is written, all closed on every exit path):

- ``config.yaml``: the exact config the supervisor ran with;
- ``flight.tlog``: every MAVLink message sent and received (MAVProxy's tlog format);
- ``ugv_states.jsonl``: every UGV state received (arrival time on the supervisor clock);
- ``snapshots.jsonl``: what the law saw at each tick and the setpoints sent (exact floats);
- ``ticks.csv``: the same columns as ``safeland simulate``;
- ``events.jsonl``: every mission transition with its reason;
- ``summary.json`` (at close) and the plots.
"""
from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np

from gcs.config import Config, dump_config
from gcs.control.snapshot import Command, Snapshot
from gcs.logs.snapshots import SnapshotLog
from gcs.logs.ticks import TicksWriter, read_ticks
from gcs.logs.tlog import TlogWriter
from gcs.report.plots import plot_run
from gcs.report.summary import summarize, write_summary

log = logging.getLogger(__name__)


class JsonLines:
    """An append-only JSON-lines file, flushed per line."""

    def __init__(self, path: Path):
        self._file = open(path, "w", encoding="utf-8")

    def write(self, record: dict) -> None:
        if not self._file.closed:
            self._file.write(json.dumps(record, separators=(",", ":")) + "\n")
            self._file.flush()

    def close(self) -> None:
        self._file.close()


class RunRecorder:
    """Writes one supervision's run folder (see the module docstring)."""

    def __init__(self, run_dir: Path, config: Config):
        run_dir.mkdir(parents=True, exist_ok=True)
        self.run_dir = run_dir
        self.config = config
        self.uav_ids = [u.id for u in config.uavs]
        (run_dir / "config.yaml").write_text(dump_config(config))
        self.tlog = TlogWriter(run_dir / "flight.tlog")
        self.ugv_states = JsonLines(run_dir / "ugv_states.jsonl")
        self.events = JsonLines(run_dir / "events.jsonl")
        self._snapshots = SnapshotLog(run_dir / "snapshots.jsonl", self.uav_ids, overwrite=False)
        self._ticks = TicksWriter(run_dir / "ticks.csv", overwrite=False)
        self._closed = False

    def tick(self, snapshot: Snapshot, command: Command, sent: np.ndarray) -> None:
        statuses = command.status_names()
        self._snapshots.write(snapshot, sent, statuses)
        self._ticks.write_tick(snapshot.t, self.uav_ids, snapshot.position, snapshot.velocity, snapshot.pad_position,
                               snapshot.pad_velocity, command.nominal, sent, command.h_landing, statuses)

    def event(self, now: float, uav_id: int, before: str, after: str, reason: str) -> None:
        self.events.write({"time": now, "uav": uav_id, "from": before, "to": after, "reason": reason})

    def close(self, touchdowns: dict[int, tuple[float, float] | None], min_separation_m: float, qp_stats: dict,
              plots: bool = True) -> dict | None:
        """Close every file, then write summary.json (and the plots) from ticks.csv; idempotent."""
        if self._closed:
            return None
        self._closed = True
        for part in (self._snapshots, self._ticks, self.tlog, self.ugv_states, self.events):
            try:
                part.close()
            except OSError as error:
                log.error("closing %s: %s", part, error)
        table = read_ticks(self.run_dir / "ticks.csv")
        if len(table) == 0:
            return None
        summary = summarize(table, self.config, touchdowns, min_separation_m=min_separation_m, qp_stats=qp_stats)
        write_summary(self.run_dir / "summary.json", summary)
        if plots:
            plot_run(table, self.config, summary, self.run_dir)
        return summary
