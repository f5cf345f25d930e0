"""The supervisor's MAVLink link to PX4 vehicles (pymavlink), one connection per UAV.

Default connection strings follow PX4 SITL's multi-vehicle convention: UAV ``i`` (1-based, in
config order) on ``udpin:0.0.0.0:14540+i-1``; ``uavs[k].mavlink.url`` overrides it. The
supervisor speaks as system ``mavlink.system_id`` (245 by default; QGroundControl is 255),
component 190 (a ground station), sends a GCS HEARTBEAT at 1 Hz on every link (the links'
phases spread over the second), and writes every message it sends and receives to the tlog.

Telemetry used: HEARTBEAT (armed, custom_mode, system_status), GLOBAL_POSITION_INT (position and
velocity in the world ENU frame through the mission origin; ``alt`` AMSL, never
``relative_alt``), or LOCAL_POSITION_NED when the UAV's config gives ``local_origin_enu`` and
for every ``external_vision`` UAV (its local frame is then the motion-capture frame, which is the
world frame: origin zero);
EXTENDED_SYS_STATE (landed_state), COMMAND_ACK, STATUSTEXT, and TIMESYNC answers: with its 1 Hz
heartbeat the link sends each vehicle a TIMESYNC request (``tc1 = 0``, ``ts1`` the supervisor
clock in ns); PX4 answers with ``ts1`` echoed, and the time from request to the poll that reads
the answer is one round trip (``VehicleState.round_trips``). Messages from other system ids,
and bytes that do not parse, are dropped and counted. With a signing key (``mavlink.signing``)
everything sent is signed and unsigned or wrongly signed frames are dropped and counted.

Motion capture: :meth:`MavlinkUavLink.send_odometry` sends a pose as ODOMETRY
(:mod:`gcs.links.odometry`), logged to the tlog like every command. An ``external_vision``
vehicle has no GPS and so no global origin; PX4 then refuses its modes that need a global
position (AUTO.LOITER, which it boots in and which its offboard-loss failsafe Hold uses, AUTO.RTL):
with each stream trim (below) the link sends it SET_GPS_GLOBAL_ORIGIN with the config's origin
latitude and longitude, so that its local frame, the motion-capture frame, is anchored where the
world frame is. The origin altitude sent is 0 m: PX4 v1.17's EKF2 keeps the global altitude
when an origin altitude it already holds changes, so a vehicle already fusing vision height
would see its local z jump by the difference (measured on PX4 SITL: +488 m for an origin at
488 m AMSL, and the vehicle climbed to 90 m chasing it); with 0 the local z stays the vision
height, and PX4's global altitude reads as the height above the world origin.

Setpoints: SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED with type_mask 2503
(velocity + yaw, what MAVSDK sends); PX4 reads the velocity in NED regardless of the EKF origin.

Received datagrams are cut into frames and checked by :mod:`gcs.links.mavlink_wire` without
building a pymavlink message per frame: positions are unpacked straight from the payload, only
the rare types read by field (:data:`DECODED`) go through pymavlink, and the tlog gets each
frame's bytes as received (stamped with the Unix time it was read). Setpoints are packed by a
:class:`~gcs.links.mavlink_wire.FrameEncoder`.

Taking telemetry in is split in two so that the control tick does little of it. Between ticks
the supervisor calls :meth:`MavlinkUavLink.wait`, which sleeps, then reads every UDP socket that
has data (``selectors``) and cuts, checks, counts, logs and decodes what it finds into each
vehicle's :class:`TelemetryInbox`; :meth:`MavlinkUavLink.poll`, at the start of the tick, reads
what came since the same way and then moves every inbox into its
:class:`~gcs.links.base.VehicleState`, stamped with the poll's ``now``. A state therefore reads
exactly as if the poll had read every datagram itself (a TIMESYNC round trip still ends at the
poll that takes the answer in), whoever did the reading.

PX4 streams some 30 message types on its offboard link (ATTITUDE alone at 100 Hz); parsing what
the supervisor never reads is most of its CPU. On a vehicle's first heartbeat, on its first after
a silence of ``RETRIM_AFTER_SILENCE_S`` (it may have restarted), and once more a second later in
case of loss, the link asks it with SET_MESSAGE_INTERVAL (interval -1) to stop the streams in
:data:`UNUSED_STREAMS`; PX4 honours it, and a vehicle that does not simply keeps streaming.
"""
from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import logging
import selectors
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from gcs.config import Config, UavConfig
from gcs.frames import global_position_int_to_enu, ned_to_enu, yaw_enu_to_ned
from gcs.links.base import ARMED_FLAG, SENSOR_PREARM_CHECK, CommandAck, VehicleState
from gcs.links.odometry import odometry_message
from gcs.links.params import PARAM_TYPE_REAL32, decode_param_value, encode_param_value
from gcs.mocap import MocapPose
from gcs.links.mavlink_wire import FrameEncoder, Packet, packet_of, split_datagram, unpack
from gcs.config import SigningKey

log = logging.getLogger(__name__)

GCS_COMPONENT_ID = 190  # MAV_COMP_ID_MISSIONPLANNER; the system id is the config's mavlink.system_id
MASK_VELOCITY_YAW = 2503
FRAME_LOCAL_NED = 1
MAX_MESSAGES_PER_POLL = 2000
HEARTBEAT_PERIOD_S = 1.0  # GCS HEARTBEAT and TIMESYNC request to each vehicle
RETRIM_AFTER_SILENCE_S = 3.0  # a vehicle silent this long may have restarted: trim its streams again
MAX_ROUND_TRIP_S = 5.0  # a TIMESYNC answer later than this (or from the future) is not ours
INBOX_LIMIT = 32  # queued ACKs, STATUSTEXTs and TIMESYNC answers per vehicle between two polls
CMD_SET_MESSAGE_INTERVAL = 511
EXTERNAL_VISION_ORIGIN_ALT_MM = 0  # SET_GPS_GLOBAL_ORIGIN altitude of an external_vision vehicle (module docstring)
#: PX4 onboard-link streams the supervisor does not read (message ids)
UNUSED_STREAMS = (30, 31, 105, 331, 83, 36, 132, 74, 141, 85, 29, 12901, 12904, 4, 2, 42, 436, 147)
HEARTBEAT_ID = mavlink.MAVLINK_MSG_ID_HEARTBEAT
GLOBAL_POSITION_INT_ID = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
LOCAL_POSITION_NED_ID = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
TIMESYNC_ID = mavlink.MAVLINK_MSG_ID_TIMESYNC
#: message ids read field by field through pymavlink (rare: 1-5 Hz); positions are unpacked directly
DECODED = frozenset((HEARTBEAT_ID, mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, mavlink.MAVLINK_MSG_ID_COMMAND_ACK,
                     mavlink.MAVLINK_MSG_ID_STATUSTEXT, mavlink.MAVLINK_MSG_ID_SYS_STATUS,
                     mavlink.MAVLINK_MSG_ID_ESTIMATOR_STATUS, mavlink.MAVLINK_MSG_ID_GPS_RAW_INT,
                     mavlink.MAVLINK_MSG_ID_PARAM_VALUE))
GLOBAL_POSITION_INT = mavlink.MAVLink_global_position_int_message.unpacker  # time_boot_ms lat lon alt rel vx vy vz hdg
LOCAL_POSITION_NED = mavlink.MAVLink_local_position_ned_message.unpacker  # time_boot_ms x y z vx vy vz
TIMESYNC = mavlink.MAVLink_timesync_message.unpacker  # tc1 ts1 (ns)
SETPOINT = FrameEncoder(mavlink.MAVLink_set_position_target_local_ned_message)
assert mavlink.MAVLink_set_position_target_local_ned_message.ordered_fieldnames[:7] == [
    "time_boot_ms", "x", "y", "z", "vx", "vy", "vz"]


def default_url(index: int) -> str:
    """PX4 SITL's offboard port of the ``index``-th UAV (0-based): ``udpin:0.0.0.0:14540+index``."""
    return f"udpin:0.0.0.0:{14540 + index}"


def uav_system_id(uav: UavConfig) -> int:
    """The MAVLink system id of a UAV (config's ``mavlink.system_id``, else its UAV id)."""
    return uav.mavlink.system_id or uav.id


@dataclass
class TelemetryInbox:
    """What one vehicle said since the link's last poll, decoded but not yet stamped.

    Positions and velocities (world ENU, m and m/s) and the heartbeat's and EXTENDED_SYS_STATE's
    fields keep only the newest; ACKs (command, result), STATUSTEXTs (severity, text) and the
    ``ts1`` of TIMESYNC answers (the supervisor-clock time of the request, s) are queued, at most
    :data:`INBOX_LIMIT` each.
    """

    position: np.ndarray | None = None
    velocity: np.ndarray | None = None
    heartbeat: tuple[bool, int, int] | None = None
    """armed, custom_mode, system_status"""
    landed_state: int | None = None
    prearm_ok: bool | None = None
    accuracy: tuple[float, float] | None = None
    """ESTIMATOR_STATUS pos_horiz_accuracy, pos_vert_accuracy (m)"""
    gps_fix_type: int | None = None
    params: dict[str, tuple[float, int]] = field(default_factory=dict)
    """name -> (value, MAV_PARAM_TYPE)"""
    acks: deque = field(default_factory=lambda: deque(maxlen=INBOX_LIMIT))
    statustexts: deque = field(default_factory=lambda: deque(maxlen=INBOX_LIMIT))
    timesync_requests_s: deque = field(default_factory=lambda: deque(maxlen=INBOX_LIMIT))


class MavlinkUavLink:
    """pymavlink connections to every configured UAV; see the module docstring."""

    def __init__(self, config: Config, tlog=None, signing: SigningKey | None = None):
        self.config = config
        self._tlog = tlog
        self._states: dict[int, VehicleState] = {}
        self._inboxes: dict[int, TelemetryInbox] = {}
        self._connections: dict[int, object] = {}
        self._local_origin: dict[int, np.ndarray] = {}
        self._external_vision: set[int] = set()
        self._param_types: dict[int, dict[str, int]] = {uav.id: {} for uav in config.uavs}
        self._heartbeat_due: dict[int, float] = {}  # per UAV, supervisor clock (s); phases set at the first poll
        for k, uav in enumerate(config.uavs):
            url = uav.mavlink.url or default_url(k)
            try:
                connection = mavutil.mavlink_connection(url, source_system=config.mavlink.system_id,
                                                        source_component=GCS_COMPONENT_ID, dialect="common")
            except OSError as error:  # a port taken, a device missing: say which
                for opened in self._connections.values():
                    opened.close()
                raise OSError(f"UAV {uav.id}: cannot open {url}: {error.strerror or error}") from None
            if signing is not None:  # unsigned or wrongly signed frames then parse as BAD_DATA: dropped
                connection.setup_signing(signing.secret, sign_outgoing=True, allow_unsigned_callback=None,
                                         initial_timestamp=signing.initial_timestamp())
            self._connections[uav.id] = connection
            self._states[uav.id] = VehicleState(uav_id=uav.id, system_id=uav_system_id(uav))
            self._inboxes[uav.id] = TelemetryInbox()
            if uav.positioning == "external_vision":
                self._local_origin[uav.id] = np.zeros(3)
                self._external_vision.add(uav.id)
            elif uav.mavlink.local_origin_enu is not None:
                self._local_origin[uav.id] = np.array(uav.mavlink.local_origin_enu, dtype=float)
        self._selector: selectors.BaseSelector | None = None
        if all(isinstance(c, mavutil.mavudp) for c in self._connections.values()):
            self._selector = selectors.DefaultSelector()
            for uav_id, connection in self._connections.items():
                self._selector.register(connection.port, selectors.EVENT_READ, uav_id)
        self._signing = signing
        self._trim_due: dict[int, list[float]] = {}
        self._unlogged_setpoints: list[tuple[bytes, float]] = []  # (frame, Unix time sent), for the tlog
        self.sent = 0
        self.received = 0

    # ----------------------------------------------------------------- receiving
    def state(self, uav_id: int) -> VehicleState:
        return self._states[uav_id]

    def poll(self, now: float) -> None:
        """Take in what has arrived (non-blocking) and stamp everything received since the last
        poll with ``now`` (supervisor clock, s)."""
        self._receive(self._ready())
        for uav_id, state in self._states.items():
            self._stamp(state, self._inboxes[uav_id], now)

    def after_setpoints(self, now: float) -> None:
        """Log the setpoints just sent, then send what is due: the 1 Hz GCS heartbeat and TIMESYNC
        request, and the stream trims (see the module docstring); ``now`` is the tick's time (s)."""
        self._log_setpoints()
        self._send_heartbeats(now)
        for uav_id, due in self._trim_due.items():
            if due and now >= due[0]:
                due.pop(0)
                self._trim_streams(uav_id, now)

    def _send_heartbeats(self, now: float) -> None:
        """Each vehicle's GCS HEARTBEAT and TIMESYNC request, every :data:`HEARTBEAT_PERIOD_S`.

        The vehicles' phases are spread over the period from the first poll on, so a poll sends
        a few of them, not every vehicle's at once.
        """
        if not self._heartbeat_due:
            n = len(self._connections)
            self._heartbeat_due = {uav_id: now + k * HEARTBEAT_PERIOD_S / n for k, uav_id in enumerate(self._connections)}
        for uav_id, due in self._heartbeat_due.items():
            if now >= due:
                self._heartbeat_due[uav_id] = now + HEARTBEAT_PERIOD_S
                self._send(uav_id, lambda mav: mav.heartbeat_encode(mavutil.mavlink.MAV_TYPE_GCS,
                                                                     mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                                                     mavutil.mavlink.MAV_STATE_ACTIVE))
                self._send(uav_id, lambda mav: mav.timesync_encode(0, int(now * 1e9)))

    def wait(self, timeout_s: float) -> None:
        """Sleep ``timeout_s`` (wall clock, s), then take in whatever arrived meanwhile.

        Called between ticks: the datagrams are cut, checked, logged and decoded, and the next
        :meth:`poll` only stamps them (see the module docstring).
        """
        if timeout_s > 0:
            time.sleep(timeout_s)
        self._receive(self._ready())

    def _ready(self) -> list[int]:
        """The UAVs whose connection has data waiting; every UAV when a connection cannot be
        watched (not UDP: pymavlink's stream parser may hold whole messages)."""
        if self._selector is None:
            return list(self._connections)
        return [key.data for key, _ in self._selector.select(0.0)]

    def _receive(self, uav_ids: list[int]) -> None:
        for uav_id in uav_ids:
            state = self._states[uav_id]
            for packet in receive(self._connections[uav_id], state, DECODED):
                self._file(state, packet)

    def _file(self, state: VehicleState, packet: Packet) -> None:
        """Count, log and decode one received frame into the vehicle's inbox (not yet stamped)."""
        if packet.system != state.system_id:
            state.dropped += 1
            return
        self.received += 1
        if self._tlog is not None:
            self._tlog.write(packet.raw, time.time())
        inbox = self._inboxes[state.uav_id]
        msgid = packet.msgid
        if msgid == GLOBAL_POSITION_INT_ID:
            if state.uav_id not in self._local_origin:
                _, lat, lon, alt, _, vx, vy, vz, _ = unpack(packet, GLOBAL_POSITION_INT)
                self._file_position(state, inbox, *global_position_int_to_enu(lat, lon, alt, vx, vy, vz,
                                                                              self.config.origin))
            return
        if msgid == LOCAL_POSITION_NED_ID:
            origin = self._local_origin.get(state.uav_id)
            if origin is not None:
                _, x, y, z, vx, vy, vz = unpack(packet, LOCAL_POSITION_NED)
                self._file_position(state, inbox, origin + ned_to_enu(np.array([x, y, z])),
                                    ned_to_enu(np.array([vx, vy, vz])))
            return
        if msgid == TIMESYNC_ID:
            tc1, ts1 = unpack(packet, TIMESYNC)[:2]
            if tc1 != 0:  # an answer (to one of ours if its ts1 is a recent supervisor time: see _stamp)
                inbox.timesync_requests_s.append(ts1 * 1e-9)
            return
        msg = packet.message
        if msg is None or (msgid == HEARTBEAT_ID and packet.component != 1):
            return
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            inbox.heartbeat = (bool(msg.base_mode & ARMED_FLAG), int(msg.custom_mode), int(msg.system_status))
        elif kind == "EXTENDED_SYS_STATE":
            inbox.landed_state = int(msg.landed_state)
        elif kind == "COMMAND_ACK":
            inbox.acks.append((int(msg.command), int(msg.result)))
        elif kind == "STATUSTEXT":
            inbox.statustexts.append((int(msg.severity), str(msg.text)))
        elif kind == "SYS_STATUS":
            inbox.prearm_ok = bool(msg.onboard_control_sensors_health & SENSOR_PREARM_CHECK)
        elif kind == "ESTIMATOR_STATUS":
            inbox.accuracy = (float(msg.pos_horiz_accuracy), float(msg.pos_vert_accuracy))
        elif kind == "GPS_RAW_INT":
            inbox.gps_fix_type = int(msg.fix_type)
        elif kind == "PARAM_VALUE" and len(inbox.params) < INBOX_LIMIT * 8:
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode("ascii", "replace")
            inbox.params[name.rstrip("\x00")] = (decode_param_value(float(msg.param_value), int(msg.param_type)),
                                                int(msg.param_type))

    @staticmethod
    def _file_position(state: VehicleState, inbox: TelemetryInbox, position: np.ndarray,
                       velocity: np.ndarray) -> None:
        if np.isfinite(position).all() and np.isfinite(velocity).all():
            inbox.position, inbox.velocity = position, velocity
        else:
            state.dropped += 1

    def _stamp(self, state: VehicleState, inbox: TelemetryInbox, now: float) -> None:
        """Move what ``inbox`` holds into ``state``, everything stamped ``now`` (supervisor clock, s)."""
        if inbox.position is not None:
            state.position, state.velocity, state.position_time = inbox.position, inbox.velocity, now
            inbox.position = inbox.velocity = None
        if inbox.heartbeat is not None:
            if now - state.heartbeat_time > RETRIM_AFTER_SILENCE_S:  # first heartbeat, or back after a restart
                self._trim_due[state.uav_id] = [now, now + 1.0]
            state.heartbeat_time = now
            state.armed, state.custom_mode, state.system_status = inbox.heartbeat
            inbox.heartbeat = None
        if inbox.landed_state is not None:
            state.landed_state, inbox.landed_state = inbox.landed_state, None
        if inbox.prearm_ok is not None:
            state.prearm_ok, inbox.prearm_ok = inbox.prearm_ok, None
        if inbox.accuracy is not None:
            (state.horizontal_accuracy_m, state.vertical_accuracy_m), inbox.accuracy = inbox.accuracy, None
        if inbox.gps_fix_type is not None:
            state.gps_fix_type, inbox.gps_fix_type = inbox.gps_fix_type, None
        if inbox.params:
            for name, (value, param_type) in inbox.params.items():
                state.params[name] = value
                self._param_types[state.uav_id][name] = param_type
            inbox.params.clear()
        while inbox.acks:
            command, result = inbox.acks.popleft()
            state.acks.append(CommandAck(command=command, result=result, time=now))
        while inbox.statustexts:
            severity, text = inbox.statustexts.popleft()
            state.statustexts.append((now, severity, text))
        while inbox.timesync_requests_s:
            round_trip = now - inbox.timesync_requests_s.popleft()
            if 0.0 <= round_trip <= MAX_ROUND_TRIP_S:  # an answer to one of our requests
                state.round_trips.append(round_trip)

    # ----------------------------------------------------------------- sending
    def _send(self, uav_id: int, build) -> None:
        """Send the pymavlink message ``build(mav)`` (commands, heartbeats: a few a second) and log it."""
        connection = self._connections[uav_id]
        msg = build(connection.mav)
        try:
            connection.mav.send(msg)
        except OSError as error:  # no peer yet (udpin before the first packet) or a dead socket
            log.debug("UAV %d: send failed: %s", uav_id, error)
            return
        self._sent(msg.get_msgbuf())

    def _sent(self, frame: bytes) -> None:
        self.sent += 1
        if self._tlog is not None:
            self._tlog.write(frame, time.time())

    def send_velocity(self, uav_id: int, velocity_enu: np.ndarray, yaw_enu_rad: float, now: float) -> None:
        state = self._states[uav_id]
        connection = self._connections[uav_id]
        east, north, up = np.asarray(velocity_enu, dtype=float).tolist()  # ENU -> NED: (north, east, -up)
        frame = SETPOINT.encode(connection.mav, int(now * 1000) & 0xFFFFFFFF, 0.0, 0.0, 0.0, north, east, -up,
                                0.0, 0.0, 0.0, yaw_enu_to_ned(yaw_enu_rad), 0.0, MASK_VELOCITY_YAW, state.system_id, 1,
                                FRAME_LOCAL_NED)
        try:
            connection.write(frame)
        except OSError as error:
            log.debug("UAV %d: send failed: %s", uav_id, error)
            return
        self.sent += 1
        self._unlogged_setpoints.append((frame, time.time()))

    def _log_setpoints(self) -> None:
        """Write the setpoints sent since the last call to the tlog, stamped when they were sent."""
        if self._tlog is not None:
            for frame, unix_time_s in self._unlogged_setpoints:
                self._tlog.write(frame, unix_time_s)
        self._unlogged_setpoints.clear()

    def _trim_streams(self, uav_id: int, now: float) -> None:
        """Ask the vehicle to stop the streams the supervisor does not read (see the module docstring);
        LOCAL_POSITION_NED too unless the UAV's positions come from it (``local_origin_enu``, external vision)."""
        unused = UNUSED_STREAMS if uav_id in self._local_origin else (*UNUSED_STREAMS, LOCAL_POSITION_NED_ID)
        for message_id in unused:
            self.send_command(uav_id, CMD_SET_MESSAGE_INTERVAL, (float(message_id), -1.0), now)
        if uav_id in self._external_vision:
            self._set_global_origin(uav_id)

    def _set_global_origin(self, uav_id: int) -> None:
        """SET_GPS_GLOBAL_ORIGIN: the config's origin latitude and longitude, altitude 0 (see the module
        docstring), as the vehicle's EKF origin."""
        origin, system_id = self.config.origin, self._states[uav_id].system_id
        self._send(uav_id, lambda mav: mav.set_gps_global_origin_encode(
            system_id, round(origin.lat_deg * 1e7), round(origin.lon_deg * 1e7), EXTERNAL_VISION_ORIGIN_ALT_MM))

    def send_odometry(self, uav_id: int, pose: MocapPose, now: float) -> None:
        self._send(uav_id, lambda mav: odometry_message(mav, pose))

    def send_command(self, uav_id: int, command: int, params: tuple[float, ...], now: float) -> None:
        state = self._states[uav_id]
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        self._send(uav_id, lambda mav: mav.command_long_encode(state.system_id, 1, command, 0, *p[:7]))

    def request_params(self, uav_id: int, names: list[str], now: float) -> None:
        state = self._states[uav_id]
        for name in names:
            self._send(uav_id, lambda mav: mav.param_request_read_encode(state.system_id, 1, name.encode("ascii"), -1))

    def set_param(self, uav_id: int, name: str, value: float, now: float) -> None:
        state = self._states[uav_id]
        param_type = self._param_types[uav_id].get(name, PARAM_TYPE_REAL32)
        wire_value = encode_param_value(value, param_type)
        self._send(uav_id, lambda mav: mav.param_set_encode(state.system_id, 1, name.encode("ascii"), wire_value,
                                                             param_type))

    def close(self) -> None:
        if self._tlog is None or not self._tlog.closed:
            self._log_setpoints()
        if self._signing is not None and self._connections:
            self._signing.save_timestamp(max(c.mav.signing.timestamp for c in self._connections.values()))
        for connection in self._connections.values():
            try:
                connection.close()
            except OSError:
                pass
        self._connections.clear()
        if self._selector is not None:
            self._selector.close()
            self._selector = None


def receive(connection, state: VehicleState, decode: frozenset[int] = frozenset()) -> list[Packet]:
    """Every valid frame that has arrived on ``connection`` (non-blocking); bad data counted in ``state.dropped``.

    On UDP each datagram is cut into frames on its own (:func:`~gcs.links.mavlink_wire.split_datagram`):
    a MAVLink packet never spans datagrams, so a truncated or garbage datagram cannot swallow
    the good packets that follow it. Frames of an id in ``decode`` carry their pymavlink
    message. Other connections (TCP, serial) go through pymavlink's stream parser.
    """
    packets: list[Packet] = []
    udp = isinstance(connection, mavutil.mavudp)
    for _ in range(MAX_MESSAGES_PER_POLL):
        try:
            if not udp:
                msg = connection.recv_msg()
                if msg is None:
                    break
                if msg.get_type() == "BAD_DATA":
                    state.dropped += 1
                else:
                    packets.append(packet_of(msg))
                continue
            datagram = connection.recv()
            if not datagram:
                break
            good, bad = split_datagram(datagram, connection.mav, decode)
            packets.extend(good)
            state.dropped += bad
        except (OSError, ValueError, mavlink.MAVError) as error:  # a broken datagram never stops the loop
            state.dropped += 1
            log.debug("UAV %d: unreadable data dropped: %s", state.uav_id, error)
    return packets
