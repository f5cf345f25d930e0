"""The audit of any MAVLink log (``.tlog``): who flew, where, in which mode, how close, what was commanded.

No SafeLand config is needed. The vehicles are the systems that send an autopilot's HEARTBEAT
(component 1, an autopilot other than MAV_AUTOPILOT_INVALID): ground stations, MAVProxy and
SafeLand itself are not vehicles. Per vehicle, from what it sent and what was sent to it:

- its trajectory: GLOBAL_POSITION_INT (``alt`` AMSL, never ``relative_alt``) in one world ENU
  frame about an origin: given, else the earliest HOME_POSITION in the log, else the first
  position. These are the vehicle's own estimates (PX4's EKF2), not the truth;
- its mode and arming state from its HEARTBEATs (PX4's mode names for PX4), and its landed
  state from EXTENDED_SYS_STATE;
- the SET_POSITION_TARGET_LOCAL_NED setpoints addressed to it (velocity ones in world ENU);
- its STATUSTEXTs and COMMAND_ACKs.

Between aircraft (every vehicle that is not a ground rover or a boat) the smallest centre
distance of every pair, when it happened and who, on a common time grid of
:data:`GRID_HZ`; a vehicle's position is unknown farther than :data:`MAX_GAP_S` from its
samples. Times are seconds since the log's first record.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pymap3d

from gcs.inputs import InputError
from gcs.links.base import ARMED_FLAG
from gcs.logs.tlog import MavlinkMessage, enum_name, mode_name, read_tlog

AUTOPILOT_COMPONENT = 1
MAV_AUTOPILOT_INVALID = 8
GROUND_TYPES = {10, 11}
"""MAV_TYPE_GROUND_ROVER, MAV_TYPE_SURFACE_BOAT: vehicles left out of the separations."""
MAV_FRAME_LOCAL_NED = 1
VELOCITY_IGNORE_BITS = 8 | 16 | 32
"""SET_POSITION_TARGET_LOCAL_NED type_mask bits that mark vx, vy, vz as ignored."""
GRID_HZ = 20.0
MAX_GAP_S = 1.0
LISTED_AT_MOST = 100
"""Mode changes, status texts and acknowledgements listed per vehicle in the report."""


@dataclass
class Track:
    """A vehicle's positions: ``t`` (K,) s since the log start, world ENU ``position`` (K, 3) m and
    ``velocity`` (K, 3) m/s."""

    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray

    def at(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Position and velocity (T, 3) interpolated at ``times``; NaN outside the track and farther
        than :data:`MAX_GAP_S` from its nearest sample."""
        known = _known(self.t, times)
        position = np.column_stack([np.interp(times, self.t, self.position[:, a]) for a in range(3)])
        velocity = np.column_stack([np.interp(times, self.t, self.velocity[:, a]) for a in range(3)])
        position[~known] = np.nan
        velocity[~known] = np.nan
        return position, velocity


def _known(samples: np.ndarray, times: np.ndarray) -> np.ndarray:
    """(T,) bool: ``times`` inside the samples' span with a sample within :data:`MAX_GAP_S`."""
    if samples.size == 0:
        return np.zeros(times.shape, dtype=bool)
    right = np.clip(np.searchsorted(samples, times), 0, samples.size - 1)
    left = np.clip(right - 1, 0, samples.size - 1)
    nearest = np.minimum(np.abs(samples[right] - times), np.abs(samples[left] - times))
    return (times >= samples[0]) & (times <= samples[-1]) & (nearest <= MAX_GAP_S)


@dataclass
class VehicleLog:
    """What one vehicle said and was told, in log order (times s since the log start)."""

    system_id: int
    mav_type: int
    autopilot: int
    heartbeats: list[tuple[float, str, bool]] = field(default_factory=list)
    """(t, mode name, armed) of every HEARTBEAT."""
    positions: list[tuple[float, float, float, float, float, float, float]] = field(default_factory=list)
    """(t, lat deg, lon deg, alt m AMSL, east, north, up m/s) of every GLOBAL_POSITION_INT."""
    home: tuple[float, float, float] | None = None
    home_t: float | None = None
    landed_states: list[tuple[float, str]] = field(default_factory=list)
    setpoints: int = 0
    velocity_setpoints: list[tuple[float, float, float, float]] = field(default_factory=list)
    """(t, east, north, up m/s) of every velocity setpoint in MAV_FRAME_LOCAL_NED sent to it."""
    setpoint_senders: Counter = field(default_factory=Counter)
    statustexts: list[tuple[float, int, str]] = field(default_factory=list)
    acks: list[tuple[float, str, str]] = field(default_factory=list)
    track: Track | None = None

    @property
    def is_aircraft(self) -> bool:
        return self.mav_type not in GROUND_TYPES

    def state_at(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(T,) mode names and armed flags at ``times`` (the last HEARTBEAT before; ``"no heartbeat"`` before the first)."""
        beat_t = np.array([b[0] for b in self.heartbeats])
        k = np.searchsorted(beat_t, times, side="right") - 1
        modes = np.array(["no heartbeat"] + [b[1] for b in self.heartbeats], dtype=object)[k + 1]
        armed = np.array([False] + [b[2] for b in self.heartbeats])[k + 1]
        return modes, armed

    def landed_at(self, times: np.ndarray) -> np.ndarray:
        """(T,) the landed state (``ON_GROUND``, ``IN_AIR``, ...) at ``times``, ``"unknown"`` before the first."""
        state_t = np.array([s[0] for s in self.landed_states])
        k = np.searchsorted(state_t, times, side="right") - 1
        return np.array(["unknown"] + [s[1] for s in self.landed_states], dtype=object)[k + 1]


@dataclass
class LogAudit:
    """A whole log read: its vehicles, their tracks in one frame, what was skipped."""

    path: Path
    start_unix_s: float
    end_unix_s: float
    messages: int
    skipped: dict[str, int]
    vehicles: dict[int, VehicleLog]
    other_systems: dict[int, int]
    origin: tuple[float, float, float]
    origin_source: str

    @property
    def duration_s(self) -> float:
        return self.end_unix_s - self.start_unix_s

    def aircraft(self) -> list[int]:
        """System ids of the vehicles with a track that fly (no rovers or boats)."""
        return [sid for sid, v in self.vehicles.items() if v.is_aircraft and v.track is not None and v.track.t.size]


def read_log(path: Path, origin: tuple[float, float, float] | None = None, origin_source: str = "given") -> LogAudit:
    """Read a tlog into a :class:`LogAudit`; ``origin`` ``(lat deg, lon deg, alt m)`` fixes the world frame.

    Two passes over the file: the vehicles' HEARTBEATs first, then everything else filed under them.

    Raises
    ------
    InputError : the file is missing, holds no complete MAVLink record, or no vehicle's HEARTBEAT.
    """
    vehicles, count = _vehicles(path)
    skipped: Counter = Counter()
    others: Counter = Counter()
    first = last = None
    for stamp, msg in read_tlog(path, skipped):
        first = stamp if first is None else first
        last = stamp
        _take(vehicles, others, stamp, msg)
    if not vehicles:
        raise InputError(f"{path}: {count} MAVLink messages but no vehicle's HEARTBEAT (systems: {sorted(others)})")
    for vehicle in vehicles.values():
        _relative_times(vehicle, first)
    if origin is None:
        origin, origin_source = _origin(vehicles)
    for vehicle in vehicles.values():
        vehicle.track = _track(vehicle, origin)
    return LogAudit(path=Path(path), start_unix_s=first, end_unix_s=last, messages=count, skipped=dict(skipped),
                    vehicles=dict(sorted(vehicles.items())), other_systems=dict(others), origin=origin,
                    origin_source=origin_source)


def _vehicles(path: Path) -> tuple[dict[int, VehicleLog], int]:
    """The vehicles of the log (an autopilot's HEARTBEAT each) and how many messages it holds."""
    skipped: Counter = Counter()
    try:
        messages = read_tlog(path, skipped)
    except FileNotFoundError as error:
        raise InputError(str(error)) from None
    vehicles: dict[int, VehicleLog] = {}
    count = 0
    for _, msg in messages:
        count += 1
        if msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == AUTOPILOT_COMPONENT \
                and msg.autopilot != MAV_AUTOPILOT_INVALID and msg.get_srcSystem() not in vehicles:
            vehicles[msg.get_srcSystem()] = VehicleLog(system_id=msg.get_srcSystem(), mav_type=msg.type,
                                                       autopilot=msg.autopilot)
    if count == 0:
        raise InputError(f"{path}: not a MAVLink log: no complete record in it"
                         + (" (skipped: " + ", ".join(f"{kind} {n}" for kind, n in skipped.items()) + ")" if skipped else ""))
    return vehicles, count


def _take(vehicles: dict[int, VehicleLog], others: Counter, stamp: float, msg: MavlinkMessage) -> None:
    """File one message under the vehicle that sent it, or that it is addressed to (setpoints)."""
    kind = msg.get_type()
    source = msg.get_srcSystem()
    if kind == "SET_POSITION_TARGET_LOCAL_NED" and msg.target_system in vehicles:
        target = vehicles[msg.target_system]
        target.setpoints += 1
        target.setpoint_senders[source] += 1
        if msg.coordinate_frame == MAV_FRAME_LOCAL_NED and not msg.type_mask & VELOCITY_IGNORE_BITS:
            target.velocity_setpoints.append((stamp, msg.vy, msg.vx, -msg.vz))
    vehicle = vehicles.get(source)
    if vehicle is None:
        others[source] += 1
    elif kind == "HEARTBEAT":
        if msg.get_srcComponent() == AUTOPILOT_COMPONENT:
            vehicle.heartbeats.append((stamp, mode_name(msg), bool(msg.base_mode & ARMED_FLAG)))
    elif kind == "GLOBAL_POSITION_INT":
        vehicle.positions.append((stamp, msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3, msg.vy * 1e-2, msg.vx * 1e-2,
                                  -msg.vz * 1e-2))
    elif kind == "HOME_POSITION" and vehicle.home is None:
        vehicle.home, vehicle.home_t = (msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3), stamp
    elif kind == "EXTENDED_SYS_STATE":
        state = enum_name("MAV_LANDED_STATE", msg.landed_state)
        if not vehicle.landed_states or vehicle.landed_states[-1][1] != state:
            vehicle.landed_states.append((stamp, state))
    elif kind == "STATUSTEXT":
        vehicle.statustexts.append((stamp, msg.severity, msg.text.rstrip("\x00").strip()))
    elif kind == "COMMAND_ACK":
        vehicle.acks.append((stamp, enum_name("MAV_CMD", msg.command), enum_name("MAV_RESULT", msg.result)))


def _relative_times(vehicle: VehicleLog, start: float) -> None:
    """Every time of ``vehicle`` as seconds since ``start`` (Unix s), in place."""
    vehicle.heartbeats = [(t - start, *rest) for t, *rest in vehicle.heartbeats]
    vehicle.positions = sorted((t - start, *rest) for t, *rest in vehicle.positions)
    vehicle.home_t = None if vehicle.home_t is None else vehicle.home_t - start
    vehicle.landed_states = [(t - start, s) for t, s in vehicle.landed_states]
    vehicle.velocity_setpoints = sorted((t - start, *rest) for t, *rest in vehicle.velocity_setpoints)
    vehicle.statustexts = [(t - start, *rest) for t, *rest in vehicle.statustexts]
    vehicle.acks = [(t - start, *rest) for t, *rest in vehicle.acks]


def _origin(vehicles: dict[int, VehicleLog]) -> tuple[tuple[float, float, float], str]:
    """The earliest HOME_POSITION of any vehicle, else the earliest position, and where it came from."""
    homes = [(v.home_t, sid, v.home) for sid, v in vehicles.items() if v.home is not None]
    if homes:
        _, sid, home = min(homes)
        return home, f"HOME_POSITION of system {sid}"
    firsts = [(v.positions[0][0], sid, v.positions[0][1:4]) for sid, v in vehicles.items() if v.positions]
    if firsts:
        _, sid, first = min(firsts)
        return tuple(first), f"first GLOBAL_POSITION_INT of system {sid}"
    return (0.0, 0.0, 0.0), "none (no vehicle position in the log)"


def _track(vehicle: VehicleLog, origin: tuple[float, float, float]) -> Track:
    rows = np.array(vehicle.positions, dtype=float).reshape(-1, 7)
    e, n, u = pymap3d.geodetic2enu(rows[:, 1], rows[:, 2], rows[:, 3], *origin)
    return Track(t=rows[:, 0], position=np.column_stack((e, n, u)), velocity=rows[:, 4:7])


# ---------------------------------------------------------------------- separations
@dataclass(frozen=True)
class Separations:
    """Centre distances of every pair of aircraft on a common grid.

    t : (T,) s since the log start. pairs : (P, 2) system ids. distance : (T, P) m, NaN where
    a position is unknown.
    """

    t: np.ndarray
    pairs: np.ndarray
    distance: np.ndarray


def separations(audit: LogAudit) -> Separations:
    """Every aircraft pair's centre distance, every 1 / :data:`GRID_HZ` s over the log."""
    ids = audit.aircraft()
    t = np.arange(0.0, audit.duration_s + 1e-9, 1.0 / GRID_HZ)
    positions = {sid: audit.vehicles[sid].track.at(t)[0] for sid in ids}
    i, j = np.triu_indices(len(ids), 1)
    pairs = np.array([(ids[a], ids[b]) for a, b in zip(i, j)], dtype=int).reshape(-1, 2)
    distance = np.column_stack([np.linalg.norm(positions[a] - positions[b], axis=1) for a, b in pairs]) \
        if pairs.size else np.zeros((t.size, 0))
    return Separations(t=t, pairs=pairs, distance=distance)


# ---------------------------------------------------------------------- report
def audit_report(audit: LogAudit, separation: Separations, required_m: float) -> dict[str, object]:
    """The JSON content of the audit (see the module docstring); ``required_m``: the distance a pair
    must keep (the sum of two radii), m."""
    return {
        "tlog": str(audit.path),
        "start_unix_s": audit.start_unix_s,
        "start_utc": datetime.fromtimestamp(audit.start_unix_s, timezone.utc).isoformat(timespec="milliseconds"),
        "duration_s": audit.duration_s,
        "messages": audit.messages,
        "skipped_messages": audit.skipped,
        "other_systems": {str(s): n for s, n in sorted(audit.other_systems.items())},
        "origin": {"lat_deg": audit.origin[0], "lon_deg": audit.origin[1], "alt_m": audit.origin[2],
                   "from": audit.origin_source},
        "position_source": "each vehicle's GLOBAL_POSITION_INT (its own estimate; alt AMSL) in world ENU about the "
                           "origin",
        "vehicles": {str(sid): _vehicle_report(v) for sid, v in audit.vehicles.items()},
        "separation": _separation_report(separation, required_m),
    }


def _vehicle_report(vehicle: VehicleLog) -> dict[str, object]:
    track = vehicle.track
    changes = [b for k, b in enumerate(vehicle.heartbeats) if k == 0 or b[1:] != vehicle.heartbeats[k - 1][1:]]
    velocity = np.array([s[1:] for s in vehicle.velocity_setpoints], dtype=float).reshape(-1, 3)
    setpoint_t = np.array([s[0] for s in vehicle.velocity_setpoints])
    moved = np.linalg.norm(np.diff(track.position, axis=0), axis=1) if track.t.size > 1 else np.zeros(0)
    return {
        "system_id": vehicle.system_id,
        "type": enum_name("MAV_TYPE", vehicle.mav_type),
        "autopilot": enum_name("MAV_AUTOPILOT", vehicle.autopilot),
        "heartbeats": len(vehicle.heartbeats),
        "positions": int(track.t.size),
        "first_position_s": float(track.t[0]) if track.t.size else None,
        "last_position_s": float(track.t[-1]) if track.t.size else None,
        "path_length_m": float(moved.sum()),
        "height_range_m": [float(track.position[:, 2].min()), float(track.position[:, 2].max())] if track.t.size else None,
        "max_horizontal_speed_mps": float(np.hypot(*track.velocity[:, :2].T).max()) if track.t.size else None,
        "home": None if vehicle.home is None else {"lat_deg": vehicle.home[0], "lon_deg": vehicle.home[1],
                                                   "alt_m": vehicle.home[2]},
        "modes": [{"t_s": t, "mode": mode, "armed": armed} for t, mode, armed in changes[:LISTED_AT_MOST]],
        "landed_states": [{"t_s": t, "state": s} for t, s in vehicle.landed_states[:LISTED_AT_MOST]],
        "setpoints": {
            "count": vehicle.setpoints,
            "velocity": int(setpoint_t.size),
            "from_systems": {str(s): n for s, n in sorted(vehicle.setpoint_senders.items())},
            "first_s": float(setpoint_t[0]) if setpoint_t.size else None,
            "last_s": float(setpoint_t[-1]) if setpoint_t.size else None,
            "rate_hz": float((setpoint_t.size - 1) / np.ptp(setpoint_t)) if setpoint_t.size > 1 and np.ptp(setpoint_t) else None,
            "max_speed_mps": float(np.linalg.norm(velocity, axis=1).max()) if velocity.size else None,
        },
        "statustexts": [{"t_s": t, "severity": s, "text": text} for t, s, text in vehicle.statustexts[:LISTED_AT_MOST]],
        "acks": [{"t_s": t, "command": c, "result": r} for t, c, r in vehicle.acks[:LISTED_AT_MOST]],
    }


def _separation_report(separation: Separations, required_m: float) -> dict[str, object]:
    pairs: dict[str, object] = {}
    for p, (a, b) in enumerate(separation.pairs):
        column = separation.distance[:, p]
        if np.all(np.isnan(column)):
            pairs[f"{a}-{b}"] = {"min_m": None, "t_s": None, "below_required": None}
            continue
        k = int(np.nanargmin(column))
        pairs[f"{a}-{b}"] = {"min_m": float(column[k]), "t_s": float(separation.t[k]),
                             "below_required": bool(column[k] < required_m)}
    seen = {name: entry for name, entry in pairs.items() if entry["min_m"] is not None}
    closest = min(seen, key=lambda name: seen[name]["min_m"]) if seen else None
    return {
        "aircraft": sorted({int(s) for s in separation.pairs.ravel()}),
        "grid_hz": GRID_HZ,
        "required_m": required_m,
        "pairs": pairs,
        "closest": None if closest is None else {"pair": [int(s) for s in closest.split("-")], **seen[closest]},
    }
