"""Frame conversions at the MAVLink boundary: NED <-> ENU, geodetic <-> world ENU.

The world frame is ENU (x east, y north, z up) around the config's geodetic origin. MAVLink
local frames are NED (x north, y east, z down); PX4's LOCAL_POSITION_NED is relative to each
vehicle's own EKF origin, so only GLOBAL_POSITION_INT (WGS-84) is a common frame.

Geodetic -> ENU is pymap3d's ``geodetic2enu`` (WGS-84) written out with ``math`` on scalars:
the same formulas (results agree with pymap3d to about 1e-9 m), some 6 times faster, which
matters at 50 Hz per UAV. ENU -> geodetic (rare) stays pymap3d's.
"""
from __future__ import annotations

import functools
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


WGS84_A_M, WGS84_B_M = 6378137.0, 6356752.31424518  # semi-major and semi-minor axes (pymap3d's)


def _geodetic_to_ecef(lat_rad: float, lon_rad: float, alt_m: float) -> tuple[float, float, float]:
    """WGS-84 geodetic (rad, m) -> ECEF (m), as pymap3d's ``geodetic2ecef``."""
    cos_lat, sin_lat = math.cos(lat_rad), math.sin(lat_rad)
    n = WGS84_A_M ** 2 / math.hypot(WGS84_A_M * cos_lat, WGS84_B_M * sin_lat)
    return ((n + alt_m) * cos_lat * math.cos(lon_rad), (n + alt_m) * cos_lat * math.sin(lon_rad),
            (n * (WGS84_B_M / WGS84_A_M) ** 2 + alt_m) * sin_lat)


@functools.lru_cache(maxsize=8)
def _origin_terms(lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, ...]:
    """An origin's ECEF position (m) and the cosines and sines of its latitude and longitude."""
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    return (*_geodetic_to_ecef(lat, lon, alt_m), math.cos(lat), math.sin(lat), math.cos(lon), math.sin(lon))


def geodetic_to_enu(lat_deg: float, lon_deg: float, alt_m: float, origin: Origin) -> np.ndarray:
    """WGS-84 latitude/longitude (deg) and altitude AMSL (m) -> world ENU (m) around ``origin``."""
    x0, y0, z0, cos_lat0, sin_lat0, cos_lon0, sin_lon0 = _origin_terms(origin.lat_deg, origin.lon_deg, origin.alt_m)
    x1, y1, z1 = _geodetic_to_ecef(math.radians(lat_deg), math.radians(lon_deg), alt_m)
    u, v, w = x1 - x0, y1 - y0, z1 - z0
    t = cos_lon0 * u + sin_lon0 * v
    return np.array([-sin_lon0 * u + cos_lon0 * v, -sin_lat0 * t + cos_lat0 * w, cos_lat0 * t + sin_lat0 * w])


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
    velocity = np.array([vy_cms * 0.01, vx_cms * 0.01, -(vz_cms * 0.01)])  # NED cm/s -> ENU m/s
    return position, velocity


#: ENU <-> NED axis swap (its own inverse) and FLU <-> FRD body axes (its own inverse)
_ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
_FLU_FRD = np.diag([1.0, -1.0, -1.0])


def quaternion_to_matrix(q) -> np.ndarray:
    """Unit quaternion ``[w, x, y, z]`` -> its (3, 3) rotation matrix."""
    w, x, y, z = (float(c) for c in q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quaternion(r: np.ndarray) -> np.ndarray:
    """(3, 3) rotation matrix -> unit quaternion ``[w, x, y, z]`` with ``w >= 0``."""
    trace = r[0, 0] + r[1, 1] + r[2, 2]
    if trace > 0.0:
        s = 2.0 * math.sqrt(trace + 1.0)
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = [(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif r[1, 1] > r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return -q if q[0] < 0.0 else q


def rotation_enu_flu_to_ned_frd(r_enu_flu: np.ndarray) -> np.ndarray:
    """The attitude matrix of a body FLU in ENU -> the same attitude as body FRD in NED (MAVLink's)."""
    return _ENU_NED @ r_enu_flu @ _FLU_FRD


def quaternion_enu_flu_to_ned_frd(q_enu_flu) -> np.ndarray:
    """``[w, x, y, z]`` rotating body FLU into ENU (ROS) -> rotating body FRD into NED (PX4, MAVLink)."""
    return matrix_to_quaternion(rotation_enu_flu_to_ned_frd(quaternion_to_matrix(q_enu_flu)))


def quaternion_ned_frd_to_enu_flu(q_ned_frd) -> np.ndarray:
    """The inverse of :func:`quaternion_enu_flu_to_ned_frd` (the same axis swaps, undone)."""
    return matrix_to_quaternion(_ENU_NED @ quaternion_to_matrix(q_ned_frd) @ _FLU_FRD)
