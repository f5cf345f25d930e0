"""Helpers shared by the simulator tests: free ports, scenario configs, ``safeland sim`` as a process,
a raw MAVLink GCS.

Every port a helper hands out is free on 127.0.0.1 at that moment and all ports of one call
are different (:func:`gcs.loopback.distinct_free_ports`): nothing a test starts sends to or binds
the fixed ports of genuine PX4 instances (14540-14549, 14580-14589, 19410-19459, 14550) or
Zenoh's default 7447.
"""
from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import contextlib
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import yaml
from pymavlink.dialects.v20 import development as mavlink

from gcs.loopback import distinct_free_ports, free_port

SAFELAND = str(Path(sys.executable).with_name("safeland"))
SIM_READY_TIMEOUT_S = 30.0  # wall seconds for ``safeland sim`` to print its ready line


def free_ports(count: int, kind: int = socket.SOCK_DGRAM) -> list[int]:
    """``count`` different ports free on 127.0.0.1 right now (UDP by default)."""
    return distinct_free_ports(count, kind)


@contextlib.contextmanager
def held_consecutive_ports(count: int, attempts: int = 100) -> Iterator[list[socket.socket]]:
    """``count`` UDP sockets bound to consecutive ports of 127.0.0.1 (for tools that take a base port),
    held by the caller while the ``with`` block runs; each is non-blocking."""
    for _ in range(attempts):
        base = free_port()
        held: list[socket.socket] = []
        try:
            for k in range(count):
                held.append(socket.socket(socket.AF_INET, socket.SOCK_DGRAM))
                held[-1].bind(("127.0.0.1", base + k))
                held[-1].setblocking(False)
        except OSError:
            for s in held:
                s.close()
            continue
        try:
            yield held
        finally:
            for s in held:
                s.close()
        return
    raise RuntimeError(f"no {count} consecutive free ports in {attempts} attempts")


def scenario(n_uavs: int, ports: list[int], zenoh_port: int | None = None, ugv_ports: list[int] | None = None,
             ugv_motion: dict | None = None) -> dict:
    """A config mapping: UAV k on the ground 5 m apart, sending to ports[k]; one UGV per UAV.

    The UGV rovers send to ``ugv_ports`` and Zenoh listens on TCP ``zenoh_port``; either, when
    not given, on ports free right now (the rovers' different from ``ports``).
    """
    if ugv_ports is None:
        ugv_ports = [p for p in free_ports(n_uavs + len(ports)) if p not in ports][:n_uavs]
    zenoh_port = zenoh_port or free_port(socket.SOCK_STREAM)
    ugvs = [{"id": k + 1, "start": [5.0 * k, 10.0, 0.1], "motion": ugv_motion or {"kind": "constant"},
             "mavlink": {"sim_port": ugv_ports[k]}} for k in range(n_uavs)]
    uavs = [{"id": k + 1, "target_ugv": k + 1, "start": [5.0 * k, 0.0, 0.0], "mavlink": {"sim_port": ports[k]}}
            for k in range(n_uavs)]
    return {"name": "test", "ugvs": ugvs, "uavs": uavs,
            "zenoh": {"listen": [f"tcp/127.0.0.1:{zenoh_port}"], "publish_hz": 20.0}}


def write_config(tmp_path: Path, data: dict) -> Path:
    path = tmp_path / "scenario.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def start_sim(config: Path, *args: str) -> subprocess.Popen:
    """``safeland sim CONFIG ARGS`` as a subprocess, returned once it printed its ready line."""
    proc = subprocess.Popen([SAFELAND, "sim", str(config), "--gcs-port", "0", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + SIM_READY_TIMEOUT_S
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if line.startswith("ready"):
            return proc
        if not line and proc.poll() is not None:
            raise RuntimeError(f"safeland sim exited {proc.returncode}: {proc.stderr.read()}")
    proc.kill()
    proc.wait()
    raise RuntimeError(f"safeland sim did not get ready within {SIM_READY_TIMEOUT_S:g} s")


def stop_sim(proc: subprocess.Popen, timeout: float = 5.0) -> int:
    """SIGTERM, then wait (kill after ``timeout``); returns the exit status."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


class RawGcs:
    """A bare UDP MAVLink peer on 127.0.0.1:port (sysid 255, comp 190) for protocol tests."""

    def __init__(self, port: int):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.setblocking(False)
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.rx = mavlink.MAVLink(None)
        self.rx.robust_parsing = True
        self.peer: tuple[str, int] | None = None

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.peer)

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.peer)

    def drain(self) -> list:
        out = []
        while True:
            try:
                data, address = self.sock.recvfrom(65536)
            except BlockingIOError:
                return out
            self.peer = self.peer or address
            out.extend(m for m in (self.rx.parse_buffer(data) or []) if m.get_type() != "BAD_DATA")

    def close(self) -> None:
        self.sock.close()
