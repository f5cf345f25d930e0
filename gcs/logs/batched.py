"""An append-only log file that takes whole records and writes them in batches.

Every log of a run (``flight.tlog``, ``ticks.csv``, ``snapshots.jsonl``, the JSON-lines files)
writes through a :class:`BatchedFile`. With ``max_delay_s = 0`` every record is written at once
(one ``write(2)`` each, the default); with ``max_delay_s > 0`` records wait in memory and go to
disk together, in one ``write(2)``, on :meth:`BatchedFile.flush`, on :meth:`BatchedFile.close`,
and at the first record appended more than ``max_delay_s`` after the oldest waiting one. The
live supervisor flushes every log once per control tick, after the setpoints have gone out
(:meth:`gcs.supervisor.recorder.RunRecorder.flush`): a ``kill -9`` loses at most the records
of the tick in progress, and what is on disk is whole records (a ``write(2)`` cut short by the
kill can leave one torn record at the end, which every reader tolerates).
"""
from __future__ import annotations

import threading
import time
from pathlib import Path


class BatchedFile:
    """Appends byte records to ``path`` (opened with ``mode``: ``"ab"``, ``"wb"`` or ``"xb"``), thread-safely.

    Parameters
    ----------
    path : the file.
    mode : how to open it (binary; ``"xb"`` refuses an existing file).
    max_delay_s : how long a record may wait in memory, s (0: written at once).
    """

    def __init__(self, path: str | Path, mode: str, max_delay_s: float = 0.0):
        self.path = Path(path)
        self.max_delay_s = max_delay_s
        self._file = open(self.path, mode, buffering=0)
        self._lock = threading.Lock()
        self._batch: list[bytes] = []
        self._oldest = 0.0
        self.records = 0

    @property
    def closed(self) -> bool:
        return self._file.closed

    def append(self, record: bytes) -> None:
        """Add one whole record (written now, or with its batch; see the module docstring).

        Raises
        ------
        ValueError : on a closed file.
        """
        with self._lock:
            if self._file.closed:
                raise ValueError(f"{self.path}: write on a closed file")
            now = time.monotonic()
            if not self._batch:
                self._oldest = now
            self._batch.append(record)
            self.records += 1
            if now - self._oldest >= self.max_delay_s:
                self._write()

    def flush(self) -> None:
        """Write every waiting record (one ``write(2)``); nothing to do on a closed file."""
        with self._lock:
            if not self._file.closed:
                self._write()

    def close(self) -> None:
        """Write what waits and close (idempotent)."""
        with self._lock:
            if self._file.closed:
                return
            try:
                self._write()
            finally:
                self._file.close()

    def _write(self) -> None:
        if not self._batch:
            return
        data = memoryview(b"".join(self._batch))
        self._batch.clear()
        while data:
            data = data[self._file.write(data):]
