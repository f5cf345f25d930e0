"""Helpers shared by the simulator tests (no tests here): ports, configs, a raw MAVLink GCS."""
from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import socket
import subprocess
import sys
import time
from pathlib import Path

import yaml
from pymavlink.dialects.v20 import development as mavlink

from gcs.loopback import free_port  # noqa: F401 (the tests import it from here)

SAFELAND = str(Path(sys.executable).with_name("safeland"))


def scenario(n_uavs: int, ports: list[int], zenoh_port: int | None = None, ugv_ports: list[int] | None = None,
             ugv_motion: dict | None = None) -> dict:
    """A config mapping: UAV k on the ground 5 m apart, sending to ports[k]; one UGV per UAV."""
    ugvs = [{"id": k + 1, "start": [5.0 * k, 10.0, 0.1], "motion": ugv_motion or {"kind": "constant"},
             **({"mavlink": {"sim_port": ugv_ports[k]}} if ugv_ports else {})} for k in range(n_uavs)]
    uavs = [{"id": k + 1, "target_ugv": k + 1, "start": [5.0 * k, 0.0, 0.0], "mavlink": {"sim_port": ports[k]}}
            for k in range(n_uavs)]
    data = {"name": "test", "ugvs": ugvs, "uavs": uavs}
    if zenoh_port:
        data["zenoh"] = {"listen": [f"tcp/127.0.0.1:{zenoh_port}"], "publish_hz": 20.0}
    return data


def write_config(tmp_path: Path, data: dict) -> Path:
    path = tmp_path / "scenario.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def start_sim(config: Path, *args: str) -> subprocess.Popen:
    """``safeland sim CONFIG ARGS`` as a subprocess, returned once it printed its ready line."""
    proc = subprocess.Popen([SAFELAND, "sim", str(config), "--gcs-port", "0", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if line.startswith("ready"):
            return proc
        if not line and proc.poll() is not None:
            raise RuntimeError(f"safeland sim exited {proc.returncode}: {proc.stderr.read()}")
    proc.kill()
    raise RuntimeError("safeland sim did not get ready within 10 s")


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
