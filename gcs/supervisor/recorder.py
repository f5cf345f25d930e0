"""The run folder of a live supervision: everything needed to review and replay a flight.

Files (each appended as it is written, all closed on every exit path):

- ``config.yaml``: the exact config the supervisor ran with;
- ``flight.tlog``: every MAVLink message sent and received (MAVProxy's tlog format);
- ``ugv_states.jsonl``: every UGV state received (arrival time on the supervisor clock);
- ``snapshots.jsonl``: what the law saw at each tick and the setpoints sent (exact floats);
- ``ticks.csv``: the same columns as ``safeland simulate``;
- ``events.jsonl``: every mission transition with its reason;
- ``summary.json`` (at close) and the plots.

Every file is a :class:`~gcs.logs.batched.BatchedFile` holding its records for at most
:data:`MAX_DELAY_S`; the supervisor calls :meth:`RunRecorder.flush` at the end of every tick,
after the setpoints are out, so each tick costs one ``write(2)`` per file and a ``kill -9``
loses at most the tick in progress.
"""
from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np

from gcs.config import Config, dump_config
from gcs.control.snapshot import Command, Snapshot
from gcs.logs.batched import BatchedFile
from gcs.logs.snapshots import SnapshotLog
from gcs.logs.ticks import TicksWriter, read_ticks
from gcs.logs.tlog import TlogWriter
from gcs.report.plots import plot_run
from gcs.report.summary import summarize, write_summary

log = logging.getLogger(__name__)

MAX_DELAY_S = 0.5
"""The longest a record waits in memory before it is written, s (the supervisor flushes every tick)."""


class JsonLines:
    """An append-only JSON-lines file; records written after :meth:`close` are ignored.

    :meth:`write` only keeps the record: it is serialized at the next :meth:`flush` or
    :meth:`close`, which the supervisor calls once a tick after its setpoints, so a record
    written on the latency path (a UGV state taken in by the tick's poll) costs it nothing
    but an append. A record must not be changed after it is written.
    """

    def __init__(self, path: Path, max_delay_s: float = 0.0):
        self._out = BatchedFile(path, "wb", max_delay_s)
        self._unserialized: list[dict] = []

    def write(self, record: dict) -> None:
        if not self._out.closed:
            self._unserialized.append(record)

    def _serialize(self) -> None:
        records, self._unserialized = self._unserialized, []
        if records and not self._out.closed:
            self._out.append("".join(json.dumps(r, separators=(",", ":")) + "\n" for r in records).encode())

    def flush(self) -> None:
        self._serialize()
        self._out.flush()

    def close(self) -> None:
        self._serialize()
        self._out.close()


class RunRecorder:
    """Writes one supervision's run folder (see the module docstring)."""

    def __init__(self, run_dir: Path, config: Config):
        run_dir.mkdir(parents=True, exist_ok=True)
        self.run_dir = run_dir
        self.config = config
        self.uav_ids = [u.id for u in config.uavs]
        (run_dir / "config.yaml").write_text(dump_config(config))
        self.tlog = TlogWriter(run_dir / "flight.tlog", MAX_DELAY_S)
        self.ugv_states = JsonLines(run_dir / "ugv_states.jsonl", MAX_DELAY_S)
        self.events = JsonLines(run_dir / "events.jsonl", MAX_DELAY_S)
        self._snapshots = SnapshotLog(run_dir / "snapshots.jsonl", self.uav_ids, overwrite=False,
                                      max_delay_s=MAX_DELAY_S)
        self._ticks = TicksWriter(run_dir / "ticks.csv", overwrite=False, max_delay_s=MAX_DELAY_S)
        self._parts = (self._snapshots, self._ticks, self.tlog, self.ugv_states, self.events)
        self._closed = False

    def tick(self, snapshot: Snapshot, command: Command, sent: np.ndarray, uncertainty: np.ndarray | None = None) -> None:
        """One control tick: the snapshot, the command, the setpoints ``sent`` (N, 3) and each UAV's
        position uncertainty (m)."""
        statuses = command.status_names()
        self._snapshots.write(snapshot, sent, statuses, uncertainty)
        self._ticks.write_tick(snapshot.t, self.uav_ids, snapshot.position, snapshot.velocity, snapshot.pad_position,
                               snapshot.pad_velocity, command.nominal, sent, command.h_landing, statuses)

    def flush(self) -> None:
        """Write everything waiting in every file (one ``write(2)`` each)."""
        for part in self._parts:
            try:
                part.flush()
            except OSError as error:
                log.error("writing %s: %s", part, error)

    def event(self, now: float, uav_id: int, before: str, after: str, reason: str) -> None:
        self.events.write({"time": now, "uav": uav_id, "from": before, "to": after, "reason": reason})

    def close(self, touchdowns: dict[int, tuple[float, float] | None], min_separation_m: float, qp_stats: dict,
              inputs: dict | None = None, plots: bool = True) -> dict | None:
        """Close every file, then write summary.json (and the plots) from ticks.csv; idempotent."""
        if self._closed:
            return None
        self._closed = True
        for part in self._parts:
            try:
                part.close()
            except OSError as error:
                log.error("closing %s: %s", part, error)
        table = read_ticks(self.run_dir / "ticks.csv")
        if len(table) == 0:
            return None
        summary = summarize(table, self.config, touchdowns, min_separation_m=min_separation_m, qp_stats=qp_stats,
                            inputs=inputs)
        write_summary(self.run_dir / "summary.json", summary)
        if plots:
            plot_run(table, self.config, summary, self.run_dir)
        return summary
