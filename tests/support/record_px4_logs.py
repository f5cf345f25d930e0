"""Record the genuine-PX4 MAVLink logs that ``tests/test_log_audit.py`` audits (run by hand, not a test).

    python tests/support/record_px4_logs.py tests/data [crossing] [mavproxy]

writes into the given folder:

- ``px4-two-crossing.tlog``: two genuine PX4 SITL instances (SIH quadrotors, 4 m apart east to
  west), flown at once by this script as a pymavlink client over their offboard links, every
  packet received and sent logged with :class:`gcs.logs.tlog.TlogWriter`: velocity setpoints at
  10 Hz, OFFBOARD, arm, climb at 1 m/s (the second vehicle 0.3 s longer), fly towards each
  other at 1 m/s for 5.5 s (past each other, a little apart in height), hold,
  MAV_CMD_NAV_LAND, until PX4 disarms them. The streams are slowed with SET_MESSAGE_INTERVAL (GLOBAL_POSITION_INT 10 Hz,
  LOCAL_POSITION_NED 5 Hz, most others 2 Hz) so the log stays small.
- ``px4-two-crossing.truth.csv``: SIH's ground truth of both vehicles at 10 Hz
  (``system_id, unix_s, x, y, z``: world ENU metres about the first vehicle's home).
- ``mavproxy-px4-takeoff-land.tlog``: one genuine PX4 instance behind a real MAVProxy process
  (``--master`` its offboard link, ``--out`` to this script, ``--logfile`` the tlog, written by
  MAVProxy itself, link bits in the stamps): arm, MAV_CMD_NAV_TAKEOFF, MAV_CMD_NAV_LAND, sent
  through MAVProxy.

Instances are started through :class:`~support.px4_sitl.Px4Fleet` (it locks instance
numbers machine-wide and stops them by pid).
"""
from __future__ import annotations

import csv
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
from pymavlink import mavutil

from gcs.logs.tlog import TlogWriter  # noqa: E402
from gcs.loopback import free_port  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests/, as pytest puts it
from support.px4_sitl import Px4Fleet, east_of  # noqa: E402

ORIGIN = (47.397742, 8.545594, 488.0)
SETPOINT_HZ = 10.0
VELOCITY_ONLY = 3527  # SET_POSITION_TARGET_LOCAL_NED type_mask: vx, vy, vz used
MAV_FRAME_LOCAL_NED = 1
SLOWED_STREAMS_US = {33: 100_000, 32: 200_000, 30: 500_000, 31: 500_000, 105: 500_000, 331: 500_000,
                     24: 500_000, 87: 500_000, 83: 500_000, 36: 500_000, 74: 500_000, 141: 500_000, 85: 500_000,
                     132: 500_000}
"""Message id -> interval (us): GLOBAL_POSITION_INT 10 Hz; LOCAL_POSITION_NED 5 Hz; ATTITUDE,
ATTITUDE_QUATERNION, HIGHRES_IMU, ODOMETRY, GPS_RAW_INT, POSITION_TARGET_GLOBAL_INT, ATTITUDE_TARGET,
SERVO_OUTPUT_RAW, VFR_HUD, ALTITUDE, POSITION_TARGET_LOCAL_NED, DISTANCE_SENSOR 2 Hz."""
TRUTH_HZ = 10.0
LANDED_STATE_IN_AIR = 2


class LoggedLink:
    """A pymavlink connection whose every received and sent packet goes into one tlog."""

    def __init__(self, url: str, tlog: TlogWriter, target_system: int):
        self.connection = mavutil.mavlink_connection(url, source_system=255, source_component=190, dialect="common")
        self.target = target_system
        self.tlog = tlog
        self.mav = self.connection.mav
        self.armed = False
        self.custom_mode = 0
        self.landed_state = 0

    def pump(self) -> None:
        """Take in and log what has arrived."""
        while True:
            msg = self.connection.recv_match(blocking=False)
            if msg is None:
                return
            if msg.get_type() != "BAD_DATA":
                self.tlog.write(msg.get_msgbuf(), time.time())
            if msg.get_srcSystem() == self.target and msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == 1:
                self.armed = bool(msg.base_mode & 128)
                self.custom_mode = msg.custom_mode
            if msg.get_srcSystem() == self.target and msg.get_type() == "EXTENDED_SYS_STATE":
                self.landed_state = msg.landed_state

    def send(self, msg) -> None:
        self.connection.mav.send(msg)
        self.tlog.write(msg.get_msgbuf(), time.time())

    def command(self, command: int, *params: float) -> None:
        params = (list(params) + [0.0] * 7)[:7]
        self.send(self.mav.command_long_encode(self.target, 1, command, 0, *params))

    def velocity(self, east: float, north: float, up: float) -> None:
        self.send(self.mav.set_position_target_local_ned_encode(
            int(time.monotonic() * 1000) & 0xFFFFFFFF, self.target, 1, MAV_FRAME_LOCAL_NED, VELOCITY_ONLY,
            0, 0, 0, north, east, -up, 0, 0, 0, 0, 0))

    def slow_streams(self) -> None:
        for message_id, interval_us in SLOWED_STREAMS_US.items():
            self.command(mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, message_id, interval_us)


def _fly(links: list[LoggedLink], plan: list[tuple[float, list[tuple[float, float, float]]]],
         before_step=None) -> None:
    """Stream each link's velocity of every plan step ``(seconds, [(east, north, up) per link])`` at 20 Hz."""
    for step, (seconds, velocities) in enumerate(plan):
        if before_step is not None:
            before_step(step)
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            for link, velocity in zip(links, velocities):
                link.pump()
                link.velocity(*velocity)
            time.sleep(1.0 / SETPOINT_HZ)


def _wait(links: list[LoggedLink], done, timeout_s: float, keep_streaming: bool = False) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for link in links:
            link.pump()
            if keep_streaming:
                link.velocity(0.0, 0.0, 0.0)
        if done():
            return True
        time.sleep(0.05)
    return False


def _arm(links: list[LoggedLink], keep_streaming: bool = False, attempts: int = 10) -> None:
    """Arm every vehicle, again each second while PX4 refuses (its heading estimate settles after boot)."""
    for _ in range(attempts):
        for link in links:
            if not link.armed:
                link.command(mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        if _wait(links, lambda: all(link.armed for link in links), 1.0, keep_streaming):
            return
    raise RuntimeError(f"PX4 did not arm after {attempts} attempts")


def record_crossing(out: Path, work: Path) -> None:
    lat, lon, alt = ORIGIN
    homes = [(lat, lon, alt), (lat, east_of(lat, lon, 4.0), alt)]
    tlog_path = out / "px4-two-crossing.tlog"
    tlog_path.unlink(missing_ok=True)
    with Px4Fleet(homes, work / "crossing", ORIGIN) as fleet, TlogWriter(tlog_path) as tlog:
        clock_offset = time.time() - time.monotonic()
        links = [LoggedLink(inst.url, tlog, inst.system_id) for inst in fleet.instances]
        if not _wait(links, lambda: all(link.custom_mode for link in links), 30.0):
            raise RuntimeError("no heartbeat from PX4")
        for link in links:
            link.slow_streams()
        _fly(links, [(1.5, [(0.0, 0.0, 0.0)] * 2)])
        for link in links:
            link.command(mavutil.mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0)
        _fly(links, [(0.5, [(0.0, 0.0, 0.0)] * 2)])
        _arm(links, keep_streaming=True)
        _fly(links, [
            (1.0, [(0.0, 0.0, 0.0)] * 2),            # PX4 spools up
            (6.0, [(0.0, 0.0, 1.0), (0.0, 0.0, 1.0)]),  # and ramps its climb over MPC_TKO_RAMP_T
            (0.3, [(0.0, 0.0, 0.0), (0.0, 0.0, 1.0)]),
            (2.5, [(0.0, 0.0, 0.0)] * 2),
            (5.5, [(1.0, 0.0, 0.0), (-1.0, 0.0, 0.0)]),  # towards each other, past each other
            (2.5, [(0.0, 0.0, 0.0)] * 2),
        ])
        for link in links:
            link.command(mavutil.mavlink.MAV_CMD_NAV_LAND)
        if not _wait(links, lambda: not any(link.armed for link in links), 40.0):
            raise RuntimeError("PX4 did not land and disarm within 40 s")
        _wait(links, lambda: False, 1.0)
        truth = fleet.truth_arrays()
    with open(out / "px4-two-crossing.truth.csv", "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["system_id", "unix_s", "x", "y", "z"])
        for system_id, (t, position, _) in sorted(truth.items()):
            keep = np.searchsorted(t, np.arange(t[0], t[-1], 1.0 / TRUTH_HZ))
            for k in keep:
                writer.writerow([system_id, f"{t[k] + clock_offset:.3f}", *(f"{v:.3f}" for v in position[k])])


def record_mavproxy(out: Path, work: Path) -> None:
    tlog_path = (out / "mavproxy-px4-takeoff-land.tlog").resolve()  # MAVProxy reads a relative one from its state folder
    tlog_path.unlink(missing_ok=True)
    port = free_port()
    with Px4Fleet([ORIGIN], work / "mavproxy", ORIGIN) as fleet, TlogWriter(work / "client.tlog") as client_log:
        instance = fleet.instances[0]
        mavproxy = subprocess.Popen(
            [shutil.which("mavproxy.py") or str(Path(sys.executable).parent / "mavproxy.py"), f"--master={instance.url}", f"--out=udpout:127.0.0.1:{port}",
             f"--logfile={tlog_path}", "--daemon", "--non-interactive", "--default-modules=", "--streamrate=-1",
             f"--state-basedir={work}"], stdin=subprocess.DEVNULL, stdout=open(work / "mavproxy.out", "w"),
            stderr=subprocess.STDOUT)
        try:
            link = LoggedLink(f"udpin:127.0.0.1:{port}", client_log, instance.system_id)
            if not _wait([link], lambda: link.custom_mode != 0, 30.0):
                raise RuntimeError("no heartbeat through MAVProxy")
            link.slow_streams()
            _wait([link], lambda: False, 1.0)
            link.slow_streams()
            _arm([link])
            link.command(mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), float("nan"), float("nan"),
                         ORIGIN[2] + 2.5)
            if not _wait([link], lambda: link.landed_state == LANDED_STATE_IN_AIR, 10.0):
                raise RuntimeError("PX4 did not take off within 10 s")
            _wait([link], lambda: False, 5.0)
            link.command(mavutil.mavlink.MAV_CMD_NAV_LAND)
            if not _wait([link], lambda: not link.armed, 40.0):
                raise RuntimeError("PX4 did not land and disarm within 40 s")
            _wait([link], lambda: False, 1.0)
        finally:
            mavproxy.terminate()
            try:
                mavproxy.wait(10)
            except subprocess.TimeoutExpired:
                mavproxy.kill()
                mavproxy.wait(10)
            tlog_path.with_name(tlog_path.name + ".raw").unlink(missing_ok=True)  # MAVProxy's raw byte log


def main() -> int:
    out = Path(sys.argv[1] if len(sys.argv) > 1 else "tests/data")
    which = sys.argv[2:] or ["crossing", "mavproxy"]
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="safeland-px4-logs-") as scratch:
        if "crossing" in which:
            record_crossing(out, Path(scratch))
        if "mavproxy" in which:
            record_mavproxy(out, Path(scratch))
    for path in sorted(out.glob("*px4*")):
        print(f"{path}: {path.stat().st_size} bytes")
    return 0


if __name__ == "__main__":
    sys.exit(main())
