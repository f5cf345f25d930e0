"""The per-tick control log ``ticks.csv``: what the law saw and what it commanded.

One row per UAV per control tick, appended as the run goes (each tick written at once, or in
batches: :mod:`gcs.logs.batched`), with the header
:data:`HEADER`. Frames and units: world ENU (x east, y north, z up), metres, metres per
second, seconds.

Columns
-------
t : s since controller switch-on.
uav : the UAV's config id (numbered from 1).
x, y, z / vx, vy, vz : the UAV's position (m) and velocity (m/s).
xd, yd, zd / vxd, vyd, vzd : the landing spot of the UAV's own target UGV (pad centre, top
    surface, m) and that UGV's velocity (m/s) at the tick.
ux_nom, uy_nom, uz_nom : the nominal command ``u'`` (m/s).
ux, uy, uz : the filtered (safe) velocity command (m/s).
h_l : the UAV's landing barrier value (m).
status : the filter's status for the UAV (``ok``, ``landing_relaxed``, ``collisions_relaxed``, ``braking``,
    ``idle``).

Floats are written with ``repr`` (the shortest string that reads back to the same double), so
:func:`read_ticks` returns bit-identical numbers and a replay can be compared at 1e-12.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Sequence

import numpy as np

from gcs.logs.batched import BatchedFile

logger = logging.getLogger(__name__)

COLUMNS: tuple[str, ...] = (
    "t", "uav", "x", "y", "z", "vx", "vy", "vz", "xd", "yd", "zd", "vxd", "vyd", "vzd",
    "ux_nom", "uy_nom", "uz_nom", "ux", "uy", "uz", "h_l", "status",
)
HEADER = ",".join(COLUMNS)

_VECTOR_GROUPS: tuple[tuple[str, tuple[str, str, str]], ...] = (
    ("position", ("x", "y", "z")),
    ("velocity", ("vx", "vy", "vz")),
    ("pad_position", ("xd", "yd", "zd")),
    ("pad_velocity", ("vxd", "vyd", "vzd")),
    ("nominal", ("ux_nom", "uy_nom", "uz_nom")),
    ("command", ("ux", "uy", "uz")),
)
_FLOAT_COLUMNS = COLUMNS[2:-1]


class TicksWriter:
    """Appends tick rows to ``ticks.csv``, each tick's rows as one record.

    Use it as a context manager: the file is closed on every exit path (normal end,
    ``KeyboardInterrupt``, exception). The header is written when the file is opened.

    Parameters
    ----------
    path : the CSV file to create.
    overwrite : replace an existing file (the default, for a run folder that is reused).
        ``False`` makes an existing file an error (:class:`FileExistsError`), for logs that must
        never replace an earlier one (a flight).
    max_delay_s : 0 (default): every tick is written at once; otherwise in batches
        (:class:`~gcs.logs.batched.BatchedFile`), at the latest on :meth:`flush` or :meth:`close`.
    """

    def __init__(self, path: str | Path, overwrite: bool = True, max_delay_s: float = 0.0):
        self.path = Path(path)
        self._out = BatchedFile(self.path, "wb" if overwrite else "xb", max_delay_s)
        self._out.append((HEADER + "\n").encode())
        self._out.flush()
        self._statuses_seen: set[str] = set()
        self.rows_written = 0
        logger.debug("ticks log opened at %s", self.path)

    @property
    def closed(self) -> bool:
        return self._out.closed

    def write_tick(
        self,
        t: float,
        uav_ids: Sequence[int],
        position: np.ndarray,
        velocity: np.ndarray,
        pad_position: np.ndarray,
        pad_velocity: np.ndarray,
        nominal: np.ndarray,
        command: np.ndarray,
        h_landing: np.ndarray,
        status: Sequence[str],
    ) -> None:
        """Append the N rows of one tick.

        Parameters
        ----------
        t : s since controller switch-on.
        uav_ids : (N,) config ids of the UAVs, in the order of the array rows.
        position, velocity : (N, 3) UAV position (m) and velocity (m/s), world ENU.
        pad_position, pad_velocity : (N, 3) landing spot of each UAV's target UGV (m) and that
            UGV's velocity (m/s), world ENU.
        nominal, command : (N, 3) nominal and filtered velocity commands (m/s), world ENU.
        h_landing : (N,) landing barrier values (m).
        status : (N,) status names; must not contain commas, quotes or line breaks.

        Raises
        ------
        ValueError : on a shape mismatch, a bad status string, or a closed writer.
        """
        if self._out.closed:
            raise ValueError(f"{self.path}: write_tick on a closed TicksWriter")
        n = len(uav_ids)
        vectors = [np.asarray(a, dtype=float) for a in (position, velocity, pad_position, pad_velocity, nominal, command)]
        for (name, _), array in zip(_VECTOR_GROUPS, vectors):
            if array.shape != (n, 3):
                raise ValueError(f"{name}: expected shape ({n}, 3), got {array.shape}")
        h = np.asarray(h_landing, dtype=float)
        if h.shape != (n,):
            raise ValueError(f"h_landing: expected shape ({n},), got {h.shape}")
        if len(status) != n:
            raise ValueError(f"status: expected {n} entries, got {len(status)}")
        for name in status:
            if name not in self._statuses_seen:
                if not name or any(c in name for c in ',"\r\n'):
                    raise ValueError(f"status: {name!r} is empty or contains a comma, quote or line break")
                self._statuses_seen.add(name)
        values = np.column_stack(vectors + [h]).tolist()
        prefix = repr(float(t))
        rows = "".join([
            f"{prefix},{int(uav)},{','.join(map(repr, row))},{name}\n"
            for uav, row, name in zip(uav_ids, values, status)
        ])
        self._out.append(rows.encode())
        self.rows_written += n

    def flush(self) -> None:
        """Write every waiting tick."""
        self._out.flush()

    def close(self) -> None:
        """Write what waits and close the file (idempotent)."""
        if not self._out.closed:
            self._out.close()
            logger.debug("ticks log %s closed after %d rows", self.path, self.rows_written)

    def __enter__(self) -> "TicksWriter":
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 traceback: TracebackType | None) -> None:
        self.close()


@dataclass(frozen=True)
class PerUavTicks:
    """A ticks table reshaped to ticks x UAVs (T ticks, N UAVs, UAVs in the log's order).

    Attributes
    ----------
    t : (T,) s since controller switch-on.
    uav_ids : (N,) config ids.
    position, velocity, pad_position, pad_velocity, nominal, command : (T, N, 3), world ENU,
        m or m/s as in :class:`TicksTable`.
    h_landing : (T, N) landing barrier values, m.
    status : (T, N) status names.
    """

    t: np.ndarray
    uav_ids: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    pad_position: np.ndarray
    pad_velocity: np.ndarray
    nominal: np.ndarray
    command: np.ndarray
    h_landing: np.ndarray
    status: np.ndarray


@dataclass(frozen=True)
class TicksTable:
    """The rows of a ``ticks.csv`` as numpy arrays (R rows).

    Attributes
    ----------
    t : (R,) s since controller switch-on.
    uav : (R,) int config ids.
    position, velocity : (R, 3) UAV position (m) and velocity (m/s), world ENU.
    pad_position, pad_velocity : (R, 3) the UAV's pad (m) and its UGV's velocity (m/s).
    nominal, command : (R, 3) nominal and filtered commands (m/s).
    h_landing : (R,) landing barrier values (m).
    status : (R,) status names.
    """

    t: np.ndarray
    uav: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    pad_position: np.ndarray
    pad_velocity: np.ndarray
    nominal: np.ndarray
    command: np.ndarray
    h_landing: np.ndarray
    status: np.ndarray

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def column(self, name: str) -> np.ndarray:
        """One CSV column by its header name, (R,)."""
        if name == "h_l":
            return self.h_landing
        if name in ("t", "uav", "status"):
            return getattr(self, name)
        for group, names in _VECTOR_GROUPS:
            if name in names:
                return getattr(self, group)[:, names.index(name)]
        raise KeyError(f"no column {name!r} (columns: {HEADER})")

    def per_uav(self) -> PerUavTicks:
        """The table reshaped to (T, N, ...), one tick per row block.

        Raises
        ------
        ValueError : when the ticks do not all list the same UAVs in the same order.
        """
        rows = len(self)
        if rows == 0:
            return PerUavTicks(np.zeros(0), np.zeros(0, dtype=int), *(np.zeros((0, 0, 3)),) * 6,
                               np.zeros((0, 0)), np.zeros((0, 0), dtype=self.status.dtype))
        ids = _first_tick_ids(self.uav)
        n = ids.shape[0]
        if rows % n != 0:
            raise ValueError(f"{rows} rows are not whole ticks of {n} UAVs")
        ticks = rows // n
        uav = self.uav.reshape(ticks, n)
        t = self.t.reshape(ticks, n)
        if not (uav == ids).all() or not (t == t[:, :1]).all():
            raise ValueError(f"the ticks do not all hold UAVs {ids.tolist()} in that order")
        return PerUavTicks(
            t=t[:, 0].copy(),
            uav_ids=ids,
            **{group: getattr(self, group).reshape(ticks, n, 3) for group, _ in _VECTOR_GROUPS},
            h_landing=self.h_landing.reshape(ticks, n),
            status=self.status.reshape(ticks, n),
        )


def _first_tick_ids(uav: np.ndarray) -> np.ndarray:
    """The UAV ids of the first tick: the rows before the first id repeats."""
    seen: list[int] = []
    for uid in uav.tolist():
        if uid in seen:
            break
        seen.append(uid)
    return np.array(seen, dtype=int)


def read_ticks(path: str | Path) -> TicksTable:
    """Read a ``ticks.csv`` written by :class:`TicksWriter`.

    Raises
    ------
    ValueError : when the header is not :data:`HEADER` or a row is malformed (names the line).
    """
    path = Path(path)
    with open(path, newline="", encoding="utf-8") as handle:
        header = handle.readline().rstrip("\r\n")
        if header != HEADER:
            raise ValueError(f"{path}: header is {header!r}, expected {HEADER!r}")
        lines = handle.read().splitlines()
    width = len(COLUMNS)
    t = np.empty(len(lines))
    uav = np.empty(len(lines), dtype=int)
    floats = np.empty((len(lines), len(_FLOAT_COLUMNS)))
    status: list[str] = []
    for k, line in enumerate(lines):
        fields = line.split(",")
        if len(fields) != width:
            raise ValueError(f"{path}:{k + 2}: expected {width} fields, got {len(fields)}")
        try:
            t[k] = float(fields[0])
            uav[k] = int(fields[1])
            floats[k] = [float(v) for v in fields[2:-1]]
        except ValueError as error:
            raise ValueError(f"{path}:{k + 2}: {error}") from None
        status.append(fields[-1])
    groups = {group: floats[:, 3 * g: 3 * g + 3] for g, (group, _) in enumerate(_VECTOR_GROUPS)}
    return TicksTable(t=t, uav=uav, h_landing=floats[:, -1], status=np.array(status, dtype=str), **groups)
