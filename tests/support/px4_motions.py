"""The same motions flown on genuine PX4 (SIH) and on ``safeland sim``: estimates against truth.

One script of OFFBOARD velocity setpoints, flown by every vehicle of a small fleet (three by
default, homes 4 m apart east-west, as in the supervisor's PX4 runs), recorded over MAVLink
exactly as a client sees it, with the vehicle's true state beside it:

1. ``idle``: 10 s disarmed on the ground (what the estimate says before arming);
2. ``stream``: 1.5 s of zero setpoints, then OFFBOARD and ARM;
3. ``climb``: up at the vehicle's climb speed until 2.5 m above its start by truth (at most
   15 s; a vehicle still on the ground then is recorded as stuck and climbs at 1 m/s);
4. ``hover`` 5 s, ``north`` 1 m/s 5 s, ``hover`` 4 s, ``east`` 1 m/s 5 s, ``hover`` 4 s;
5. ``descend``: down at 0.5 m/s until 0.7 m above the ground by truth (at most 15 s);
6. ``gentle``: down at 0.15 m/s for 12 s (touching down on the way: PX4's land detector
   needs a commanded descent, so it should not report ON_GROUND here);
7. ``into_ground``: down at 0.7 m/s until the vehicle disarms (at most 12 s), then 3 s more.

Genuine PX4 runs through :class:`tests.support.px4_sitl.Px4Fleet` at real time (its truth is
SIH's HIL_STATE_QUATERNION); the simulator runs in this process, ticked as fast as it goes
(its truth is the world's state). Both are flown over UDP MAVLink by the same code::

    python -m tests.support.px4_motions px4 --runs 3 --out px4.json
    python -m tests.support.px4_motions sim --runs 3 --out sim.json
    python -m tests.support.px4_motions table px4.json sim.json

Frames: world ENU (m) around the fleet's origin (the first vehicle's home); times in seconds
from the start of the motion (``idle``).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import socket

import numpy as np
import pymap3d
from pymavlink.dialects.v20 import development as mavlink

HOME = (47.397742, 8.545594, 488.0)
SPACING_M = 4.0
SETPOINT_PERIOD_S = 0.05
VELOCITY_ONLY = 3527  # SET_POSITION_TARGET_LOCAL_NED type_mask: velocity, no yaw
CLIENT_SYSTEM_ID = 245
RECORDED = ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "EXTENDED_SYS_STATE", "STATUSTEXT", "HEARTBEAT",
            "GPS_RAW_INT", "ESTIMATOR_STATUS", "ODOMETRY", "ALTITUDE", "VFR_HUD")
CLIMB_TARGET_M, CLIMB_TIMEOUT_S, RESCUE_CLIMB_MPS, RESCUE_S = 2.5, 15.0, 1.0, 10.0
DESCEND_FLOOR_M = 0.7
#: a vehicle has left the ground when its true height exceeds this (m)
LIFTED_M = 0.1


@dataclass
class Phase:
    """One leg of the motion: NED velocity setpoint (m/s) for at most ``seconds``, ended early by
    ``until(height_m, armed)`` (true height above the start, m)."""

    name: str
    velocity_ned: tuple[float, float, float]
    seconds: float
    until: object = None


def motion(climb_mps: float) -> list[Phase]:
    """The motion script after arming, for a vehicle climbing at ``climb_mps``."""
    return [
        Phase("climb", (0.0, 0.0, -climb_mps), CLIMB_TIMEOUT_S, lambda h, armed: h >= CLIMB_TARGET_M),
        Phase("rescue", (0.0, 0.0, -RESCUE_CLIMB_MPS), RESCUE_S, lambda h, armed: h >= CLIMB_TARGET_M),
        Phase("hover", (0.0, 0.0, 0.0), 5.0),
        Phase("north", (1.0, 0.0, 0.0), 5.0),
        Phase("hover2", (0.0, 0.0, 0.0), 4.0),
        Phase("east", (0.0, 1.0, 0.0), 5.0),
        Phase("hover3", (0.0, 0.0, 0.0), 4.0),
        Phase("descend", (0.0, 0.0, 0.5), 15.0, lambda h, armed: h <= DESCEND_FLOOR_M),
        Phase("gentle", (0.0, 0.0, 0.15), 12.0),
        Phase("into_ground", (0.0, 0.0, 0.7), 12.0, lambda h, armed: not armed),
        Phase("after", (0.0, 0.0, 0.0), 3.0),
    ]


@dataclass
class Track:
    """What one vehicle said (MAVLink, by receive time) and what it truly did."""

    system_id: int
    climb_mps: float
    truth: list[tuple[float, float, float, float, float, float, float]] = field(default_factory=list)
    messages: dict[str, list] = field(default_factory=lambda: {name: [] for name in RECORDED})
    phases: list[tuple[str, float]] = field(default_factory=list)

    def to_json(self) -> dict:
        return {"system_id": self.system_id, "climb_mps": self.climb_mps, "truth": self.truth,
                "messages": self.messages, "phases": self.phases}


def _message_row(msg) -> list:
    """The fields of a recorded message that the analysis reads."""
    kind = msg.get_type()
    if kind == "GLOBAL_POSITION_INT":
        return [msg.lat, msg.lon, msg.alt, msg.relative_alt, msg.vx, msg.vy, msg.vz]
    if kind == "LOCAL_POSITION_NED":
        return [msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz]
    if kind == "EXTENDED_SYS_STATE":
        return [msg.landed_state]
    if kind == "STATUSTEXT":
        return [msg.severity, msg.text]
    if kind == "HEARTBEAT":
        return [int(bool(msg.base_mode & 128)), msg.custom_mode, msg.system_status]
    if kind == "GPS_RAW_INT":
        return [msg.eph, msg.epv, msg.h_acc, msg.v_acc, msg.satellites_visible, msg.fix_type]
    if kind == "ESTIMATOR_STATUS":
        return [msg.pos_horiz_accuracy, msg.pos_vert_accuracy, msg.flags]
    if kind == "ODOMETRY":
        cov = list(msg.pose_covariance)
        return [cov[0], cov[6], cov[11], msg.x, msg.y, msg.z, msg.estimator_type]
    if kind == "ALTITUDE":
        return [msg.altitude_amsl, msg.altitude_local, msg.altitude_relative, msg.bottom_clearance]
    if kind == "VFR_HUD":
        return [msg.alt, msg.climb, msg.throttle]
    return []


class _Link:
    """One vehicle's MAVLink over UDP: listens on ``port``, talks only to ``source`` (the address the
    vehicle sends from); what arrives from elsewhere is dropped and counted (``foreign``)."""

    def __init__(self, port: int, source: tuple[str, int]):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.setblocking(False)
        self.source = source
        self.foreign = 0
        self.mav = mavlink.MAVLink(self, srcSystem=CLIENT_SYSTEM_ID, srcComponent=190)
        self.mav.robust_parsing = True
        self._rx = mavlink.MAVLink(None)
        self._rx.robust_parsing = True

    def write(self, buf: bytes) -> None:
        self.sock.sendto(buf, self.source)

    def messages(self, limit: int = 2000) -> list:
        out = []
        for _ in range(limit):
            try:
                data, address = self.sock.recvfrom(65536)
            except BlockingIOError:
                break
            if address != self.source:
                self.foreign += 1
                continue
            out.extend(m for m in (self._rx.parse_buffer(data) or []) if m.get_type() != "BAD_DATA")
        return out

    def close(self) -> None:
        self.sock.close()


class Flier:
    """Flies the motion over MAVLink on several vehicles at once; ``driver`` keeps the clock.

    Vehicle ``k`` sends to local ``ports[k]`` from ``sources[k]``; anything else arriving there
    (another program sending to PX4's well-known ports) is dropped and counted (:attr:`foreign`).
    """

    def __init__(self, driver, ports: list[int], system_ids: list[int], climbs: list[float],
                 sources: list[tuple[str, int]]):
        self.driver = driver
        self.links = [_Link(port, source) for port, source in zip(ports, sources)]
        self.tracks = [Track(sid, c) for sid, c in zip(system_ids, climbs)]
        self.armed = [False] * len(ports)

    @property
    def foreign(self) -> int:
        return sum(link.foreign for link in self.links)

    def close(self) -> None:
        for link in self.links:
            link.close()

    def _drain(self) -> None:
        now = self.driver.now()
        for k, link in enumerate(self.links):
            for msg in link.messages():
                kind = msg.get_type()
                if kind not in RECORDED or msg.get_srcSystem() != self.tracks[k].system_id:
                    continue
                if kind == "HEARTBEAT":
                    if msg.get_srcComponent() != 1:
                        continue
                    self.armed[k] = bool(msg.base_mode & 128)
                self.tracks[k].messages[kind].append([now] + _message_row(msg))

    def _setpoint(self, k: int, velocity_ned) -> None:
        self.links[k].mav.set_position_target_local_ned_send(0, self.tracks[k].system_id, 1, 1, VELOCITY_ONLY,
                                                            0, 0, 0, *velocity_ned, 0, 0, 0, 0, 0)

    def _command(self, k: int, command: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.links[k].mav.command_long_send(self.tracks[k].system_id, 1, command, 0, *p)

    def _run(self, seconds: float, setpoints=None, heartbeat=True) -> None:
        end = self.driver.now() + seconds
        next_heartbeat = 0.0
        while self.driver.now() < end - 1e-9:
            if setpoints is not None:
                for k, v in enumerate(setpoints()):
                    if v is not None:
                        self._setpoint(k, v)
            if heartbeat and self.driver.now() >= next_heartbeat:
                for link in self.links:
                    link.mav.heartbeat_send(6, 8, 0, 0, 4)
                next_heartbeat = self.driver.now() + 1.0
            self.driver.advance(SETPOINT_PERIOD_S)
            self._record_truth()
            self._drain()

    def _record_truth(self) -> None:
        for k, track in enumerate(self.tracks):
            sample = self.driver.truth(k)
            if sample is not None and (not track.truth or sample[0] > track.truth[-1][0]):
                track.truth.append(sample)

    def _height(self, k: int) -> float:
        truth = self.tracks[k].truth
        return truth[-1][3] - truth[0][3] if truth else 0.0

    def fly(self) -> list[Track]:
        for track in self.tracks:
            track.phases.append(("idle", self.driver.now()))
        self._run(10.0)
        for track in self.tracks:
            track.phases.append(("stream", self.driver.now()))
        zero = lambda: [(0.0, 0.0, 0.0)] * len(self.links)
        self._run(1.5, zero)
        for k in range(len(self.links)):
            self._command(k, 176, 1, 6, 0)  # DO_SET_MODE OFFBOARD
        self._run(0.5, zero)
        for k in range(len(self.links)):
            self._command(k, 400, 1)  # ARM
        scripts = [motion(t.climb_mps) for t in self.tracks]
        index = [0] * len(self.links)
        started = [self.driver.now()] * len(self.links)
        for k, track in enumerate(self.tracks):
            track.phases.append((scripts[k][0].name, started[k]))

        def current():
            now = self.driver.now()
            out = []
            for k, script in enumerate(scripts):
                while index[k] < len(script):
                    phase = script[index[k]]
                    done = now - started[k] >= phase.seconds or (
                        phase.until is not None and phase.until(self._height(k), self.armed[k]))
                    if not done:
                        break
                    index[k] += 2 if phase.name == "climb" and self._height(k) >= CLIMB_TARGET_M else 1  # no rescue
                    started[k] = now
                    if index[k] < len(script):
                        self.tracks[k].phases.append((script[index[k]].name, now))
                out.append(script[index[k]].velocity_ned if index[k] < len(script) else None)
            return out

        deadline = self.driver.now() + sum(p.seconds for p in scripts[0]) + 5.0
        while any(i < len(s) for i, s in zip(index, scripts)) and self.driver.now() < deadline:
            self._run(SETPOINT_PERIOD_S, current)
        for track in self.tracks:
            track.phases.append(("end", self.driver.now()))
        return self.tracks


# ---------------------------------------------------------------------- drivers
def homes(count: int) -> list[tuple[float, float, float]]:
    """Homes ``SPACING_M`` apart east-west from :data:`HOME` (lat, lon deg, alt m)."""
    lat, lon, alt = HOME
    return [(lat, lon + SPACING_M * k / (111_320.0 * math.cos(math.radians(lat))), alt) for k in range(count)]


class Px4Driver:
    """Genuine PX4 instances (real time); truth from SIH's HIL_STATE_QUATERNION."""

    def __init__(self, fleet):
        self.fleet = fleet
        self._t0 = time.monotonic()
        self._ids = [inst.system_id for inst in fleet.instances]

    def now(self) -> float:
        return time.monotonic() - self._t0

    def advance(self, seconds: float) -> None:
        time.sleep(seconds)

    def truth(self, k: int):
        track = self.fleet.truth.tracks[self._ids[k]]
        n = min(len(track.t), len(track.position), len(track.velocity))
        if n == 0:
            return None
        p, v = track.position[n - 1], track.velocity[n - 1]
        return (track.t[n - 1] - self._t0, *p, *v)


class SimDriver:
    """``safeland sim``'s server in this process, ticked as fast as it goes; truth from its world."""

    def __init__(self, server):
        self.server = server
        self._t0 = server.t

    def now(self) -> float:
        return self.server.t - self._t0

    def advance(self, seconds: float) -> None:
        for _ in range(round(seconds / 0.01)):
            self.server.tick()

    def truth(self, k: int):
        w = self.server.world
        p, v = w.bodies.position[k], w.bodies.velocity[k]
        return (self.now(), *map(float, p), *map(float, v))


def sim_config(count: int, ports: list[int], seed: int, extra: dict | None = None):
    """A config of ``count`` UAVs resting on the ground at :func:`homes` (origin: the first home)."""
    from gcs.config import parse_config

    data = {"name": "px4-motions", "origin": {"lat_deg": HOME[0], "lon_deg": HOME[1], "alt_m": HOME[2]},
            "sim": {"faults": {"seed": seed}, "estimator": {"seed": seed}, **(extra or {})},
            "ugvs": [{"id": k + 1, "start": [SPACING_M * k, 30.0, 0.1]} for k in range(count)],
            "uavs": [{"id": k + 1, "target_ugv": k + 1, "start": [SPACING_M * k, 0.0, 0.0],
                      "mavlink": {"sim_port": ports[k]}} for k in range(count)]}
    return parse_config(data, "<px4 motions>")


def fly_px4(climbs: list[float], work: Path) -> dict:
    from tests.support.px4_sitl import OFFBOARD_LOCAL_PORT_BASE, OFFBOARD_REMOTE_PORT_BASE, Px4Fleet

    with Px4Fleet(homes(len(climbs)), work, HOME) as fleet:
        flier = Flier(Px4Driver(fleet), [OFFBOARD_REMOTE_PORT_BASE + inst.index for inst in fleet.instances],
                      [inst.system_id for inst in fleet.instances], climbs,
                      [("127.0.0.1", OFFBOARD_LOCAL_PORT_BASE + inst.index) for inst in fleet.instances])
        try:
            tracks = flier.fly()
        finally:
            flier.close()
        ulogs = [[str(p) for p in inst.ulogs()] for inst in fleet.instances]
    return {"kind": "px4", "tracks": [t.to_json() for t in tracks], "ulogs": ulogs, "foreign": flier.foreign}


def fly_sim(climbs: list[float], seed: int) -> dict:
    from gcs.loopback import _distinct_free_ports
    from sim_bridge.server import SimServer

    ports = _distinct_free_ports(len(climbs))
    server = SimServer(sim_config(len(climbs), ports, seed), speed=math.inf, only="uavs", gcs_port=None)
    try:
        flier = Flier(SimDriver(server), ports,
                      [v.sysid for v in server.vehicles], climbs, [tuple(v.address) for v in server.vehicles])
        try:
            tracks = flier.fly()
        finally:
            flier.close()
    finally:
        server.close()
    return {"kind": "sim", "seed": seed, "tracks": [t.to_json() for t in tracks]}


# ---------------------------------------------------------------------- analysis
def _enu(lat_e7, lon_e7, alt_mm):
    e, n, u = pymap3d.geodetic2enu(np.asarray(lat_e7) * 1e-7, np.asarray(lon_e7) * 1e-7, np.asarray(alt_mm) * 1e-3,
                                   *HOME)
    return np.stack([e, n, u], axis=1)


def _phase_times(track: dict) -> dict[str, float]:
    out = {}
    for name, t in track["phases"]:
        out.setdefault(name, t)
    return out


def analyse_track(track: dict) -> dict:
    """Estimate errors, take-off and land-detector timings of one recorded vehicle."""
    truth = np.array(track["truth"])
    gpi = np.array([row[:8] for row in track["messages"]["GLOBAL_POSITION_INT"]], dtype=float)
    phases = _phase_times(track)
    t_arm = phases["climb"]
    est = _enu(gpi[:, 1], gpi[:, 2], gpi[:, 3])
    true_at = np.stack([np.interp(gpi[:, 0], truth[:, 0], truth[:, c]) for c in (1, 2, 3)], axis=1)
    err = est - true_at
    armed = (gpi[:, 0] >= t_arm) & (gpi[:, 0] <= phases.get("gentle", phases["end"]))
    horizontal = np.hypot(err[armed, 0], err[armed, 1])
    vertical = np.abs(err[armed, 2])
    ground = truth[0, 3]
    height = truth[:, 3] - ground
    after_arm = truth[:, 0] >= t_arm
    lifted = np.flatnonzero(after_arm & (height > LIFTED_M))
    t_lift = float(truth[lifted[0], 0] - t_arm) if lifted.size else None
    one_m = np.flatnonzero(after_arm & (height > 1.0))
    t_1m = float(truth[one_m[0], 0] - t_arm) if one_m.size else None
    est_up = np.interp(truth[:, 0], gpi[:, 0], est[:, 2])
    rise_before_lift = None
    if t_lift is not None:
        k_arm, k_lift = np.searchsorted(truth[:, 0], t_arm), lifted[0]
        rise_before_lift = float(est_up[k_lift] - est_up[k_arm])
    landed = [(row[0], int(row[1])) for row in track["messages"]["EXTENDED_SYS_STATE"]]
    texts = [(row[0], row[2]) for row in track["messages"]["STATUSTEXT"]]

    def first_state(state, t_from, t_to=math.inf):
        return next((t for t, s in landed if t_from <= t < t_to and s == state), None)

    def first_text(prefix, t_from):
        return next((t for t, text in texts if t >= t_from and text.startswith(prefix)), None)

    t_gentle, t_into = phases.get("gentle"), phases.get("into_ground")
    contact = None
    if t_gentle is not None:
        down = np.flatnonzero((truth[:, 0] >= t_gentle) & (height < 0.03))
        contact = float(truth[down[0], 0]) if down.size else None
    in_air = first_state(2, t_arm)
    out = {
        "system_id": track["system_id"], "climb_mps": track["climb_mps"],
        "takeoff_s": t_lift, "takeoff_1m_s": t_1m, "in_air_s": None if in_air is None else in_air - t_arm,
        "stuck_on_ground": t_lift is None or t_lift > CLIMB_TIMEOUT_S,
        "estimate_rise_before_takeoff_m": rise_before_lift,
        "boot_alt_error_m": float(np.median(err[gpi[:, 0] < phases["stream"], 2])),
        "horizontal_error_m": _percentiles(horizontal), "vertical_error_m": _percentiles(vertical),
        "gentle_contact_s": None if contact is None or t_gentle is None else contact - t_gentle,
        "on_ground_while_gentle": None if t_gentle is None else first_state(1, t_gentle, t_into or math.inf) is not None,
    }
    if t_into is not None:
        on_ground, disarmed = first_state(1, t_into), first_text("Disarmed by landing", t_into)
        out["into_ground_on_ground_s"] = None if on_ground is None else on_ground - t_into
        out["into_ground_disarmed_s"] = None if disarmed is None else disarmed - t_into
        out["landing_detected_text"] = first_text("Landing detected", t_into) is not None
    gps = np.array([row[1:5] for row in track["messages"]["GPS_RAW_INT"]], dtype=float)
    if len(gps):
        out["gps_raw_eph_epv_m"] = [float(np.median(gps[:, 0])) / 100.0, float(np.median(gps[:, 1])) / 100.0]
    status = np.array([row[1:3] for row in track["messages"]["ESTIMATOR_STATUS"]], dtype=float)
    if len(status):
        out["estimator_accuracy_m"] = [float(np.median(status[:, 0])), float(np.median(status[:, 1]))]
    odometry = np.array([row[1:4] for row in track["messages"]["ODOMETRY"]], dtype=float)
    if len(odometry):
        out["odometry_variance_m2"] = [float(np.median(odometry[:, c])) for c in range(3)]
    return out


def _percentiles(x: np.ndarray) -> list[float] | None:
    if not len(x):
        return None
    return [round(float(np.percentile(x, q)), 3) for q in (50, 95)] + [round(float(x.max()), 3)]


# ---------------------------------------------------------------------- command line
def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tests.support.px4_motions", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="what", required=True)
    for name in ("px4", "sim"):
        p = sub.add_parser(name, help=f"fly the motions on {'genuine PX4' if name == 'px4' else 'safeland sim'}")
        p.add_argument("--runs", type=int, default=1)
        p.add_argument("--climbs", default="0.6,1.0,0.6", help="climb speed (m/s) of each vehicle")
        p.add_argument("--out", required=True)
        p.add_argument("--seed", type=int, default=0, help="(sim) first seed; run k uses seed + k")
    t = sub.add_parser("table", help="summarise recordings side by side")
    t.add_argument("files", nargs="+")
    args = parser.parse_args(argv)
    if args.what == "table":
        for path in args.files:
            print(json.dumps(summarise(json.loads(Path(path).read_text())), indent=1))
        return 0
    climbs = [float(x) for x in args.climbs.split(",")]
    runs = []
    for k in range(args.runs):
        if args.what == "px4":
            work = Path(tempfile.mkdtemp(prefix="px4-motions-"))
            runs.append(fly_px4(climbs, work))
        else:
            runs.append(fly_sim(climbs, args.seed + k))
        print(json.dumps([analyse_track(tr) for tr in runs[-1]["tracks"]]), flush=True)
    Path(args.out).write_text(json.dumps({"kind": args.what, "climbs": climbs, "runs": runs}))
    return 0


def summarise(recording: dict) -> dict:
    """Per climb speed: the spread of every figure of :func:`analyse_track` over the runs."""
    rows = [analyse_track(tr) for run in recording["runs"] for tr in run["tracks"]]
    return {"kind": recording["kind"], "vehicles": rows}


if __name__ == "__main__":
    sys.exit(main())
