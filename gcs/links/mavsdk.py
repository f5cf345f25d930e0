"""The supervisor's link to PX4 vehicles through MAVSDK 4.x (in-process, the ``mavsdk`` package).

Same interface and the same meaning as :class:`gcs.links.mavlink.MavlinkUavLink`; choose it with
``supervisor.link: mavsdk``. One ``Mavsdk`` instance speaks as system ``mavlink.system_id``, component 190 (a
ground station; MAVSDK sends the 1 Hz GCS HEARTBEAT itself) and holds one connection per
distinct ``uavs[k].mavlink.url`` (pymavlink syntax, default PX4 SITL's ``udpin:0.0.0.0:14540+k``;
``udpin:H:P`` becomes MAVSDK's ``udpin://H:P``, likewise ``udpout``, ``tcp`` and ``tcpin``). A
background thread waits for each UAV's autopilot (its MAVLink system id, component 1) to appear,
then subscribes to its telemetry; MAVSDK's callbacks (on MAVSDK's own thread) only store the
newest values, and :meth:`MavsdkUavLink.poll` moves them into the :class:`VehicleState`, stamped
with the supervisor clock's ``now``, exactly as the pymavlink link stamps each message it drains.

Telemetry used (all world ENU through the mission origin, SI units):

- position and velocity: ``Telemetry.position()`` (GLOBAL_POSITION_INT lat/lon and ``alt``
  AMSL as ``absolute_altitude_m``, never the relative altitude) with ``Telemetry.velocity_ned()``
  (GLOBAL_POSITION_INT vx/vy/vz); or, when the UAV's config gives ``local_origin_enu``,
  ``Telemetry.position_velocity_ned()`` (LOCAL_POSITION_NED) offset by that origin;
- ``Telemetry.armed()``; ``Telemetry.flight_mode()`` mapped to PX4's custom_mode word
  (:data:`FLIGHT_MODE_CUSTOM_MODE`) so that ``VehicleState.mode`` reads ``"OFFBOARD"``,
  ``"AUTO.LOITER"``, ...; ``Telemetry.landed_state()`` (same numbering as EXTENDED_SYS_STATE);
  ``Telemetry.status_text()``;
- the raw HEARTBEAT through ``MavlinkDirect`` for ``heartbeat_time`` and ``system_status``
  (MAVSDK's telemetry does not expose either), and likewise SYS_STATUS (PX4's pre-arm check bit),
  ESTIMATOR_STATUS (position accuracies) and GPS_RAW_INT (fix type), read as the pymavlink link
  reads them.

Parameters: ``Param.get_param_int`` / ``get_param_float`` and ``set_param_*`` (MAVSDK knows each
parameter's type and its byte-wise encoding). They block, so one worker thread per link runs them
in order; each answer lands in the state's ``params`` at the next poll, a parameter MAVSDK cannot
read (timeout, no such parameter) never does, as a lost PARAM_VALUE would not.

Setpoints: ``Offboard.set_velocity_ned`` (velocity + yaw, NED, yaw in degrees; MAVSDK sends
SET_POSITION_TARGET_LOCAL_NED with type_mask 2503, as the pymavlink link does). MAVSDK then
resends the last setpoint at 20 Hz on its own, which would keep PX4's offboard-loss failsafe
(COM_OF_LOSS_T) from ever firing after the supervisor stops streaming to a UAV (landed,
failed). So once a UAV has had no setpoint for :data:`SETPOINT_SILENCE_S` of supervisor time
and over at least :data:`SILENT_POLLS` polls (so that one long stall of the loop, which MAVSDK's
resend covers, does not count), the link calls ``Offboard.stop()``: MAVSDK's resend stops and
PX4 switches to HOLD (AUTO.LOITER), where the pymavlink link would leave it to PX4's own failsafe.

Not served: motion capture (``external_vision`` UAVs; ``safeland supervise`` refuses them with this
link).

Commands (the supervisor's COMMAND_LONGs) become MAVSDK calls:

- DO_SET_MODE main mode 6 (OFFBOARD): ``Offboard.start()``; main 4 sub 3 (AUTO.LOITER):
  ``Offboard.stop()``;
- ARM_DISARM 1: ``Action.arm()`` (``arm_force()`` with param2 21196); 0: ``Action.disarm()``;
- ARM_DISARM 0 with param2 21196 (forced disarm, which ``Action.kill()`` is not) and every other
  command: sent verbatim as a COMMAND_LONG through ``MavlinkDirect.send_command``, whose
  answer is PX4's own COMMAND_ACK;
- NAV_LAND: ``Action.land()``.

Each MAVSDK result becomes a :class:`CommandAck` with PX4's result code
(:data:`ACTION_RESULTS`, :data:`OFFBOARD_RESULTS`): success 0, busy 1, denied 2, unsupported 3,
failed 4; a timeout, no system or a connection error gives no ACK (as a lost COMMAND_ACK would),
and the mission's bounded retries take over. MAVSDK folds PX4's TEMPORARILY_REJECTED (1) into
``COMMAND_DENIED``, so through this link such refusals read DENIED (2). Every MAVSDK command
ends within MAVSDK's own timeout (retries every 0.5 s, TIMEOUT after about 2 s).

Not provided by this link: the tlog (MAVSDK hands over decoded messages, not the bytes), MAVLink
signing, and counting messages from other system ids (MAVSDK separates systems itself).
"""
from __future__ import annotations

import json
import logging
import math
import queue
import re
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from mavsdk import ComponentType, Configuration, ConnectionResult, Mavsdk, System
from mavsdk import logging as mavsdk_logging
from mavsdk.plugins.action import Action, ActionResult
from mavsdk.plugins.mavlink_direct import MavlinkDirect, MavlinkDirectResult, MavlinkMessage
from mavsdk.plugins.offboard import Offboard, OffboardError, OffboardResult, VelocityNedYaw
from mavsdk.plugins.param import Param, ParamError, ParamResult
from mavsdk.plugins.telemetry import FlightMode, Telemetry

from gcs.config import Config
from gcs.frames import enu_to_ned, geodetic_to_enu, ned_to_enu, yaw_enu_to_ned
from gcs.links.base import (CMD_ARM_DISARM, CMD_DO_SET_MODE, CMD_NAV_LAND, FORCE_DISARM, SENSOR_PREARM_CHECK,
                            CommandAck, VehicleState)
from gcs.links.mavlink import GCS_COMPONENT_ID, default_url, uav_system_id

log = logging.getLogger(__name__)
mavsdk_log = logging.getLogger(__name__ + ".cmavsdk")

#: supervisor-clock seconds, and polls, without a setpoint after which MAVSDK's 20 Hz resend is stopped
SETPOINT_SILENCE_S, SILENT_POLLS = 0.5, 5
#: how often the discovery thread looks for autopilots that have not appeared yet (wall s)
DISCOVERY_PERIOD_S = 0.1
#: how long close() waits for the discovery thread (wall s)
JOIN_TIMEOUT_S = 2.0
AUTOPILOT_COMPONENT_ID = 1

#: MAVSDK FlightMode -> PX4 custom_mode word ((sub_mode << 24) | (main_mode << 16))
FLIGHT_MODE_CUSTOM_MODE = {
    FlightMode.UNKNOWN: 0, FlightMode.MANUAL: 0x00010000, FlightMode.ALTCTL: 0x00020000,
    FlightMode.POSCTL: 0x00030000, FlightMode.ACRO: 0x00050000, FlightMode.OFFBOARD: 0x00060000,
    FlightMode.STABILIZED: 0x00070000, FlightMode.RATTITUDE: 0x00080000, FlightMode.READY: 0x01040000,
    FlightMode.TAKEOFF: 0x02040000, FlightMode.HOLD: 0x03040000, FlightMode.MISSION: 0x04040000,
    FlightMode.RETURN_TO_LAUNCH: 0x05040000, FlightMode.LAND: 0x06040000, FlightMode.FOLLOW_ME: 0x08040000,
}
#: MAVSDK Action results -> MAV_RESULT; results not listed (timeout, no system, ...) give no ACK
ACTION_RESULTS = {
    ActionResult.SUCCESS: 0, ActionResult.BUSY: 1, ActionResult.COMMAND_DENIED: 2,
    ActionResult.COMMAND_DENIED_LANDED_STATE_UNKNOWN: 2, ActionResult.COMMAND_DENIED_NOT_LANDED: 2,
    ActionResult.UNSUPPORTED: 3, ActionResult.FAILED: 4,
}
#: MAVSDK Offboard results -> MAV_RESULT; NO_SETPOINT_SET (no setpoint yet) reads as "not now"
OFFBOARD_RESULTS = {
    OffboardResult.SUCCESS: 0, OffboardResult.BUSY: 1, OffboardResult.NO_SETPOINT_SET: 1,
    OffboardResult.COMMAND_DENIED: 2, OffboardResult.FAILED: 4,
}
MAIN_MODE_OFFBOARD, MAIN_MODE_AUTO, SUB_MODE_LOITER = 6, 4, 3
#: the health messages read through MavlinkDirect (MAVSDK's telemetry has no pre-arm bit or EKF accuracies)
_HEALTH_MESSAGES = ("SYS_STATUS", "ESTIMATOR_STATUS", "GPS_RAW_INT")
_WRONG_TYPE = (ParamResult.WRONG_TYPE, ParamResult.TYPE_MISMATCH)
_PYMAVLINK_URL = re.compile(r"^(udpin|udpout|udp|tcpin|tcp):([^:]*):(\d+)$")
_MAVSDK_SCHEME = {"udpin": "udpin", "udp": "udpin", "udpout": "udpout", "tcpin": "tcpin", "tcp": "tcpout"}
_MAVSDK_LOG_LEVELS = {mavsdk_logging.LogLevel.DEBUG: logging.DEBUG, mavsdk_logging.LogLevel.INFO: logging.INFO,
                      mavsdk_logging.LogLevel.WARN: logging.WARNING, mavsdk_logging.LogLevel.ERROR: logging.ERROR}


def mavsdk_url(pymavlink_url: str) -> str:
    """MAVSDK connection URL of a pymavlink one: ``udpin:0.0.0.0:14540`` -> ``udpin://0.0.0.0:14540``.

    ``udp:`` is pymavlink's alias of ``udpin:`` and ``tcp:`` its client (MAVSDK ``tcpout://``).
    Raises ValueError for anything else (serial ports need MAVSDK's own ``serial://`` syntax).
    """
    match = _PYMAVLINK_URL.match(pymavlink_url)
    if match is None:
        raise ValueError(f"uavs[].mavlink.url {pymavlink_url!r}: the MAVSDK link understands "
                         "udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT and tcpin:HOST:PORT")
    scheme, host, port = match.groups()
    return f"{_MAVSDK_SCHEME[scheme]}://{host}:{port}"


@dataclass
class _Inbox:
    """What MAVSDK's callback thread has for :meth:`MavsdkUavLink.poll`, guarded by ``lock``.

    Position is kept raw: (lat deg, lon deg, alt AMSL m) from ``position()``, or NED metres from
    LOCAL_POSITION_NED; velocity NED m/s. ``None`` means nothing new since the last poll.
    """

    lock: threading.Lock = field(default_factory=threading.Lock)
    position: tuple[float, float, float] | None = None
    velocity_ned: tuple[float, float, float] | None = None
    heartbeat_status: int | None = None
    armed: bool | None = None
    custom_mode: int | None = None
    landed_state: int | None = None
    prearm_ok: bool | None = None
    accuracy: tuple[float, float] | None = None
    gps_fix_type: int | None = None
    params: dict[str, float] = field(default_factory=dict)
    acks: deque = field(default_factory=lambda: deque(maxlen=32))
    statustexts: deque = field(default_factory=lambda: deque(maxlen=32))
    dropped: int = 0


@dataclass
class _Vehicle:
    """The MAVSDK side of one discovered UAV: its system and plugins."""

    system: System
    telemetry: Telemetry
    action: Action
    offboard: Offboard
    direct: MavlinkDirect
    param: Param
    last_setpoint: float | None = None
    polls_since_setpoint: int = 0


class MavsdkUavLink:
    """MAVSDK connections to every configured UAV; see the module docstring."""

    def __init__(self, config: Config):
        self.config = config
        self._states: dict[int, VehicleState] = {}
        self._inboxes: dict[int, _Inbox] = {}
        self._vehicles: dict[int, _Vehicle] = {}
        self._local_origin: dict[int, np.ndarray] = {}
        self._by_system_id: dict[int, int] = {}
        urls: list[str] = []
        for k, uav in enumerate(config.uavs):
            url = mavsdk_url(uav.mavlink.url or default_url(k))
            if url not in urls:
                urls.append(url)
            state = VehicleState(uav_id=uav.id, system_id=uav_system_id(uav))
            self._states[uav.id] = state
            self._inboxes[uav.id] = _Inbox()
            self._by_system_id[state.system_id] = uav.id
            if uav.mavlink.local_origin_enu is not None:
                self._local_origin[uav.id] = np.array(uav.mavlink.local_origin_enu, dtype=float)
        mavsdk_logging.log_subscribe(_forward_mavsdk_log)
        configuration = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        configuration.system_id, configuration.component_id = config.mavlink.system_id, GCS_COMPONENT_ID
        self._mavsdk = Mavsdk(configuration)
        self._stop = threading.Event()
        self._closed = False
        try:
            for url in urls:
                result = self._mavsdk.add_any_connection(url)
                if result != ConnectionResult.SUCCESS:
                    raise OSError(f"MAVSDK cannot open {url}: {result.name}")
        except Exception:
            self.close()
            raise
        self._discovery = threading.Thread(target=self._discover, name="mavsdk-discovery", daemon=True)
        self._discovery.start()
        self._param_jobs: queue.Queue = queue.Queue()
        self._param_worker = threading.Thread(target=self._run_param_jobs, name="mavsdk-params", daemon=True)
        self._param_worker.start()

    # ----------------------------------------------------------------- discovery (background thread)
    def _discover(self) -> None:
        """Attach every configured UAV whose autopilot appears; ends when all are attached or on close()."""
        while not self._stop.is_set() and len(self._vehicles) < len(self._states):
            for system in self._mavsdk.get_systems():
                system_id = system.get_system_id()
                uav_id = self._by_system_id.get(system_id)
                if uav_id is not None and uav_id not in self._vehicles and system.has_autopilot():
                    self._attach(uav_id, system)
            self._stop.wait(DISCOVERY_PERIOD_S)

    def _attach(self, uav_id: int, system: System) -> None:
        inbox = self._inboxes[uav_id]
        system_id = self._states[uav_id].system_id
        vehicle = _Vehicle(system, Telemetry(system), Action(system), Offboard(system), MavlinkDirect(system),
                           Param(system))
        telemetry = vehicle.telemetry
        if uav_id in self._local_origin:
            telemetry.subscribe_position_velocity_ned(lambda pv, _: self._put_local(inbox, pv))
        else:
            telemetry.subscribe_position(lambda p, _: self._put(inbox, "position", (
                p.latitude_deg, p.longitude_deg, p.absolute_altitude_m)))
            telemetry.subscribe_velocity_ned(lambda v, _: self._put(inbox, "velocity_ned", (
                v.north_m_s, v.east_m_s, v.down_m_s)))
        telemetry.subscribe_armed(lambda armed, _: self._put(inbox, "armed", bool(armed)))
        telemetry.subscribe_flight_mode(lambda mode, _: self._put(inbox, "custom_mode",
                                                                  FLIGHT_MODE_CUSTOM_MODE.get(mode, 0)))
        telemetry.subscribe_landed_state(lambda landed, _: self._put(inbox, "landed_state", int(landed)))
        telemetry.subscribe_status_text(lambda text, _: self._put_text(inbox, text))
        vehicle.direct.subscribe_message("HEARTBEAT", lambda msg, _: self._put_heartbeat(inbox, system_id, msg))
        for name in _HEALTH_MESSAGES:
            vehicle.direct.subscribe_message(name, lambda msg, _: self._put_health(inbox, system_id, msg))
        self._vehicles[uav_id] = vehicle
        log.info("UAV %d: MAVSDK autopilot (system %d) attached", uav_id, system_id)

    # ----------------------------------------------------------------- callbacks (MAVSDK's thread)
    @staticmethod
    def _put(inbox: _Inbox, name: str, value) -> None:
        with inbox.lock:
            setattr(inbox, name, value)

    @staticmethod
    def _put_local(inbox: _Inbox, pv) -> None:
        with inbox.lock:
            inbox.position = (pv.position.north_m, pv.position.east_m, pv.position.down_m)
            inbox.velocity_ned = (pv.velocity.north_m_s, pv.velocity.east_m_s, pv.velocity.down_m_s)

    @staticmethod
    def _put_text(inbox: _Inbox, text) -> None:
        severity = 7 - int(text.type)  # MAVSDK StatusTextType counts up from DEBUG, MAV_SEVERITY down
        with inbox.lock:
            inbox.statustexts.append((severity, str(text.text)))

    @staticmethod
    def _put_heartbeat(inbox: _Inbox, system_id: int, msg: MavlinkMessage) -> None:
        if msg.system_id != system_id or msg.component_id != AUTOPILOT_COMPONENT_ID:
            return
        try:
            status = int(json.loads(msg.fields_json)["system_status"])
        except (ValueError, KeyError, TypeError):
            with inbox.lock:
                inbox.dropped += 1
            return
        with inbox.lock:
            inbox.heartbeat_status = status

    @staticmethod
    def _put_health(inbox: _Inbox, system_id: int, msg: MavlinkMessage) -> None:
        """SYS_STATUS, ESTIMATOR_STATUS or GPS_RAW_INT of the autopilot, read as the pymavlink link reads them."""
        if msg.system_id != system_id or msg.component_id != AUTOPILOT_COMPONENT_ID:
            return
        try:
            fields = json.loads(msg.fields_json)
            if msg.message_name == "SYS_STATUS":
                value = ("prearm_ok", bool(int(fields["onboard_control_sensors_health"]) & SENSOR_PREARM_CHECK))
            elif msg.message_name == "ESTIMATOR_STATUS":
                value = ("accuracy", (float(fields["pos_horiz_accuracy"]), float(fields["pos_vert_accuracy"])))
            else:
                value = ("gps_fix_type", int(fields["fix_type"]))
        except (ValueError, KeyError, TypeError):
            with inbox.lock:
                inbox.dropped += 1
            return
        with inbox.lock:
            setattr(inbox, *value)

    @staticmethod
    def _put_ack(inbox: _Inbox, uav_id: int, command: int, result: int | None, what: str) -> None:
        if result is None:
            log.warning("UAV %d: command %d: no answer (%s)", uav_id, command, what)
            return
        with inbox.lock:
            inbox.acks.append((command, result))

    # ----------------------------------------------------------------- receiving
    def state(self, uav_id: int) -> VehicleState:
        return self._states[uav_id]

    def wait(self, timeout_s: float) -> None:
        """Sleep ``timeout_s`` (s): MAVSDK delivers into the inboxes on its own threads."""
        time.sleep(max(timeout_s, 0.0))

    def after_setpoints(self, now: float) -> None:
        """Nothing to do: MAVSDK sends its own heartbeats, and this link writes no tlog."""

    def poll(self, now: float) -> None:
        """Move what MAVSDK delivered into the states, stamped ``now``; stop silent setpoint resends."""
        for uav_id, state in self._states.items():
            inbox = self._inboxes[uav_id]
            with inbox.lock:
                position, velocity_ned, inbox.position = inbox.position, inbox.velocity_ned, None
                heartbeat, inbox.heartbeat_status = inbox.heartbeat_status, None
                armed, inbox.armed = inbox.armed, None
                custom_mode, inbox.custom_mode = inbox.custom_mode, None
                landed_state, inbox.landed_state = inbox.landed_state, None
                prearm_ok, inbox.prearm_ok = inbox.prearm_ok, None
                accuracy, inbox.accuracy = inbox.accuracy, None
                gps_fix_type, inbox.gps_fix_type = inbox.gps_fix_type, None
                params, inbox.params = inbox.params, {}
                acks, texts = list(inbox.acks), list(inbox.statustexts)
                inbox.acks.clear()
                inbox.statustexts.clear()
                state.dropped += inbox.dropped
                inbox.dropped = 0
            if heartbeat is not None:
                state.heartbeat_time, state.system_status = now, heartbeat
            if armed is not None:
                state.armed = armed
            if custom_mode is not None:
                state.custom_mode = custom_mode
            if landed_state is not None:
                state.landed_state = landed_state
            if prearm_ok is not None:
                state.prearm_ok = prearm_ok
            if accuracy is not None:
                state.horizontal_accuracy_m, state.vertical_accuracy_m = accuracy
            if gps_fix_type is not None:
                state.gps_fix_type = gps_fix_type
            state.params.update(params)
            if position is not None and velocity_ned is not None:
                self._set_position(state, position, velocity_ned, now)
            state.acks.extend(CommandAck(command=c, result=r, time=now) for c, r in acks)
            state.statustexts.extend((now, severity, text) for severity, text in texts)
            self._watch_setpoints(uav_id, now)

    def _set_position(self, state: VehicleState, position: tuple[float, float, float],
                      velocity_ned: tuple[float, float, float], now: float) -> None:
        if not (all(math.isfinite(x) for x in position) and all(math.isfinite(x) for x in velocity_ned)):
            state.dropped += 1
            return
        origin = self._local_origin.get(state.uav_id)
        if origin is None:
            enu = geodetic_to_enu(position[0], position[1], position[2], self.config.origin)
        else:
            enu = origin + ned_to_enu(np.array(position))
        state.position, state.velocity, state.position_time = enu, ned_to_enu(np.array(velocity_ned)), now

    def _watch_setpoints(self, uav_id: int, now: float) -> None:
        vehicle = self._vehicles.get(uav_id)
        if vehicle is None or vehicle.last_setpoint is None:
            return
        vehicle.polls_since_setpoint += 1
        if vehicle.polls_since_setpoint <= SILENT_POLLS or now - vehicle.last_setpoint <= SETPOINT_SILENCE_S:
            return
        log.info("UAV %d: no setpoint for %.2f s: Offboard.stop() ends MAVSDK's resend (PX4 holds)", uav_id,
                 now - vehicle.last_setpoint)
        vehicle.last_setpoint = None
        vehicle.offboard.stop_async(lambda result, _: log.info("UAV %d: Offboard.stop(): %s", uav_id,
                                                               OffboardResult(result).name))

    # ----------------------------------------------------------------- sending
    def send_velocity(self, uav_id: int, velocity_enu: np.ndarray, yaw_enu_rad: float, now: float) -> None:
        vehicle = self._vehicles.get(uav_id)
        if vehicle is None:
            log.debug("UAV %d: setpoint dropped: autopilot not discovered yet", uav_id)
            return
        vn, ve, vd = (float(x) for x in enu_to_ned(velocity_enu))
        yaw_deg = math.degrees(yaw_enu_to_ned(yaw_enu_rad))
        try:
            vehicle.offboard.set_velocity_ned(VelocityNedYaw(vn, ve, vd, yaw_deg))
        except OffboardError as error:
            log.debug("UAV %d: setpoint not sent: %s", uav_id, error)
            return
        vehicle.last_setpoint, vehicle.polls_since_setpoint = now, 0

    def send_command(self, uav_id: int, command: int, params: tuple[float, ...], now: float) -> None:
        vehicle = self._vehicles.get(uav_id)
        if vehicle is None:
            log.debug("UAV %d: command %d dropped: autopilot not discovered yet", uav_id, command)
            return
        inbox = self._inboxes[uav_id]
        p = [float(x) for x in params] + [0.0] * (7 - len(params))

        def answer(table: dict, result_type):
            def callback(result, _user_data) -> None:
                self._put_ack(inbox, uav_id, command, table.get(result), result_type(result).name)
            return callback

        if command == CMD_DO_SET_MODE and int(p[1]) == MAIN_MODE_OFFBOARD:
            vehicle.offboard.start_async(answer(OFFBOARD_RESULTS, OffboardResult))
        elif command == CMD_DO_SET_MODE and (int(p[1]), int(p[2])) == (MAIN_MODE_AUTO, SUB_MODE_LOITER):
            vehicle.last_setpoint = None
            vehicle.offboard.stop_async(answer(OFFBOARD_RESULTS, OffboardResult))
        elif command == CMD_ARM_DISARM and p[0] == 1.0:
            arm = vehicle.action.arm_force_async if p[1] == FORCE_DISARM else vehicle.action.arm_async
            arm(answer(ACTION_RESULTS, ActionResult))
        elif command == CMD_ARM_DISARM and p[0] == 0.0 and p[1] != FORCE_DISARM:
            vehicle.action.disarm_async(answer(ACTION_RESULTS, ActionResult))
        elif command == CMD_NAV_LAND:
            vehicle.action.land_async(answer(ACTION_RESULTS, ActionResult))
        else:
            self._send_command_long(vehicle, inbox, uav_id, command, p)

    def _send_command_long(self, vehicle: _Vehicle, inbox: _Inbox, uav_id: int, command: int, p: list[float]) -> None:
        """The COMMAND_LONG itself through MavlinkDirect; PX4's final COMMAND_ACK is the answer."""
        system_id = self._states[uav_id].system_id
        fields = {"target_system": system_id, "target_component": AUTOPILOT_COMPONENT_ID, "command": command,
                  "confirmation": 0, **{f"param{i + 1}": p[i] for i in range(7)}}
        message = MavlinkMessage("COMMAND_LONG", self.config.mavlink.system_id, GCS_COMPONENT_ID, system_id, AUTOPILOT_COMPONENT_ID,
                                 json.dumps(fields))

        def callback(result, ack: MavlinkMessage, _user_data) -> None:
            code = None
            if MavlinkDirectResult(result) == MavlinkDirectResult.SUCCESS:
                code = int(json.loads(ack.fields_json)["result"])
            self._put_ack(inbox, uav_id, command, code, MavlinkDirectResult(result).name)

        vehicle.direct.send_command_async(message, callback)

    # ----------------------------------------------------------------- parameters (worker thread)
    def request_params(self, uav_id: int, names: list[str], now: float) -> None:
        for name in names:
            self._param_jobs.put((uav_id, name, None))

    def set_param(self, uav_id: int, name: str, value: float, now: float) -> None:
        self._param_jobs.put((uav_id, name, float(value)))

    def _run_param_jobs(self) -> None:
        """Read or set one parameter at a time (MAVSDK's Param calls block) until close()."""
        while not self._stop.is_set():
            try:
                uav_id, name, value = self._param_jobs.get(timeout=DISCOVERY_PERIOD_S)
            except queue.Empty:
                continue
            vehicle = self._vehicles.get(uav_id)
            if vehicle is None:
                log.debug("UAV %d: parameter %s dropped: autopilot not discovered yet", uav_id, name)
                continue
            try:
                read = self._set_param(vehicle.param, name, value) if value is not None else _read_param(vehicle.param, name)
            except ParamError as error:
                log.warning("UAV %d: parameter %s: %s", uav_id, name, error.result.name)
                continue
            inbox = self._inboxes[uav_id]
            with inbox.lock:
                inbox.params[name] = read

    @staticmethod
    def _set_param(param: Param, name: str, value: float) -> float:
        """Set ``name`` with its own type (integer first, as PX4's are mostly INT32) and read it back."""
        try:
            if value != int(value):
                raise ParamError(ParamResult.WRONG_TYPE, "set_param_int()", name, value)
            param.set_param_int(name, int(value))
        except ParamError as error:
            if error.result not in _WRONG_TYPE:
                raise
            param.set_param_float(name, value)
        return _read_param(param, name)

    def close(self) -> None:
        """Stop the discovery and parameter threads, then MAVSDK (its resends and callbacks end); idempotent."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        for thread in (getattr(self, "_discovery", None), getattr(self, "_param_worker", None)):
            if thread is not None:
                thread.join(JOIN_TIMEOUT_S)
                if thread.is_alive():
                    log.warning("MAVSDK %s thread still running after %.1f s", thread.name, JOIN_TIMEOUT_S)
        self._vehicles.clear()
        self._mavsdk.destroy()
        mavsdk_logging.log_unsubscribe()


def _read_param(param: Param, name: str) -> float:
    """``name``'s value, read as an integer parameter or, if it is not one, as a float."""
    try:
        return float(param.get_param_int(name))
    except ParamError as error:
        if error.result not in _WRONG_TYPE:
            raise
        return float(param.get_param_float(name))


def _forward_mavsdk_log(level, message: str, file: str | None, line: int) -> bool:
    """MAVSDK's own log lines go to Python logging (``gcs.links.mavsdk.cmavsdk``), not stdout."""
    mavsdk_log.log(_MAVSDK_LOG_LEVELS.get(level, logging.INFO), "%s (%s:%d)", message, file, line)
    return True
