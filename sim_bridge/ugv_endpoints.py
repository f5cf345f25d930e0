"""The UGVs' faces to the outside: state over Zenoh, and each UGV as a MAVLink ground rover.

Zenoh (``eclipse-zenoh`` 1.x, peer mode, no multicast or gossip scouting, the endpoints of
``config.zenoh``): every UGV publishes its state at ``zenoh.publish_hz`` (20 Hz by default) on
``safeland/@v1/ugv/<id>/state`` and holds the liveliness token ``safeland/@v1/ugv/<id>/alive``
while the simulator runs. The UGVs' publications are spread over the period (UGV ``k`` of ``M``
starts ``k / M`` of a period late, on the simulator's tick grid), as independent vehicles'
would be: publishing all of them at once would hand a subscriber bursts of ``M`` samples that
no real fleet sends.

State payload (encoding ``application/json``, schema version 1)::

    {"schema": "safeland/ugv_state", "version": 1, "id": 2, "seq": 17, "t": 12.34,
     "position_enu_m": [x, y, z], "velocity_enu_mps": [vx, vy, vz],
     "pad_radius_m": 0.3, "pad_height_m": 0.1}

``t`` is the simulated time (s) at which the state holds; ``position_enu_m`` is the pad centre
on the pad's top surface in world ENU (m) around the config's origin; ``velocity_enu_mps`` its
velocity; ``pad_height_m`` the pad top's nominal height above the ground (the config's start
z); ``seq`` counts this UGV's publications from 0 (gaps are lost samples). A reader must
ignore keys it does not know; a change that breaks readers bumps ``version`` and the ``@v1``
key chunk.

MAVLink: each UGV is system ``100 + id`` (or ``ugvs[k].mavlink.system_id``), component 1,
``MAV_TYPE_GROUND_ROVER``, sending HEARTBEAT at 1 Hz and GLOBAL_POSITION_INT at the Zenoh
rate to UDP ``14540 + sysid - 1`` (or ``sim_port``) and to the GCS port.
"""
from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import json
import logging
import socket

import numpy as np
from pymavlink.dialects.v20 import development as mavlink

from gcs.config import UgvConfig, ZenohConfig, zenoh_session_config
from sim_bridge.clock import SimClock
from sim_bridge.faults import FaultPlan, FaultyLink
from sim_bridge.mavlink_vehicle import Framer, GeodeticFrame

log = logging.getLogger(__name__)

KEY_PREFIX = "safeland/@v1/ugv"
SCHEMA = "safeland/ugv_state"
SCHEMA_VERSION = 1
ROVER_SYSID_BASE = 100


def state_key(ugv_id: int) -> str:
    """Zenoh key of UGV ``ugv_id``'s state."""
    return f"{KEY_PREFIX}/{ugv_id}/state"


def alive_key(ugv_id: int) -> str:
    """Zenoh liveliness-token key of UGV ``ugv_id``."""
    return f"{KEY_PREFIX}/{ugv_id}/alive"


def encode_state(ugv_id: int, seq: int, t: float, position: list[float], velocity: list[float],
                 pad_radius_m: float, pad_height_m: float) -> bytes:
    """The JSON payload of one UGV state sample (see the module docstring)."""
    return json.dumps({
        "schema": SCHEMA, "version": SCHEMA_VERSION, "id": ugv_id, "seq": seq, "t": round(t, 6),
        "position_enu_m": [round(x, 6) for x in position], "velocity_enu_mps": [round(x, 6) for x in velocity],
        "pad_radius_m": pad_radius_m, "pad_height_m": pad_height_m,
    }, separators=(",", ":")).encode()


class UgvZenohPublisher:
    """Publishes every UGV's state and holds its liveliness token (one Zenoh session)."""

    def __init__(self, cfg: ZenohConfig, ugvs: list[UgvConfig], faults: FaultPlan, noise_rng: np.random.Generator,
                 start_t: float = 0.0):
        import zenoh

        self.period = 1.0 / cfg.publish_hz
        self.ugvs = list(ugvs)
        self._faults = [faults.for_link("ugv", g.id) for g in ugvs]
        self._links = [FaultyLink[bytes](f, faults.rng("ugv", g.id)) for f, g in zip(self._faults, ugvs)]
        self._noise = np.array([f.noise_m for f in self._faults])
        self._rng = noise_rng
        self._seq = [0] * len(ugvs)
        self._next_t = start_t + self.period * np.arange(len(ugvs)) / max(len(ugvs), 1)  # per UGV, s
        self.published = 0
        self.paused = 0
        try:
            self.session = zenoh.open(zenoh_session_config(cfg, "ugv"))
        except zenoh.ZError as error:
            raise RuntimeError(f"zenoh: cannot open a session listening on {list(cfg.listen)}: {error}") from None
        try:
            self._publishers = [
                self.session.declare_publisher(state_key(g.id), encoding=zenoh.Encoding.APPLICATION_JSON,
                                               congestion_control=zenoh.CongestionControl.DROP, express=True)
                for g in ugvs]
            self._tokens = [self.session.liveliness().declare_token(alive_key(g.id)) for g in ugvs]
        except Exception:
            self.close()
            raise

    def publish(self, t: float, position: np.ndarray, velocity: np.ndarray) -> None:
        """Publish every UGV's state (pad centres (M, 3), velocities (M, 3), world ENU) when due."""
        for k, link in enumerate(self._links):
            for payload in link.due(t):
                self._publishers[k].put(payload)
        due = np.flatnonzero(t + 1e-9 >= self._next_t)
        if not due.size:
            return
        late = t - self._next_t[due] > self.period  # after a stall: start over from now, no catch-up burst
        self._next_t[due] = np.where(late, t, self._next_t[due]) + self.period
        if self._noise.any():
            position = position + self._rng.standard_normal(position.shape) * self._noise[:, None]
        positions, velocities = position.tolist(), velocity.tolist()
        for k in due.tolist():
            g = self.ugvs[k]
            if self._faults[k].paused(t):
                self.paused += 1
                continue
            payload = encode_state(g.id, self._seq[k], t, positions[k], velocities[k], g.pad_radius_m, g.start[2])
            self._seq[k] += 1
            if self._links[k].offer(t, payload):
                self._publishers[k].put(payload)
                self.published += 1

    def close(self) -> None:
        """Withdraw the tokens and close the session; never raises (a frozen peer can make close() time out)."""
        for entity in getattr(self, "_tokens", []) + getattr(self, "_publishers", []):
            try:
                entity.undeclare()
            except Exception:  # zenoh raises its own error types on a closing session
                log.debug("zenoh undeclare failed", exc_info=True)
        try:
            self.session.close()
        except Exception:
            log.warning("zenoh session close failed", exc_info=True)


class UgvRover:
    """One UGV as a MAVLink ground rover: HEARTBEAT (1 Hz) and GLOBAL_POSITION_INT."""

    def __init__(self, index: int, ugv: UgvConfig, clock: SimClock, origin: tuple[float, float, float],
                 rate_hz: float, gcs_port: int | None, faults: FaultPlan):
        self.index = index
        self.sysid = ugv.mavlink.system_id or ROVER_SYSID_BASE + ugv.id
        port = ugv.mavlink.sim_port or 14540 + self.sysid - 1
        self.destinations = list(dict.fromkeys([("127.0.0.1", port)] + ([("127.0.0.1", gcs_port)] if gcs_port else [])))
        self.clock = clock
        self.geodetic = GeodeticFrame(origin)
        self.period = 1.0 / rate_hz
        self._next_pos = -np.inf
        self._next_hb = -np.inf
        self.frame = Framer(self.sysid, 1).encode
        self._link = FaultyLink[bytes](faults.for_link("ugv", ugv.id), faults.rng("ugv", 1000 + ugv.id))
        self.peers: set[tuple[str, int]] = set()
        self.rx_datagrams = 0
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.sock.bind(("127.0.0.1", 0))

    def step(self, t: float, position: np.ndarray, velocity: np.ndarray) -> None:
        """Learn peers from incoming datagrams and send what is due at simulated ``t``."""
        for _ in range(16):
            try:
                _, address = self.sock.recvfrom(4096)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                continue
            self.rx_datagrams += 1
            if len(self.peers) < 4:
                self.peers.add(address)
        for buf in self._link.due(t):
            self._send(buf)
        if t + 1e-9 >= self._next_hb:
            self._next_hb = max(self._next_hb + 1.0, t + 0.5)
            self._offer(t, self.frame("HEARTBEAT", mavlink.MAV_TYPE_GROUND_ROVER, mavlink.MAV_AUTOPILOT_GENERIC,
                                      mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED,
                                      0, mavlink.MAV_STATE_ACTIVE, 3))
        if t + 1e-9 >= self._next_pos:
            self._next_pos = max(self._next_pos + self.period, t + 0.5 * self.period)
            lat, lon, alt = (float(x[0]) for x in self.geodetic.to_geodetic(np.asarray(position, dtype=float)[None, :]))
            ve, vn, vu = (float(x) for x in velocity)
            self._offer(t, self.frame("GLOBAL_POSITION_INT", self.clock.boot_ms(t), int(round(lat * 1e7)), int(round(lon * 1e7)),
                                      int(alt * 1000), int(float(position[2]) * 1000), int(vn * 100), int(ve * 100),
                                      int(-vu * 100), 65535))

    def _offer(self, t: float, buf: bytes) -> None:
        if self._link.offer(t, buf):
            self._send(buf)

    def _send(self, buf: bytes) -> None:
        for address in self.destinations + [p for p in self.peers if p not in self.destinations]:
            try:
                self.sock.sendto(buf, address)
            except OSError:
                pass

    def close(self) -> None:
        """Close the socket."""
        try:
            self.sock.close()
        except OSError:
            pass
