"""A UDP relay between a PX4 instance's offboard link and the supervisor, that a test can cut.

PX4 SITL instance ``K`` sends its offboard MAVLink stream to ``127.0.0.1:14540+K`` and answers
whoever sends to it. :class:`CuttableRelay` takes ``14540+K`` in PX4's place and forwards every
datagram to the supervisor, which listens on a free port (:attr:`CuttableRelay.url`); the
supervisor's datagrams come back through the relay's own socket and go to PX4's sending address.
:meth:`CuttableRelay.cut` drops everything in both directions from then on: to PX4 and to the
supervisor the link is lost, as a radio out of range would be, while both processes run on.
"""
from __future__ import annotations

import select
import socket
import threading

from gcs.loopback import free_port

LOOPBACK = "127.0.0.1"


class CuttableRelay:
    """Relays one PX4 offboard link (``px4_port``: the port PX4 sends to) on its own thread."""

    def __init__(self, px4_port: int):
        self.supervisor_port = free_port(socket.SOCK_DGRAM)
        self._px4_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._px4_side.bind((LOOPBACK, px4_port))
        self._supervisor_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._supervisor_side.bind((LOOPBACK, 0))
        self._px4_address: tuple[str, int] | None = None
        self._cut = threading.Event()
        self._stop = threading.Event()
        self.relayed = self.dropped = 0
        self._thread = threading.Thread(target=self._run, name=f"relay-{px4_port}", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        """The supervisor's pymavlink connection string for this vehicle."""
        return f"udpin:{LOOPBACK}:{self.supervisor_port}"

    def cut(self) -> None:
        """Lose the link: from now on nothing passes either way."""
        self._cut.set()

    def _run(self) -> None:
        sockets = [self._px4_side, self._supervisor_side]
        while not self._stop.is_set():
            readable, _, _ = select.select(sockets, [], [], 0.1)
            for sock in readable:
                data, address = sock.recvfrom(65536)
                if self._cut.is_set():
                    self.dropped += 1
                    continue
                if sock is self._px4_side:
                    self._px4_address = address
                    self._supervisor_side.sendto(data, (LOOPBACK, self.supervisor_port))
                elif self._px4_address is not None:
                    self._px4_side.sendto(data, self._px4_address)
                self.relayed += 1

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._px4_side.close()
        self._supervisor_side.close()
