"""``safeland identify``: fit each UAV's velocity-loop lag from a velocity step response.

The lag-aware law models a flight stack's velocity tracking as ``v' = (u - v) / tau`` per axis.
This command hovers a vehicle, steps its velocity setpoint (horizontal, then vertical), records
the velocity, and fits two models to each step:

- first order plus dead time: ``v(t) = g u (1 - exp(-(t - L) / tau))`` for ``t > L``
  (time constant ``tau``, dead time ``L``, steady-state gain ``g``);
- the law's own model, first order with unit gain and no dead time (``tau`` alone).

It reports both with their RMS fit errors (in units of the step), and how much faster the
vehicle starts than the law's model with the configured ``tau_s``: ``fast ratio = tau / (g
tau_s)``, the slope ``1 / tau_s`` of the model over the fitted initial slope ``g / tau``. The
smallest over the fleet is the most the lag-aware law may take for
``control.barrier.tau_fast_ratio``. The vehicle is the simulated
one of the config (:class:`sim_bridge.world.World`, exactly the dynamics of ``safeland simulate``),
or with ``--mavlink`` each configured UAV over its MAVLink link (``safeland sim`` or real PX4):
OFFBOARD, arm, climb to about 1.5 m (PX4's take-off spool-up and ramp included), hover, step east and up, then MAV_CMD_NAV_LAND.
"""
from __future__ import annotations

import argparse
import json
from dataclasses import asdict, dataclass

import numpy as np
from scipy.optimize import curve_fit

from gcs.config import Config, load_config
from gcs.inputs import config_file, output_file, positive_float
from gcs.control.filter import uav_tau


@dataclass(frozen=True)
class StepFit:
    """Fits of one velocity step (times in s, errors in units of the step size)."""

    axis: str
    step_mps: float
    tau_s: float
    dead_time_s: float
    gain: float
    rmse: float
    first_order_tau_s: float
    first_order_rmse: float

    def fast_ratio(self, model_tau_s: float) -> float:
        """A unit-gain lag ``model_tau_s``'s initial slope over the fitted one, ``tau / (g model_tau_s)``."""
        return self.tau_s / (self.gain * model_tau_s)


def _first_order_dead_time(t: np.ndarray, tau: float, dead: float, gain: float) -> np.ndarray:
    return gain * (1.0 - np.exp(-np.clip(t - dead, 0.0, None) / tau))


def fit_step(t: np.ndarray, response: np.ndarray, axis: str, step_mps: float) -> StepFit:
    """Fit both models to a normalized step response (``response`` = v / step, from 0 to ~1)."""
    (tau, dead, gain), _ = curve_fit(_first_order_dead_time, t, response, p0=(0.5, 0.05, 1.0),
                                     bounds=([1e-3, 0.0, 0.1], [10.0, 2.0, 2.0]))
    rmse = float(np.sqrt(np.mean((_first_order_dead_time(t, tau, dead, gain) - response) ** 2)))
    (tau1,), _ = curve_fit(lambda x, a: _first_order_dead_time(x, a, 0.0, 1.0), t, response, p0=(0.5,),
                           bounds=([1e-3], [10.0]))
    rmse1 = float(np.sqrt(np.mean((_first_order_dead_time(t, tau1, 0.0, 1.0) - response) ** 2)))
    return StepFit(axis=axis, step_mps=step_mps, tau_s=float(tau), dead_time_s=float(dead), gain=float(gain),
                   rmse=rmse, first_order_tau_s=float(tau1), first_order_rmse=rmse1)


def step_response_simulated(config: Config, uav: int, axis: int, step_mps: float, duration_s: float = 4.0,
                            sample_s: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """Hover UAV ``uav`` (index) at ~1.5 m above its start, step its velocity setpoint on ``axis``.

    Returns sample times since the step (s) and the velocity on that axis divided by the step.
    """
    from sim_bridge.world import World

    world = World(config.model_copy(update={"sim": config.sim.model_copy(update={"start_time_s": 0.0})}))
    n = len(config.uavs)
    world.arm(np.arange(n))
    climb = np.zeros((n, 3))
    climb[:, 2] = 1.0
    world.set_velocity_setpoints(climb, np.zeros(n))
    world.step(1.5)
    world.set_velocity_setpoints(np.zeros((n, 3)), np.zeros(n))
    world.step(3.0)
    command = np.zeros((n, 3))
    command[uav, axis] = step_mps
    world.set_velocity_setpoints(command, np.zeros(n))
    start, times, values = world.t, [], []
    for _ in range(int(round(duration_s / sample_s))):
        world.step(sample_s)
        times.append(world.t - start)
        values.append(world.uav_velocity[uav, axis] / step_mps)
    return np.array(times), np.array(values)


def step_responses_mavlink(config: Config, step_mps: float, duration_s: float = 4.0) -> dict[int, list[StepFit]]:
    """Fly every UAV of the config over MAVLink through the step sequence (see the module docstring)."""
    import time

    from gcs.links.base import CMD_ARM_DISARM, CMD_DO_SET_MODE, CMD_NAV_LAND
    from gcs.links.mavlink import MavlinkUavLink

    link = MavlinkUavLink(config)
    ids = [u.id for u in config.uavs]
    start = time.monotonic()
    clock = lambda: time.monotonic() - start

    def hold(setpoint: np.ndarray, seconds: float, record_axis: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        t0, times, values = clock(), [], {u: [] for u in ids}
        while clock() - t0 < seconds:
            now = clock()
            link.poll(now)
            for u in ids:
                link.send_velocity(u, setpoint, 0.0, now)
            link.after_setpoints(now)
            for u in ids:
                state = link.state(u)
                if record_axis is not None and state.velocity is not None:
                    values[u].append(state.velocity[record_axis] / step_mps)
            times.append(now - t0)
            time.sleep(0.02)
        return np.array(times), {u: np.array(v) for u, v in values.items()}

    try:
        hold(np.zeros(3), 1.5)
        for command, params in ((CMD_DO_SET_MODE, (1.0, 6.0, 0.0)), (CMD_ARM_DISARM, (1.0,))):
            for u in ids:
                link.send_command(u, command, params, clock())
            hold(np.zeros(3), 1.0)
        not_armed = [u for u in ids if not link.state(u).armed]
        if not_armed:
            raise RuntimeError(f"UAVs {not_armed} did not arm in OFFBOARD (modes: "
                               f"{[link.state(u).mode for u in not_armed]})")
        hold(np.array([0.0, 0.0, 0.5]), 6.0)  # PX4 spools up for 1 s and ramps the take-off over 3 s
        hold(np.zeros(3), 3.0)
        fits: dict[int, list[StepFit]] = {u: [] for u in ids}
        for axis, name in ((0, "horizontal"), (2, "vertical")):
            step = np.zeros(3)
            step[axis] = step_mps
            times, values = hold(step, duration_s, record_axis=axis)
            for u in ids:
                fits[u].append(fit_step(times[: values[u].size], values[u], name, step_mps))
            hold(np.zeros(3), 3.0)
        for u in ids:
            link.send_command(u, CMD_NAV_LAND, (0.0,) * 7, clock())
        hold(np.zeros(3), 0.5)
        return fits
    finally:
        link.close()


def identify_simulated(config: Config, step_mps: float = 0.5) -> dict[int, list[StepFit]]:
    """Horizontal (east) and vertical (up) step fits for every UAV of the config."""
    fits: dict[int, list[StepFit]] = {}
    for k, uav in enumerate(config.uavs):
        fits[uav.id] = [fit_step(*step_response_simulated(config, k, axis, step_mps), name, step_mps)
                        for axis, name in ((0, "horizontal"), (2, "vertical"))]
    return fits


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("config", type=config_file,
                        help="scenario whose UAVs are identified: a YAML file or the name of a shipped one")
    parser.add_argument("--step", type=positive_float, default=0.5, help="velocity step (m/s, default 0.5)")
    parser.add_argument("--set", action="append", default=[], metavar="PATH=VALUE", help="override a config field")
    parser.add_argument("--json", type=output_file, metavar="FILE", help="also write the fits as JSON")
    parser.add_argument("--mavlink", action="store_true",
                        help="fly the UAVs over their MAVLink links (safeland sim or real PX4) instead of the offline model")


def run(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    config = load_config(args.config, args.set)
    fits = step_responses_mavlink(config, args.step) if args.mavlink else identify_simulated(config, args.step)
    source = "over MAVLink" if args.mavlink else f"offline {config.sim.dynamics}, {config.sim.velocity_loop} loop"
    table = Table(title=f"safeland identify {args.config} ({source})")
    for column in ("UAV", "axis", "tau (s)", "dead time (s)", "gain", "fit rmse", "first-order tau (s)",
                   "first-order rmse", "fast ratio", "configured tau_s"):
        table.add_column(column, justify="right")
    ratios = []
    for uav, tau in zip(config.uavs, uav_tau(config)):  # tau per world axis x, y, z (s)
        for fit in fits[uav.id]:
            ratios.append(fit.fast_ratio(tau[2] if fit.axis == "vertical" else tau[0]))
            table.add_row(str(uav.id), fit.axis, f"{fit.tau_s:.3f}", f"{fit.dead_time_s:.3f}", f"{fit.gain:.3f}",
                          f"{fit.rmse:.4f}", f"{fit.first_order_tau_s:.3f}", f"{fit.first_order_rmse:.4f}",
                          f"{ratios[-1]:.3f}", str(uav.tau_s))
    console = Console()
    console.print(table)
    console.print(f"smallest fast ratio {min(ratios):.3f} (configured control.barrier.tau_fast_ratio: "
                  f"{config.control.barrier.tau_fast_ratio}); the dead time is not in it, so stay below it")
    if args.json is not None:
        args.json.write_text(json.dumps({str(u): [asdict(f) for f in v] for u, v in fits.items()}, indent=2))
    return 0
