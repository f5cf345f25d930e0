"""The simulator's motion capture: the true pose of every ``external_vision`` UAV over Zenoh.

A lab's motion-capture system sees the vehicles themselves; the simulator's sees its world's
truth. Every ``mocap.publish_hz`` (simulated time) it publishes each ``external_vision`` UAV's
true position, attitude and velocity on ``safeland/@v1/mocap/<body>/pose`` (:mod:`gcs.mocap`:
world ENU, body FLU, ``t`` the simulated time), so the supervisor's subscriber and its relay
to the vehicle run as they do in a lab. Its Zenoh session is the simulator's UGV session when
it serves the UGVs, else one of its own with the same settings.

The simulated vehicles report LOCAL_POSITION_NED about the world origin for these UAVs (their
local frame is the motion-capture frame: :func:`local_origins`) and count
the ODOMETRY they receive (``LinkStats.rx_odometry``); their estimate stays the simulator's.
"""
from __future__ import annotations

import logging

import numpy as np

from gcs.config import Config, zenoh_session_config
from gcs.frames import matrix_to_quaternion
from gcs.mocap import encode_pose, pose_key

log = logging.getLogger(__name__)


def external_vision_indices(config: Config) -> list[int]:
    """World indices (config order) of the UAVs positioned by motion capture."""
    return [k for k, u in enumerate(config.uavs) if u.positioning == "external_vision"]


def local_origins(config: Config, boot_enu: np.ndarray) -> np.ndarray:
    """(N, 3) origins of the UAVs' local frames (world ENU, m): the boot position (PX4's EKF origin
    under GPS), the world origin for a UAV under motion capture."""
    origins = np.array(boot_enu, dtype=float)
    origins[external_vision_indices(config)] = 0.0
    return origins


class MocapPublisher:
    """Publishes the true poses of the ``external_vision`` UAVs of ``config`` (see the module docstring)."""

    def __init__(self, config: Config, session=None, start_t: float = 0.0):
        import zenoh

        self.indices = external_vision_indices(config)
        self.bodies = [config.uavs[k].body for k in self.indices]
        self.period = 1.0 / config.mocap.publish_hz
        self._next_t = start_t
        self.published = 0
        self._own_session = session is None
        self.session = zenoh.open(zenoh_session_config(config.zenoh, "ugv")) if session is None else session
        self._publishers = [self.session.declare_publisher(pose_key(body), encoding=zenoh.Encoding.APPLICATION_JSON,
                                                           congestion_control=zenoh.CongestionControl.DROP,
                                                           express=True)
                            for body in self.bodies]

    def publish(self, t: float, position: np.ndarray, rotation: np.ndarray, velocity: np.ndarray) -> None:
        """When due: every body's pose from the world's (N, 3) positions, (N, 3, 3) body-FLU-to-ENU
        rotations and (N, 3) velocities (world ENU, m, m/s) at simulated time ``t`` (s)."""
        if t + 1e-9 < self._next_t:
            return
        late = t - self._next_t > self.period  # after a stall: start over from now, no catch-up burst
        self._next_t = (t if late else self._next_t) + self.period
        for publisher, body, k in zip(self._publishers, self.bodies, self.indices):
            publisher.put(encode_pose(body, t, position[k], matrix_to_quaternion(rotation[k]), velocity[k]))
            self.published += 1

    def close(self) -> None:
        """Undeclare the publishers (and close an own session); never raises."""
        for publisher in self._publishers:
            try:
                publisher.undeclare()
            except Exception:  # zenoh raises its own error types on a closing session
                log.debug("zenoh undeclare failed", exc_info=True)
        self._publishers = []
        if self._own_session:
            try:
                self.session.close()
            except Exception as error:
                log.warning("closing the Zenoh session: %s", error)
