"""``safeland bench supervisor``: tick latency and CPU use of the live supervisor against ``safeland sim``.

For each fleet size N: a random scenario of simulated quadrotors flown by the PX4 configs' law
(:func:`gcs.scenarios.px4_like_scenario`, ``seed``) moved
onto loopback ports that are free at that moment (each UAV's MAVLink port, each UGV rover's
port, the Zenoh endpoint); ``safeland sim`` on it as a subprocess at real time (speed 1, no GCS
port); and, in this process, the real supervisor (:class:`~gcs.supervisor.loop.Supervisor` with
the links of :func:`gcs.supervisor.main.open_links`: the UAV link ``link``, pymavlink by default, and
Zenoh for the UGVs; the :class:`~gcs.supervisor.recorder.RunRecorder` writing every log) paced at
``control.rate_hz`` on the monotonic clock exactly as ``safeland supervise`` paces it (taking
telemetry in between the ticks), for
``seconds`` of wall time or until every UAV has landed (or failed). The UAVs fly their real
mission: stream, OFFBOARD, arm, take off, then the CBF law from switch-on.

What is measured, per tick (milliseconds), from :class:`~gcs.supervisor.loop.SupervisorStats`:

- ``poll``: the UAV link's and the UGV source's poll at the start of the tick: reading and
  decoding what is still waiting, and stamping every vehicle's telemetry with the tick's time.
  Most datagrams and Zenoh samples are read, checked, logged and decoded before, between the
  ticks (:meth:`~gcs.supervisor.loop.Supervisor.idle_until`, as in ``safeland supervise``): that
  work is not latency but counts in the CPU;
- ``processing``: from just after both polls to the last setpoint handed to the link: reading
  the states, the snapshot, the safety filter (``filter``: ``filter.step`` alone), the setpoints and
  their tlog records;
- ``in_to_out`` = poll + processing: from the start of taking in telemetry to the last
  setpoint out. **The latency target is on its p99.**
- ``after``: what the tick does once the setpoints are out: counting the filter's fallbacks,
  the recorder's rows (``ticks.csv``, ``snapshots.jsonl``), the missions, writing every log's
  records of the tick, and the tick's garbage collection (:mod:`gcs.supervisor.garbage`, as in
  ``safeland supervise``). Not latency, but CPU.

CPU: ``time.process_time()`` delta over wall delta of the loop, in % of one core; it counts every
thread of this process (Zenoh's, MAVSDK's) and not the simulator, whose CPU is reported apart
(``resource.getrusage(RUSAGE_CHILDREN)``). Statistics are given over the ticks with the law on
(after switch-on) and, for CPU, over the whole loop as well. Targets for 10 vehicles: p99 of
``in_to_out`` at most 2 ms and at most 25 % of one core. The machine's 1-minute load average
before and after each size is recorded: on a loaded machine the tails measure the scheduler.
"""
from __future__ import annotations

import logging
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from gcs.config import Config, dump_config
from gcs.loopback import on_free_ports
from gcs.scenarios import px4_like_scenario
from gcs.supervisor.garbage import TickGarbage
from gcs.supervisor.loop import Supervisor
from gcs.supervisor.main import PacedClock, open_links, open_mocap
from gcs.supervisor.recorder import RunRecorder

log = logging.getLogger(__name__)

SIM_READY_TIMEOUT_S = 20.0
SIM_STOP_TIMEOUT_S = 5.0
TARGET_P99_MS, TARGET_CPU_PERCENT, TARGET_FLEET = 2.0, 25.0, 10


def loopback_config(n: int, seed: int = 0, link: str = "pymavlink") -> Config:
    """``px4_like_scenario(n, seed)`` (simulated quadrotors, the lag-aware law the PX4 configs fly) on
    free loopback ports (UAV MAVLink, UGV rovers, Zenoh), ``supervisor.link``."""
    config = px4_like_scenario(n, seed)
    supervisor = config.supervisor.model_copy(update={"link": link})
    return on_free_ports(config.model_copy(update={"name": f"bench-supervisor-{n}", "supervisor": supervisor}))


def _start_sim(config_path: Path, log_path: Path) -> subprocess.Popen:
    """``safeland sim CONFIG --speed 1 --gcs-port 0``, returned once it printed its ready line."""
    with open(log_path, "w", encoding="utf-8") as stderr:
        proc = subprocess.Popen([sys.executable, "-m", "gcs.cli", "sim", str(config_path), "--speed", "1",
                                 "--gcs-port", "0"], stdout=subprocess.PIPE, stderr=stderr, text=True)
    deadline = time.monotonic() + SIM_READY_TIMEOUT_S
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if line.startswith("ready"):
            return proc
        if not line and proc.poll() is not None:
            raise RuntimeError(f"safeland sim exited {proc.returncode}: {log_path.read_text()[-2000:]}")
    _stop_sim(proc)
    raise RuntimeError(f"safeland sim was not ready within {SIM_READY_TIMEOUT_S:.0f} s")


def _stop_sim(proc: subprocess.Popen) -> int:
    """SIGTERM, wait (SIGKILL after SIM_STOP_TIMEOUT_S); returns the exit status."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(SIM_STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(SIM_STOP_TIMEOUT_S)
    proc.stdout.close()
    return proc.returncode


def _stats_ms(seconds: np.ndarray) -> dict:
    ms = np.asarray(seconds) * 1e3
    if ms.size == 0:
        return {"p50_ms": None, "p99_ms": None, "max_ms": None}
    return {"p50_ms": round(float(np.percentile(ms, 50)), 4), "p99_ms": round(float(np.percentile(ms, 99)), 4),
            "max_ms": round(float(ms.max()), 4)}


def run_supervisor(config: Config, run_dir: Path, seconds: float) -> dict:
    """Run the supervisor on ``config`` for at most ``seconds`` of wall time, measuring (see the module docstring)."""
    clock = PacedClock(config.supervisor.speed)
    recorder = RunRecorder(run_dir, config)
    garbage = TickGarbage()
    uavs = ugvs = mocap = supervisor = None
    try:
        uavs, ugvs = open_links(config, recorder, clock)
        mocap = open_mocap(config, uavs, clock)
        supervisor = Supervisor(config, uavs, ugvs, recorder=recorder, garbage=garbage, mocap=mocap)
        period = 1.0 / config.control.rate_hz
        garbage.start()
        law_from: tuple[int, float, float] | None = None
        wall0, cpu0 = time.perf_counter(), time.process_time()
        next_tick = clock()
        while not supervisor.done and clock() < seconds * config.supervisor.speed:
            now = clock()
            supervisor.tick(now)
            if law_from is None and supervisor.switch_on_time is not None:
                law_from = (supervisor.stats.ticks, time.perf_counter(), time.process_time())
            next_tick = max(next_tick + period, now)
            supervisor.idle_until(next_tick, clock, clock.speed)
        wall1, cpu1 = time.perf_counter(), time.process_time()
    finally:
        garbage.stop()
        if supervisor is not None:
            supervisor.hold_airborne()
        for link in (uavs, ugvs, mocap.source if mocap is not None else None):
            if link is not None:
                link.close()
        if supervisor is not None:
            supervisor.close(plots=False)
        else:
            recorder.close({}, float("nan"), {}, plots=False)
    stats = supervisor.stats
    ticks = stats.ticks
    poll, processing, after = (np.array(x) for x in (stats.poll_seconds, stats.tick_seconds, stats.after_seconds))
    first = law_from[0] if law_from is not None else ticks
    return {
        "control_rate_hz": config.control.rate_hz, "ticks": ticks, "law_ticks": ticks - first,
        "wall_s": round(wall1 - wall0, 3), "rate_hz": round(ticks / (wall1 - wall0), 2),
        "switch_on_s": None if law_from is None else round(law_from[1] - wall0, 3),
        "in_to_out": _stats_ms((poll + processing)[first:]), "poll": _stats_ms(poll[first:]),
        "processing": _stats_ms(processing[first:]), "filter": _stats_ms(np.array(stats.filter_seconds)),
        "after": _stats_ms(after[first:]), "processing_all_ticks": _stats_ms(processing),
        "cpu_percent": round(100.0 * (cpu1 - cpu0) / (wall1 - wall0), 1),
        "cpu_percent_law": None if law_from is None or wall1 - law_from[1] <= 0 else
        round(100.0 * (cpu1 - law_from[2]) / (wall1 - law_from[1]), 1),
        "phases": [m.phase.value for m in supervisor.missions],
        "min_separation_m": None if not np.isfinite(supervisor.stats.min_separation_m) else
        round(supervisor.stats.min_separation_m, 3),
    }


def bench_supervisor(sizes: list[int], seconds: float = 10.0, seed: int = 0, link: str = "pymavlink") -> dict:
    """Per fleet size: the live supervisor's tick latency and CPU use against ``safeland sim``; prints a table.

    ``link`` is the UAV link (``supervisor.link``: ``pymavlink`` or ``mavsdk``); see the module docstring.
    """
    runs: dict[str, dict] = {}
    with tempfile.TemporaryDirectory(prefix="safeland-bench-supervisor-") as scratch:
        for n in sizes:
            config = loopback_config(n, seed, link)
            folder = Path(scratch) / f"n{n}"
            folder.mkdir()
            config_path = folder / "config.yaml"
            config_path.write_text(dump_config(config))
            load_before = os.getloadavg()[0]
            children_before = resource.getrusage(resource.RUSAGE_CHILDREN)
            sim_started = time.perf_counter()
            sim = _start_sim(config_path, folder / "sim.log")
            try:
                result = run_supervisor(config, folder / "run", seconds)
            finally:
                sim_status = _stop_sim(sim)
            children = resource.getrusage(resource.RUSAGE_CHILDREN)
            sim_cpu = (children.ru_utime + children.ru_stime) - (children_before.ru_utime + children_before.ru_stime)
            result["sim_cpu_percent"] = round(100.0 * sim_cpu / (time.perf_counter() - sim_started), 1)
            result["sim_exit"] = sim_status
            result["load_average_1min"] = [round(load_before, 2), round(os.getloadavg()[0], 2)]
            runs[str(n)] = result
            log.info("bench supervisor %d UAVs: %s", n, result)
    results = {"seconds": seconds, "seed": seed, "link": link,
               "targets": {"fleet": TARGET_FLEET, "in_to_out_p99_ms": TARGET_P99_MS,
                           "cpu_percent_of_one_core": TARGET_CPU_PERCENT},
               "runs": runs}
    _print_table(results)
    return results


def _print_table(results: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"safeland bench supervisor ({results['link']} link) against safeland sim, "
                        f"{results['seconds']:g} s per size; "
                        "latencies in ms over the ticks with the law on")
    for column in ("N", "law ticks", "Hz", "in->out p50", "in->out p99", "in->out max", "poll p99", "proc p99",
                   "filter p50", "filter p99", "after p50", "after p99", "CPU %", "CPU % law", "sim CPU %", "load avg"):
        table.add_column(column, justify="right")

    def ms(value: float | None) -> str:
        return "-" if value is None else f"{value:.3f}"

    for n, r in results["runs"].items():
        total, poll, proc, filt, after = (r[k] for k in ("in_to_out", "poll", "processing", "filter", "after"))
        table.add_row(n, str(r["law_ticks"]), f"{r['rate_hz']:.1f}", ms(total["p50_ms"]), ms(total["p99_ms"]),
                      ms(total["max_ms"]), ms(poll["p99_ms"]), ms(proc["p99_ms"]), ms(filt["p50_ms"]),
                      ms(filt["p99_ms"]), ms(after["p50_ms"]), ms(after["p99_ms"]), f"{r['cpu_percent']:.1f}",
                      "-" if r["cpu_percent_law"] is None else f"{r['cpu_percent_law']:.1f}",
                      f"{r['sim_cpu_percent']:.1f}", "{:.1f}-{:.1f}".format(*r["load_average_1min"]))
    console = Console()
    if not console.is_terminal:
        console = Console(width=160)
    console.print(table)
    targets = results["targets"]
    console.print(f"targets at N = {targets['fleet']}: in->out p99 <= {targets['in_to_out_p99_ms']:g} ms, "
                  f"CPU <= {targets['cpu_percent_of_one_core']:g} % of one core. in->out: start of the polls to the "
                  "last setpoint = poll (UAV link + UGV source) + proc (states, snapshot, filter, setpoints); "
                  "filter: its step (part of proc); after: recording, missions, log writes (after the setpoints)")
