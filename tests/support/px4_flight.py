"""One flight of the supervisor against genuine PX4 SITL, judged on PX4's ground truth.

:func:`fly` starts the UGVs (``safeland sim --only ugvs``) and ``safeland supervise`` as real
processes against a :class:`~support.px4_sitl.Px4Fleet`, on the PX4 instances' own ports and a
free Zenoh port, waits for the supervisor to end, and returns a :class:`Flight`: the supervisor's
exit status, phases and events, SIH's true trajectories (world ENU about the config's origin)
and the pads' positions as the UGVs published them, both on this process's monotonic clock.
:class:`Verdict` measures what the genuine-PX4 tests judge: the true smallest separation (pair
and time), who took off, each UAV's true touchdown error against its pad, and the lowest true
height of a UAV far from its pad after its take-off.
"""
from __future__ import annotations

import json
import math
import socket
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from gcs.config import ZenohConfig, dump_config, parse_config, zenoh_session_config
from gcs.loopback import free_port
from support.live import CLI, events, start_sim, stop, tail
from support.px4_sitl import Px4Fleet, east_of

ORIGIN = (47.397742, 8.545594, 488.0)
#: how high above its pad a UAV transits (m): PX4's GPS altitude may be 0.8 m off, motion capture's cm
TRANSIT_CLEARANCE_M = {"gps": 1.5, "external_vision": 1.0}
#: the final approach per positioning (docs/px4.md): under GPS a UAV comes over its pad at
#: APPROACH_HEIGHT_M (its altitude may be 0.8 m off) and descends vertically from there, in a touchdown
#: zone whose exit is wide, as a GPS estimate of a vehicle resting on its pad wanders by half a metre
#: within seconds; under motion capture a UAV comes over its pad 0.3 m up and descends vertically once it is
#: within 5 cm of the pad's axis and slower than 0.1 m/s
APPROACH_HEIGHT_M = {"gps": 1.0, "external_vision": 0.3}
#: how far each UAV climbs by its estimate before the law takes it (m): during take-off PX4's GPS
#: altitude can run 0.8 m ahead of the vehicle
TAKEOFF_HEIGHT_M = {"gps": 1.5, "external_vision": 1.0}
TOUCHDOWN = {"gps": {"height_m": 1.15, "exit_radius_m": 1.0, "exit_height_m": 1.5},
             "external_vision": {"radius_m": 0.05, "height_m": 0.35, "max_relative_speed_mps": 0.1, "exit_radius_m": 0.15,
                                 "exit_height_m": 0.5}}
#: SIH keeps its home in 32-bit floats: the vehicles really boot this far north of it (m)
SIH_HOME_NORTH_M = 0.13
TRUTH_GRID_S = 0.02
#: a UAV this high (true, m) has left the ground
AIRBORNE_M = 0.5
#: a UAV lower than this above the ground (true, m) has landed
ON_GROUND_M = 0.08


def px4_scenario(homes_east_m: list[float], pads_east_m: list[float], pad_velocity=(0.0, 0.0, 0.0),
                 positioning: str = "gps", **supervisor) -> dict:
    """A config mapping for UAVs booted ``homes_east_m`` east of :data:`ORIGIN` (on the ground), UAV
    ``k`` landing on UGV ``k`` whose pad (ground level) starts ``pads_east_m[k]`` east and moves at
    ``pad_velocity`` (world ENU, m/s). PX4 instance ``k`` of the fleet flies UAV ``k + 1``."""
    lat, lon, alt = ORIGIN
    ugvs = [{"id": k + 1, "start": [x, SIH_HOME_NORTH_M, 0.0], "pad_radius_m": 0.3,
             "motion": {"kind": "constant", "velocity": list(pad_velocity)}} for k, x in enumerate(pads_east_m)]
    uavs = [{"id": k + 1, "target_ugv": k + 1, "start": [x, SIH_HOME_NORTH_M, 0.0], "radius_m": 0.25,
             "tau_s": [1.5, 0.35], "positioning": positioning} for k, x in enumerate(homes_east_m)]
    return {"name": "px4-sitl", "origin": {"lat_deg": lat, "lon_deg": lon, "alt_m": alt},
            "control": {"barrier": {"order": 2, "tau_fast_ratio": 0.28, "landing_shape": "bowl",
                                    "clearance_m": TRANSIT_CLEARANCE_M[positioning]},
                        "touchdown": TOUCHDOWN[positioning]},
            "sim": {"gcs_port": None},
            "supervisor": {"approach_height_m": APPROACH_HEIGHT_M[positioning],
                           "takeoff_height_m": TAKEOFF_HEIGHT_M[positioning], **supervisor}, "ugvs": ugvs, "uavs": uavs}


def homes(homes_east_m: list[float]) -> list[tuple[float, float, float]]:
    """The PX4 homes (lat, lon, alt) of UAVs booted ``homes_east_m`` east of :data:`ORIGIN`."""
    lat, lon, alt = ORIGIN
    return [(lat, east_of(lat, lon, x), alt) for x in homes_east_m]


class PadRecorder:
    """Every UGV state published on Zenoh, stamped with this process's monotonic clock."""

    def __init__(self, zenoh: ZenohConfig):
        import zenoh as zenoh_api

        self.samples: dict[int, list[tuple[float, tuple[float, float, float]]]] = {}
        self._lock = threading.Lock()
        self._session = zenoh_api.open(zenoh_session_config(zenoh, "supervisor"))
        self._subscriber = self._session.declare_subscriber("safeland/@v1/ugv/*/state", self._on_sample)

    def _on_sample(self, sample) -> None:
        try:
            state = json.loads(sample.payload.to_string())
            position = tuple(float(v) for v in state["position_enu_m"])
            ugv = int(state["id"])
        except (ValueError, KeyError, TypeError):
            return
        with self._lock:
            self.samples.setdefault(ugv, []).append((time.monotonic(), position))

    def position_at(self, ugv: int, t: float) -> np.ndarray:
        """The pad centre of ``ugv`` at monotonic time ``t`` (m, world ENU; the nearest sample)."""
        with self._lock:
            samples = list(self.samples.get(ugv, []))
        if not samples:
            raise ValueError(f"no state of UGV {ugv} was published")
        times = np.array([s[0] for s in samples])
        return np.array(samples[int(np.argmin(np.abs(times - t)))][1])

    def close(self) -> None:
        try:
            self._subscriber.undeclare()
            self._session.close()
        except Exception:  # a session that cannot close cleanly is gone anyway
            pass


@dataclass
class Flight:
    """What one flight left: the supervisor's exit status, run folder and output, the truth, the pads."""

    status: int | None
    run_dir: Path
    config: dict
    truth: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]
    """per UAV id: ``(t, position, velocity)`` of its true track (monotonic s, world ENU m, m/s)"""
    modes: dict[int, list[tuple[float, bool, int]]]
    """per UAV id: PX4's HEARTBEATs on the truth link, ``(monotonic s, armed, custom_mode)``"""
    pads: PadRecorder
    stderr: str
    phases: dict[int, str] = field(default_factory=dict)

    @property
    def events(self) -> list[dict]:
        return events(self.run_dir)

    def summary(self) -> dict:
        path = self.run_dir / "summary.json"
        return json.loads(path.read_text()) if path.exists() else {}


def fly(work: Path, fleet: Px4Fleet, config: dict, timeout_s: float = 240.0, on_start=None,
        urls: dict[int, str] | None = None) -> Flight:
    """Fly ``config`` (from :func:`px4_scenario`) on ``fleet``; see the module docstring.

    ``on_start(supervisor_process, run_dir)`` runs once the supervisor has started (a test's
    fault); ``urls`` replaces the connection string of the UAVs it names (a relay in between).
    """
    data = json.loads(json.dumps(config))
    for uav, instance in zip(data["uavs"], fleet.instances):
        uav["mavlink"] = {"system_id": instance.system_id, "url": (urls or {}).get(uav["id"], instance.url)}
    data["zenoh"] = {"listen": [f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"], "publish_hz": 20.0}
    parsed = parse_config(data, "<px4 flight>")
    path = work / "flight.yaml"
    path.write_text(dump_config(parsed))
    run_dir = work / "run"
    pads = PadRecorder(parsed.zenoh)
    ugvs = supervisor = None
    try:
        ugvs = start_sim(path, work / "ugvs.out", work / "ugvs.err", 1.0, "--only", "ugvs")
        with open(work / "supervise.out", "w") as out, open(work / "supervise.err", "w") as err:
            supervisor = subprocess.Popen(CLI + ["-v", "supervise", str(path), "--out", str(run_dir)],
                                          stdout=out, stderr=err)
        if on_start is not None:
            on_start(supervisor, run_dir)
        try:
            status = supervisor.wait(timeout_s)
        except subprocess.TimeoutExpired:
            status = None
    finally:
        stop(supervisor)
        stop(ugvs)
    truth_by_system = fleet.truth_arrays()
    truth = {uav["id"]: truth_by_system[instance.system_id] for uav, instance in zip(data["uavs"], fleet.instances)}
    modes = {uav["id"]: list(fleet.truth.tracks[instance.system_id].modes)
             for uav, instance in zip(data["uavs"], fleet.instances)}
    return Flight(status=status, run_dir=run_dir, config=data, truth=truth, modes=modes, pads=pads,
                  stderr=tail(work / "supervise.err", 6000), phases=supervisor_phases(work))


def supervisor_phases(work: Path) -> dict[int, str]:
    """Each UAV's last phase as the supervisor printed it ("UAV k: phase ...") in ``work``."""
    phases = {}
    for line in (work / "supervise.out").read_text().splitlines() + (work / "supervise.err").read_text().splitlines():
        if line.startswith("UAV ") and ":" in line:
            uav, rest = line[4:].split(":", 1)
            if uav.isdigit():
                phases[int(uav)] = rest.strip().split(" ")[0]
    return phases


@dataclass
class Verdict:
    """The truth of a :class:`Flight`, measured (all in metres and seconds, world ENU)."""

    min_separation_m: float
    closest: tuple[int, int, float]
    """the pair (UAV ids) and the monotonic time of the smallest separation"""
    took_off: dict[int, bool]
    touchdown_error_m: dict[int, float]
    """per UAV: its true distance from its pad's centre at its first ground contact after take-off"""
    lowest_far_from_pad_m: dict[int, float]
    """per UAV: its lowest true height above the ground while farther than ``far_m`` from its pad,
    between take-off and its first ground contact"""

    @classmethod
    def of(cls, flight: Flight, far_m: float = 1.5) -> "Verdict":
        ids = sorted(flight.truth)
        start = max(flight.truth[i][0][0] for i in ids)
        end = min(flight.truth[i][0][-1] for i in ids)
        grid = np.arange(start, end, TRUTH_GRID_S)
        position = {i: np.column_stack([np.interp(grid, flight.truth[i][0], flight.truth[i][1][:, a])
                                        for a in range(3)]) for i in ids}
        best = (math.inf, (0, 0, 0.0))
        for a in range(len(ids)):
            for b in range(a + 1, len(ids)):
                d = np.linalg.norm(position[ids[a]] - position[ids[b]], axis=1)
                k = int(np.argmin(d))
                if d[k] < best[0]:
                    best = (float(d[k]), (ids[a], ids[b], float(grid[k])))
        took_off, touchdown, lowest = {}, {}, {}
        for i in ids:
            z = position[i][:, 2]
            up = np.flatnonzero(z > AIRBORNE_M)
            took_off[i] = up.size > 0
            if not up.size:
                continue
            pad = np.array([flight.pads.position_at(i, t) for t in grid])
            down = np.flatnonzero((np.arange(grid.size) > up[0]) & (z < ON_GROUND_M))
            end = down[0] if down.size else grid.size
            if down.size:  # its first ground contact after take-off (SIH's ground does not move with a pad)
                touchdown[i] = float(np.hypot(*(position[i][end, :2] - pad[end, :2])))
            flying = np.arange(up[0], end)
            far = np.hypot(*(position[i][flying, :2] - pad[flying, :2]).T) > far_m
            lowest[i] = float(z[flying][far].min()) if np.any(far) else math.inf
        return cls(min_separation_m=best[0], closest=best[1], took_off=took_off, touchdown_error_m=touchdown,
                   lowest_far_from_pad_m=lowest)

    def line(self) -> str:
        """One line for a test's output and the docs' tables."""
        a, b, _ = self.closest
        td = ", ".join(f"{i}: {e:.2f}" for i, e in sorted(self.touchdown_error_m.items()))
        low = ", ".join(f"{i}: {z:.2f}" for i, z in sorted(self.lowest_far_from_pad_m.items()))
        return (f"true min separation {self.min_separation_m:.3f} m (UAVs {a}-{b}); touchdown errors {td} m; "
                f"lowest far from pad {low} m")


def write_verdict(work: Path, flight: Flight, verdict: Verdict) -> None:
    """Keep the verdict beside the run (``verdict.json``) for the docs' tables."""
    (work / "verdict.json").write_text(json.dumps({
        "status": flight.status, "phases": flight.phases, "min_separation_m": verdict.min_separation_m,
        "closest": verdict.closest, "took_off": verdict.took_off, "touchdown_error_m": verdict.touchdown_error_m,
        "lowest_far_from_pad_m": verdict.lowest_far_from_pad_m}, indent=1))
    yaml.safe_dump(flight.config, open(work / "flight-config.yaml", "w"))
    np.savez_compressed(work / "truth.npz", **{f"uav{i}_{name}": array for i, arrays in flight.truth.items()
                                               for name, array in zip(("t", "position", "velocity"), arrays)})
