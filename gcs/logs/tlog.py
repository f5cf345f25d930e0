"""MAVLink telemetry logs (``.tlog``) in the format MAVProxy, MAVExplorer and QGroundControl read.

A tlog is a plain sequence of records, each an 8-byte big-endian unsigned integer, the
Unix time in microseconds at which the packet was sent or received, followed by the raw
MAVLink packet bytes (``msg.get_msgbuf()``, MAVLink 1 or 2, signed or not). There is no file
header, so a file that was appended to across several runs is still one valid tlog.

:class:`TlogWriter` appends whole records through a :class:`~gcs.logs.batched.BatchedFile`:
one unbuffered ``write`` each by default, in batches with ``max_delay_s`` (the live supervisor
flushes once per tick). A ``kill -9`` loses at most the records not yet written, and a torn
record can only be the last one of a run.
:func:`read_tlog` reads every complete record back with pymavlink, skipping (and counting)
what pymavlink cannot decode. When a later run appends to a file that ends in a torn record,
the torn record's length swallows the start of the next one: the reader loses at most those two and
resynchronises on the record after.
"""
from __future__ import annotations

import logging
import math
import os
import struct
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from types import TracebackType

from gcs.logs.batched import BatchedFile

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402  (MAVLINK20 must be set before the import)

logger = logging.getLogger(__name__)

MavlinkMessage = mavutil.mavlink.MAVLink_message
"""A decoded message of pymavlink's current dialect (fields as attributes)."""

_STAMP = struct.Struct(">Q")
_MAVLINK_MARKERS = (0xFE, 0xFD)


class TlogWriter:
    """Appends MAVLink packets with their Unix time stamps to a tlog, thread-safely.

    Each record (stamp and packet together) is appended whole, so the link thread and the
    control loop can log into the same file and a record is either complete on disk or the
    last one. Use it as a context manager: the file is closed on every exit path.

    Parameters
    ----------
    path : the tlog file; created if missing, appended to otherwise.
    max_delay_s : 0 (default): every record is written at once; otherwise records are written
        in batches, on :meth:`flush`, on :meth:`close`, or when one has waited ``max_delay_s`` s.
    """

    def __init__(self, path: str | Path, max_delay_s: float = 0.0):
        self.path = Path(path)
        self._out = BatchedFile(self.path, "ab", max_delay_s)
        logger.debug("tlog opened at %s", self.path)

    @property
    def closed(self) -> bool:
        return self._out.closed

    @property
    def records_written(self) -> int:
        return self._out.records

    def write(self, msg_bytes: bytes, unix_time_s: float) -> None:
        """Append one record: ``msg_bytes`` (a whole MAVLink packet) stamped ``unix_time_s``.

        Parameters
        ----------
        msg_bytes : the packet as sent or received on the wire.
        unix_time_s : when it was sent or received, s since the Unix epoch (stored to 1 us).

        Raises
        ------
        ValueError : on an empty buffer, one that does not start with a MAVLink 1 or 2 marker,
            a negative time, or a closed writer.
        """
        packet = bytes(msg_bytes)  # the same object when it is bytes already
        if not packet or packet[0] not in _MAVLINK_MARKERS:
            raise ValueError(f"{self.path}: not a MAVLink packet (starts with {packet[:1]!r})")
        if not math.isfinite(unix_time_s) or unix_time_s < 0.0:
            raise ValueError(f"{self.path}: time stamp {unix_time_s!r} s is not a non-negative Unix time")
        if self._out.closed:
            raise ValueError(f"{self.path}: write on a closed TlogWriter")
        self._out.append(_STAMP.pack(int(round(unix_time_s * 1e6))) + packet)

    def flush(self) -> None:
        """Write every waiting record."""
        self._out.flush()

    def close(self) -> None:
        """Write what waits and close the file (idempotent)."""
        if not self._out.closed:
            self._out.close()
            logger.debug("tlog %s closed after %d records", self.path, self.records_written)

    def __enter__(self) -> "TlogWriter":
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 traceback: TracebackType | None) -> None:
        self.close()


def read_tlog(path: str | Path, skipped: Counter | None = None) -> Iterator[tuple[float, MavlinkMessage]]:
    """Every decodable message of a tlog, in file order, as ``(unix_time_s, msg)``.

    ``msg`` is a pymavlink message (``msg.get_type()``, ``msg.get_srcSystem()``,
    its fields as attributes); ``unix_time_s`` is the record's stamp, s since the Unix epoch.
    Messages pymavlink cannot decode (``UNKNOWN_<id>``: ids missing from its dialect, such as
    the 8, 380, 410 and 411 genuine PX4 sends) and garbage (``BAD_DATA``) are skipped and
    counted by type in ``skipped`` when given. A torn final record ends the iteration quietly.

    The file is read with pymavlink's sequential tlog reader ``mavutil.mavlogfile`` (what
    ``mavutil.mavlink_connection`` returns for a log opened with ``write``/``append``): the
    memory-mapped reader that ``mavlink_connection(path)`` picks otherwise (pymavlink 2.4.50)
    raises ``AttributeError`` while indexing a file whose last record is torn.

    Raises
    ------
    FileNotFoundError : when ``path`` is not a file (raised at the call, not at the first item).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such tlog file")
    return _messages(path, Counter() if skipped is None else skipped)


def _messages(path: Path, skipped: Counter) -> Iterator[tuple[float, MavlinkMessage]]:
    connection = mavutil.mavlogfile(str(path))
    try:
        while True:
            msg = connection.recv_match()
            if msg is None:
                return
            kind = msg.get_type()
            if kind == "BAD_DATA" or kind.startswith("UNKNOWN_"):
                skipped[kind] += 1
                continue
            yield float(msg._timestamp), msg
    finally:
        connection.close()
        if skipped:
            logger.info("%s: skipped %s", path, dict(skipped))
