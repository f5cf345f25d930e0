"""One PX4-compatible MAVLink 2 system per simulated UAV: streams, commands, parameters.

Each :class:`MavlinkVehicle` owns one non-blocking UDP socket (bound to an ephemeral port
on the loopback interface), encodes with pymavlink's ``development`` dialect (what PX4 SITL
is built with), sends every stream at PX4's onboard-link rate to its destinations (the
configured port, by PX4's convention 14540 + i - 1, the GCS port 14550, and whoever talks
to it) and answers commands with PX4's results. Like PX4, it packs the frames of one tick
into one datagram (about 1.2 kB at most). The mode logic is :mod:`sim_bridge.px4_modes`.

Frames: the world is ENU; NED appears only here. ``LOCAL_POSITION_NED`` is relative to the
vehicle's own boot position (PX4's EKF origin), or to the world origin for a UAV under motion
capture (``external_vision``: its local frame is the motion-capture frame); ``GLOBAL_POSITION_INT`` comes from the
mission origin through pymap3d. Every time field follows the simulated clock.

Every malformed datagram is dropped and counted (``stats``), never raised; no NaN is sent.
"""
from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import hashlib
import heapq
import inspect
import logging
import math
import operator
import socket
import struct
import zlib
from dataclasses import dataclass
from typing import Callable

import numpy as np
import pymap3d
from pymavlink.dialects.v20 import development as mavlink
from pymavlink.generator.mavcrc import mcrf4xx as _mcrf4xx

from gcs.config import GPS_ERRORS, PositioningErrors, SigningKey
from sim_bridge.clock import SimClock
from sim_bridge.faults import FaultyLink, LinkFaults
from sim_bridge.land_detector import RANGE_VALID_M
from sim_bridge.px4_modes import (
    ACCEPTED,
    DENIED,
    FAILED,
    UNSUPPORTED,
    Guidance,
    Mode,
    OffboardSetpoint,
    PARAM_INT32,
    Px4Commander,
    SEV_CRITICAL,
    VehicleState,
)

log = logging.getLogger(__name__)

NAN = float("nan")
GCS_PORT = 14550
#: first offboard-link port of PX4's multi-vehicle convention (UAV i sends to 14540 + i - 1)
OFFBOARD_PORT_BASE = 14540
#: frames are batched into datagrams of about this size (bytes; under a 1500-byte MTU)
DATAGRAM_BYTES = 1200
#: most datagrams read from one socket per tick (the rest wait for the next tick)
MAX_DATAGRAMS_PER_TICK = 64
#: most peers (addresses that talked to the vehicle) it also streams to
MAX_PEERS = 4
PEER_TIMEOUT_S = 10.0

# PX4 v1.17's AUTOPILOT_VERSION, as read from the genuine SITL
CAPABILITIES = 0xE8FF
FLIGHT_SW_VERSION = 17891392
OS_SW_VERSION = 101854463
FORCE_DISARM = 21196

# type_mask bits of SET_POSITION_TARGET_LOCAL_NED
_IGNORE_POS, _IGNORE_VEL, _IGNORE_ACC = (1, 2, 4), (8, 16, 32), (64, 128, 256)
_FORCE, _IGNORE_YAW, _IGNORE_YAW_RATE = 512, 1024, 2048
FRAME_LOCAL_NED, FRAME_BODY_NED = 1, 8

# SYS_STATUS sensor bits PX4 reports (MAV_SYS_STATUS_SENSOR)
_SENSORS = (1 | 2 | 4 | 8 | 32 | 1024 | 2048 | 4096 | 8192 | 16384 | 32768 | 0x200000 | 0x2000000)
_PREARM_CHECK = 0x10000000

_BATTERY_MAH = 5000.0
_CELLS = 4
_EARTH_FIELD_NED = np.array([0.21, 0.01, 0.43])  # gauss, roughly Zurich
_ZEROS_4, _ZEROS_21 = (0.0,) * 4, (0.0,) * 21
# body FLU -> world ENU rotation R to body FRD -> world NED: rows (1, 0, 2) of R with signs
# (row: +, +, -) times (column: +, -, -), the same numbers as the products with the axis-swap
# matrices ENU -> NED (left) and FLU -> FRD (right)
_NED_ROWS = np.array([1, 0, 2])
_NED_FRD_SIGNS = np.outer([1.0, 1.0, -1.0], [1.0, -1.0, -1.0])
_STANDARD_MODE = {Mode.POSCTL: 1, Mode.ALTCTL: 4, Mode.AUTO_RTL: 5, Mode.AUTO_MISSION: 6,
                  Mode.AUTO_LAND: 7, Mode.AUTO_TAKEOFF: 8}

#: streams of PX4's onboard link: name -> rate (Hz). Left out on purpose: LINK_NODE_STATUS,
#: TIME_ESTIMATE_TO_TARGET, CURRENT_EVENT_SEQUENCE (pymavlink 2.4.50 cannot encode them).
DEFAULT_RATES_HZ: dict[str, float] = {
    "HEARTBEAT": 1.0, "ATTITUDE": 100.0, "ATTITUDE_QUATERNION": 50.0, "GLOBAL_POSITION_INT": 50.0,
    "HIGHRES_IMU": 50.0, "LOCAL_POSITION_NED": 30.0, "ODOMETRY": 30.0, "ALTITUDE": 10.0,
    "ATTITUDE_TARGET": 10.0, "DISTANCE_SENSOR": 10.0, "POSITION_TARGET_LOCAL_NED": 10.0,
    "SERVO_OUTPUT_RAW": 10.0, "TIMESYNC": 10.0, "VFR_HUD": 10.0, "GPS_RAW_INT": 8.0,
    "EXTENDED_SYS_STATE": 5.0, "SYS_STATUS": 5.0, "ESTIMATOR_STATUS": 1.0, "MISSION_CURRENT": 1.0,
    "OPEN_DRONE_ID_LOCATION": 1.0, "OPEN_DRONE_ID_SYSTEM": 1.0, "PING": 1.0, "SCALED_PRESSURE": 1.0,
    "SYSTEM_TIME": 1.0, "BATTERY_STATUS": 0.5, "CURRENT_MODE": 0.5, "HOME_POSITION": 0.5,
    "VIBRATION": 0.5,
}
#: streams PX4 sends only on request (MAV_CMD_SET_MESSAGE_INTERVAL): name -> rate (Hz) of an
#: interval of 0. HIL_STATE_QUATERNION is SIH's ground truth (``time_usec`` 0, as PX4 sends it).
REQUESTED_RATES_HZ: dict[str, float] = {"HIL_STATE_QUATERNION": 50.0}
MSG_IDS: dict[str, int] = {name: getattr(mavlink, f"MAVLINK_MSG_ID_{name}")
                           for name in (*DEFAULT_RATES_HZ, *REQUESTED_RATES_HZ)}
MSG_IDS["AUTOPILOT_VERSION"] = mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION


_SWAP_XY = np.array([1, 0, 2])
_FLIP_Z = np.array([1.0, 1.0, -1.0])


def enu_to_ned(v: np.ndarray) -> np.ndarray:
    """(..., 3) ENU vectors -> NED (a new array)."""
    return v.take(_SWAP_XY, axis=-1) * _FLIP_Z


# (r00, r11, r22) @ _DIAGONAL_SIGNS + 1 = 4 w^2, 4 x^2, 4 y^2, 4 z^2
_DIAGONAL_SIGNS = np.array([[1.0, 1.0, -1.0, -1.0], [1.0, -1.0, 1.0, -1.0], [1.0, -1.0, -1.0, 1.0]])
# r (row-major, flat) @ _SKEW_DIFFERENCES = (r21 - r12, r02 - r20, r10 - r01): the signs of x, y, z
_SKEW_DIFFERENCES = np.zeros((9, 3))
_SKEW_DIFFERENCES[[7, 2, 3], [0, 1, 2]], _SKEW_DIFFERENCES[[5, 6, 1], [0, 1, 2]] = 1.0, -1.0
_ONES_4 = np.ones(4)


def _quaternions(r: np.ndarray) -> np.ndarray:
    """Unit quaternions (K, 4) w, x, y, z, w >= 0, of rotation matrices (K, 3, 3)."""
    flat = r.reshape(-1, 9)
    q = flat[:, ::4].dot(_DIAGONAL_SIGNS)
    q += 1.0
    np.maximum(q, 0.0, out=q)
    np.sqrt(q, q)
    q *= 0.5
    np.copysign(q[:, 1:], flat.dot(_SKEW_DIFFERENCES), q[:, 1:])
    q /= np.sqrt((q * q).dot(_ONES_4))[:, None]
    return q


class GeodeticFrame:
    """World ENU (m) around the mission origin -> WGS-84 latitude, longitude (deg), altitude (m).

    pymap3d gives the origin's ECEF position; ENU -> ECEF is then a fixed rotation, and ECEF ->
    geodetic is Bowring's closed form, vectorized: the same numbers as
    ``pymap3d.enu2geodetic`` (within 1e-9 deg and 1 mm near the origin, checked by the tests)
    without its ~0.3 ms of per-call overhead, which would dominate the simulator's tick.
    """

    _A = 6378137.0
    _F = 1.0 / 298.257223563

    def __init__(self, origin: tuple[float, float, float]):
        lat, lon = math.radians(origin[0]), math.radians(origin[1])
        self.origin = origin
        self._ecef0 = np.array(pymap3d.geodetic2ecef(*origin), dtype=float)
        sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
        self._enu_to_ecef = np.array([[-so, -sl * co, cl * co], [co, -sl * so, cl * so], [0.0, cl, sl]])
        self._b = self._A * (1.0 - self._F)
        self._e2 = self._F * (2.0 - self._F)
        self._ep2 = self._e2 / (1.0 - self._e2)

    def to_geodetic(self, enu: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Latitudes, longitudes (deg) and altitudes (m) of ENU positions (N, 3)."""
        ecef = self._ecef0 + enu @ self._enu_to_ecef.T
        x, y, z = ecef[:, 0], ecef[:, 1], ecef[:, 2]
        a, b, e2 = self._A, self._b, self._e2
        p = np.hypot(x, y)
        theta = np.arctan2(z * a, p * b)
        lat = np.arctan2(z + self._ep2 * b * np.sin(theta) ** 3, p - e2 * a * np.cos(theta) ** 3)
        sin_lat = np.sin(lat)
        alt = p / np.cos(lat) - a / np.sqrt(1.0 - e2 * sin_lat * sin_lat)
        return np.degrees(lat), np.degrees(np.arctan2(y, x)), alt


class FleetTelemetry:
    """Everything the UAVs report at one instant, computed for all N at once.

    Built from the world's read-outs and the estimate's errors after each tick. ``rows[i]`` is
    UAV ``i``'s record as a list of Python floats (per-vehicle message building is then cheap),
    its columns named by the class attributes: the *estimated* positions relative to the boot
    position (the local NED origin, m) and velocities (m/s) in NED, the true positions relative
    to the boot position, body rates (rad/s) in FRD, Euler angles (rad, NED/FRD), thrust (PX4's
    normalized collective thrust setpoint), the true clearance (m, what the range finder
    measures), the norm of the roll and pitch rates (rad/s), of the specific force (m/s^2), and
    the estimated clearance (m); the true velocities (NED, m/s) beside the estimated ones.
    ``boot_enu`` (N, 3) holds each UAV's boot position in world ENU; ``local_origin_enu`` (N, 3)
    the origins of their local frames (default: the boot positions, PX4's EKF origin under GPS;
    the world origin for a UAV under motion capture).
    """

    POS, TRUE_POS, VEL, TRUE_VEL, RATES = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15)
    ROLL, YAW, PITCH, THRUST, CLEARANCE, TILT_RATE, SPECIFIC_FORCE, EST_CLEARANCE = 15, 16, 17, 18, 19, 20, 21, 22
    #: the ENU / FLU vector columns 0..14 -> NED / FRD: source columns and signs
    _VECTOR_ORDER = np.array([1, 0, 2, 4, 3, 5, 7, 6, 8, 10, 9, 11, 12, 13, 14])
    _VECTOR_SIGNS = np.array([1.0, 1.0, -1.0] * 4 + [1.0, -1.0, -1.0])

    def __init__(self, origin: tuple[float, float, float], boot_enu: np.ndarray, noise_m: np.ndarray,
                 rng: np.random.Generator, hover_thrust: float, local_origin_enu: np.ndarray | None = None):
        self.origin = origin
        self.frame = GeodeticFrame(origin)
        self.boot_enu = boot_enu.copy()
        self.local_origin_enu = self.boot_enu if local_origin_enu is None else np.array(local_origin_enu, dtype=float)
        self.noise_m = noise_m
        self._noisy = bool(noise_m.any())
        self.rng = rng
        self.hover_thrust = hover_thrust
        self.boot_geodetic = np.stack(self.frame.to_geodetic(boot_enu), axis=1)
        n = len(boot_enu)
        self._enu = enu = np.zeros((n, 15))
        self._block = block = np.zeros((n, 23))
        # column views of the two blocks (_col_*), named for what update() writes into them
        self._col_reported, self._col_true, self._col_velocity = enu[:, 0:3], enu[:, 3:6], enu[:, 6:9]
        self._col_true_velocity, self._col_rates = enu[:, 9:12], enu[:, 12:15]
        self._col_vectors, self._col_roll_yaw = block[:, :15], block[:, 15:17]
        self._col_pitch, self._col_thrust, self._col_clearance = block[:, 17], block[:, 18], block[:, 19]
        self._col_tilt_rate, self._col_force, self._col_est_clearance = block[:, 20], block[:, 21], block[:, 22]
        self._gravity = np.zeros(3)
        self.rows: list[list[float]] = []

    def update(self, world, pad_enu: np.ndarray, pad_radius: np.ndarray, position_error: np.ndarray,
               velocity_error: np.ndarray) -> None:
        """Read the world (positions, attitude, thrust) and the estimate's errors (N, 3), world ENU
        (m, m/s), and refresh :attr:`rows`.

        Geodetic positions (:meth:`geodetic`), quaternions (:meth:`quaternions`) and IMU values
        (:meth:`imu`) are computed on first use after each update: not every tick sends them.
        """
        p = world.uav_position
        reported = p + position_error
        if self._noisy:
            reported += self.rng.standard_normal(p.shape) * self.noise_m[:, None]
        rot = world.uav_rotation.take(_NED_ROWS, axis=1)
        rot *= _NED_FRD_SIGNS
        rot += 0.0  # zeros +0.0, as the matrix products gave them (the sign of a zero pitch shows on the wire)
        self._world, self._rot, self._reported, self._true = world, rot, reported, p
        self._geodetic = self._true_geodetic = self._quaternions = self._imu = None
        np.subtract(reported, self.local_origin_enu, self._col_reported)
        np.subtract(p, self.local_origin_enu, self._col_true)
        velocity = world.uav_velocity
        self._col_true_velocity[...] = velocity
        np.add(velocity, velocity_error, self._col_velocity)
        rates = self._col_rates
        rates[...] = world.uav_body_rates
        np.multiply(self._enu.take(self._VECTOR_ORDER, axis=1), self._VECTOR_SIGNS, self._col_vectors)
        flat = rot.reshape(-1, 9)
        np.arctan2(flat[:, 7:2:-4], flat[:, 8::-8], self._col_roll_yaw)  # roll (r21, r22), yaw (r10, r00)
        pitch = self._col_pitch
        np.minimum(flat[:, 6], 1.0, out=pitch)
        np.maximum(pitch, -1.0, out=pitch)
        np.arcsin(pitch, pitch)
        np.negative(pitch, pitch)
        self._gravity[2] = g = world.params.gravity_mps2
        thrust = self._col_thrust
        np.multiply(np.linalg.norm(world.acceleration_command + self._gravity, axis=1), self.hover_thrust / g, thrust)
        thrust *= world.armed
        np.minimum(thrust, 1.0, out=thrust)
        np.hypot(rates[:, 0], rates[:, 1], self._col_tilt_rate)
        self._col_force[...] = np.linalg.norm(world.uav_acceleration + self._gravity, axis=1)
        clearance = self._col_clearance
        clearance[...] = _clearance(p, pad_enu, pad_radius)
        np.add(clearance, position_error[:, 2], self._col_est_clearance)
        np.maximum(self._col_est_clearance, 0.0, out=self._col_est_clearance)
        self.rows = self._block.tolist()

    def geodetic(self) -> tuple[list[int], list[int], list[float]]:
        """Reported positions as (lat 1e-7 deg, lon 1e-7 deg, alt m AMSL)."""
        if self._geodetic is None:
            lat, lon, alt = self.frame.to_geodetic(self._reported)
            lat *= 1e7
            lon *= 1e7
            self._geodetic = (np.rint(lat, lat).astype(np.int64).tolist(), np.rint(lon, lon).astype(np.int64).tolist(),
                              alt.tolist())
        return self._geodetic

    def true_geodetic(self) -> tuple[list[int], list[int], list[int]]:
        """True positions as (lat 1e-7 deg, lon 1e-7 deg, alt mm AMSL): SIH's ground truth."""
        if self._true_geodetic is None:
            lat, lon, alt = self.frame.to_geodetic(self._true)
            self._true_geodetic = (np.rint(lat * 1e7).astype(np.int64).tolist(),
                                   np.rint(lon * 1e7).astype(np.int64).tolist(),
                                   np.rint(alt * 1000.0).astype(np.int64).tolist())
        return self._true_geodetic

    def quaternions(self) -> list[list[float]]:
        """Attitude quaternions (w, x, y, z), body FRD to NED."""
        if self._quaternions is None:
            self._quaternions = _quaternions(self._rot).tolist()
        return self._quaternions

    def imu(self) -> tuple[list[list[float]], list[list[float]]]:
        """(specific force m/s^2, magnetic field gauss), body FRD."""
        if self._imu is None:
            world, rot = self._world, self._rot
            specific_enu = world.uav_acceleration + np.array([0.0, 0.0, world.params.gravity_mps2])
            self._imu = (np.matmul(enu_to_ned(specific_enu)[:, None, :], rot)[:, 0, :].tolist(),
                         np.matmul(_EARTH_FIELD_NED, rot).tolist())
        return self._imu

    def state(self, i: int) -> VehicleState:
        """What UAV ``i``'s PX4 sees of itself: its estimate, thrust, rates and range finder."""
        row = self.rows[i]
        return VehicleState(tuple(row[self.POS]), tuple(row[self.VEL]), row[self.YAW], row[self.THRUST],
                            row[self.TILT_RATE], row[self.SPECIFIC_FORCE], row[self.EST_CLEARANCE],
                            row[self.CLEARANCE] > RANGE_VALID_M)

    def yaw(self, i: int) -> float:
        """UAV ``i``'s yaw, rad (NED: from north towards east)."""
        return self.rows[i][self.YAW]


def _clearance(p: np.ndarray, pad_enu: np.ndarray, pad_radius: np.ndarray) -> np.ndarray:
    """Height (m) of each UAV above the highest surface below it (pad or ground, z = 0)."""
    height = p[:, 2]
    if not len(pad_enu):
        return np.maximum(0.0, height)
    offset = p[:, None, :2] - pad_enu[None, :, :2]
    offset *= offset
    below = np.add.reduce(offset, axis=2) <= pad_radius * pad_radius
    pad_z = pad_enu[:, 2]
    below &= pad_z <= (height + 1e-6)[:, None]
    surface = np.where(below, pad_z, 0.0).max(axis=1)
    np.maximum(surface, 0.0, out=surface)
    return np.maximum(0.0, height - surface)


class Signer:
    """MAVLink 2 signatures: link id, 48-bit timestamp (10 us units since 2015, strictly
    increasing) and the first 6 bytes of SHA-256(secret + frame + link id + timestamp)."""

    def __init__(self, secret: bytes, initial_timestamp: int, link_id: int = 0):
        self.secret = secret
        self.timestamp = initial_timestamp
        self.link_id = link_id

    def sign(self, frame: bytes) -> bytes:
        """``frame`` (header with the signed flag, payload, CRC) followed by its signature."""
        self.timestamp += 1
        tail = struct.pack("<BQ", self.link_id, self.timestamp)[:7]
        return frame + tail + hashlib.sha256(self.secret + frame + tail).digest()[:6]


class Framer:
    """MAVLink 2 frames of one system/component, byte-identical to pymavlink's, without its
    per-message objects (the simulator's hot path), and with a running sequence number;
    signed when it has a :class:`Signer`.

    ``encode("ATTITUDE", *fields)`` takes the fields in pymavlink's ``attitude_encode`` order
    (trailing extension fields may be left out: their defaults are used).
    """

    #: per message name: (msgid low 16 bits, msgid high byte, CRC_EXTRA byte, payload packer)
    _specs: dict[str, tuple[int, int, bytes, Callable[[tuple], bytes]]] = {}
    #: the header after the magic byte: length, incompat and compat flags, seq, sysid, compid, msgid
    _header = struct.Struct("<BBBBBBHB")
    _crc_tail = struct.Struct("<H")

    def __init__(self, sysid: int, compid: int, signer: Signer | None = None):
        self.sysid, self.compid = sysid, compid
        self.seq = 0
        self.signer = signer
        self._encoders: dict[str, Callable[[tuple], bytes]] = {}

    @classmethod
    def _spec(cls, name: str) -> tuple[int, int, bytes, Callable[[tuple], bytes]]:
        """Message ``name``'s id bytes, CRC_EXTRA and a packer of its encode-order fields into the wire payload."""
        spec = cls._specs.get(name)
        if spec is not None:
            return spec
        klass = getattr(mavlink, f"MAVLink_{name.lower()}_message")
        params = list(inspect.signature(getattr(mavlink.MAVLink, f"{name.lower()}_encode")).parameters.values())[1:]
        defaults = tuple(p.default for p in params)
        wire = [klass.fieldnames.index(f) for f in klass.ordered_fieldnames]
        # wire positions of the numeric array fields, last first: splicing them in keeps earlier positions valid
        arrays = [k for k, (i, n) in enumerate(zip(wire, klass.array_lengths))
                  if n and not klass.fieldtypes[i].startswith("char")][::-1]
        pick = operator.itemgetter(*wire)
        pack = klass.unpacker.pack
        n_fields = len(defaults)

        def payload(fields: tuple) -> bytes:
            if len(fields) < n_fields:
                fields = fields + defaults[len(fields):]
            return pack(*pick(fields))

        def payload_with_arrays(fields: tuple) -> bytes:
            if len(fields) < n_fields:
                fields = fields + defaults[len(fields):]
            flat = list(pick(fields))
            for k in arrays:
                flat[k:k + 1] = flat[k]
            return pack(*flat)

        spec = cls._specs[name] = (klass.id & 0xFFFF, klass.id >> 16, bytes((klass.crc_extra,)),
                                   payload_with_arrays if arrays else payload)
        return spec

    def encoder(self, name: str) -> Callable[[tuple], bytes]:
        """The frame builder of message ``name`` for this system: fields (encode order) -> frame bytes."""
        encoder = self._encoders.get(name)
        if encoder is not None:
            return encoder
        lo, hi, crc_extra, payload_of = self._spec(name)
        header_pack, crc_pack = self._header.pack, self._crc_tail.pack
        sysid, compid, signer = self.sysid, self.compid, self.signer
        flags = 0x01 if signer is not None else 0

        def encode(fields: tuple) -> bytes:
            payload = payload_of(fields).rstrip(b"\0") or b"\0"
            seq = self.seq
            self.seq = (seq + 1) & 0xFF
            body = header_pack(len(payload), flags, 0, seq, sysid, compid, lo, hi) + payload
            frame = b"\xfd" + body + crc_pack(_crc16(body + crc_extra))
            return frame if signer is None else signer.sign(frame)

        self._encoders[name] = encode
        return encode

    def encode(self, name: str, *fields) -> bytes:
        """One frame of message ``name`` (e.g. "ATTITUDE")."""
        return self.encoder(name)(fields)


def _crc16_python(data: bytes) -> int:
    return mavlink.x25crc(data).crc


#: CRC-16/MCRF4XX of MAVLink: the fastcrc extension when pymavlink found it, else pymavlink's own
_crc16 = _mcrf4xx if _mcrf4xx is not None else _crc16_python  # fastcrc starts from 0xFFFF by default


@dataclass(slots=True)
class _Stream:
    """One periodic message: ``encode(fields(t, i))`` is its frame at simulated ``t`` for UAV index ``i``."""

    name: str
    msgid: int
    period: float  # s; <= 0: off
    next_t: float
    fields: Callable[[float, int], tuple | None]  # None: nothing to send now
    encode: Callable[[tuple], bytes]

    def build(self, t: float, i: int) -> bytes | None:
        """The frame at simulated ``t`` (s) for UAV index ``i``, None when there is nothing to send."""
        fields = self.fields(t, i)
        return None if fields is None else self.encode(fields)


@dataclass
class LinkStats:
    """Counters of one vehicle's link (packets)."""

    rx_packets: int = 0
    rx_malformed: int = 0
    rx_bad_signature: int = 0
    rx_foreign_target: int = 0
    rx_unsupported: int = 0
    rx_ignored: int = 0
    rx_fault_dropped: int = 0
    rx_odometry: int = 0
    """ODOMETRY received (the supervisor's motion-capture relay)"""
    tx_frames: int = 0
    tx_datagrams: int = 0
    tx_errors: int = 0
    tx_fault_dropped: int = 0


class MavlinkVehicle:
    """The MAVLink face of one simulated UAV (system id ``sysid``, component 1).

    Parameters
    ----------
    index : int
        Array index of the UAV in the world.
    sysid : int
        MAVLink system id.
    commander : Px4Commander
        Its mode machine.
    destinations : list of (host, port)
        Where streams go (besides peers that talk to it).
    clock : SimClock
        For time_boot_ms / time_usec.
    faults, rng
        Link faults (both directions) and their random generator.
    signing : SigningKey, optional
        With a key, every frame sent is signed and unsigned or wrongly signed frames received
        are dropped and counted (``stats.rx_bad_signature``).
    accuracy : PositioningErrors, optional
        The vehicle's positioning: ESTIMATOR_STATUS reports its ``reported_*`` accuracies (default:
        GPS, as PX4 on GPS and barometer).
    """

    def __init__(self, index: int, sysid: int, commander: Px4Commander, destinations: list[tuple[str, int]],
                 clock: SimClock, faults: LinkFaults, rng: np.random.Generator, bind_host: str = "127.0.0.1",
                 signing: SigningKey | None = None, accuracy: PositioningErrors = GPS_ERRORS):
        self.index = index
        self.accuracy = accuracy
        self.sysid = sysid
        self.commander = commander
        self.clock = clock
        self.destinations = list(dict.fromkeys(destinations))
        self.peers: dict[tuple[str, int], float] = {}
        self.stats = LinkStats()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.sock.bind((bind_host, 0))
        self.address = self.sock.getsockname()
        self.signer = Signer(signing.secret, signing.initial_timestamp()) if signing is not None else None
        self.framer = Framer(sysid, 1, self.signer)
        self.frame = self.framer.encode
        self._rx = mavlink.MAVLink(None)
        self._rx.robust_parsing = True
        if signing is not None:
            self._rx.signing.secret_key = signing.secret
            self._rx.signing.allow_unsigned_callback = None
        self._tx_faults = FaultyLink[bytes](faults, rng) if faults.active else None
        self._rx_faults = FaultyLink[tuple[bytes, tuple[str, int]]](faults, rng) if faults.active else None
        self._text_id = 0
        self._ping_seq = 0
        self._mah_used = 0.0
        self._t_battery = NAN
        self._home_cache: tuple[tuple[float, float, float] | None, tuple[float, float, float]] = (None, (0.0, 0.0, 0.0))
        self.guidance = Guidance((0.0, 0.0, 0.0), 0.0, False)
        self._out: list[bytes] = []
        self._out_bytes = 0
        self._ms = self._us = 0  # time_boot_ms / time_usec of the tick being emitted
        self.tel: FleetTelemetry | None = None
        self._streams = self._make_streams(clock.boot_t)
        self._by_id = {s.msgid: s for s in self._streams}
        self._reschedule()
        self._handlers = {
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: self._on_heartbeat,
            mavlink.MAVLINK_MSG_ID_COMMAND_LONG: self._on_command,
            mavlink.MAVLINK_MSG_ID_COMMAND_INT: self._on_command,
            mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED: self._on_setpoint,
            mavlink.MAVLINK_MSG_ID_SET_MODE: self._on_set_mode,
            mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: self._on_param_list,
            mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ: self._on_param_read,
            mavlink.MAVLINK_MSG_ID_PARAM_SET: self._on_param_set,
            mavlink.MAVLINK_MSG_ID_TIMESYNC: self._on_timesync,
            mavlink.MAVLINK_MSG_ID_PING: self._on_ping,
            mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_LIST: self._on_mission_list,
            mavlink.MAVLINK_MSG_ID_ODOMETRY: self._on_odometry,
        }

    # ------------------------------------------------------------------ life cycle
    def close(self) -> None:
        """Close the socket (idempotent)."""
        try:
            self.sock.close()
        except OSError:
            pass

    # ------------------------------------------------------------------ sending
    def send(self, t: float, buf: bytes) -> None:
        """Queue one frame; :meth:`flush` sends the queue as few datagrams (PX4 batches too)."""
        self._out.append(buf)
        self._out_bytes += len(buf)
        self.stats.tx_frames += 1
        if self._out_bytes >= DATAGRAM_BYTES:
            self.flush(t)

    def flush(self, t: float) -> None:
        """Send the queued frames as one datagram to every destination and live peer, through
        the link faults (which act per datagram, as on a UDP link), and what they now release."""
        if self._out:
            datagram = b"".join(self._out)
            self._out.clear()
            self._out_bytes = 0
            if self._tx_faults is None or self._tx_faults.offer(t, datagram):
                self._sendto(datagram)
        if self._tx_faults is not None:
            for datagram in self._tx_faults.due(t):
                self._sendto(datagram)
            self.stats.tx_fault_dropped = self._tx_faults.dropped

    def _sendto(self, datagram: bytes) -> None:
        for address in self.destinations:
            self._sendto_one(datagram, address)
        for address in self.peers:
            if address not in self.destinations:
                self._sendto_one(datagram, address)

    def _sendto_one(self, datagram: bytes, address: tuple[str, int]) -> None:
        try:
            self.sock.sendto(datagram, address)
            self.stats.tx_datagrams += 1
        except OSError:
            self.stats.tx_errors += 1

    def statustext(self, t: float, severity: int, text: str) -> None:
        """Send a STATUSTEXT, chunked by MAVLink 2's id/chunk_seq when over 50 characters."""
        data = text.encode("utf-8", "replace")
        if len(data) <= 50:
            self.send(t, self.frame("STATUSTEXT", severity, data.ljust(50, b"\0")[:50]))
            return
        self._text_id = self._text_id % 65535 + 1
        for seq, start in enumerate(range(0, len(data), 50)):
            self.send(t, self.frame("STATUSTEXT", severity, data[start:start + 50], self._text_id, seq))

    def ack(self, t: float, command: int, result: int, target: tuple[int, int] = (0, 0)) -> None:
        """COMMAND_ACK for ``command`` with MAV_RESULT ``result``."""
        self.send(t, self.frame("COMMAND_ACK", command, result, 0, 0, target[0], target[1]))

    # ------------------------------------------------------------------ receiving
    def poll(self, t: float, readable: bool = True) -> None:
        """Read and handle every datagram waiting on the socket (bounded per call), then those the
        link faults release; ``readable=False`` (nothing waiting, as a selector found) skips the read."""
        for _ in range(MAX_DATAGRAMS_PER_TICK if readable else 0):
            try:
                data, address = self.sock.recvfrom(4096)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self.stats.rx_malformed += 1
                continue
            if self._rx_faults is not None and not self._rx_faults.offer(t, (data, address)):
                continue
            self._datagram(t, data, address)
        if self._rx_faults is not None:
            for data, address in self._rx_faults.due(t):
                self._datagram(t, data, address)
            self.stats.rx_fault_dropped = self._rx_faults.dropped

    def _datagram(self, t: float, data: bytes, address: tuple[str, int]) -> None:
        rx = self._rx
        try:
            messages = rx.parse_buffer(data) or []
        except Exception:  # pymavlink raises various errors on hostile bytes
            messages = []
            self.stats.rx_malformed += 1
        if rx.buf_len():
            self.stats.rx_malformed += 1
        rx.buf, rx.buf_index, rx.expected_length = bytearray(), 0, mavlink.HEADER_LEN_V1 + 2
        good = False
        for msg in messages:
            if msg.get_type() == "BAD_DATA":
                if self.signer is not None and "signature" in str(getattr(msg, "reason", "")).lower():
                    self.stats.rx_bad_signature += 1
                else:
                    self.stats.rx_malformed += 1
                continue
            good = True
            self.stats.rx_packets += 1
            handler = self._handlers.get(msg.get_msgId())
            if handler is None:
                self.stats.rx_ignored += 1
                continue
            try:
                handler(t, msg)
            except (ValueError, TypeError, OverflowError, struct.error):
                log.debug("sysid %d: dropped malformed %s", self.sysid, msg.get_type(), exc_info=True)
                self.stats.rx_malformed += 1
        if good and address not in self.destinations:
            if address not in self.peers and len(self.peers) >= MAX_PEERS:
                del self.peers[min(self.peers, key=self.peers.get)]
            self.peers[address] = t

    def expire_peers(self, t: float) -> None:
        """Forget peers silent for more than PEER_TIMEOUT_S."""
        for address in [a for a, seen in self.peers.items() if t - seen > PEER_TIMEOUT_S]:
            del self.peers[address]

    def _for_me(self, target_system: int, target_component: int | None = None) -> bool:
        ok = target_system in (0, self.sysid) and (target_component is None or target_component in (0, 1))
        if not ok:
            self.stats.rx_foreign_target += 1
        return ok

    def _on_heartbeat(self, t: float, msg) -> None:
        """A GCS or companion heartbeat: only marks its sender as a peer."""

    # ------------------------------------------------------------------ commands
    def _on_command(self, t: float, msg) -> None:
        if not self._for_me(msg.target_system, msg.target_component):
            return
        params = [msg.param1, msg.param2, msg.param3, msg.param4]
        if msg.get_msgId() == mavlink.MAVLINK_MSG_ID_COMMAND_INT:
            params += [msg.x, msg.y, msg.z]
        else:
            params += [msg.param5, msg.param6, msg.param7]
        target = (msg.get_srcSystem(), msg.get_srcComponent())
        cmd = msg.command
        c = self.commander
        if cmd == mavlink.MAV_CMD_DO_SET_MODE:
            self.ack(t, cmd, ACCEPTED, target)  # PX4's MAVLink receiver answers at once ...
            result = self._set_mode(t, params)  # ... and the commander its real result
        elif cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            force = _finite(params[1]) and int(params[1]) == FORCE_DISARM
            result = c.arm(t, force) if _finite(params[0]) and params[0] > 0.5 else c.disarm(t, force)
        elif cmd == mavlink.MAV_CMD_NAV_LAND:
            result = c.land(t)
        elif cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
            result = c.takeoff(t, params[6] if _finite(params[6]) else NAN)
        elif cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result = c.return_to_launch(t)
        elif cmd == mavlink.MAV_CMD_NAV_LOITER_UNLIM:
            result = c.hold(t)
        elif cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            result = self._request_message(t, params[0])
        elif cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(t, params[0], params[1])
        elif cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            result = self._request_message(t, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        elif cmd == mavlink.MAV_CMD_GET_HOME_POSITION:
            result = self._request_message(t, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
        else:
            self.stats.rx_unsupported += 1
            result = UNSUPPORTED
        self.ack(t, cmd, result, target)
        self._flush_texts(t)

    def _set_mode(self, t: float, params: list[float]) -> int:
        if not all(_finite(x) for x in params[:3]):
            return DENIED
        base, main, sub = (int(x) if 0 <= x < 256 else 0 for x in params[:3])
        if not base & 1 or main == 0:
            return ACCEPTED  # PX4 ignores what it cannot read as a custom mode, and says yes
        return self.commander.set_mode(t, (sub << 24 if main == 4 else 0) | (main << 16))

    def _on_set_mode(self, t: float, msg) -> None:
        if not self._for_me(msg.target_system):
            return
        result = ACCEPTED
        if msg.base_mode & 1 and msg.custom_mode:
            custom = msg.custom_mode if (msg.custom_mode >> 16) & 0xFF == 4 else msg.custom_mode & 0x00FF0000
            result = self.commander.set_mode(t, custom)
        self.ack(t, mavlink.MAV_CMD_DO_SET_MODE, result, (msg.get_srcSystem(), msg.get_srcComponent()))
        self._flush_texts(t)

    def _request_message(self, t: float, msgid: float) -> int:
        if not _finite(msgid):
            return DENIED
        msgid = int(msgid)
        if msgid == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self.send(t, self._autopilot_version())
            return ACCEPTED
        stream = self._by_id.get(msgid)
        if stream is None or self.tel is None:
            return DENIED
        self._ms, self._us = self.clock.boot_ms(t), self.clock.boot_us(t)
        msg = stream.build(t, self.index)
        if msg is None:
            return FAILED
        self.send(t, msg)
        return ACCEPTED

    def _set_interval(self, t: float, msgid: float, interval_us: float) -> int:
        if not (_finite(msgid) and _finite(interval_us)):
            return DENIED
        stream = self._by_id.get(int(msgid))
        if stream is None:
            return DENIED
        if interval_us < 0:
            stream.period = 0.0
        elif interval_us == 0:
            stream.period = 1.0 / (DEFAULT_RATES_HZ.get(stream.name) or REQUESTED_RATES_HZ[stream.name])
        else:
            stream.period = max(interval_us * 1e-6, 0.001)
        stream.next_t = t
        self._reschedule()
        return ACCEPTED

    def _autopilot_version(self):
        uid = 0x4951_0000_0000_0000 | self.sysid
        return self.frame("AUTOPILOT_VERSION", 
            CAPABILITIES, FLIGHT_SW_VERSION, FLIGHT_SW_VERSION, OS_SW_VERSION, 1,
            [0] * 8, [0] * 8, [0] * 8, 0, 0, uid)

    # ------------------------------------------------------------------ setpoints
    def _on_setpoint(self, t: float, msg) -> None:
        if not self._for_me(msg.target_system):
            return
        frame, mask = msg.coordinate_frame, msg.type_mask
        if frame not in (FRAME_LOCAL_NED, FRAME_BODY_NED):
            self.stats.rx_unsupported += 1
            self.statustext(t, SEV_CRITICAL, f"SET_POSITION_TARGET_LOCAL_NED coordinate frame {frame} unsupported\t")
            return
        pos = tuple(NAN if mask & bit else _nan_if_inf(x) for bit, x in zip(_IGNORE_POS, (msg.x, msg.y, msg.z)))
        vel = [NAN if mask & bit else _nan_if_inf(x) for bit, x in zip(_IGNORE_VEL, (msg.vx, msg.vy, msg.vz))]
        if mask & _FORCE or all(math.isnan(x) for x in pos + tuple(vel)):
            self.stats.rx_unsupported += 1  # force or acceleration-only setpoints are not emulated
            return
        if frame == FRAME_BODY_NED and self.tel is not None:
            yaw = self.tel.yaw(self.index)
            c, s = math.cos(yaw), math.sin(yaw)
            bx, by = (0.0 if math.isnan(vel[0]) else vel[0]), (0.0 if math.isnan(vel[1]) else vel[1])
            if not (math.isnan(vel[0]) and math.isnan(vel[1])):
                vel[0], vel[1] = c * bx - s * by, s * bx + c * by
        yaw_sp = NAN if mask & _IGNORE_YAW else _nan_if_inf(msg.yaw)
        rate_sp = NAN if mask & _IGNORE_YAW_RATE else _nan_if_inf(msg.yaw_rate)
        self.commander.on_setpoint(OffboardSetpoint(t, pos, tuple(vel), yaw_sp, rate_sp))

    # ------------------------------------------------------------------ parameters
    def _param_value(self, t: float, name: str) -> None:
        params = self.commander.params
        value, kind = params[name]
        index = list(params).index(name)
        self.send(t, self.frame("PARAM_VALUE", name.encode(), _param_wire(value, kind), kind, len(params), index))

    def _on_param_list(self, t: float, msg) -> None:
        if not self._for_me(msg.target_system, msg.target_component):
            return
        params = self.commander.params
        for name in params:
            self._param_value(t, name)
        digest = zlib.crc32(repr(sorted(params.items())).encode())
        wire = struct.unpack("<f", struct.pack("<I", digest))[0]
        self.send(t, self.frame("PARAM_VALUE", b"_HASH_CHECK", wire, mavlink.MAV_PARAM_TYPE_UINT32, len(params), 65535))

    def _on_param_read(self, t: float, msg) -> None:
        if not self._for_me(msg.target_system, msg.target_component):
            return
        params = self.commander.params
        name = _param_name(msg.param_id)
        if msg.param_index >= 0:
            name = list(params)[msg.param_index] if msg.param_index < len(params) else ""
        if name in params:
            self._param_value(t, name)
        else:
            self.send(t, self.frame("PARAM_ERROR", msg.get_srcSystem(), msg.get_srcComponent(),
                                                     _param_name(msg.param_id).encode(), msg.param_index, 1))

    def _on_param_set(self, t: float, msg) -> None:
        if not self._for_me(msg.target_system, msg.target_component):
            return
        params = self.commander.params
        name = _param_name(msg.param_id)
        if name not in params or not math.isfinite(msg.param_value):
            self.send(t, self.frame("PARAM_ERROR", msg.get_srcSystem(), msg.get_srcComponent(),
                                                     name.encode(), -1, 1 if name not in params else 5))
            return
        _, kind = params[name]
        value = msg.param_value
        if kind == PARAM_INT32:
            value = float(struct.unpack("<i", struct.pack("<f", value))[0])
        params[name] = (value, kind)
        self._param_value(t, name)

    # ------------------------------------------------------------------ small protocols
    def _on_timesync(self, t: float, msg) -> None:
        if msg.tc1 == 0:
            self.send(t, self.frame("TIMESYNC", self.clock.boot_us(t) * 1000, msg.ts1))

    def _on_ping(self, t: float, msg) -> None:
        if msg.target_system == 0:
            self.send(t, self.frame("PING", msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()))

    def _on_odometry(self, t: float, msg) -> None:
        """Counted only: the simulator's estimate is its own (see :mod:`sim_bridge.mocap_publisher`)."""
        self.stats.rx_odometry += 1

    def _on_mission_list(self, t: float, msg) -> None:
        if self._for_me(msg.target_system, msg.target_component):
            self.send(t, self.frame("MISSION_COUNT", msg.get_srcSystem(), msg.get_srcComponent(), 0,
                                                       getattr(msg, "mission_type", 0)))

    def _flush_texts(self, t: float) -> None:
        for severity, text in self.commander.pop_statustexts():
            self.statustext(t, severity, text)

    # ------------------------------------------------------------------ streams
    def emit(self, t: float, tel: FleetTelemetry) -> None:
        """Send the STATUSTEXTs the commander produced and every stream due at simulated ``t``."""
        self.tel = tel
        self._ms, self._us = self.clock.boot_ms(t), self.clock.boot_us(t)
        self._drain_battery(t)
        self._flush_texts(t)
        i, heap, due, send = self.index, self._schedule, t + 1e-9, self.send
        while heap and heap[0][0] <= due:
            _, order, s = heap[0]
            buf = s.build(t, i)
            if buf is not None:
                send(t, buf)
            next_t = s.next_t + s.period
            s.next_t = next_t = next_t if next_t > t else t + s.period
            heapq.heapreplace(heap, (next_t, order, s))
        self.flush(t)

    def _reschedule(self) -> None:
        """Rebuild the stream schedule: (next time, order, stream) of every stream that is on."""
        self._schedule = [(s.next_t, k, s) for k, s in enumerate(self._streams) if s.period > 0.0]
        heapq.heapify(self._schedule)

    def _drain_battery(self, t: float) -> None:
        if not math.isnan(self._t_battery):
            amps = 0.5 + 15.0 * self.tel.rows[self.index][FleetTelemetry.THRUST] if self.commander.armed else 0.5
            self._mah_used += amps * (t - self._t_battery) / 3.6
        self._t_battery = t

    def _battery(self) -> tuple[float, int, int]:
        """(voltage V, current cA, remaining %)."""
        remaining = max(0.0, 1.0 - self._mah_used / _BATTERY_MAH)
        armed = self.commander.armed
        amps = 0.5 + 15.0 * self.tel.rows[self.index][FleetTelemetry.THRUST] if armed else 0.5
        volts = _CELLS * (3.5 + 0.7 * remaining) - 0.01 * amps
        return volts, int(amps * 100), int(round(remaining * 100))

    def _make_streams(self, t0: float) -> list[_Stream]:
        """Every PX4 stream at its default rate; each builder gives its message's fields in encode order."""
        clock, c = self.clock, self.commander
        T = FleetTelemetry
        POS, VEL, TRUE_VEL, RATES, ROLL, PITCH, YAW = T.POS, T.VEL, T.TRUE_VEL, T.RATES, T.ROLL, T.PITCH, T.YAW
        THRUST, CLEARANCE = T.THRUST, T.CLEARANCE

        def heartbeat(t, i):
            return (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, c.base_mode,
                    c.custom_mode, c.system_status(t), 3)

        def attitude(t, i):
            row = self.tel.rows[i]
            r = row[RATES]
            return (self._ms, row[ROLL], row[PITCH], row[YAW], r[0], r[1], r[2])

        def attitude_quaternion(t, i):
            tel = self.tel
            r = tel.rows[i][RATES]
            return (self._ms, *tel.quaternions()[i], r[0], r[1], r[2], _ZEROS_4)

        def global_position_int(t, i):
            tel = self.tel
            lat_e7, lon_e7, alt_m = tel.geodetic()
            row = tel.rows[i]
            v = row[VEL]
            home_alt = self._home_geodetic()[2]
            return (self._ms, lat_e7[i], lon_e7[i], int(alt_m[i] * 1000),
                    int((alt_m[i] - home_alt) * 1000), _cm(v[0]), _cm(v[1]), _cm(v[2]), _cdeg(row[YAW]))

        def highres_imu(t, i):
            tel = self.tel
            lat_e7, lon_e7, alt_m = tel.geodetic()
            accel, mag = tel.imu()
            a, g, mg = accel[i], tel.rows[i][RATES], mag[i]
            press = _pressure_hpa(alt_m[i])
            return (self._us, a[0], a[1], a[2], g[0], g[1], g[2], mg[0], mg[1], mg[2],
                    press, 0.0, alt_m[i], 25.0, 0x1FFF, 0)

        def local_position_ned(t, i):
            row = self.tel.rows[i]
            p, v = row[POS], row[VEL]
            return (self._ms, p[0], p[1], p[2], v[0], v[1], v[2])

        def odometry(t, i):
            tel = self.tel
            row = tel.rows[i]
            p, v, q = row[POS], row[VEL], tel.quaternions()[i]
            yaw = row[YAW]
            cy, sy = math.cos(yaw), math.sin(yaw)
            vb = (cy * v[0] + sy * v[1], -sy * v[0] + cy * v[1], v[2])
            r = row[RATES]
            return (self._us, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD,
                    p[0], p[1], p[2], q, vb[0], vb[1], vb[2], r[0], r[1], r[2],
                    _ZEROS_21, _ZEROS_21, 0, mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100)

        def altitude(t, i):
            tel = self.tel
            lat_e7, lon_e7, alt_m = tel.geodetic()
            amsl = alt_m[i]
            row = tel.rows[i]
            local, clearance = -row[POS][2], row[CLEARANCE]
            return (self._us, amsl, amsl, local, amsl - self._home_geodetic()[2],
                    amsl - clearance, clearance)

        def attitude_target(t, i):
            tel = self.tel
            return (self._ms, 0, tel.quaternions()[i], 0.0, 0.0, 0.0, tel.rows[i][THRUST])

        def distance_sensor(t, i):
            cm = int(min(max(self.tel.rows[i][CLEARANCE], 0.1), 40.0) * 100)
            return (self._ms, 10, 4000, cm, mavlink.MAV_DISTANCE_SENSOR_LASER, 0,
                    mavlink.MAV_SENSOR_ROTATION_PITCH_270, 0)

        def position_target_local_ned(t, i):
            g = self.guidance
            return (self._ms, FRAME_LOCAL_NED, 0b0000_1100_0000_0111,
                    0.0, 0.0, 0.0, g.vel[0], g.vel[1], g.vel[2],
                    0.0, 0.0, 0.0, _finite_or(g.yaw, 0.0), 0.0)

        def servo_output_raw(t, i):
            pwm = int(1000 + 1000 * self.tel.rows[i][THRUST]) if c.armed else 900
            return (self._us & 0xFFFFFFFF, 0, pwm, pwm, pwm, pwm, 0, 0, 0, 0)

        def timesync(t, i):
            return (0, self._us * 1000)

        def vfr_hud(t, i):
            tel = self.tel
            lat_e7, lon_e7, alt_m = tel.geodetic()
            row = tel.rows[i]
            v = row[VEL]
            speed = math.hypot(v[0], v[1])
            return (speed, speed, int(math.degrees(row[YAW])) % 360, int(100 * row[THRUST]),
                    alt_m[i], -v[2])

        def gps_raw_int(t, i):
            tel = self.tel
            lat_e7, lon_e7, alt_m = tel.geodetic()
            v = tel.rows[i][VEL]
            speed = math.hypot(v[0], v[1])
            cog = _cdeg(math.atan2(v[1], v[0])) if speed > 0.1 else 0
            return (self._us, 3, lat_e7[i], lon_e7[i], int(alt_m[i] * 1000),
                    70, 90, _cm(speed) & 0xFFFF, cog, 10, int(alt_m[i] * 1000), 300, 500, 100, 0, 0)

        def extended_sys_state(t, i):
            return (0, c.landed_state)

        def sys_status(t, i):
            volts, centiamps, remaining = self._battery()
            health = _SENSORS | (_PREARM_CHECK if c.system_status(t) != 0 or c.armed else 0)
            return (_SENSORS | _PREARM_CHECK, _SENSORS | _PREARM_CHECK, health, 250,
                    int(volts * 1000), centiamps, remaining, 0, 0, 0, 0, 0, 0)

        def estimator_status(t, i):
            a = self.accuracy
            vertical = a.reported_epv_m if c.armed else a.reported_epv_rest_m
            return (self._us, 0x3FF, 0.01, 0.01, 0.01, 0.01, 0.01, 0.0, a.reported_eph_m, vertical)

        def mission_current(t, i):
            return (0, 0, mavlink.MISSION_STATE_NO_MISSION, 0)

        def open_drone_id_location(t, i):
            tel = self.tel
            lat_e7, lon_e7, alt_m = tel.geodetic()
            v = tel.rows[i][VEL]
            speed = math.hypot(v[0], v[1])
            airborne = 1 if c.landed else 2
            direction = _cdeg(math.atan2(v[1], v[0])) // 100 if speed > 0.1 else 361
            height = alt_m[i] - self._home_geodetic()[2]
            stamp = ((clock.unix_us(t) / 1e6) % 3600.0)
            return (0, 0, [0] * 20, airborne, direction, _cm(speed) & 0xFFFF,
                    _cm(-v[2]), lat_e7[i], lon_e7[i], alt_m[i], alt_m[i],
                    0, height, 10, 4, 3, 3, stamp, 1)

        def open_drone_id_system(t, i):
            home = self._home_geodetic()
            return (0, 0, [0] * 20, 1, 0, int(home[0] * 1e7), int(home[1] * 1e7), 1, 0,
                    -1000.0, -1000.0, 0, 0, home[2], int(clock.unix_us(t) / 1e6) - 1546300800)

        def ping(t, i):
            self._ping_seq = (self._ping_seq + 1) & 0xFFFFFFFF
            return (self._us, self._ping_seq, 0, 0)

        def scaled_pressure(t, i):
            return (self._ms, _pressure_hpa(self.tel.geodetic()[2][i]), 0.0, 2500)

        def system_time(t, i):
            return (clock.unix_us(t), self._ms)

        def battery_status(t, i):
            volts, centiamps, remaining = self._battery()
            cell = int(volts * 1000 / _CELLS)
            return (0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767,
                    [cell] * _CELLS + [65535] * 6, centiamps, int(self._mah_used), -1, remaining)

        def current_mode(t, i):
            mode = Mode(c.custom_mode)
            return (_STANDARD_MODE.get(mode, 0), c.custom_mode, c.custom_mode)

        def home_position(t, i):
            lat, lon, alt = self._home_geodetic()
            h = c.home
            return (int(round(lat * 1e7)), int(round(lon * 1e7)), int(alt * 1000),
                    h[0], h[1], h[2], [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, self._us)

        def vibration(t, i):
            return (self._us, 0.01, 0.01, 0.01, 0, 0, 0)

        def hil_state_quaternion(t, i):
            tel = self.tel
            row = tel.rows[i]
            lat_e7, lon_e7, alt_mm = tel.true_geodetic()
            v, r = row[TRUE_VEL], row[RATES]
            return (0, tel.quaternions()[i], r[0], r[1], r[2], lat_e7[i], lon_e7[i], alt_mm[i],
                    _cm(v[0]), _cm(v[1]), _cm(v[2]), 0, 0, 0, 0, 0)

        builders = locals()
        rates = [(name, 1.0 / hz) for name, hz in DEFAULT_RATES_HZ.items()] + [(name, 0.0) for name in REQUESTED_RATES_HZ]
        return [_Stream(name, MSG_IDS[name], period, t0, builders[name.lower()], self.framer.encoder(name))
                for name, period in rates]

    def _home_geodetic(self) -> tuple[float, float, float]:
        """Home (lat deg, lon deg, alt m AMSL), recomputed only when the commander moves home."""
        h = self.commander.home
        if self._home_cache[0] != h:
            tel = self.tel
            local = tel.local_origin_enu[self.index]
            lat, lon, alt = tel.frame.to_geodetic(np.array([[local[0] + h[1], local[1] + h[0], local[2] - h[2]]]))
            self._home_cache = (h, (float(lat[0]), float(lon[0]), float(alt[0])))
        return self._home_cache[1]


def _param_name(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.split("\0")[0]


def _param_wire(value: float, kind: int) -> float:
    """PX4's byte-wise encoding: integer parameters travel as their int32 bits in the float."""
    if kind == PARAM_INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return value


def _finite(x: float) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x)


def _finite_or(x: float, default: float) -> float:
    return x if math.isfinite(x) else default


def _nan_if_inf(x: float) -> float:
    return x if math.isfinite(x) else NAN


def _cm(x: float) -> int:
    return int(max(-32767.0, min(32767.0, x * 100.0)))


def _cdeg(yaw: float) -> int:
    return int(math.degrees(yaw) * 100.0) % 36000


def _pressure_hpa(alt_m: float) -> float:
    return 1013.25 * (1.0 - 2.25577e-5 * alt_m) ** 5.25588
