"""UGV states from the UGVs' own MAVLink (``supervisor.ugv_source: mavlink``), over real UDP on loopback."""
from __future__ import annotations

import time

import numpy as np
from pymavlink import mavutil

from gcs.config import load_config
from gcs.links.mavlink_ugv import ROVER_SYSID_BASE, MavlinkUgvSource
from gcs.loopback import distinct_free_ports
from support.paths import config_file
from support.waiting import wait_until


def test_ugv_positions_are_taken_and_strangers_counted_as_rejected():
    ports = distinct_free_ports(3)
    config = load_config(config_file("scenario2"), [f"ugvs.{k}.mavlink.url=udpin:127.0.0.1:{port}"
                                                    for k, port in enumerate(ports)])
    source = MavlinkUgvSource(config)
    rover = mavutil.mavlink_connection(f"udpout:127.0.0.1:{ports[0]}", source_system=ROVER_SYSID_BASE + 1)
    stranger = mavutil.mavlink_connection(f"udpout:127.0.0.1:{ports[0]}", source_system=42)
    lat, lon = int(config.origin.lat_deg * 1e7), int(config.origin.lon_deg * 1e7)
    alt_mm = int((config.origin.alt_m + 0.1) * 1000)
    try:
        stranger.mav.global_position_int_send(0, lat, lon, alt_mm, 0, 0, 0, 0, 0)
        rover.mav.global_position_int_send(0, lat, lon, alt_mm, 0, 50, 0, 0, 0)  # 0.5 m/s north
        wait_until(lambda: source.poll(time.monotonic()) or (source.received >= 1 and source.rejected >= 1))
        assert source.received == 1 and source.latest(1) is not None
        np.testing.assert_allclose(source.latest(1).position, [0.0, 0.0, 0.1], atol=1e-3)
        np.testing.assert_allclose(source.latest(1).velocity, [0.0, 0.5, 0.0], atol=1e-9)  # ENU: north is y
        assert source.rejections == {"not from the UGV's system id": 1} and source.rejected == 1
        assert source.latest(2) is None
    finally:
        source.close()
        rover.close()
        stranger.close()
