"""Genuine PX4 SITL instances (``../shared/px4-sitl``, SIH quadrotor) for tests and measurements.

:class:`Px4Fleet` starts N instances with their own homes and a fresh working folder, waits
until each says "Ready for takeoff", records their ground truth (SIH's HIL_STATE_QUATERNION)
and stops them by pid on every exit path. Instance ``K`` is MAVLink system ``K + 1``; its
offboard link sends to UDP ``127.0.0.1:14540+K`` and listens on ``14580+K`` (PX4's ports), so
the supervisor reaches it with ``udpin:127.0.0.1:14540+K``.

Instance numbers are machine-wide resources (their ports are fixed by PX4): a fleet takes a
lock file per instance number under the system's temporary folder, so two test processes on
one machine never start the same instance. Only numbers 0-9 are used (PX4 sends instance 10 and
above to one shared port).

The shipped ``bin/`` folder holds the module aliases (``px4-param`` ...) as small text files
rather than symlinks to ``px4``; PX4's start-up script runs them, so every fleet builds a
folder of real symlinks beside its working files and runs ``px4`` from there.

Ground truth: SIH's display link (UDP ``19450+K`` -> ``19410+K``) streams HIL_STATE_QUATERNION,
the simulator's true state; a fleet binds ``19410+K``, asks for 50 Hz, and keeps every sample
with its receive time (PX4 leaves ``time_usec`` at 0). Positions are converted to world ENU
around the caller's origin with pymap3d. Listeners (:meth:`TruthRecorder.listen`) get every
sample as it arrives, with the attitude (the test bed's motion capture publishes them).

Positioning: ``positioning="external_vision"`` boots every instance with
:data:`EXTERNAL_VISION_PARAMS` (EKF2 on external vision only: no GPS, vision height). They are
given as ``PX4_PARAM_<name>`` environment variables, which PX4's start-up script sets before
EKF2 starts, so the instance boots configured (what a PARAM_SET, a wait for
``parameters.bson`` and a restart achieve on a running vehicle). Such an instance cannot be
ready for take-off before it receives motion capture, so the fleet waits only for its boot
(:data:`BOOTED_LINE`) and leaves PX4's pre-arm checks to the supervisor's pre-flight.
"""
from __future__ import annotations

import fcntl
import math
import os
import shutil
import signal
import socket
import subprocess
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
import pymap3d
from pymavlink.dialects.v20 import common as mavlink

REPO = Path(__file__).resolve().parents[2]

OFFBOARD_REMOTE_PORT_BASE = 14540  # PX4 sends its offboard ("Onboard" mode) link here + K
OFFBOARD_LOCAL_PORT_BASE = 14580   # and listens here + K
TRUTH_REMOTE_PORT_BASE = 19410     # SIH display link: PX4 sends HIL_STATE_QUATERNION here + K
TRUTH_LOCAL_PORT_BASE = 19450      # and listens here + K
MAX_INSTANCES = 10                 # instance 10 and above share one offboard port
SIH_QUADX_AIRFRAME = 10040
MSG_ID_HIL_STATE_QUATERNION = 115
TRUTH_INTERVAL_US = 20_000         # 50 Hz
READY_LINE = "Ready for takeoff"
BOOTED_LINE = "Startup script returned successfully"
#: EKF2 on motion capture (shared/px4-sitl/README.md): EV horizontal and vertical position,
#: velocity and yaw; vision height reference; GPS off; noise floors below the ODOMETRY covariances
EXTERNAL_VISION_PARAMS = {"EKF2_EV_CTRL": 15, "EKF2_HGT_REF": 3, "EKF2_GPS_CTRL": 0, "EKF2_EVP_NOISE": 0.01,
                          "EKF2_EVV_NOISE": 0.02, "EKF2_EVA_NOISE": 0.02}


def px4_sitl_dir() -> Path | None:
    """The genuine PX4 SITL folder, or None: ``SAFELAND_PX4_SITL`` if set, else the first
    ``shared/px4-sitl`` beside the repository or beside one of its parent folders (a clone in
    ``work/main`` and a worktree in ``work/wt/x`` both find ``work/shared/px4-sitl``)."""
    if "SAFELAND_PX4_SITL" in os.environ:
        candidates = [Path(os.environ["SAFELAND_PX4_SITL"])]
    else:
        candidates = [folder / "shared" / "px4-sitl" for folder in REPO.parents]
    return next((path for path in candidates if (path / "bin" / "px4").is_file()), None)


def east_of(lat_deg: float, lon_deg: float, metres: float) -> float:
    """The longitude ``metres`` east of ``(lat_deg, lon_deg)`` (deg; small offsets)."""
    return lon_deg + metres / (111_320.0 * math.cos(math.radians(lat_deg)))


def north_of(lat_deg: float, metres: float) -> float:
    """The latitude ``metres`` north of ``lat_deg`` (deg; small offsets)."""
    return lat_deg + metres / 111_320.0


@dataclass
class TruthTrack:
    """One vehicle's true state: receive times (``time.monotonic()``, s) and world ENU (m, m/s)."""

    t: list[float] = field(default_factory=list)
    position: list[tuple[float, float, float]] = field(default_factory=list)
    velocity: list[tuple[float, float, float]] = field(default_factory=list)
    modes: list[tuple[float, bool, int]] = field(default_factory=list)
    """every HEARTBEAT of the autopilot on the truth link: (receive time, armed, PX4 custom_mode)"""

    def mode_at(self, t: float) -> tuple[bool, int] | None:
        """``(armed, custom_mode)`` of the last HEARTBEAT received at or before ``t``, if any."""
        before = [(armed, mode) for when, armed, mode in list(self.modes) if when <= t]
        return before[-1] if before else None

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(t (n,), position (n, 3), velocity (n, 3))`` as arrays (a copy)."""
        n = min(len(self.t), len(self.position), len(self.velocity))
        return (np.array(self.t[:n]), np.array(self.position[:n]).reshape(n, 3),
                np.array(self.velocity[:n]).reshape(n, 3))


class _InstanceLock:
    """An exclusive, non-blocking lock on one PX4 instance number for this machine."""

    def __init__(self, index: int):
        self.index = index
        self.path = Path(tempfile.gettempdir()) / f"safeland-px4-instance-{index}.lock"
        self._file = None

    def acquire(self) -> bool:
        handle = open(self.path, "a")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            return False
        self._file = handle
        return True

    def release(self) -> None:
        if self._file is not None:
            fcntl.flock(self._file, fcntl.LOCK_UN)
            self._file.close()
            self._file = None


def _linked_bin(sitl: Path, folder: Path) -> Path:
    """A folder holding ``px4`` and every ``px4-<module>`` alias as symlinks to the real binary."""
    folder.mkdir(parents=True, exist_ok=True)
    binary = folder / "px4"
    if not binary.exists():
        binary.symlink_to(sitl / "bin" / "px4")
    for alias in (sitl / "bin").glob("px4-*"):
        target = folder / alias.name
        if target.exists() or target.is_symlink():
            continue
        if alias.suffix == ".sh":
            shutil.copy(alias, target)
        else:
            target.symlink_to("px4")
    return binary


class Px4Instance:
    """One running PX4 SITL process (see the module docstring)."""

    def __init__(self, index: int, home: tuple[float, float, float], work: Path, binary: Path, sitl: Path,
                 speed_factor: float, params: dict[str, float] | None = None):
        self.index = index
        self.system_id = index + 1
        self.home = home
        self.work = work
        self.log_path = work / "px4.log"
        work.mkdir(parents=True, exist_ok=True)
        env = dict(os.environ, PX4_SYS_AUTOSTART=str(SIH_QUADX_AIRFRAME), PX4_SIMULATOR="sihsim",
                   PX4_SIM_MODEL="sihsim_quadx", HEADLESS="1", PX4_HOME_LAT=repr(home[0]),
                   PX4_HOME_LON=repr(home[1]), PX4_HOME_ALT=repr(home[2]),
                   PX4_SIM_SPEED_FACTOR=repr(speed_factor),
                   **{f"PX4_PARAM_{name}": str(value) for name, value in (params or {}).items()})
        self._log = open(self.log_path, "ab")
        self.process = subprocess.Popen([str(binary), "-i", str(index), "-d", "-w", str(work), str(sitl / "etc")],
                                        cwd=work, env=env, stdout=self._log, stderr=subprocess.STDOUT,
                                        stdin=subprocess.DEVNULL, start_new_session=True)
        self.pid = self.process.pid

    @property
    def url(self) -> str:
        """The pymavlink connection string of its offboard link."""
        return f"udpin:127.0.0.1:{OFFBOARD_REMOTE_PORT_BASE + self.index}"

    def log_text(self) -> str:
        self._log.flush()
        return self.log_path.read_text(errors="replace")

    def ready(self, line: str = READY_LINE) -> bool:
        return line in self.log_text()

    def stop(self, timeout_s: float = 5.0) -> None:
        """SIGTERM by pid, then SIGKILL after ``timeout_s``."""
        if self.process.poll() is None:
            try:
                os.kill(self.pid, signal.SIGTERM)
                self.process.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                os.kill(self.pid, signal.SIGKILL)
                self.process.wait(timeout=timeout_s)
            except ProcessLookupError:
                pass
        self._log.close()

    def ulogs(self) -> list[Path]:
        """Its ULog flight logs, oldest first."""
        return sorted((self.work / "log").glob("*/*.ulg"))


class TruthRecorder:
    """Receives SIH's HIL_STATE_QUATERNION from every instance on its own thread."""

    def __init__(self, instances: list[Px4Instance], origin: tuple[float, float, float]):
        self.origin = origin
        self.tracks = {inst.system_id: TruthTrack() for inst in instances}
        self._sockets: list[tuple[socket.socket, Px4Instance]] = []
        for inst in instances:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.bind(("127.0.0.1", TRUTH_REMOTE_PORT_BASE + inst.index))
            sock.setblocking(False)
            self._sockets.append((sock, inst))
        self._mav = mavlink.MAVLink(None, srcSystem=250, srcComponent=190)
        self._parsers = {inst.system_id: mavlink.MAVLink(None) for inst in instances}
        for parser in self._parsers.values():
            parser.robust_parsing = True
        self._listeners: list = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="px4-truth", daemon=True)
        self._thread.start()

    def request_rate(self) -> None:
        """Ask every instance for HIL_STATE_QUATERNION at 50 Hz on the truth link."""
        for sock, inst in self._sockets:
            msg = self._mav.command_long_encode(inst.system_id, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                MSG_ID_HIL_STATE_QUATERNION, TRUTH_INTERVAL_US, 0, 0, 0, 0, 0)
            sock.sendto(msg.pack(self._mav), ("127.0.0.1", TRUTH_LOCAL_PORT_BASE + inst.index))

    def listen(self, callback) -> None:
        """Call ``callback(system_id, t, position_enu, velocity_enu, q_ned_frd)`` for every truth
        sample, on the recorder's thread (``t`` its receive time, ``time.monotonic()``; world ENU
        m and m/s; ``q_ned_frd`` SIH's attitude ``[w, x, y, z]``, body FRD to NED)."""
        self._listeners.append(callback)

    def _run(self) -> None:
        import select

        by_fd = {sock.fileno(): (sock, inst) for sock, inst in self._sockets}
        lat0, lon0, alt0 = self.origin
        while not self._stop.is_set():
            readable, _, _ = select.select(list(by_fd), [], [], 0.1)
            for fd in readable:
                sock, inst = by_fd[fd]
                try:
                    data = sock.recv(65536)
                except BlockingIOError:
                    continue
                now = time.monotonic()
                for msg in self._parsers[inst.system_id].parse_buffer(data) or []:
                    if msg.get_msgId() == mavlink.MAVLINK_MSG_ID_HEARTBEAT and msg.get_srcComponent() == 1:
                        self.tracks[inst.system_id].modes.append(
                            (now, bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED), int(msg.custom_mode)))
                    if msg.get_msgId() != MSG_ID_HIL_STATE_QUATERNION:
                        continue
                    e, n, u = pymap3d.geodetic2enu(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3, lat0, lon0, alt0)
                    track = self.tracks[inst.system_id]
                    track.position.append((float(e), float(n), float(u)))
                    track.velocity.append((msg.vy * 0.01, msg.vx * 0.01, -msg.vz * 0.01))
                    track.t.append(now)
                    for callback in self._listeners:
                        callback(inst.system_id, now, track.position[-1], track.velocity[-1],
                                 tuple(msg.attitude_quaternion))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        for sock, _ in self._sockets:
            sock.close()


class Px4Fleet:
    """N genuine PX4 SITL instances; a context manager that stops them by pid on every exit path.

    ``homes`` are ``(lat_deg, lon_deg, alt_m)`` per vehicle; ``origin`` is the world ENU origin of
    the truth tracks; ``speed_factor`` is PX4_SIM_SPEED_FACTOR (pair it with a client clock that
    many times faster); ``work`` a fresh folder for the instances' parameters and ULogs;
    ``positioning`` ``gps`` or ``external_vision`` (see the module docstring).
    """

    def __init__(self, homes: list[tuple[float, float, float]], work: Path, origin: tuple[float, float, float],
                 speed_factor: float = 1.0, sitl: Path | None = None, boot_timeout_s: float = 60.0,
                 positioning: str = "gps"):
        self.sitl = sitl or px4_sitl_dir()
        if self.sitl is None:
            raise FileNotFoundError("genuine PX4 SITL not found (shared/px4-sitl beside the repository, or SAFELAND_PX4_SITL)")
        self.homes = homes
        self.work = Path(work)
        self.origin = origin
        self.speed_factor = speed_factor
        self.boot_timeout_s = boot_timeout_s
        if positioning not in ("gps", "external_vision"):
            raise ValueError(f"positioning {positioning!r}: gps or external_vision")
        self.positioning = positioning
        self.instances: list[Px4Instance] = []
        self.truth: TruthRecorder | None = None
        self._locks: list[_InstanceLock] = []

    def __enter__(self) -> "Px4Fleet":
        try:
            self.start()
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def _lock_instances(self, count: int) -> list[int]:
        """``count`` consecutive instance numbers no other process of this machine holds."""
        for first in range(0, MAX_INSTANCES - count + 1):
            locks = [_InstanceLock(k) for k in range(first, first + count)]
            taken = []
            for lock in locks:
                if not lock.acquire():
                    break
                taken.append(lock)
            if len(taken) == count:
                self._locks = taken
                return [lock.index for lock in taken]
            for lock in taken:
                lock.release()
        raise RuntimeError(f"no {count} consecutive free PX4 instance numbers in 0-{MAX_INSTANCES - 1}")

    def start(self) -> None:
        indices = self._lock_instances(len(self.homes))
        binary = _linked_bin(self.sitl, self.work / "bin")
        vision = self.positioning == "external_vision"
        for index, home in zip(indices, self.homes):
            self.instances.append(Px4Instance(index, home, self.work / str(index), binary, self.sitl,
                                              self.speed_factor, EXTERNAL_VISION_PARAMS if vision else None))
        self.truth = TruthRecorder(self.instances, self.origin)
        deadline = time.monotonic() + self.boot_timeout_s
        line = BOOTED_LINE if vision else READY_LINE
        while not all(inst.ready(line) for inst in self.instances):
            for inst in self.instances:
                if inst.process.poll() is not None:
                    raise RuntimeError(f"PX4 instance {inst.index} exited {inst.process.returncode}: "
                                       f"{inst.log_text()[-2000:]}")
            if time.monotonic() > deadline:
                late = [inst.index for inst in self.instances if not inst.ready(line)]
                raise TimeoutError(f"PX4 instances {late} not ready within {self.boot_timeout_s:.0f} s")
            time.sleep(0.2)
        self.truth.request_rate()

    def stop(self) -> None:
        if self.truth is not None:
            self.truth.close()
        for inst in self.instances:
            inst.stop()
        for lock in self._locks:
            lock.release()
        self._locks = []

    def truth_arrays(self) -> dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Per system id: ``(t, position, velocity)`` of its truth track so far (world ENU)."""
        return {sid: track.arrays() for sid, track in self.truth.tracks.items()}
