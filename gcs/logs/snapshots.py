"""The snapshot log ``snapshots.jsonl``: exactly what the law saw, and what was sent.

One JSON object per line, appended as the run goes (each line written at once, or in batches:
:mod:`gcs.logs.batched`). The first line is the
header ``{"schema": "safeland/snapshots", "version": 1, "uav_ids": [...]}`` (config ids, in
the order of the array rows). Every further line is one control tick::

    {"t": ..., "position": [[x, y, z], ...], "velocity": ..., "pad_position": ...,
     "pad_velocity": ..., "pad_acceleration": ..., "radius": [...], "controlled": [...],
     "landing": [...], "target_position": ..., "target_velocity": ..., "touchdown": [...],
     "command": {"velocity": [[ux, uy, uz], ...], "status": ["ok", ...]},
     "position_uncertainty_m": [...]}

The top-level keys are the fields of :class:`~gcs.control.snapshot.Snapshot` (world ENU, m,
m/s, m/s^2, s since controller switch-on; booleans as JSON booleans); ``command`` holds the
velocity setpoints the supervisor sent (world ENU, m/s) and the filter's per-UAV status names;
``position_uncertainty_m`` (when the writer knows it) how far each UAV may truly be from its
estimate (m, already inside ``radius``).
Floats are written by ``json`` with ``repr``, which reads back to the identical double, so a
replay feeds the law bit-identical inputs. A non-finite number (which the law answers by
braking) is written as ``NaN``/``Infinity``, which Python's ``json`` reads back.
"""
from __future__ import annotations

import json
import logging
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
import numpy as np

from gcs.control.snapshot import Snapshot
from gcs.logs.batched import BatchedFile

logger = logging.getLogger(__name__)

SCHEMA = "safeland/snapshots"
VERSION = 1

VECTOR_FIELDS: tuple[str, ...] = ("position", "velocity", "pad_position", "pad_velocity", "pad_acceleration",
                                  "target_position", "target_velocity")
"""Snapshot fields of shape (N, 3), floats."""
FLAG_FIELDS: tuple[str, ...] = ("controlled", "landing", "touchdown")
"""Snapshot fields of shape (N,), booleans."""


@dataclass(frozen=True)
class SnapshotHeader:
    """The first line of a snapshot log: the UAV config ids, in array-row order."""

    uav_ids: list[int]
    version: int = VERSION


class SnapshotLog:
    """Appends one line per control tick to ``snapshots.jsonl``.

    Use it as a context manager: the file is closed on every exit path. The header is
    written when the file is opened.

    Parameters
    ----------
    path : the log file to create.
    uav_ids : the config ids of the UAVs, in the order of the snapshot's array rows.
    overwrite : replace an existing file (the default); ``False`` makes an existing file an
        error (:class:`FileExistsError`).
    max_delay_s : 0 (default): every line is written at once; otherwise in batches
        (:class:`~gcs.logs.batched.BatchedFile`), at the latest on :meth:`flush` or :meth:`close`.
    """

    def __init__(self, path: str | Path, uav_ids: Sequence[int], overwrite: bool = True, max_delay_s: float = 0.0):
        self.path = Path(path)
        self.uav_ids = [int(u) for u in uav_ids]
        self._out = BatchedFile(self.path, "wb" if overwrite else "xb", max_delay_s)
        self._out.append((json.dumps({"schema": SCHEMA, "version": VERSION, "uav_ids": self.uav_ids}) + "\n").encode())
        self._out.flush()
        self.ticks_written = 0
        logger.debug("snapshot log opened at %s", self.path)

    @property
    def closed(self) -> bool:
        return self._out.closed

    def write(self, snapshot: Snapshot, velocity: np.ndarray, statuses: Sequence[str],
              uncertainty: np.ndarray | None = None) -> None:
        """Append one tick: the snapshot the law saw and the command that was sent.

        Parameters
        ----------
        snapshot : the law's input at this tick (N UAVs, N = ``len(uav_ids)``).
        velocity : (N, 3) velocity setpoints sent, world ENU, m/s.
        statuses : (N,) the filter's status names for the tick.
        uncertainty : (N,) position uncertainty of each UAV (m), or None.

        Raises
        ------
        ValueError : on a shape mismatch or a closed log.
        """
        if self._out.closed:
            raise ValueError(f"{self.path}: write on a closed SnapshotLog")
        n = len(self.uav_ids)
        record: dict[str, object] = {"t": float(snapshot.t)}
        for name in VECTOR_FIELDS:
            record[name] = _checked(name, np.asarray(getattr(snapshot, name), dtype=float), (n, 3)).tolist()
        record["radius"] = _checked("radius", np.asarray(snapshot.radius, dtype=float), (n,)).tolist()
        for name in FLAG_FIELDS:
            record[name] = _checked(name, np.asarray(getattr(snapshot, name), dtype=bool), (n,)).tolist()
        sent = _checked("velocity setpoint", np.asarray(velocity, dtype=float), (n, 3))
        if len(statuses) != n:
            raise ValueError(f"statuses: expected {n} entries, got {len(statuses)}")
        record["command"] = {"velocity": sent.tolist(), "status": [str(s) for s in statuses]}
        if uncertainty is not None:
            record["position_uncertainty_m"] = _checked("uncertainty", np.asarray(uncertainty, dtype=float), (n,)).tolist()
        self._out.append((json.dumps(record) + "\n").encode())
        self.ticks_written += 1

    def flush(self) -> None:
        """Write every waiting line."""
        self._out.flush()

    def close(self) -> None:
        """Write what waits and close the file (idempotent)."""
        if not self._out.closed:
            self._out.close()
            logger.debug("snapshot log %s closed after %d ticks", self.path, self.ticks_written)

    def __enter__(self) -> "SnapshotLog":
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 traceback: TracebackType | None) -> None:
        self.close()


def _checked(name: str, array: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    if array.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {array.shape}")
    return array


def read_snapshot_header(path: str | Path) -> SnapshotHeader:
    """The header of a snapshot log.

    Raises
    ------
    ValueError : when the first line is not a ``safeland/snapshots`` version 1 header.
    """
    path = Path(path)
    with open(path, encoding="utf-8") as handle:
        return _parse_header(path, handle.readline())


def _parse_header(path: Path, line: str) -> SnapshotHeader:
    try:
        header = json.loads(line)
    except json.JSONDecodeError:
        header = None
    if not isinstance(header, dict) or header.get("schema") != SCHEMA:
        raise ValueError(f"{path}:1: not a {SCHEMA} header: {line[:80]!r}")
    if header.get("version") != VERSION:
        raise ValueError(f"{path}:1: version {header.get('version')!r}, this reader knows {VERSION}")
    ids = header.get("uav_ids")
    if not isinstance(ids, list) or not all(isinstance(u, int) for u in ids):
        raise ValueError(f"{path}:1: uav_ids must be a list of integers, got {ids!r}")
    return SnapshotHeader(uav_ids=ids, version=VERSION)


def read_snapshots(path: str | Path) -> Iterator[tuple[Snapshot, np.ndarray, list[str]]]:
    """Every logged tick as ``(snapshot, velocity_sent (N, 3) m/s ENU, status names)``.

    A last line without its line break (the tick being written when the process died) is
    skipped with a warning when it does not parse.

    Raises
    ------
    ValueError : on a bad header, or a complete line that is malformed (names the line).
    """
    path = Path(path)
    with open(path, encoding="utf-8") as handle:
        n = len(_parse_header(path, handle.readline()).uav_ids)
        for number, line in enumerate(handle, start=2):
            torn = not line.endswith("\n")
            try:
                yield _parse_tick(line, n)
            except (ValueError, KeyError, TypeError) as error:
                if torn:
                    logger.warning("%s:%d: torn last line skipped (%d characters)", path, number, len(line))
                    return
                raise ValueError(f"{path}:{number}: {error}") from None


def _parse_tick(line: str, n: int) -> tuple[Snapshot, np.ndarray, list[str]]:
    record = json.loads(line)
    fields: dict[str, object] = {"t": float(record["t"])}
    for name in VECTOR_FIELDS:
        fields[name] = _checked(name, np.array(record[name], dtype=float), (n, 3))
    fields["radius"] = _checked("radius", np.array(record["radius"], dtype=float), (n,))
    for name in FLAG_FIELDS:
        fields[name] = _checked(name, np.array(record[name], dtype=bool), (n,))
    command = record["command"]
    velocity = _checked("command.velocity", np.array(command["velocity"], dtype=float), (n, 3))
    statuses = [str(s) for s in command["status"]]
    if len(statuses) != n:
        raise ValueError(f"command.status: expected {n} entries, got {len(statuses)}")
    return Snapshot(**fields), velocity, statuses
