"""``safeland supervise CONFIG``: land every configured UAV on its UGV over MAVLink.

Connects to each UAV (``uavs[k].mavlink.url``, default PX4 SITL's ``udpin:0.0.0.0:14540+k``)
with pymavlink (or MAVSDK with ``supervisor.link: mavsdk``), takes UGV states from Zenoh
(``supervisor.ugv_source``), and runs the control loop at ``control.rate_hz`` on a monotonic
clock (``supervisor.speed`` times faster to pair with an accelerated ``safeland sim``).

Exit status: 0 once every UAV has landed and disarmed; 1 if any failed (the reason is
printed); 3 on ``--duration`` elapsed; 130 on Ctrl-C / SIGTERM, after commanding every
airborne UAV to hold (AUTO.LOITER). Logs are closed on every path.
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

from gcs.config import Config, load_config
from gcs.config import SigningKey, SigningKeyError
from gcs.supervisor.garbage import TickGarbage
from gcs.supervisor.loop import Supervisor
from gcs.supervisor.mission import Phase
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


def supervise(config: Config, run_dir: Path, duration_s: float | None = None,
              on_tick=None) -> tuple[int, Supervisor]:
    """Run the supervisor until every UAV is landed or failed; returns (exit status, supervisor)."""
    clock = PacedClock(config.supervisor.speed)
    key_file = config.mavlink.signing.key_file
    signing = SigningKey.load(key_file) if key_file else None
    recorder = RunRecorder(run_dir, config)
    (run_dir / "clock.json").write_text(json.dumps(clock.anchor()) + "\n")
    garbage = TickGarbage()
    uavs = ugvs = supervisor = None
    status = 1

    def _stop(signum, _frame):
        raise Stop(signal.Signals(signum).name)

    previous = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        uavs, ugvs = open_links(config, recorder, clock, signing)
        supervisor = Supervisor(config, uavs, ugvs, recorder=recorder, garbage=garbage)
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
        for link in (uavs, ugvs):
            if link is not None:
                link.close()
        if supervisor is not None:
            supervisor.close()
        else:
            recorder.close({}, float("nan"), {})
    return status, supervisor


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("config", type=Path, help="scenario YAML (vehicles, links, law)")
    parser.add_argument("--run-dir", type=Path, metavar="DIR", help="where the logs go (default runs/supervise-<time>)")
    parser.add_argument("--duration", type=float, metavar="S", help="give up after S seconds (supervisor clock)")
    parser.add_argument("--speed", type=float, help="override supervisor.speed (clock rate vs wall clock)")
    parser.add_argument("--signing-key", type=Path, metavar="FILE", help="MAVLink 2 signing key (32 bytes)")
    parser.add_argument("--set", action="append", default=[], metavar="PATH=VALUE", help="override a config field")


def run(args: argparse.Namespace) -> int:
    overrides = list(args.set) + ([f"supervisor.speed={args.speed}"] if args.speed else []) + (
        [f"mavlink.signing.key_file={args.signing_key}"] if args.signing_key else [])
    config = load_config(args.config, overrides)
    run_dir = args.run_dir or Path("runs") / f"supervise-{datetime.now():%Y%m%d-%H%M%S}"
    if run_dir.exists() and any(run_dir.iterdir()):
        print(f"safeland supervise: {run_dir} already holds a run; choose another --run-dir", file=sys.stderr)
        return 2
    try:
        SigningKey.load(config.mavlink.signing.key_file) if config.mavlink.signing.key_file else None
    except SigningKeyError as error:
        print(f"safeland supervise: {error}", file=sys.stderr)
        return 2
    status, supervisor = supervise(config, run_dir, duration_s=args.duration)
    if supervisor is not None:
        for uav_id, mission in zip(supervisor.uav_ids, supervisor.missions):
            line = f"UAV {uav_id}: {mission.phase.value}" + (f" ({mission.reason})" if mission.phase is Phase.FAILED else "")
            print(line, file=sys.stderr if mission.phase is Phase.FAILED else sys.stdout)
    print(f"run folder: {run_dir}")
    return status
