"""``safeland campaign``: Monte Carlo over random scenarios through the full MAVLink and Zenoh loop.

Each trial is a random fleet (:func:`gcs.scenarios.px4_like_scenario`, seed = trial number,
UGVs ``--spacing`` apart, quadrotor dynamics, the lag identified for PX4-like vehicles) flown by ``safeland demo``: the
simulator and the supervisor as two processes on loopback (on ports free at the trial's start,
so that ``--jobs`` trials can run side by side), with the link faults of
``--faults`` (the simulator's fault SPEC: loss, latency, jitter, blackouts, UGV pauses, noise).
Per trial it records: every UAV landed or not (and why not), the smallest separation, the
deepest dip below the landing boundary after it first became positive, fallback ticks and
failsafe events (mission transitions other than the normal sequence), and the largest latency
margin the supervisor added to a radius (``supervisor.latency_margin``) and the rejected inputs
(``summary.json`` ``inputs``: MAVLink data dropped, UGV states rejected, setpoints blocked), and
the simulator's pace: simulated seconds per supervisor second, from the UGV states' stamps
against their arrival (1 when the simulator kept up; a loaded machine slows it, and the
supervisor then rightly rejects the UGV states as too old). A trial whose simulator fell
behind is flown again, up to ``--rerun-behind`` times; its record keeps the earlier attempts.
The summary gives the landing success rate, the separation distribution, how many trials the
simulator fell behind in (in their last attempt) and what the earlier attempts came to.
"""
from __future__ import annotations

import argparse
import json
import tempfile
import threading
from collections import Counter
from pathlib import Path
from typing import Callable

import numpy as np

from gcs.config import dump_config, with_overrides
from gcs.inputs import InputError, non_negative_int, output_file, output_folder, positive_float, positive_int
from gcs.demo import run_demo
from gcs.loopback import on_free_ports
from gcs.scenarios import fleet_size, px4_like_scenario

SLOW_PACE = 0.95  # a trial whose simulator ran slower than this times --speed fell behind
NORMAL = {("wait_link", "stream"), ("stream", "offboard"), ("offboard", "arm"), ("arm", "takeoff"),
          ("takeoff", "ready"), ("ready", "landing"), ("landing", "disarm"), ("disarm", "landed")}


def run_trial(seed: int, n_uavs: int, faults: str | None, speed: float, out_dir: Path, timeout_s: float,
              spacing_m: float, overrides: list[str] | None = None, stop: threading.Event | None = None,
              attempt: int = 0) -> dict:
    """One trial; returns its record (see the module docstring). ``overrides``: ``--set`` items;
    setting ``stop`` ends the trial early (:func:`gcs.demo.run_demo`); ``attempt`` > 0 names the
    run folder ``trial-<seed>-attempt<attempt>``."""
    config = on_free_ports(px4_like_scenario(n_uavs, seed, spacing_m=spacing_m))
    config_path = out_dir / f"trial-{seed}.yaml"
    config_path.write_text(dump_config(with_overrides(config, overrides or [])))
    run_dir = out_dir / (f"trial-{seed}" if attempt == 0 else f"trial-{seed}-attempt{attempt}")
    status = run_demo(config_path, run_dir, speed, live=False, extra=[], timeout_s=timeout_s, faults=faults,
                      quiet=True, stop=stop)
    summary_path = run_dir / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    events = [json.loads(line) for line in (run_dir / "events.jsonl").read_text().splitlines()] \
        if (run_dir / "events.jsonl").exists() else []
    failsafes = [e for e in events if (e["from"], e["to"]) not in NORMAL]
    dips = [d for d in summary.get("max_landing_dip_m", {}).values() if d is not None]
    final = {}
    for e in events:
        final[e["uav"]] = (e["to"], e["reason"])
    return {
        "seed": seed, "exit_status": status,
        "landed": summary.get("landed", {}),
        "min_separation_m": summary.get("min_separation_m"),
        "max_landing_dip_m": max(dips) if dips else None,
        "fallback_ticks": summary.get("qp", {}).get("fallback_ticks", {}),
        "max_latency_margin_m": summary.get("qp", {}).get("max_latency_margin_m"),
        "inputs": summary.get("inputs", {}),
        "simulator_pace": simulator_pace(run_dir / "ugv_states.jsonl"),
        "failsafe_events": failsafes,
        "not_landed": {str(u): {"phase": p, "reason": r} for u, (p, r) in final.items() if p != "landed"},
    }


def simulator_pace(ugv_states: Path, least_span_s: float = 5.0) -> float | None:
    """Simulated seconds per supervisor-clock second over a run (the slowest UGV), or None.

    From the first and last accepted state of each UGV in ``ugv_states.jsonl`` (stamp ``t`` in
    simulated time, ``arrived`` on the supervisor's clock) over at least ``least_span_s``.
    """
    if not ugv_states.exists():
        return None
    ends: dict[int, list[tuple[float, float]]] = {}
    for line in ugv_states.read_text().splitlines():
        try:
            state = json.loads(line)
            point = (float(state["arrived"]), float(state["t"]))
        except (ValueError, KeyError, TypeError):
            continue  # a torn last line
        first_last = ends.setdefault(state["id"], [point, point])
        first_last[1] = point
    paces = [(last[1] - first[1]) / (last[0] - first[0]) for first, last in ends.values()
             if last[0] - first[0] >= least_span_s]
    return min(paces) if paces else None


def summarize_campaign(trials: list[dict], speed: float = 1.0) -> dict:
    """Landing success rate and separation distribution over the trials."""
    landed = [v for t in trials for v in t["landed"].values()]
    separations = np.array([t["min_separation_m"] for t in trials if t["min_separation_m"] is not None])
    paces = [t["simulator_pace"] for t in trials if t.get("simulator_pace") is not None]
    return {
        "trials": len(trials),
        "uavs": len(landed),
        "landing_success_rate": float(np.mean(landed)) if landed else None,
        "trials_all_landed": sum(bool(t["landed"]) and all(t["landed"].values()) for t in trials),
        "min_separation_m": {
            "min": float(separations.min()), "p05": float(np.percentile(separations, 5)),
            "median": float(np.median(separations)), "max": float(separations.max()),
        } if separations.size else None,
        "trials_under_0_5_m": int(np.sum(separations < 0.5)),
        "failsafe_events": sum(len(t["failsafe_events"]) for t in trials),
        "simulator_pace_min": min(paces) if paces else None,
        "trials_simulator_behind": sum(fell_behind(t.get("simulator_pace"), speed) for t in trials),
        "trials_rerun_behind": sum(bool(t.get("earlier_attempts")) for t in trials),
        "earlier_attempts_min_separation_m": min(
            (e["min_separation_m"] for t in trials for e in t.get("earlier_attempts", [])
             if e["min_separation_m"] is not None), default=None),
        "rejected_inputs": {
            "uav_dropped": sum(sum(t["inputs"].get("uav_dropped", {}).values()) for t in trials),
            "ugv_rejected": sum(t["inputs"].get("ugv_rejected", 0) for t in trials),
            "ugv_rejected_why": dict(sum((Counter(t["inputs"].get("ugv_rejected_why", {})) for t in trials),
                                         Counter())),
            "setpoints_blocked": sum(t["inputs"].get("setpoints_blocked", 0) for t in trials),
        },
    }


def fly_until_paced(fly: Callable[[int], dict], reruns: int, speed: float, stop: threading.Event) -> dict:
    """``fly(attempt)`` again, at most ``reruns`` times, while its simulator fell behind ``speed``.

    Returns the last attempt's record with ``earlier_attempts``: the pace, smallest separation
    and landings of the attempts before it.
    """
    earlier, last = [], max(0, reruns)
    for number in range(last + 1):
        record = fly(number)
        if stop.is_set() or not fell_behind(record["simulator_pace"], speed) or number == last:
            break
        earlier.append({k: record[k] for k in ("simulator_pace", "min_separation_m", "landed")})
    return dict(record, earlier_attempts=earlier)


def fell_behind(pace: float | None, speed: float) -> bool:
    """A trial's simulator ran slower than :data:`SLOW_PACE` times ``speed`` (unknown pace: no)."""
    return pace is not None and pace < SLOW_PACE * speed


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--trials", type=positive_int, default=10, help="number of random scenarios (seeds 0..N-1)")
    parser.add_argument("--uavs", type=fleet_size, default=3, help="UAV-UGV pairs per scenario, at least 2")
    parser.add_argument("--spacing", type=positive_float, default=2.0, help="grid spacing between UGVs (m)")
    parser.add_argument("--faults", type=fault_spec, default="loss=0.05,latency=0.05,jitter=0.02",
                        help="the simulator's fault SPEC for every trial (see safeland sim --help)")
    parser.add_argument("--speed", type=positive_float, default=1.0, help="simulated seconds per wall second")
    parser.add_argument("--jobs", type=positive_int, default=1, help="trials run side by side")
    parser.add_argument("--timeout", type=positive_float, default=60.0, help="wall seconds per trial")
    parser.add_argument("--set", action="append", default=[], metavar="PATH=VALUE",
                        help="override a field of every trial's config, e.g. --set supervisor.latency_margin=false")
    parser.add_argument("--out", type=output_folder, metavar="DIR", help="keep every trial's run folder here")
    parser.add_argument("--json", type=output_file, metavar="FILE", help="write trials and summary as JSON")
    parser.add_argument("--rerun-behind", type=non_negative_int, default=1, metavar="N",
                        help=f"fly a trial again (at most N times) when its simulator ran slower than "
                             f"{SLOW_PACE:g} x --speed (a loaded machine); default 1")


def fault_spec(text: str) -> str:
    """``type=`` of ``--faults``: a SPEC the simulator accepts (checked here, before any trial)."""
    from sim_bridge.faults import FaultPlan, FaultSpecError

    try:
        FaultPlan.from_spec(text)
    except FaultSpecError as error:
        raise InputError(f"{text!r}: {error}") from None
    return text


def _report(console, record: dict, n_uavs: int, speed: float) -> None:
    separation, pace = record["min_separation_m"], record["simulator_pace"]
    console.print(f"trial {record['seed']}: landed {sum(record['landed'].values())}/{n_uavs}, smallest separation "
                  f"{separation if separation is None else round(separation, 3)} m, "
                  f"failsafe events {len(record['failsafe_events'])}"
                  + (f", SIMULATOR BEHIND: pace {pace:.2f}" if fell_behind(pace, speed) else "")
                  + (f", not landed {record['not_landed']}" if record["not_landed"] else ""))


def run(args: argparse.Namespace) -> int:
    """Run the trials; Ctrl-C or SIGTERM stops the running ones cleanly and starts no more (exit 130)."""
    from concurrent.futures import ThreadPoolExecutor

    from rich.console import Console

    console = Console()
    stop = threading.Event()
    with tempfile.TemporaryDirectory() as scratch:
        out_dir = args.out or Path(scratch)
        out_dir.mkdir(parents=True, exist_ok=True)

        def attempt(seed: int, number: int) -> dict:
            record = run_trial(seed, args.uavs, args.faults or None, args.speed, out_dir, args.timeout,
                               args.spacing, args.set, stop, number)
            _report(console, record, args.uavs, args.speed)
            return record

        def trial(seed: int) -> dict:
            return fly_until_paced(lambda number: attempt(seed, number), args.rerun_behind, args.speed, stop)

        pool = ThreadPoolExecutor(max_workers=max(1, args.jobs))
        try:
            trials = list(pool.map(trial, range(args.trials)))
        except KeyboardInterrupt:
            stop.set()
            pool.shutdown(wait=True, cancel_futures=True)
            console.print("campaign stopped: the running trials were ended, no summary written")
            return 130
        pool.shutdown()
    summary = summarize_campaign(trials, args.speed)
    console.print_json(json.dumps(summary))
    if args.json is not None:
        args.json.write_text(json.dumps({"faults": args.faults, "overrides": args.set, "trials": trials,
                                         "summary": summary}, indent=2))
    return 0 if summary["trials_under_0_5_m"] == 0 else 1
