"""``safeland bench``: benchmarks (never timed unit tests).

- ``bench filter``: median and p99 tick time (build + solve + check) of the safety filter per
  fleet size, for both barrier orders and both backends; the pruned filter beside the
  all-pairs filter and (with the optional ``bench`` extra) a cvxpy formulation written the way a
  researcher would start; the QP backend's own time as the floor.
- ``bench sim``: real-time factor of the MAVLink simulator (see ``sim_bridge.server``).
- ``bench supervisor``: tick latency and CPU use of the live supervisor.

States for ``bench filter`` are consecutive control ticks of a random fleet
(:func:`gcs.scenarios.random_scenario`, UGVs 3 m apart, crossing paths) flown by the
kinematic closed loop, so the active set changes as in flight.
"""
from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np

from gcs.config import ControlConfig
from gcs.inputs import InputError, int_list, output_file, positive_float, positive_int, word_list
from gcs.control.filter import SafetyFilter
from gcs.control.snapshot import Snapshot
from gcs.scenarios import random_scenario


def fleet_states(n: int, ticks: int, seed: int = 0, skip_s: float = 0.6) -> list[Snapshot]:
    """``ticks`` consecutive snapshots of a random ``n``-UAV fleet in flight.

    The fleet is flown by the kinematic closed loop (:mod:`gcs.harness`) from switch-on; the
    snapshots start ``skip_s`` later, when the UAVs have risen and their paths cross.
    """
    from gcs.harness import ClosedLoop

    loop = ClosedLoop(random_scenario(max(n, 2), seed), dynamics="kinematic")
    loop.world.arm(np.arange(n))
    states = []
    for k in range(int(skip_s * loop.config.control.rate_hz) + ticks):
        snap = loop.snapshot()
        loop.tick(None)
        if len(states) < ticks and loop.world.t > skip_s:
            states.append(snap)
    return states


def _time_filter(filter_: SafetyFilter, states: list[Snapshot], warmup: int = 20) -> dict:
    for snap in states[:warmup]:
        filter_.step(snap)
    ticks, solves, not_ok = [], [], 0
    for snap in states:
        start = time.perf_counter()
        command = filter_.step(snap)
        ticks.append(time.perf_counter() - start)
        solves.append(command.solve_time_s)
        not_ok += int(not command.all_ok)
    t = np.array(ticks) * 1e6
    return {"median_us": float(np.median(t)), "p99_us": float(np.percentile(t, 99)),
            "solver_median_us": float(np.median(np.array(solves) * 1e6)), "ticks": len(ticks), "not_ok": not_ok}


def _time_cvxpy(states: list[Snapshot], control: ControlConfig) -> dict | None:
    """The paper's QP as a researcher would first write it: cvxpy + OSQP, rebuilt each tick."""
    try:
        import cvxpy as cp
    except ImportError:
        return None
    from gcs.control.rows import LawGains, landing_rows, pair_rows

    b = control.barrier
    ticks = []
    for snap in states:
        start = time.perf_counter()
        n = snap.n_uavs
        gains = LawGains.of(control, np.full((n, 3), 0.5))
        nominal = control.kp * (snap.target_position - snap.position) + snap.target_velocity
        landing = landing_rows(gains, snap.position, snap.velocity, snap.pad_position, snap.pad_velocity,
                               snap.pad_acceleration)
        i, j = np.triu_indices(n, 1)
        pairs = pair_rows(gains, snap.position, snap.velocity, snap.radius, snap.controlled, i, j)
        u = cp.Variable((n, 3))
        constraints = [cp.abs(u) <= control.sigma_mps]
        constraints += [landing.a[k] @ u[k] >= landing.lb[k] for k in range(n)]
        constraints += [pairs.ci[k] @ u[i[k]] + pairs.cj[k] @ u[j[k]] >= pairs.lb[k] for k in range(i.size)]
        cp.Problem(cp.Minimize(cp.sum_squares(u - nominal)), constraints).solve(solver=cp.OSQP)
        ticks.append(time.perf_counter() - start)
    t = np.array(ticks) * 1e6
    return {"median_us": float(np.median(t)), "p99_us": float(np.percentile(t, 99)), "ticks": len(ticks)}


ALL_PAIRS_TIMED_UP_TO = {"daqp": 300, "osqp": 100}
"""Largest fleet whose all-pairs filter is timed, per backend: its dense QP has N (N + 1) / 2 rows,
and one tick takes about 20 s with DAQP at N = 300 and 12 s with OSQP at N = 100."""


def _all_pairs_sample(n: int, states: list[Snapshot]) -> tuple[list[Snapshot], int]:
    """The ticks on which the (slow) all-pairs filter is timed, and how many of them warm it up."""
    return (states[:20], 20) if n <= 30 else (states[:3], 1)


def bench_filter(sizes: list[int], orders: list[int], solvers: list[str], ticks: int = 200,
                 cvxpy_up_to: int = 30, tau_fast_ratio: float = 1.0, tau_max: float | None = None) -> dict:
    """Filter tick times per fleet size; see the module docstring.

    ``tau_fast_ratio`` is the order-2 law's ``control.barrier.tau_fast_ratio`` (the PX4 configs use
    0.28): a smaller ratio gives a larger pruning radius and more candidate pairs. ``tau_max`` (s) times
    the order-2 law for a vehicle class (``control.vehicle_class.tau_max_s``; with ratio 1). The cvxpy
    reference is the order-1 law, which neither touches.
    """
    results: dict = {"sizes": {}, "tau_fast_ratio": tau_fast_ratio, "tau_max_s": tau_max}
    for n in sizes:
        reps = ticks if n <= 100 else max(20, ticks // 10)
        states = fleet_states(n, reps)
        entry: dict = {}
        for order in orders:
            for solver in solvers:
                control = ControlConfig().model_copy(update={
                    "solver": solver, "barrier": ControlConfig().barrier.model_copy(
                        update={"order": order, "tau_fast_ratio": tau_fast_ratio})})
                if order == 2 and tau_max is not None:
                    control = control.model_copy(update={"vehicle_class": control.vehicle_class.model_copy(
                        update={"tau_max_s": tau_max})})
                key = f"order{order}_{solver}"
                entry[key] = {"pruned": _time_filter(SafetyFilter(control, np.full(n, 0.5), pruning=True), states)}
                if n <= ALL_PAIRS_TIMED_UP_TO.get(solver, 0):
                    sample, warmup = _all_pairs_sample(n, states)
                    full = _time_filter(SafetyFilter(control, np.full(n, 0.5), pruning=False), sample, warmup)
                    entry[key]["all_pairs"] = full
                    entry[key]["all_pairs_over_pruned"] = full["median_us"] / entry[key]["pruned"]["median_us"]
        if n <= cvxpy_up_to:
            control = ControlConfig().model_copy(update={"barrier": ControlConfig().barrier.model_copy(update={"order": 1})})
            reference = _time_cvxpy(states[:20], control)
            if reference is not None:
                entry["cvxpy_osqp_order1"] = reference
                for order in orders:
                    key = f"order{order}_daqp"
                    if order == 1 and key in entry:
                        entry["cvxpy_over_pruned"] = reference["median_us"] / entry[key]["pruned"]["median_us"]
        results["sizes"][str(n)] = entry
    return results


def _print_filter(results: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title="safeland bench filter: tick = build + solve + check (microseconds), "
                        f"tau_fast_ratio {results['tau_fast_ratio']:g}"
                        + (f", vehicle class tau_max {results['tau_max_s']:g} s" if results.get("tau_max_s") else ""))
    for column in ("N", "law / backend", "pruned median", "pruned p99", "solver median", "all-pairs median",
                   "all-pairs p99", "all-pairs / pruned", "not ok"):
        table.add_column(column, justify="right", overflow="fold")
    for n, entry in results["sizes"].items():
        for key, value in entry.items():
            if not isinstance(value, dict) or "pruned" not in value:
                continue
            pruned, full = value["pruned"], value.get("all_pairs")
            table.add_row(n, key, f"{pruned['median_us']:.1f}", f"{pruned['p99_us']:.1f}",
                          f"{pruned['solver_median_us']:.1f}", "-" if full is None else f"{full['median_us']:.1f}",
                          "-" if full is None else f"{full['p99_us']:.1f}",
                          "-" if full is None else f"{value['all_pairs_over_pruned']:.1f}x", str(pruned["not_ok"]))
        if "cvxpy_osqp_order1" in entry:
            ref = entry["cvxpy_osqp_order1"]
            table.add_row(n, "cvxpy+OSQP (order 1)", f"{ref['median_us']:.0f}", f"{ref['p99_us']:.0f}", "-", "-", "-",
                          f"{entry.get('cvxpy_over_pruned', float('nan')):.0f}x slower than pruned daqp", "-")
    Console(width=max(Console().width, 140)).print(table)


def _print_sim(results: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"safeland bench sim: real-time factor, every MAVLink stream on "
                        f"(physics {results['physics_hz']:.0f} Hz)")
    for column in ("UAVs", "real-time factor", "per CPU s", "simulated s", "wall s", "physics share", "messages / wall s"):
        table.add_column(column, justify="right")
    for n, run in results["runs"].items():
        table.add_row(n, f"{run['rtf']:.1f}x", f"{run['rtf_cpu']:.1f}x", f"{run['sim_s']:.1f}", f"{run['wall_s']:.2f}",
                      f"{run['physics_share']:.0%}", f"{run['messages_per_wall_s']:.0f}")
    Console().print(table)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="target", required=True, metavar="TARGET")
    f = sub.add_parser("filter", help="safety-filter tick time per fleet size")
    f.add_argument("--uavs", type=int_list(minimum=2), default=[3, 10], metavar="N,N",
                   help="comma-separated fleet sizes, each at least 2 (default 3,10)")
    f.add_argument("--orders", type=word_list(("1", "2")), default=["1", "2"], metavar="ORDERS",
                   help="barrier orders to time (default 1,2)")
    f.add_argument("--solvers", type=word_list(("daqp", "osqp")), default=["daqp", "osqp"], metavar="SOLVERS",
                   help="backends to time (default daqp,osqp)")
    f.add_argument("--ticks", type=positive_int, default=200, help="ticks timed per configuration")
    f.add_argument("--tau-fast-ratio", type=_ratio, default=1.0, metavar="S",
                   help="control.barrier.tau_fast_ratio of the order-2 law, in (0, 1] (default 1; the PX4 configs use 0.28)")
    f.add_argument("--tau-max", type=positive_float, default=None, metavar="S",
                   help="time the order-2 law for a vehicle class with this tau_max_s (needs --tau-fast-ratio 1)")
    f.add_argument("--json", type=output_file, metavar="FILE", help="also write the results as JSON")
    s = sub.add_parser("sim", help="real-time factor of the MAVLink simulator")
    s.add_argument("--uavs", type=int_list(minimum=1), default=[3, 10, 50], metavar="N,N",
                   help="comma-separated fleet sizes (default 3,10,50)")
    s.add_argument("--seconds", type=positive_float, default=10.0, help="simulated seconds per size")
    s.add_argument("--json", type=output_file, metavar="FILE", help="also write the results as JSON")
    v = sub.add_parser("supervisor", help="supervisor tick latency and CPU use at 50 Hz")
    v.add_argument("--uavs", type=int_list(minimum=2), default=[3, 10], metavar="N,N",
                   help="comma-separated fleet sizes, each at least 2 (default 3,10)")
    v.add_argument("--seconds", type=positive_float, default=10.0, help="wall seconds per size")
    v.add_argument("--json", type=output_file, metavar="FILE", help="also write the results as JSON")


def _ratio(text: str) -> float:
    """A ``tau_fast_ratio`` from the command line: a number in (0, 1]."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0.0 < value <= 1.0:  # NaN too
        raise InputError(f"tau_fast_ratio must be in (0, 1], got {text}")
    return value


def run(args: argparse.Namespace) -> int:
    if args.target == "filter":
        if args.tau_max is not None and args.tau_fast_ratio != 1.0:
            raise InputError("--tau-max needs --tau-fast-ratio 1 (the class covers every lag up to it)")
        results = bench_filter(args.uavs, [int(order) for order in args.orders], args.solvers, ticks=args.ticks,
                               tau_fast_ratio=args.tau_fast_ratio, tau_max=args.tau_max)
        _print_filter(results)
    elif args.target == "sim":
        from sim_bridge.server import bench_sim

        results = bench_sim(tuple(args.uavs), sim_seconds=args.seconds)
        _print_sim(results)
    else:
        from gcs.supervisor.bench import bench_supervisor

        results = bench_supervisor(args.uavs, seconds=args.seconds)
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=2))
    return 0
