"""What the supervisor knows about each vehicle, and the interface every link implements.

A link turns a vehicle's traffic into a :class:`VehicleState` (world ENU, SI units, every
field stamped with the supervisor clock's time at which it arrived) and turns setpoints and
commands into the vehicle's protocol. The supervisor never sees MAVLink, MAVSDK or Zenoh
types. Links: :mod:`gcs.links.mavlink` (pymavlink), :mod:`gcs.links.mavsdk`,
:mod:`gcs.links.mock` (in memory, for tests).
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

# PX4 custom_mode words (px4_custom_mode.h): (sub_mode << 24) | (main_mode << 16)
PX4_MODES = {
    0x00010000: "MANUAL", 0x00020000: "ALTCTL", 0x00030000: "POSCTL", 0x00060000: "OFFBOARD",
    0x00070000: "STABILIZED", 0x01040000: "AUTO.READY", 0x02040000: "AUTO.TAKEOFF", 0x03040000: "AUTO.LOITER",
    0x04040000: "AUTO.MISSION", 0x05040000: "AUTO.RTL", 0x06040000: "AUTO.LAND", 0x09040000: "AUTO.PRECLAND",
}
MAV_RESULT_NAMES = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
                    5: "IN_PROGRESS", 6: "CANCELLED"}
ARMED_FLAG = 128
CMD_NAV_LAND, CMD_DO_SET_MODE, CMD_ARM_DISARM = 21, 176, 400
FORCE_DISARM = 21196.0
# EXTENDED_SYS_STATE.landed_state (MAV_LANDED_STATE): PX4's land detector
LANDED_STATE_UNDEFINED, LANDED_STATE_ON_GROUND, LANDED_STATE_IN_AIR = 0, 1, 2
LANDED_STATE_TAKEOFF, LANDED_STATE_LANDING = 3, 4
LANDED_STATE_NAMES = {0: "UNDEFINED", 1: "ON_GROUND", 2: "IN_AIR", 3: "TAKEOFF", 4: "LANDING"}
#: SYS_STATUS onboard_control_sensors_health bit PX4 sets while its pre-arm checks pass
SENSOR_PREARM_CHECK = 0x10000000
# STATUSTEXT severities (MAV_SEVERITY, 0 EMERGENCY .. 7 DEBUG)
SEVERITY_WARNING, SEVERITY_INFO = 4, 6
ROUND_TRIPS_KEPT = 5


def px4_mode_name(custom_mode: int) -> str:
    """PX4 mode name of a HEARTBEAT custom_mode word (``"UNKNOWN(0x...)"`` otherwise)."""
    return PX4_MODES.get(custom_mode, f"UNKNOWN(0x{custom_mode:08x})")


@dataclass(frozen=True)
class CommandAck:
    """A COMMAND_ACK: the command id, PX4's result code, and when it arrived (supervisor clock, s)."""

    command: int
    result: int
    time: float

    @property
    def result_name(self) -> str:
        return MAV_RESULT_NAMES.get(self.result, str(self.result))


@dataclass
class VehicleState:
    """The latest of everything one UAV has said; times on the supervisor clock (s), world ENU."""

    uav_id: int
    system_id: int
    position: np.ndarray | None = None
    velocity: np.ndarray | None = None
    position_time: float = -np.inf
    heartbeat_time: float = -np.inf
    armed: bool = False
    custom_mode: int = 0
    system_status: int = 0
    landed_state: int = 0
    acks: deque = field(default_factory=lambda: deque(maxlen=32))
    statustexts: deque = field(default_factory=lambda: deque(maxlen=32))
    """``(time, severity, text)`` of the newest STATUSTEXTs"""
    dropped: int = 0
    round_trips: deque = field(default_factory=lambda: deque(maxlen=ROUND_TRIPS_KEPT))
    params: dict[str, float] = field(default_factory=dict)
    """parameter values the vehicle reported (PARAM_VALUE), by name; integers as exact floats"""
    prearm_ok: bool | None = None
    """PX4's pre-arm checks pass (SYS_STATUS health bit); None before the first SYS_STATUS"""
    horizontal_accuracy_m: float = float("nan")
    """the estimator's own horizontal position accuracy (ESTIMATOR_STATUS pos_horiz_accuracy, m)"""
    vertical_accuracy_m: float = float("nan")
    """the estimator's own vertical position accuracy (ESTIMATOR_STATUS pos_vert_accuracy, m)"""
    gps_fix_type: int | None = None
    """GPS_RAW_INT fix_type (3 = 3D); None before the first GPS_RAW_INT"""

    @property
    def mode(self) -> str:
        return px4_mode_name(self.custom_mode)

    @property
    def landed_state_name(self) -> str:
        return LANDED_STATE_NAMES.get(self.landed_state, str(self.landed_state))

    def warning_since(self, since: float, worst_severity: int = SEVERITY_WARNING) -> str | None:
        """The newest STATUSTEXT of severity ``worst_severity`` (WARNING) or worse that arrived at or
        after ``since`` (PX4 says there why it refuses or acts: "Preflight Fail: ...", "Failsafe
        activated", ...)."""
        for when, severity, text in reversed(self.statustexts):
            if when < since:
                break
            if severity <= worst_severity:
                return text
        return None

    def position_age(self, now: float) -> float:
        return now - self.position_time

    @property
    def round_trip_s(self) -> float:
        """The largest of the last :data:`ROUND_TRIPS_KEPT` measured link round trips (s); 0 before any.

        Measured by the link (TIMESYNC for MAVLink: request out, the vehicle's answer read at a
        poll), so it includes the delay until the supervisor's next tick reads the answer: the
        dead time between a vehicle's state and the command computed from it taking effect.
        """
        return max(self.round_trips, default=0.0)

    def ack_since(self, command: int, since: float) -> CommandAck | None:
        """The newest ACK for ``command`` that arrived at or after ``since``."""
        for ack in reversed(self.acks):
            if ack.command == command and ack.time >= since:
                return ack
        return None


class UavLink(Protocol):
    """A connection to every UAV of the config."""

    def poll(self, now: float) -> None:
        """Read everything that has arrived (non-blocking) and update the states."""

    def wait(self, timeout_s: float) -> None:
        """Between polls: sleep ``timeout_s`` (wall clock, s), then take in what arrived meanwhile if the
        link can (what the next :meth:`poll` then need not read)."""

    def after_setpoints(self, now: float) -> None:
        """Once a tick, right after its setpoints, off the latency path: the link's periodic traffic
        (GCS heartbeats, TIMESYNC requests) and the log records of the setpoints just sent."""

    def state(self, uav_id: int) -> VehicleState:
        """The state of UAV ``uav_id``."""

    def send_velocity(self, uav_id: int, velocity_enu: np.ndarray, yaw_enu_rad: float, now: float) -> None:
        """One velocity + yaw setpoint (world ENU, m/s; yaw from east, counter-clockwise)."""

    def send_odometry(self, uav_id: int, pose, now: float) -> None:
        """One motion-capture pose (:class:`gcs.mocap.MocapPose`, world frame) as the vehicle's
        external-vision input (MAVLink ODOMETRY)."""

    def send_command(self, uav_id: int, command: int, params: tuple[float, ...], now: float) -> None:
        """One COMMAND_LONG (7 params); its COMMAND_ACK lands in the state's ``acks``."""

    def request_params(self, uav_id: int, names: list[str], now: float) -> None:
        """Ask for these parameters (PARAM_REQUEST_READ); the answers land in the state's ``params``."""

    def set_param(self, uav_id: int, name: str, value: float, now: float) -> None:
        """Set one parameter (PARAM_SET, with PX4's type for it); the vehicle's answer lands in
        ``params``. Integer parameters take integral values."""

    def close(self) -> None:
        """Flush and release everything (idempotent)."""


@dataclass(frozen=True)
class UgvObservation:
    """One UGV state: pad centre (top surface) and velocity, world ENU; ``time`` on the supervisor clock."""

    ugv_id: int
    position: np.ndarray
    velocity: np.ndarray
    time: float


class UgvInputTally:
    """The UGV states a source took (``received``) and rejected, the rejected ones also by reason."""

    def __init__(self) -> None:
        self.received = 0
        self.rejected = 0
        self.rejections: dict[str, int] = {}

    def _reject(self, reason: str, count: int = 1) -> None:
        if count:
            self.rejected += count
            self.rejections[reason] = self.rejections.get(reason, 0) + count


class UgvSource(Protocol):
    """Where UGV states come from (Zenoh or MAVLink); counts ``received`` and ``rejected`` states.

    ``rejections`` counts the rejected ones by reason (the same total as ``rejected``).
    """

    received: int
    rejected: int
    rejections: dict[str, int]

    def poll(self, now: float) -> None:
        """Take in what has arrived."""

    def latest(self, ugv_id: int) -> UgvObservation | None:
        """The newest valid state of UGV ``ugv_id`` (None before the first)."""

    def alive(self, ugv_id: int) -> bool:
        """False once the UGV is known to be gone (liveliness token lost); True when unknown."""

    def close(self) -> None:
        """Release everything (idempotent)."""
