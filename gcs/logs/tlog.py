"""MAVLink telemetry logs (``.tlog``) in the format MAVProxy, MAVExplorer and QGroundControl read.

A tlog is a plain sequence of records, each an 8-byte big-endian unsigned integer, the
Unix time in microseconds at which the packet was sent or received, followed by the raw
MAVLink packet bytes (``msg.get_msgbuf()``, MAVLink 1 or 2, signed or not). There is no file
header, so a file that was appended to across several runs is still one valid tlog.

:class:`TlogWriter` appends whole records through a :class:`~gcs.logs.batched.BatchedFile`:
one unbuffered ``write`` each by default, in batches with ``max_delay_s`` (the live supervisor
flushes once per tick). A ``kill -9`` loses at most the records not yet written, and a torn
record can only be the last one of a run.
:func:`read_tlog` reads every complete record back, skipping (and counting) what pymavlink
cannot decode. It finds records by their shape (a plausible stamp, a MAVLink marker, a frame
that decodes with its checksum), so a file that starts in the middle of a record, holds garbage,
or was appended to after a torn record loses only the bytes that are not whole records: it
resynchronises on the next record.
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

from gcs.links.base import px4_mode_name
from gcs.logs.batched import BatchedFile

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402  (MAVLINK20 must be set before the import)

logger = logging.getLogger(__name__)

MavlinkMessage = mavutil.mavlink.MAVLink_message
"""A decoded message of pymavlink's current dialect (fields as attributes)."""
MAV_AUTOPILOT_PX4 = 12


def mode_name(heartbeat: MavlinkMessage) -> str:
    """The flight mode of a HEARTBEAT: PX4's names for PX4 (``OFFBOARD``, ``AUTO.LAND``), pymavlink's otherwise."""
    if heartbeat.autopilot == MAV_AUTOPILOT_PX4:
        return px4_mode_name(heartbeat.custom_mode)
    return mavutil.mode_string_v10(heartbeat)


def enum_name(enum: str, value: int) -> str:
    """The name of ``value`` in the MAVLink enum ``enum`` without its prefix (``enum_name("MAV_TYPE", 2)``
    is ``"QUADROTOR"``); the number as text when the dialect does not know it."""
    entry = mavutil.mavlink.enums.get(enum, {}).get(value)
    return entry.name.removeprefix(enum + "_") if entry is not None else str(value)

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

    ``msg`` is a pymavlink message (``msg.get_type()``, ``msg.get_srcSystem()``, its fields as
    attributes); ``unix_time_s`` is the record's stamp, s since the Unix epoch (MAVProxy keeps
    its link number in the stamp's two lowest bits: 3 us at most). Counted by kind in
    ``skipped`` when given, and not yielded:

    - ``UNKNOWN_<id>``: whole frames of messages missing from pymavlink's dialect (such as the
      8, 380, 410 and 411 that genuine PX4 sends); such a frame counts as a record only when a
      record or the end of the file follows it, since its checksum cannot be checked;
    - ``BAD_DATA``: each run of bytes that is not a record (garbage, a record torn inside the
      file, the tail of a record the file starts in), skipped to the next record;
    - ``TORN_RECORD``: a last record cut short by the end of the file.

    Raises
    ------
    FileNotFoundError : when ``path`` is not a file (raised at the call, not at the first item).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such tlog file")
    return _messages(path, Counter() if skipped is None else skipped)


PLAUSIBLE_STAMP_US = (946_684_800 * 10**6, 4_102_444_800 * 10**6)
"""Record stamps from 2000-01-01 to 2100-01-01 (us since the Unix epoch); anything else is not a record."""
READ_CHUNK = 1 << 20
_V1_MARKER, _V2_MARKER = 0xFE, 0xFD
_V1_FIXED, _V2_FIXED = 6 + 2, 10 + 2  # header + checksum bytes
_SIGNATURE = 13
_SIGNED_FLAG = 0x01


class _Records:
    """A tlog file read in chunks, with the byte position of the next record to try."""

    def __init__(self, handle):
        self._handle = handle
        self.buffer = bytearray()
        self.pos = 0
        self._eof = False

    def have(self, n: int) -> bool:
        """Whether ``n`` bytes from :attr:`pos` are there (reading more as needed)."""
        while len(self.buffer) - self.pos < n and not self._eof:
            if self.pos > READ_CHUNK:
                del self.buffer[: self.pos]
                self.pos = 0
            chunk = self._handle.read(READ_CHUNK)
            self._eof = not chunk
            self.buffer += chunk
        return len(self.buffer) - self.pos >= n

    def starts_record(self, offset: int) -> bool:
        """A plausible record begins ``offset`` bytes after :attr:`pos` (a stamp, then a marker)."""
        if not self.have(offset + _STAMP.size + 1):
            return False
        stamp = _STAMP.unpack_from(self.buffer, self.pos + offset)[0]
        marker = self.buffer[self.pos + offset + _STAMP.size]
        return PLAUSIBLE_STAMP_US[0] <= stamp <= PLAUSIBLE_STAMP_US[1] and marker in _MAVLINK_MARKERS

    def frame_length(self) -> int | None:
        """The length of the frame after the stamp at :attr:`pos`, from its header (None: too short)."""
        start = self.pos + _STAMP.size
        if not self.have(_STAMP.size + 3):
            return None
        payload = self.buffer[start + 1]
        if self.buffer[start] == _V1_MARKER:
            return _V1_FIXED + payload
        return _V2_FIXED + payload + (_SIGNATURE if self.buffer[start + 2] & _SIGNED_FLAG else 0)


def _messages(path: Path, skipped: Counter) -> Iterator[tuple[float, MavlinkMessage]]:
    mav = mavutil.mavlink.MAVLink(None)
    in_garbage = False
    with open(path, "rb") as handle:
        records = _Records(handle)
        while records.have(1):
            message = _record_at(records, mav)
            if message is None:
                if _ends_inside_a_record(records):
                    if not in_garbage:  # garbage up to the end was counted where it began
                        skipped["TORN_RECORD"] += 1
                    break
                if not in_garbage:
                    skipped["BAD_DATA"] += 1
                in_garbage = True
                records.pos += 1
                continue
            in_garbage = False
            stamp_us, msg, length = message
            records.pos += _STAMP.size + length
            kind = msg.get_type()
            if kind.startswith("UNKNOWN_"):
                skipped[kind] += 1
                continue
            msg._timestamp = stamp_us * 1e-6
            yield msg._timestamp, msg
    if skipped:
        logger.info("%s: skipped %s", path, dict(skipped))


def _ends_inside_a_record(records: _Records) -> bool:
    """The file ends before the record that starts at ``records.pos`` does (or within a stamp)."""
    if not records.have(_STAMP.size + 1):
        return True
    if not records.starts_record(0):
        return False
    length = records.frame_length()
    return length is None or not records.have(_STAMP.size + length)


def _record_at(records: _Records, mav) -> tuple[int, MavlinkMessage, int] | None:
    """``(stamp in us, message, frame length)`` of the whole record at ``records.pos``, or None.

    A known message must pass its checksum; an unknown one (no checksum to check) counts only when
    the next record, or the end of the file, follows it exactly.
    """
    if not records.starts_record(0):
        return None
    length = records.frame_length()
    if length is None or not records.have(_STAMP.size + length):
        return None
    start = records.pos + _STAMP.size
    try:
        msg = mav.decode(bytearray(records.buffer[start:start + length]))
    except (mavutil.mavlink.MAVError, struct.error):
        return None
    if msg.get_type().startswith("UNKNOWN_"):
        follows = _STAMP.size + length
        if records.have(follows + 1) and not records.starts_record(follows):
            return None
    return _STAMP.unpack_from(records.buffer, records.pos)[0], msg, length
