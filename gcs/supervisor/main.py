"""``safeland supervise CONFIG``: land every configured UAV on its UGV over MAVLink.

Connects to each UAV (``uavs[k].mavlink.url``, default PX4 SITL's ``udpin:0.0.0.0:14540+k``)
with pymavlink (or MAVSDK with ``supervisor.link: mavsdk``), takes UGV states from Zenoh
(``supervisor.ugv_source``), relays motion capture to the ``external_vision`` UAVs, and runs the
control loop at ``control.rate_hz`` on a monotonic clock (``supervisor.speed`` times faster to pair with an accelerated ``safeland sim``).

Exit status: 0 once every UAV has landed and disarmed and no two UAVs came closer than the
sum of their radii (as the supervisor measured them); 1 if a UAV failed or a pair came too
close (each reason on stderr); 2 on a bad input (config, key file, a port already in use,
a run folder that holds a run); 3 on ``--duration`` elapsed; 130 on Ctrl-C / SIGTERM, after
commanding every airborne UAV to hold (AUTO.LOITER). Logs are closed on every path.
"""
from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import time
from datetime import datetime
from pathlib import Path
from typing import Callable

from gcs.config import Config, SigningKey, load_config
from gcs.inputs import InputError, config_file, existing_file, output_folder, positive_float
from gcs.report.verdict import FAILED, separation_failures
from gcs.supervisor.garbage import TickGarbage
from gcs.supervisor.loop import Supervisor
from gcs.supervisor.mission import Phase
from gcs.supervisor.mocap_relay import MocapRelay
from gcs.supervisor.recorder import RunRecorder

log = logging.getLogger(__name__)


class PacedClock:
    """Monotonic time (s) running ``speed`` times faster than the wall clock."""

    def __init__(self, speed: float = 1.0):
        self.speed = speed
        self._origin = time.monotonic()
        self._origin_unix = time.time()

    def __call__(self) -> float:
        return (time.monotonic() - self._origin) * self.speed

    def anchor(self) -> dict[str, float]:
        """Where this clock's zero lies on the machine's clocks: ``{"monotonic_s", "unix_s", "speed"}``
        (a log's supervisor time ``t`` is ``monotonic_s + t / speed`` on CLOCK_MONOTONIC)."""
        return {"monotonic_s": self._origin, "unix_s": self._origin_unix, "speed": self.speed}


class Stop(Exception):
    """Raised by the signal handler to leave the loop through its cleanup."""


def open_links(config: Config, recorder: RunRecorder, clock: Callable[[], float], signing: SigningKey | None = None):
    """The UAV link and the UGV source the config asks for."""
    if config.supervisor.link == "mavsdk":
        from gcs.links.mavsdk import MavsdkUavLink

        uavs = MavsdkUavLink(config)
    else:
        from gcs.links.mavlink import MavlinkUavLink

        uavs = MavlinkUavLink(config, tlog=recorder.tlog, signing=signing)
    try:
        if config.supervisor.ugv_source == "mavlink":
            from gcs.links.mavlink_ugv import MavlinkUgvSource

            ugvs = MavlinkUgvSource(config, tlog=recorder.tlog)
        else:
            from gcs.links.zenoh_ugv import ZenohUgvSource

            ugvs = ZenohUgvSource(config, clock)
            ugvs.log_sink = recorder.ugv_states.write
    except Exception:
        uavs.close()
        raise
    return uavs, ugvs


def mocap_link_problem(config: Config) -> str | None:
    """Why the config's UAV link cannot serve its ``external_vision`` UAVs, or None."""
    vision = [u.id for u in config.external_vision_uavs()]
    if vision and config.supervisor.link == "mavsdk":
        return (f"supervisor.link mavsdk does not relay motion capture to the external_vision UAVs {vision}: "
                f"use supervisor.link pymavlink, or positioning gps")
    return None


def open_mocap(config: Config, uavs, clock: Callable[[], float]) -> MocapRelay | None:
    """The motion-capture relay of the ``external_vision`` UAVs (None when there are none)."""
    problem = mocap_link_problem(config)
    if problem is not None:
        raise ValueError(problem)
    if not config.external_vision_uavs():
        return None
    from gcs.links.zenoh_mocap import ZenohMocapSource

    return MocapRelay(config, ZenohMocapSource(config, clock), uavs)


def supervise(config: Config, run_dir: Path, duration_s: float | None = None,
              on_tick=None) -> tuple[int, Supervisor]:
    """Run the supervisor until every UAV is landed or failed; returns (exit status, supervisor)."""
    clock = PacedClock(config.supervisor.speed)
    key_file = config.mavlink.signing.key_file
    signing = SigningKey.load(key_file) if key_file else None
    recorder = RunRecorder(run_dir, config)
    (run_dir / "clock.json").write_text(json.dumps(clock.anchor()) + "\n")
    garbage = TickGarbage()
    uavs = ugvs = mocap = supervisor = None
    status = 1

    def _stop(signum, _frame):
        raise Stop(signal.Signals(signum).name)

    previous = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        try:
            uavs, ugvs = open_links(config, recorder, clock, signing)
        except OSError as error:  # a port taken, a device missing: the message names it
            raise InputError(f"cannot open the vehicle links: {error}") from None
        mocap = open_mocap(config, uavs, clock)
        supervisor = Supervisor(config, uavs, ugvs, recorder=recorder, garbage=garbage, mocap=mocap)
        period = 1.0 / config.control.rate_hz
        garbage.start()
        next_tick = clock()
        while not supervisor.done:
            now = clock()
            if duration_s is not None and now > duration_s:
                status = 3
                break
            supervisor.tick(now)
            if on_tick is not None:
                on_tick(supervisor)
            next_tick = max(next_tick + period, now)
            supervisor.idle_until(next_tick, clock, clock.speed)
        else:
            status = 0 if supervisor.all_landed else 1
    except Stop as stop:
        log.warning("%s: commanding airborne UAVs to hold", stop)
        status = 130
    finally:
        garbage.stop()
        for s, handler in previous.items():
            signal.signal(s, handler)
        if supervisor is not None and status != 0:
            held = supervisor.hold_airborne()
            if held:
                log.warning("holding UAVs %s (AUTO.LOITER)", held)
        for link in (uavs, ugvs, mocap.source if mocap is not None else None):
            if link is not None:
                link.close()
        if supervisor is not None:
            supervisor.close()
        else:
            recorder.close({}, float("nan"), {})
    return status, supervisor


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("config", type=config_file,
                        help="scenario: a YAML file (vehicles, links, law) or the name of a shipped one")
    parser.add_argument("--out", "--run-dir", dest="out", type=output_folder, metavar="DIR",
                        help="run folder for the logs (default runs/supervise-<time>; --run-dir is the old name)")
    parser.add_argument("--duration", type=positive_float, metavar="S", help="give up after S seconds (supervisor clock)")
    parser.add_argument("--speed", type=positive_float, help="override supervisor.speed (clock rate vs wall clock)")
    parser.add_argument("--signing-key", type=existing_file, metavar="FILE", help="MAVLink 2 signing key (32 bytes)")
    parser.add_argument("--set", action="append", default=[], metavar="PATH=VALUE", help="override a config field")


def run(args: argparse.Namespace) -> int:
    overrides = list(args.set) + ([f"supervisor.speed={args.speed}"] if args.speed else []) + (
        [f"mavlink.signing.key_file={args.signing_key}"] if args.signing_key else [])
    config = load_config(args.config, overrides)
    run_dir = args.out or Path("runs") / f"supervise-{datetime.now():%Y%m%d-%H%M%S}"
    if run_dir.exists() and any(run_dir.iterdir()):
        raise InputError(f"{run_dir} already holds a run; choose another --out")
    problem = mocap_link_problem(config)
    if problem is not None:
        raise InputError(problem)
    if config.mavlink.signing.key_file:
        SigningKey.load(config.mavlink.signing.key_file)  # a bad key stops here, before any link opens
    status, supervisor = supervise(config, run_dir, duration_s=args.duration)
    if supervisor is not None:
        for uav_id, mission in zip(supervisor.uav_ids, supervisor.missions):
            line = f"UAV {uav_id}: {mission.phase.value}" + (f" ({mission.reason})" if mission.phase is Phase.FAILED else "")
            print(line, file=sys.stderr if mission.phase is Phase.FAILED else sys.stdout)
    summary_path = run_dir / "summary.json"
    too_close = separation_failures(json.loads(summary_path.read_text()), config) if summary_path.is_file() else []
    for failure in too_close:
        print(f"safeland supervise: FAILED: {failure}", file=sys.stderr)
    print(f"run folder: {run_dir}")
    return FAILED if status == 0 and too_close else status
