"""The motion-capture key space: one Zenoh key per rigid body, JSON poses in the world frame.

Key (schema version 1): ``safeland/@v1/mocap/<body>/pose``, ``<body>`` the rigid body's name
(``uavs[k].mocap_body``, default ``uav<id>``; letters, digits, ``_`` and ``-``). Payload
(encoding ``application/json``)::

    {"schema": "safeland/mocap_pose", "version": 1, "body": "uav1", "t": 1766230000.123,
     "position_enu_m": [x, y, z], "q_enu_flu": [w, x, y, z],
     "velocity_enu_mps": [vx, vy, vz]}

Frames and units: the motion-capture frame *is* the SafeLand world frame, ENU (x east, y north,
z up, m) about the config's origin, the frame the UGV pads are published in; a lab aligns its
motion-capture system's axes and zero with it (a fixed transform in the bridge otherwise).
``position_enu_m`` is the body's origin (the vehicle's centre, m); ``q_enu_flu`` the unit
quaternion ``[w, x, y, z]`` that rotates body FLU (x forward, y left, z up) vectors into ENU, as
ROS ``geometry_msgs/Pose`` carries it; ``velocity_enu_mps`` (optional) the body's velocity in
ENU (m/s). ``t`` is the sender's time of the measurement (s, any steady clock: used only to
drop a pose older than the last one taken); freshness is judged by arrival time.

A reader ignores keys it does not know; a change that breaks readers bumps ``version`` and the
``@v1`` key chunk. :func:`decode_pose` rejects (raises :class:`RejectedPose`) a payload that is
not JSON of this schema, names another body than its key, holds non-finite numbers, vectors of
the wrong length, or a quaternion whose norm is not 1 within :data:`QUATERNION_NORM_TOLERANCE`.
"""
from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass

import numpy as np

from gcs.config import MOCAP_BODY_PATTERN

KEY_PREFIX = "safeland/@v1/mocap"
POSE_KEY_EXPR = f"{KEY_PREFIX}/*/pose"
SCHEMA, VERSION = "safeland/mocap_pose", 1
QUATERNION_NORM_TOLERANCE = 0.01
_BODY = re.compile(MOCAP_BODY_PATTERN)


class RejectedPose(ValueError):
    """A motion-capture payload that must not be used."""


@dataclass(frozen=True)
class MocapPose:
    """One motion-capture pose of ``body``: world ENU position (m), ``q_enu_flu`` ``[w, x, y, z]``,
    velocity (ENU, m/s; None when the source gives none), the sender's time ``t`` (s), and
    ``arrived``, the receiver's clock at arrival (s; the supervisor clock in the supervisor)."""

    body: str
    position: np.ndarray
    q_enu_flu: np.ndarray
    velocity: np.ndarray | None
    t: float
    arrived: float = math.nan


def pose_key(body: str) -> str:
    """The Zenoh key of ``body``'s poses."""
    return f"{KEY_PREFIX}/{body}/pose"


def body_of_key(key: str) -> str | None:
    """The body a pose key names, or None when ``key`` is not a pose key."""
    prefix, _, rest = key.partition(KEY_PREFIX + "/")
    body, _, tail = rest.partition("/")
    if prefix or tail != "pose" or not _BODY.match(body):
        return None
    return body


def encode_pose(body: str, t: float, position_enu_m, q_enu_flu, velocity_enu_mps=None) -> bytes:
    """The JSON payload of one pose (see the module docstring); ``velocity_enu_mps`` may be None."""
    data = {"schema": SCHEMA, "version": VERSION, "body": body, "t": round(float(t), 6),
            "position_enu_m": [round(float(x), 6) for x in position_enu_m],
            "q_enu_flu": [round(float(x), 8) for x in q_enu_flu]}
    if velocity_enu_mps is not None:
        data["velocity_enu_mps"] = [round(float(x), 6) for x in velocity_enu_mps]
    return json.dumps(data, separators=(",", ":")).encode()


def decode_pose(payload: bytes, key_body: str | None = None, arrived: float = math.nan) -> MocapPose:
    """Validate one payload (for the key of ``key_body`` when given); raises :class:`RejectedPose`."""
    try:
        data = json.loads(payload)
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise RejectedPose(f"not JSON: {error}") from None
    if not isinstance(data, dict) or data.get("schema") != SCHEMA or data.get("version") != VERSION:
        raise RejectedPose("unknown schema or version")
    body = data.get("body")
    if not isinstance(body, str) or not _BODY.match(body):
        raise RejectedPose("bad body name")
    if key_body is not None and body != key_body:
        raise RejectedPose(f"body {body!r} on the key of {key_body!r}")
    try:
        t = float(data["t"])
        position = _vector(data["position_enu_m"], 3, "position_enu_m")
        q = _vector(data["q_enu_flu"], 4, "q_enu_flu")
        velocity = _vector(data["velocity_enu_mps"], 3, "velocity_enu_mps") if "velocity_enu_mps" in data else None
    except (KeyError, TypeError, ValueError, OverflowError) as error:
        raise RejectedPose(f"bad field: {error}") from None
    if not math.isfinite(t):
        raise RejectedPose("non-finite time")
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
        raise RejectedPose(f"quaternion norm {norm:.4f}, not 1")
    return MocapPose(body, position, q / norm, velocity, t, arrived)


def _vector(value, length: int, name: str) -> np.ndarray:
    if not isinstance(value, list) or len(value) != length:
        raise ValueError(f"{name} must have {length} components")
    if not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value):
        raise ValueError(f"{name} must hold numbers")
    vector = np.array(value, dtype=float)
    if not np.isfinite(vector).all():
        raise ValueError(f"{name}: non-finite number")
    return vector
