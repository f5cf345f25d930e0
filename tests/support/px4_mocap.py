"""The test bed's motion capture: PX4 SIH's ground truth published on the mocap key space.

A lab's motion-capture system measures the vehicles themselves; on the test bed that is SIH's
true state (HIL_STATE_QUATERNION, recorded by :class:`~support.px4_sitl.TruthRecorder`).
:class:`TruthMocap` publishes every truth sample of every instance, as it arrives (about 50 Hz),
on ``safeland/@v1/mocap/<body>/pose`` (:mod:`gcs.mocap`: world ENU about the fleet's origin,
attitude body FLU to ENU, velocity ENU, ``t`` the receive time on ``time.monotonic()``), from a
Zenoh peer that listens on a free loopback port: give the supervisor :attr:`TruthMocap.endpoint`
in ``mocap.connect``.
"""
from __future__ import annotations

import socket

from gcs.config import ZenohConfig, zenoh_session_config
from gcs.frames import quaternion_ned_frd_to_enu_flu
from gcs.loopback import free_port
from gcs.mocap import encode_pose, pose_key
from support.px4_sitl import Px4Fleet


class TruthMocap:
    """Publishes the fleet's truth as motion capture; ``bodies`` maps PX4 system id -> body name."""

    def __init__(self, fleet: Px4Fleet, bodies: dict[int, str]):
        import zenoh

        self.endpoint = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
        self.published = {system_id: 0 for system_id in bodies}
        self._session = zenoh.open(zenoh_session_config(ZenohConfig(listen=[self.endpoint]), "ugv"))
        self._publishers = {system_id: self._session.declare_publisher(
            pose_key(body), encoding=zenoh.Encoding.APPLICATION_JSON, congestion_control=zenoh.CongestionControl.DROP,
            express=True) for system_id, body in bodies.items()}
        self._bodies = dict(bodies)
        fleet.truth.listen(self._on_truth)

    def _on_truth(self, system_id: int, t: float, position, velocity, q_ned_frd) -> None:
        publisher = self._publishers.get(system_id)
        if publisher is None or self._session is None:
            return
        q = quaternion_ned_frd_to_enu_flu(q_ned_frd)
        try:
            publisher.put(encode_pose(self._bodies[system_id], t, position, q, velocity))
        except Exception:  # the session is closing
            return
        self.published[system_id] += 1

    def close(self) -> None:
        session, self._session = self._session, None
        if session is None:
            return
        try:
            for publisher in self._publishers.values():
                publisher.undeclare()
            session.close()
        except Exception:  # a session that cannot close cleanly is gone anyway
            pass
