"""The whole system as processes on loopback: ``safeland sim`` and ``safeland supervise`` (or ``demo``)
on a bundled scenario moved onto ports free at the time, their output in files, and what their
run folders say.

The config is moved onto free ports (UAV MAVLink, UGV rovers, Zenoh: :func:`gcs.loopback.on_free_ports`)
and both processes read that one file; the simulator runs with ``--gcs-port 0`` so that nothing
else on the machine listening on the shared GCS port 14550 can talk to these vehicles.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from gcs.config import dump_config, load_config
from gcs.config import MavlinkConfig
from gcs.logs.tlog import read_tlog
from gcs.loopback import on_free_ports
from support.paths import config_file
from support.sim import RawGcs
from support.waiting import GENEROUS_S, wait_until

CLI = [sys.executable, "-m", "gcs.cli"]
SIM_READY_TIMEOUT_S = 30.0  # wall seconds


def loopback_config(folder: Path, name: str = "scenario2-px4", *overrides: str) -> Path:
    """The bundled scenario ``name`` with ``overrides`` on ports free right now, written into ``folder``; the file."""
    path = folder / f"{name}-loopback.yaml"
    path.write_text(dump_config(on_free_ports(load_config(config_file(name), list(overrides)))))
    load_config(path)  # what both processes will read must validate
    return path


def tail(path: Path, chars: int = 3000) -> str:
    """The end of a log file, for failure messages."""
    return path.read_text(errors="replace")[-chars:] if path.exists() else "(none)"


def start_sim(config_path: Path, out: Path, err: Path, speed: float, *args: str) -> subprocess.Popen:
    """``safeland sim`` at ``speed`` with no GCS port, its output in files; returned once it is ready."""
    with open(out, "w") as stdout, open(err, "w") as stderr:
        proc = subprocess.Popen(CLI + ["sim", str(config_path), "--speed", str(speed), "--gcs-port", "0", *args],
                                stdout=stdout, stderr=stderr)
    ready = wait_until(lambda: proc.poll() is not None
                       or any(line.startswith("ready") for line in out.read_text().splitlines()),
                       SIM_READY_TIMEOUT_S, 0.1)
    if ready and proc.poll() is None:
        return proc
    stop(proc)
    raise RuntimeError(f"safeland sim not ready (exit {proc.returncode}):\n{tail(out)}\n{tail(err)}")


def stop(proc: subprocess.Popen | None, timeout_s: float = 10.0) -> int | None:
    """SIGTERM, then SIGKILL after ``timeout_s``; the exit status (None for no process)."""
    if proc is None:
        return None
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout_s)
    return proc.returncode


def events(run_dir: Path) -> list[dict]:
    """The mission transitions logged so far (``events.jsonl``; a torn last line is left out)."""
    path = run_dir / "events.jsonl"
    if not path.exists():
        return []
    lines = path.read_text().splitlines()
    out = []
    for line in lines:
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            break
    return out


def law_ticks(run_dir: Path) -> int:
    """How many ticks of the law the run folder holds (``snapshots.jsonl`` lines after its header)."""
    path = run_dir / "snapshots.jsonl"
    return max(0, path.read_text().count("\n") - 1) if path.exists() else 0


def wait_for_phase(run_dir: Path, phase: str, timeout_s: float = GENEROUS_S) -> bool:
    """Whether some UAV's mission reaches ``phase`` within ``timeout_s`` wall seconds."""
    return wait_until(lambda: any(e["to"] == phase for e in events(run_dir)), timeout_s, 0.1)


def wait_for_law_ticks(run_dir: Path, count: int, timeout_s: float = GENEROUS_S) -> bool:
    """Whether the run folder holds ``count`` ticks of the law within ``timeout_s`` wall seconds."""
    return wait_until(lambda: law_ticks(run_dir) >= count, timeout_s, 0.1)


def wait_for_exit(proc: subprocess.Popen, timeout_s: float = GENEROUS_S) -> int | None:
    """The process's exit status, or None if it still runs after ``timeout_s``."""
    try:
        return proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        return None


#: the supervisor's own MAVLink system id in the bundled configs
SUPERVISOR_SYSTEM_ID = MavlinkConfig().system_id


def sent_setpoints(tlog: Path) -> list[tuple[float, int, np.ndarray]]:
    """Every velocity setpoint the ground station sent, from its tlog: (Unix time s, target system,
    velocity world ENU m/s)."""
    return [(t, m.target_system, np.array([m.vy, m.vx, -m.vz])) for t, m in read_tlog(tlog)
            if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and m.get_srcSystem() == SUPERVISOR_SYSTEM_ID]


def sent_commands(tlog: Path) -> list[tuple[float, int, int, tuple[float, ...]]]:
    """Every COMMAND_LONG the ground station sent, from its tlog: (Unix time s, target system, command, params)."""
    return [(t, m.target_system, m.command, (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7))
            for t, m in read_tlog(tlog) if m.get_type() == "COMMAND_LONG" and m.get_srcSystem() == SUPERVISOR_SYSTEM_ID]


def uav_ports(config_path: Path) -> list[int]:
    """The UDP port of each UAV's ``udpin:`` URL in a loopback config, in config order."""
    return [int(u.mavlink.url.rsplit(":", 1)[1]) for u in load_config(config_path).uavs]


def wait_for_modes(ports: list[int], accept, timeout_s: float = GENEROUS_S) -> dict[int, int]:
    """Listen where the vehicles send (the supervisor's ports, while no supervisor runs) until the
    newest HEARTBEAT of every vehicle has a ``custom_mode`` that ``accept`` takes; returns the
    modes by system id, or raises AssertionError with what was seen after ``timeout_s``."""
    listeners = [RawGcs(port) for port in ports]
    modes: dict[int, int] = {}

    def accepted() -> bool:
        for listener in listeners:
            for msg in listener.drain():
                if msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == 1:
                    modes[msg.get_srcSystem()] = msg.custom_mode
        return len(modes) == len(ports) and all(accept(mode) for mode in modes.values())

    try:
        assert wait_until(accepted, timeout_s), f"modes seen: { {k: hex(v) for k, v in modes.items()} }"
    finally:
        for listener in listeners:
            listener.close()
    return modes
