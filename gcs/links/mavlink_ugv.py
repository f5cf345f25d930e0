"""UGV states from the UGVs' own MAVLink (``supervisor.ugv_source: mavlink``).

For users whose UGVs speak MAVLink: each UGV is a ground rover (system ``100 + id`` by default,
``ugvs[k].mavlink.system_id`` otherwise) whose GLOBAL_POSITION_INT gives the pad centre through
the mission origin (``alt`` AMSL is the pad's top surface). The supervisor listens on
``ugvs[k].mavlink.url`` (default ``udpin:0.0.0.0:<14540 + sysid - 1>``, PX4's convention).
There is no liveliness token: a UGV whose messages stop is simply stale.
"""
from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import logging
import time

import numpy as np
from pymavlink import mavutil

from gcs.config import Config
from gcs.frames import global_position_int_to_enu
from gcs.links.base import UgvInputTally, UgvObservation, VehicleState
from gcs.links.mavlink import GCS_COMPONENT_ID, GLOBAL_POSITION_INT, GLOBAL_POSITION_INT_ID, receive
from gcs.links.mavlink_wire import unpack

log = logging.getLogger(__name__)

ROVER_SYSID_BASE = 100


class MavlinkUgvSource(UgvInputTally):
    """The newest GLOBAL_POSITION_INT of every configured UGV, in world ENU."""

    def __init__(self, config: Config, tlog=None):
        super().__init__()
        self.config = config
        self._tlog = tlog
        self._latest: dict[int, UgvObservation] = {}
        self._connections: dict[int, tuple[int, object]] = {}
        for ugv in config.ugvs:
            sysid = ugv.mavlink.system_id or ROVER_SYSID_BASE + ugv.id
            url = ugv.mavlink.url or f"udpin:0.0.0.0:{14540 + sysid - 1}"
            try:
                self._connections[ugv.id] = (sysid, mavutil.mavlink_connection(
                    url, source_system=config.mavlink.system_id, source_component=GCS_COMPONENT_ID, dialect="common"))
            except OSError as error:  # a port taken: say which
                self.close()
                raise OSError(f"UGV {ugv.id}: cannot open {url}: {error.strerror or error}") from None

    def poll(self, now: float) -> None:
        for ugv_id, (sysid, connection) in self._connections.items():
            counter = VehicleState(uav_id=ugv_id, system_id=sysid)
            messages = receive(connection, counter)
            self._reject("unreadable MAVLink", counter.dropped)
            for packet in messages:
                if packet.system != sysid:
                    self._reject("not from the UGV's system id")
                    continue
                if self._tlog is not None:
                    self._tlog.write(packet.raw, time.time())
                if packet.msgid == GLOBAL_POSITION_INT_ID:
                    _, lat, lon, alt, _, vx, vy, vz, _ = unpack(packet, GLOBAL_POSITION_INT)
                    position, velocity = global_position_int_to_enu(lat, lon, alt, vx, vy, vz, self.config.origin)
                    if np.isfinite(position).all() and np.isfinite(velocity).all():
                        self.received += 1
                        self._latest[ugv_id] = UgvObservation(ugv_id, position, velocity, now)
                    else:
                        self._reject("not finite")

    def latest(self, ugv_id: int) -> UgvObservation | None:
        return self._latest.get(ugv_id)

    def alive(self, ugv_id: int) -> bool:
        return True

    def close(self) -> None:
        for _, connection in self._connections.values():
            try:
                connection.close()
            except OSError:
                pass
        self._connections.clear()
