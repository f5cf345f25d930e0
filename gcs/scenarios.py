"""``safeland scenario random``: valid fleet configs with N UAV-UGV pairs.

Layout: the UGVs sit on a square grid with ``spacing_m`` between neighbours and all drift
with one common velocity ``c`` (below ``sigma``) plus a per-UGV sinusoid of amplitude
``A <= spacing_m / 8`` per axis. A sinusoid starting at an arbitrary phase strays up to ``2 A``
from its start, so two UGVs' relative offset stays within ``4 A <= spacing_m / 2`` per axis and
they stay at least ``spacing_m / 2`` apart (more than the sum of two UAV radii); their speed is
at most ``|c| + |a|`` < ``sigma``: the paper's assumptions.

Assignment: the grid is cut into blocks of three neighbouring UGVs (two or four at the end);
inside a block each UAV starts on the next UGV's pad and must land on its own, a cyclic
shift, so no UAV starts on its own target and the paths inside a block cross, as in the
paper's scenario 1.
"""
from __future__ import annotations

import argparse
import math

import numpy as np

from gcs.config import Config, dump_config, parse_config
from gcs.inputs import InputError, non_negative_int, output_file, positive_float, positive_int


def block_derangement(n: int) -> np.ndarray:
    """``start[k]``: index of the UGV that UAV k starts on; cyclic shifts inside blocks of 3 (2 or 4 at the end)."""
    if n < 2:
        raise ValueError("a random scenario needs at least 2 UAV-UGV pairs")
    sizes = [3] * (n // 3)
    if n % 3 == 1:
        sizes[-1] = 4 if sizes else 1
    elif n % 3 == 2:
        sizes.append(2)
    start = np.empty(n, dtype=int)
    first = 0
    for size in sizes:
        block = np.arange(first, first + size)
        start[block] = np.roll(block, -1)
        first += size
    return start


def random_scenario(n: int, seed: int, spacing_m: float = 3.0, sigma: float = 2.0, duration_s: float = 30.0,
                    dynamics: str = "kinematic", tau_s: float | list[float] | None = None,
                    tau_fast_ratio: float = 1.0) -> Config:
    """A validated config with ``n`` pairs (see the module docstring for the guarantees).

    The law fits the dynamics: the paper's (order 1) for ``kinematic``, the lag-aware one for
    ``quadrotor`` with ``tau_s`` (default the offline quadrotor's ``[0.8, 0.5]``, as in
    ``configs/scenario*.yaml``; PX4-like vehicles over MAVLink want ``[1.5, 0.35]`` with
    ``tau_fast_ratio`` 0.28, as in ``configs/scenario*-px4.yaml``). Its UAVs fly under motion
    capture (``positioning: external_vision``), as the paper's did: GPS's uncertainty would grow
    every radius by about 1.3 m, more than the grid's spacing allows.
    """
    rng = np.random.default_rng(seed)
    side = math.ceil(math.sqrt(n))
    cells = np.array([(k % side, k // side) for k in range(n)], dtype=float)
    # snake order so consecutive UGVs (one block) are grid neighbours
    odd_rows = cells[:, 1] % 2 == 1
    cells[odd_rows, 0] = side - 1 - cells[odd_rows, 0]
    centre = cells * spacing_m - (side - 1) * spacing_m / 2.0
    drift_speed = rng.uniform(0.0, 0.2 * sigma)
    heading = rng.uniform(0.0, 2 * math.pi)
    drift = (drift_speed * math.cos(heading), drift_speed * math.sin(heading), 0.0)
    max_amplitude = spacing_m / 8.0
    ugvs = []
    for k in range(n):
        w = rng.uniform(0.2, 0.6, 2)
        displacement = rng.uniform(0.2, 1.0, 2) * max_amplitude
        a = np.minimum(displacement * w, 0.4 * sigma - drift_speed)  # speed |c| + |a| < sigma
        ugvs.append({
            "id": k + 1,
            "start": [float(centre[k, 0]), float(centre[k, 1]), 0.1],
            "max_speed_mps": float(drift_speed + np.hypot(*a) + 0.1),
            "motion": {"kind": "sinusoid", "c": list(drift), "a": [float(a[0]), float(a[1]), 0.0],
                       "w": [float(w[0]), float(w[1]), 0.0],
                       "phi": [float(p) for p in rng.uniform(0, 2 * math.pi, 2)] + [0.0]},
        })
    start = block_derangement(n)
    order, tau = (1, 0.5) if dynamics == "kinematic" else (2, [0.8, 0.5])
    tau = tau if tau_s is None else tau_s
    uavs = [{"id": k + 1, "target_ugv": k + 1, "start_on_ugv": int(start[k]) + 1, "radius_m": 0.25, "tau_s": tau,
             "positioning": "external_vision"}
            for k in range(n)]
    data = {
        "name": f"random-{n}-seed{seed}",
        "control": {"sigma_mps": sigma, "barrier": {"order": order, "tau_fast_ratio": tau_fast_ratio}},
        "sim": {"dynamics": dynamics, "start_time_s": 0.0, "duration_s": duration_s},
        "zenoh": {"listen": ["tcp/127.0.0.1:7447"]},
        "ugvs": ugvs,
        "uavs": uavs,
    }
    return parse_config(data, f"random scenario (n={n}, seed={seed})")


PX4_LIKE_TAU_S = [1.5, 0.35]
"""Velocity-loop lag (horizontal, vertical; s) of PX4-like vehicles, as in ``configs/scenario*-px4.yaml``."""
PX4_LIKE_TAU_FAST_RATIO = 0.28
"""``control.barrier.tau_fast_ratio`` for PX4-like vehicles (genuine PX4's step responses: 0.28-0.53)."""


def px4_like_scenario(n: int, seed: int, **kwargs) -> Config:
    """:func:`random_scenario` for quadrotors behind a PX4-like velocity loop (``safeland sim`` or
    genuine PX4): the lag-aware law with :data:`PX4_LIKE_TAU_S` and :data:`PX4_LIKE_TAU_FAST_RATIO`,
    the law ``configs/scenario*-px4.yaml`` fly. ``kwargs`` go to :func:`random_scenario`."""
    return random_scenario(n, seed, dynamics="quadrotor", tau_s=PX4_LIKE_TAU_S,
                           tau_fast_ratio=PX4_LIKE_TAU_FAST_RATIO, **kwargs)


def circle_swap_scenario(n: int, radius_m: float = 4.0, duration_s: float = 30.0) -> Config:
    """``n`` static UGVs evenly on a circle of ``radius_m`` (m) round the origin; UAV k starts on UGV k and
    must land on the opposite one (for odd ``n``, the one ``n // 2`` further on), so every path crosses the
    centre at once. Schema defaults for the law, the offline quadrotor's lag ``[0.8, 0.5]``."""
    if n < 2:
        raise ValueError("a circle swap needs at least 2 UAV-UGV pairs")
    angle = 2.0 * math.pi * np.arange(n) / n
    ugvs = [{"id": k + 1, "start": [float(radius_m * math.cos(a)), float(radius_m * math.sin(a)), 0.1]}
            for k, a in enumerate(angle)]
    uavs = [{"id": k + 1, "target_ugv": (k + n // 2) % n + 1, "start_on_ugv": k + 1, "radius_m": 0.25,
             "tau_s": [0.8, 0.5]} for k in range(n)]
    data = {"name": f"circle-swap-{n}", "sim": {"dynamics": "quadrotor", "start_time_s": 0.0, "duration_s": duration_s},
            "ugvs": ugvs, "uavs": uavs}
    return parse_config(data, f"circle swap (n={n})")


def abreast_convoy_scenario(n: int = 5, spacing_m: float = 1.2, speed_mps: float = 1.4,
                            duration_s: float = 30.0) -> Config:
    """``n`` UGVs in a line abreast ``spacing_m`` (m) apart (along y), all driving along +x at ``speed_mps``
    (m/s) from ``t = -3 s``; UAV k starts on UGV k and must land on UGV ``n + 1 - k`` (reverse order: the
    outer UAVs cross over the whole line; for odd ``n`` the middle one lands where it rides)."""
    if n < 2:
        raise ValueError("a convoy needs at least 2 UAV-UGV pairs")
    offsets = (np.arange(n) - (n - 1) / 2.0) * spacing_m
    ugvs = [{"id": k + 1, "start": [0.0, float(y), 0.1], "max_speed_mps": speed_mps + 0.1,
             "motion": {"kind": "constant", "velocity": [speed_mps, 0.0, 0.0]}} for k, y in enumerate(offsets)]
    uavs = [{"id": k + 1, "target_ugv": n - k, "start_on_ugv": k + 1, "radius_m": 0.25, "tau_s": [0.8, 0.5]}
            for k in range(n)]
    data = {"name": f"abreast-convoy-{n}",
            "sim": {"dynamics": "quadrotor", "start_time_s": -3.0, "duration_s": duration_s},
            "ugvs": ugvs, "uavs": uavs}
    return parse_config(data, f"abreast convoy (n={n})")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="kind", required=True, metavar="KIND")
    rnd = sub.add_parser("random", help="N UAV-UGV pairs on a grid, crossing paths, moving UGVs")
    rnd.add_argument("--uavs", type=fleet_size, required=True, metavar="N", help="UAV-UGV pairs, at least 2")
    rnd.add_argument("--seed", type=non_negative_int, default=0, help="random seed (default 0)")
    rnd.add_argument("--spacing", type=positive_float, default=3.0, help="grid spacing between UGVs (m)")
    rnd.add_argument("--duration", type=positive_float, default=30.0, help="sim.duration_s of the config (s)")
    rnd.add_argument("--dynamics", choices=["kinematic", "quadrotor"], default="kinematic")
    rnd.add_argument("--out", type=output_file, metavar="FILE", help="write the YAML here (default: standard output)")


def fleet_size(text: str) -> int:
    """``type=`` of a random fleet's size: an integer of at least 2 (one pair has nothing to avoid)."""
    value = positive_int(text)
    if value < 2:
        raise InputError(f"{text}: a random scenario needs at least 2 UAV-UGV pairs")
    return value


def run(args: argparse.Namespace) -> int:
    config = random_scenario(args.uavs, args.seed, spacing_m=args.spacing, duration_s=args.duration,
                             dynamics=args.dynamics)
    text = dump_config(config)
    if args.out is None:
        print(text, end="")
    else:
        args.out.write_text(text)
    return 0
