"""Frame conversions at the MAVLink boundary: NED <-> ENU, geodetic <-> world ENU.

The world frame is ENU (x east, y north, z up) around the config's geodetic origin. MAVLink
local frames are NED (x north, y east, z down); PX4's LOCAL_POSITION_NED is relative to each
vehicle's own EKF origin, so only GLOBAL_POSITION_INT (WGS-84) is a common frame.
"""
from __future__ import annotations

import math

import numpy as np
import pymap3d

from gcs.config import Origin


def ned_to_enu(v: np.ndarray) -> np.ndarray:
    """``[n, e, d] -> [e, n, -d]`` for (3,) or (N, 3) arrays (positions or velocities)."""
    v = np.asarray(v, dtype=float)
    return np.stack((v[..., 1], v[..., 0], -v[..., 2]), axis=-1)


def enu_to_ned(v: np.ndarray) -> np.ndarray:
    """``[e, n, u] -> [n, e, -u]``; its own inverse's inverse."""
    v = np.asarray(v, dtype=float)
    return np.stack((v[..., 1], v[..., 0], -v[..., 2]), axis=-1)


def yaw_enu_to_ned(yaw_enu_rad: float) -> float:
    """Heading from east, counter-clockwise (ENU) -> from north, clockwise (NED), in (-pi, pi]."""
    return math.atan2(math.cos(yaw_enu_rad), math.sin(yaw_enu_rad))


def geodetic_to_enu(lat_deg: float, lon_deg: float, alt_m: float, origin: Origin) -> np.ndarray:
    """WGS-84 latitude/longitude (deg) and altitude AMSL (m) -> world ENU (m) around ``origin``."""
    e, n, u = pymap3d.geodetic2enu(lat_deg, lon_deg, alt_m, origin.lat_deg, origin.lon_deg, origin.alt_m)
    return np.array([e, n, u], dtype=float)


def enu_to_geodetic(position: np.ndarray, origin: Origin) -> tuple[float, float, float]:
    """World ENU (m) -> (latitude deg, longitude deg, altitude AMSL m)."""
    lat, lon, alt = pymap3d.enu2geodetic(position[0], position[1], position[2], origin.lat_deg, origin.lon_deg,
                                         origin.alt_m)
    return float(lat), float(lon), float(alt)


def global_position_int_to_enu(lat_e7: int, lon_e7: int, alt_mm: int, vx_cms: int, vy_cms: int, vz_cms: int,
                               origin: Origin) -> tuple[np.ndarray, np.ndarray]:
    """GLOBAL_POSITION_INT fields -> (position ENU m, velocity ENU m/s).

    Uses ``alt`` (AMSL), not ``relative_alt``: on genuine PX4 the home altitude, and with it
    ``relative_alt``, jumps after arming (PX4-MAVLINK.md).
    """
    position = geodetic_to_enu(lat_e7 * 1e-7, lon_e7 * 1e-7, alt_mm * 1e-3, origin)
    velocity = ned_to_enu(np.array([vx_cms, vy_cms, vz_cms], dtype=float) * 0.01)
    return position, velocity
