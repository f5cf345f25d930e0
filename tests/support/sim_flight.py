"""The genuine-PX4 test bed's flights flown on ``safeland sim`` instead, judged the same way.

:func:`fly_sim` runs one :func:`support.px4_flight.px4_scenario` config with ``safeland sim``
simulating the UAVs and the UGVs (PX4's estimate errors, take-off handling and land detector:
``sim.estimator``, :mod:`sim_bridge.land_detector`) and ``safeland supervise`` flying them, as
real processes on free ports. Ground truth comes as on SIH: HIL_STATE_QUATERNION, asked for
with MAV_CMD_SET_MESSAGE_INTERVAL on the simulator's GCS link (:class:`SimTruth`). The
:class:`support.px4_flight.Flight` it returns is judged by the same
:class:`support.px4_flight.Verdict`, so a genuine-PX4 flight and its simulated twin compare
figure for figure (:mod:`support.flight_figures`).
"""
from __future__ import annotations

import json
import select
import socket
import subprocess
import threading
import time
from pathlib import Path

import pymap3d
import yaml
from pymavlink.dialects.v20 import common as mavlink

from gcs.config import parse_config
from gcs.loopback import distinct_free_ports, free_port
from support.live import CLI, stop, tail
from support.px4_flight import Flight, PadRecorder, supervisor_phases
from support.px4_sitl import TruthTrack
from support.waiting import wait_until

#: HIL_STATE_QUATERNION every 20 ms (50 Hz, as the genuine-PX4 fleet asks)
TRUTH_INTERVAL_US = 20000
SIM_READY_TIMEOUT_S = 60.0


class SimTruth:
    """Binds the simulator's GCS port, asks every vehicle heard there for HIL_STATE_QUATERNION
    and keeps each sample with its receive time (``time.monotonic()``), world ENU about ``origin``,
    and every HEARTBEAT's arming and mode beside it, as :class:`support.px4_sitl.TruthRecorder` does."""

    def __init__(self, port: int, origin: tuple[float, float, float]):
        self.origin = origin
        self.tracks: dict[int, TruthTrack] = {}
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(("127.0.0.1", port))
        self._mav = mavlink.MAVLink(None, srcSystem=250, srcComponent=190)
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        self._asked: set[int] = set()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sim-truth", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        lat0, lon0, alt0 = self.origin
        while not self._stop.is_set():
            readable, _, _ = select.select([self._sock], [], [], 0.1)
            if not readable:
                continue
            data, sender = self._sock.recvfrom(65536)
            now = time.monotonic()
            for msg in self._parser.parse_buffer(data) or []:
                system = msg.get_srcSystem()
                if system not in self._asked:
                    self._asked.add(system)
                    ask = self._mav.command_long_encode(system, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                        mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION,
                                                        TRUTH_INTERVAL_US, 0, 0, 0, 0, 0)
                    self._sock.sendto(ask.pack(self._mav), sender)
                if msg.get_msgId() == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
                    self.tracks.setdefault(system, TruthTrack()).modes.append(
                        (now, bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED), msg.custom_mode))
                if msg.get_msgId() != mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION:
                    continue
                e, n, u = pymap3d.geodetic2enu(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3, lat0, lon0, alt0)
                track = self.tracks.setdefault(system, TruthTrack())
                track.position.append((float(e), float(n), float(u)))
                track.velocity.append((msg.vy * 0.01, msg.vx * 0.01, -msg.vz * 0.01))
                track.t.append(now)

    def arrays(self) -> dict:
        return {system: track.arrays() for system, track in self.tracks.items()}

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._sock.close()


def fly_sim(work: Path, config: dict, timeout_s: float = 240.0, supervisor_cli: list[str] | None = None,
            out_option: str = "--out") -> Flight:
    """Fly ``config`` (from :func:`support.px4_flight.px4_scenario`) on ``safeland sim`` at real time.

    ``supervisor_cli`` replaces the command that runs the supervisor (default: this checkout's
    ``safeland``), e.g. another checkout's, to fly an older supervisor on this simulator;
    ``out_option`` is its option for the run folder (``--run-dir`` before ``--out``).
    """
    data = json.loads(json.dumps(config))
    ports = distinct_free_ports(len(data["uavs"]) + 1)
    truth_port, uav_ports = ports[0], ports[1:]
    for uav, port in zip(data["uavs"], uav_ports):
        uav["mavlink"] = {"url": f"udpin:127.0.0.1:{port}"}
    data["zenoh"] = {"listen": [f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"], "publish_hz": 20.0}
    parsed = parse_config(data, "<sim flight>")
    path = work / "flight.yaml"
    path.write_text(yaml.safe_dump(data))  # the mapping itself: an older supervisor reads it with its own defaults
    run_dir = work / "run"
    truth = SimTruth(truth_port, (parsed.origin.lat_deg, parsed.origin.lon_deg, parsed.origin.alt_m))
    pads = PadRecorder(parsed.zenoh)
    sim = supervisor = None
    try:
        with open(work / "sim.out", "w") as out, open(work / "sim.err", "w") as err:
            sim = subprocess.Popen(CLI + ["sim", str(path), "--speed", "1", "--gcs-port", str(truth_port)],
                                   stdout=out, stderr=err)
        ready = wait_until(lambda: sim.poll() is not None or "ready" in (work / "sim.out").read_text(),
                           SIM_READY_TIMEOUT_S, 0.1)
        if not ready or sim.poll() is not None:
            raise RuntimeError(f"safeland sim not ready:\n{tail(work / 'sim.err')}")
        with open(work / "supervise.out", "w") as out, open(work / "supervise.err", "w") as err:
            supervisor = subprocess.Popen((supervisor_cli or CLI) + ["-v", "supervise", str(path), out_option, str(run_dir)],
                                          stdout=out, stderr=err)
        try:
            status = supervisor.wait(timeout_s)
        except subprocess.TimeoutExpired:
            status = None
    finally:
        stop(supervisor)
        stop(sim)
        truth.close()
    by_system = truth.arrays()
    systems = {u.id: u.mavlink.system_id or u.id for u in parsed.uavs if (u.mavlink.system_id or u.id) in by_system}
    return Flight(status=status, run_dir=run_dir, config=data,
                  truth={uav: by_system[system] for uav, system in systems.items()},
                  modes={uav: list(truth.tracks[system].modes) for uav, system in systems.items()}, pads=pads,
                  stderr=tail(work / "supervise.err", 6000), phases=supervisor_phases(work))


def main(argv: list[str] | None = None) -> int:
    """``python -m support.sim_flight FOLDER [--seed K]`` (from ``tests/``): the genuine-PX4 test
    bed's static-pad GPS swap on ``safeland sim`` with estimator seed ``K``, its verdict in FOLDER."""
    import argparse

    from support.px4_flight import Verdict, px4_scenario, write_verdict
    from test_px4_sitl import HOMES_EAST_M, SWAP_PADS_EAST_M

    parser = argparse.ArgumentParser(prog="python -m support.sim_flight")
    parser.add_argument("folder", type=Path)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    args.folder.mkdir(parents=True, exist_ok=True)
    config = px4_scenario(HOMES_EAST_M, SWAP_PADS_EAST_M)
    config["sim"]["estimator"] = {"seed": args.seed}
    flight = fly_sim(args.folder, config)
    try:
        verdict = Verdict.of(flight)
    finally:
        flight.pads.close()
    write_verdict(args.folder, flight, verdict)
    print(f"supervisor exit {flight.status}, phases {flight.phases}; {verdict.line()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
