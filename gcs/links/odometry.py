"""A motion-capture pose as the MAVLink ODOMETRY (331) PX4's EKF2 fuses as external vision.

Fields (PX4's recipe, ``shared/px4-sitl/README.md``): ``time_usec`` 0 (PX4 stamps it on
receipt), ``frame_id`` MAV_FRAME_LOCAL_NED with the position in NED (the world ENU frame's
axes swapped: the motion-capture frame is the world frame, so PX4's local frame becomes it),
``q`` the attitude of body FRD in NED, ``child_frame_id`` MAV_FRAME_BODY_FRD with the velocity
rotated into the body frame (NaN, "unknown", when the source gives none), angular rates NaN
(motion capture does not measure them; PX4 takes rates from its gyros), diagonal covariances
:data:`POSE_VARIANCE` (m^2, rad^2) and :data:`VELOCITY_VARIANCE` (m^2/s^2) in the upper-triangle
layout MAVLink uses (first element NaN: velocity unknown), ``estimator_type``
MAV_ESTIMATOR_TYPE_VISION, ``quality`` 100.
"""
from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from gcs.frames import enu_to_ned, quaternion_to_matrix, rotation_enu_flu_to_ned_frd, matrix_to_quaternion
from gcs.mocap import MocapPose

POSE_VARIANCE = 1e-4
VELOCITY_VARIANCE = 1e-4
QUALITY_BEST = 100
#: indices of the diagonal of a 6x6 matrix in MAVLink's row-major upper-triangle layout (21 floats)
UPPER_TRIANGLE_DIAGONAL = (0, 6, 11, 15, 18, 20)
ODOMETRY_ID = mavlink.MAVLINK_MSG_ID_ODOMETRY
#: the message's field names, in the order of :func:`odometry_fields`
ODOMETRY_FIELDS = tuple(mavlink.MAVLink_odometry_message.fieldnames)


def _diagonal_covariance(variance: float) -> list[float]:
    covariance = [0.0] * 21
    for k in UPPER_TRIANGLE_DIAGONAL:
        covariance[k] = variance
    return covariance


_POSE_COVARIANCE = _diagonal_covariance(POSE_VARIANCE)
_VELOCITY_COVARIANCE = _diagonal_covariance(VELOCITY_VARIANCE)
_UNKNOWN_COVARIANCE = [math.nan] + [0.0] * 20


def odometry_fields(pose: MocapPose) -> tuple:
    """The arguments of pymavlink's ``odometry_encode`` for ``pose`` (see the module docstring)."""
    r_ned_frd = rotation_enu_flu_to_ned_frd(quaternion_to_matrix(pose.q_enu_flu))
    x, y, z = enu_to_ned(pose.position).tolist()
    q = matrix_to_quaternion(r_ned_frd).tolist()
    if pose.velocity is None:
        velocity, velocity_covariance = [math.nan] * 3, _UNKNOWN_COVARIANCE
    else:
        velocity, velocity_covariance = (r_ned_frd.T @ enu_to_ned(pose.velocity)).tolist(), _VELOCITY_COVARIANCE
    return (0, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD, x, y, z, q, *velocity,
            math.nan, math.nan, math.nan, _POSE_COVARIANCE, velocity_covariance, 0,
            mavlink.MAV_ESTIMATOR_TYPE_VISION, QUALITY_BEST)


def odometry_message(mav: mavlink.MAVLink, pose: MocapPose) -> mavlink.MAVLink_odometry_message:
    """``pose`` as a pymavlink ODOMETRY message built on ``mav`` (pack it with ``mav``)."""
    return mav.odometry_encode(*odometry_fields(pose))

