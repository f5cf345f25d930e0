"""Run the configured UAVs and UGVs as a PX4-compatible MAVLink SITL with UGV state on Zenoh.

  safeland sim CONFIG [--speed K] [--faults SPEC] [--only uavs|ugvs] [--duration S]

Each UAV is one MAVLink 2 system that behaves like PX4 (system id from the config, default the
UAV id; it sends to UDP 127.0.0.1:14540+i-1 and to 14550, and answers whoever talks to it):
connect with ``udpin:0.0.0.0:14540`` (MAVSDK ``udpin://0.0.0.0:14540``) for UAV 1. Each UGV
publishes its state on Zenoh (``safeland/@v1/ugv/<id>/state``, liveliness token
``safeland/@v1/ugv/<id>/alive``) and speaks MAVLink as a ground rover (system 100 + id).

Time: real time by default, ``--speed K`` K times faster, ``--speed 0`` (or ``max``) as fast
as it can; every time stamp sent follows the simulated clock. Ctrl-C or SIGTERM stops cleanly.
Faults (see ``sim_bridge.faults``): e.g. ``--faults loss=0.05,latency=0.05,blackout=10-12``.
"""
from __future__ import annotations

import argparse
import logging
import math
import re
import selectors
import signal
import sys
import time
from typing import Callable

import numpy as np

from gcs.config import Config, ConfigError, SigningKey, SigningKeyError, load_config, parse_config
from gcs.inputs import InputError, config_file, existing_file, non_negative_int, positive_float
from sim_bridge.clock import SimClock, parse_speed
from sim_bridge.estimator import EstimatorErrors
from sim_bridge.faults import FaultPlan, FaultSpecError
from sim_bridge.flight_stack import AttitudeGains, Px4VelocityGains
from sim_bridge.mocap_publisher import MocapPublisher, external_vision_indices, local_origins
from sim_bridge.mavlink_vehicle import GCS_PORT, OFFBOARD_PORT_BASE, FleetTelemetry, MavlinkVehicle, enu_to_ned
from sim_bridge.land_detector import TakeoffState
from sim_bridge.px4_modes import Px4Commander, Px4VelocityResponse, default_params
from sim_bridge.ugv_endpoints import UgvRover, UgvZenohPublisher
from sim_bridge.world import AIRBORNE, World

log = logging.getLogger(__name__)

#: control and telemetry tick (s of simulated time): ATTITUDE's 100 Hz
TICK_S = 0.01
#: attitude (N m/rad) and rate (N m s/rad) gains: RotorS's Pelican roll/pitch gains, with which
#: the PX4 velocity PID reproduces PX4's horizontal tau and delay (the paper's 0.5/0.5 tilt three
#: times slower); yaw stiffer than RotorS's 0.035/0.01 (1.3 rad/s, damping 0.2, settling in
#: ~16 s) to settle in about 2 s as PX4 does (3.2 rad/s, damping 0.63 with Izz = 0.02 kg m^2)
ROTORS_ATTITUDE_GAINS = AttitudeGains((1.0, 1.0, 0.2), (0.22, 0.22, 0.08))
#: thrust produced per thrust asked: genuine PX4 on SIH hovers at 0.52 where MPC_THR_HOVER is 0.5
THRUST_EFFICIENCY = 0.5 / 0.52
#: the PX4 velocity PID with MPC_XY_VEL_P_ACC 2.2 (default 1.8): with the Pelican and
#: Px4VelocityResponse it gives the step response of PX4 on SIH; MPC_Z_VEL_I_ACC at PX4's 2.0, which
#: winds its integrator down during the take-off ramp as genuine PX4 does (lift-off times)
SIM_VELOCITY_GAINS = Px4VelocityGains(xy_p=2.2)
_URL_PORT = re.compile(r"^udp(?:in)?:[^:]*:(\d+)$")


def uav_port(uav, default_base: int = OFFBOARD_PORT_BASE) -> int:
    """UDP port UAV ``uav`` (a UavConfig) sends to: ``sim_port``, else the port of a ``udpin:`` url,
    else PX4's convention 14540 + id - 1."""
    if uav.mavlink.sim_port:
        return uav.mavlink.sim_port
    match = _URL_PORT.match(uav.mavlink.url or "")
    if match:
        return int(match.group(1))
    return default_base + uav.id - 1


class SimServer:
    """The simulator: one World stepped on a fixed grid, its MAVLink and Zenoh endpoints.

    Parameters
    ----------
    config : Config
        The scenario.
    speed : float
        Simulated seconds per wall second (``math.inf``: as fast as possible).
    faults : FaultPlan
        Link faults.
    only : {None, "uavs", "ugvs"}
        Serve only the UAVs or only the UGVs (the world still simulates everything).
    gcs_port : int or None
        Second destination of every vehicle's streams (PX4's GCS link), None for none.
    port_base : int
        First UAV port when the config gives none (UAV i sends to ``port_base + i - 1``).
    """

    def __init__(self, config: Config, speed: float = 1.0, faults: FaultPlan | None = None, only: str | None = None,
                 gcs_port: int | None = GCS_PORT, port_base: int = OFFBOARD_PORT_BASE):
        key_file = config.mavlink.signing.key_file
        self.signing = SigningKey.load(key_file) if key_file else None
        faults = faults or FaultPlan()
        substeps = TICK_S * config.sim.physics_hz
        if abs(substeps - round(substeps)) > 1e-9:
            # off the tick's grid the world would end ticks early and the 100 Hz streams go out at 50 Hz
            raise ConfigError(f"config {config.name!r}: sim.physics_hz: the MAVLink simulator needs a multiple of "
                              f"{1.0 / TICK_S:g} Hz (its tick), got {config.sim.physics_hz:g}")
        self.config = config
        self.world = w = World(config, velocity_loop="px4", px4_gains=SIM_VELOCITY_GAINS,
                               attitude_gains=ROTORS_ATTITUDE_GAINS, ground_handling="px4",
                               thrust_efficiency=THRUST_EFFICIENCY)
        self.estimator = EstimatorErrors(config.sim.estimator, [u.positioning for u in config.uavs])
        self.clock = SimClock(w.t, speed)
        origin = (config.origin.lat_deg, config.origin.lon_deg, config.origin.alt_m)
        self.pad_radius = np.array([g.pad_radius_m for g in config.ugvs])
        self.shaper = Px4VelocityResponse(w.n_uav)
        self.vehicles: list[MavlinkVehicle] = []
        # one readiness check per tick for all UAV sockets instead of a failing read on each idle one
        self._readable = selectors.DefaultSelector()
        self.zenoh: UgvZenohPublisher | None = None
        self.mocap: MocapPublisher | None = None
        self.rovers: list[UgvRover] = []
        self.ticks = 0
        self.physics_wall_s = 0.0
        noise = np.array([faults.for_link("uav", u.id).noise_m for u in config.uavs])
        self.telemetry = FleetTelemetry(origin, w.uav_position, noise, np.random.default_rng([faults.seed, 7]),
                                        SIM_VELOCITY_GAINS.thr_hover, local_origin_enu=local_origins(config, w.uav_position))
        gcs = [("127.0.0.1", gcs_port)] if gcs_port else []
        try:
            if only != "ugvs":
                for k, uav in enumerate(config.uavs):
                    sysid = uav.mavlink.system_id or uav.id
                    commander = Px4Commander(default_params(sysid), t_boot=w.t,
                                             home_amsl_m=float(self.telemetry.boot_geodetic[k, 2]))
                    self.vehicles.append(MavlinkVehicle(
                        k, sysid, commander, [("127.0.0.1", uav_port(uav, port_base))] + gcs, self.clock,
                        faults.for_link("uav", uav.id), faults.rng("uav", uav.id), signing=self.signing,
                        accuracy=self.estimator.reported[k]))
            if only != "uavs":
                self.zenoh = UgvZenohPublisher(config.zenoh, config.ugvs, faults, np.random.default_rng([faults.seed, 11]),
                                               start_t=w.t)
                self.rovers = [UgvRover(k, g, self.clock, origin, config.zenoh.publish_hz, gcs_port, faults)
                               for k, g in enumerate(config.ugvs)]
            if only != "ugvs" and external_vision_indices(config):
                self.mocap = MocapPublisher(config, self.zenoh.session if self.zenoh is not None else None, start_t=w.t)
        except Exception:
            self.close()
            raise
        self._update_telemetry()
        for v in self.vehicles:
            v.tel = self.telemetry
            self._readable.register(v.sock, selectors.EVENT_READ, v)

    @property
    def t(self) -> float:
        """Simulated time, s."""
        return self.world.t

    def tick(self) -> None:
        """Advance one TICK_S: physics, then (paced to the wall clock) receive, control, send."""
        w = self.world
        started = time.perf_counter()
        w.step(TICK_S)
        self.physics_wall_s += time.perf_counter() - started
        self.ticks += 1
        t = w.t
        pads, pad_v = w.ugv_position, w.ugv_velocity
        if self.vehicles:
            self._step_estimator()
            self._update_telemetry(pads)
        wait = self.clock.wait_time(t)
        if wait > 0.0:
            time.sleep(wait)
        if self.vehicles:
            ready = {key.data for key, _ in self._readable.select(0)}
            for v in self.vehicles:
                v.poll(t, v in ready)
            self._control(t)
            for v in self.vehicles:
                v.emit(t, self.telemetry)
                if self.ticks % 100 == 0:
                    v.expire_peers(t)
        if self.zenoh is not None:
            self.zenoh.publish(t, pads, pad_v)
        if self.mocap is not None:
            self.mocap.publish(t, w.uav_position, w.uav_rotation, w.uav_velocity)
        for rover in self.rovers:
            rover.step(t, pads[rover.index], pad_v[rover.index])

    def _step_estimator(self) -> None:
        """Advance the estimate's errors: the take-off drift starts when PX4 takes off from a surface."""
        w, est = self.world, self.estimator
        if not est.enabled:
            return
        taking_off = np.array([v.commander.takeoff_handling.state == TakeoffState.RAMPUP
                               for v in self.vehicles])
        clearance = np.array([row[FleetTelemetry.CLEARANCE] for row in self.telemetry.rows])
        est.step(TICK_S, w.armed, taking_off, w.contact != AIRBORNE, clearance, w.bodies.velocity)
        w.set_velocity_error(est.velocity_error)

    def _update_telemetry(self, pads: np.ndarray | None = None) -> None:
        w, est = self.world, self.estimator
        self.telemetry.update(w, w.ugv_position if pads is None else pads, self.pad_radius, est.position_error,
                              est.velocity_error)

    def _control(self, t: float) -> None:
        """Every commander's guidance -> the world's velocity and yaw setpoints (and arming)."""
        w, tel = self.world, self.telemetry
        armed = w.armed.tolist()
        changed = []
        velocities, yaws, idle, flying = [], [], [], []
        for v in self.vehicles:  # one per UAV, in world order
            k = v.index
            g = v.guidance = v.commander.update(t, tel.state(k))
            velocities.append(g.vel)
            idle.append(g.idle)
            flying.append(g.flying)
            yaws.append(g.yaw if math.isfinite(g.yaw) else tel.yaw(k))
            if g.armed != armed[k]:
                changed.append(k)
                (w.arm if g.armed else w.disarm)(k)
        if changed:
            mask = np.zeros(w.n_uav, dtype=bool)
            mask[changed] = True
            self.shaper.reset(mask)
        vel_enu = enu_to_ned(np.array(velocities))  # the axis swap and z flip are their own inverse
        w.set_velocity_setpoints(self.shaper.apply(vel_enu, TICK_S), np.pi / 2.0 - np.array(yaws))
        w.set_takeoff_phase(np.array(idle), np.array(flying))

    def run(self, duration_s: float | None = None, should_stop: Callable[[], bool] = lambda: False) -> None:
        """Tick until ``duration_s`` simulated seconds have passed (None: forever) or ``should_stop()``."""
        t_end = math.inf if duration_s is None else self.world.t + duration_s
        self.clock.restart(self.world.t)
        while self.world.t < t_end - 1e-9 and not should_stop():
            self.tick()

    def link_stats(self) -> dict[int, dict[str, int]]:
        """Per UAV system id: its link counters."""
        return {v.sysid: dict(vars(v.stats)) for v in self.vehicles}

    def close(self) -> None:
        """Close every socket and the Zenoh session, keep the signing timestamp (never raises)."""
        signers = [v.signer.timestamp for v in self.vehicles if v.signer is not None]
        if self.signing is not None and signers:
            try:
                self.signing.save_timestamp(max(signers))
            except OSError as error:
                log.error("cannot keep the signing timestamp: %s", error)
        self._readable.close()
        for endpoint in self.vehicles + self.rovers:
            endpoint.close()
        if self.mocap is not None:
            self.mocap.close()
            self.mocap = None
        if self.zenoh is not None:
            self.zenoh.close()
            self.zenoh = None


# ---------------------------------------------------------------------- command line
def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``safeland sim``."""
    parser.add_argument("config", type=config_file, help="scenario: a YAML file or the name of a shipped one")
    parser.add_argument("--speed", default="1", type=_speed_arg,
                        help="simulated seconds per wall second (default 1: real time; 0 or 'max': as fast as possible)")
    parser.add_argument("--faults", default="", metavar="SPEC",
                        help="link faults, e.g. loss=0.05,latency=0.05,jitter=0.02,blackout=10-12,ugv_pause=2:5-8,noise=0.02")
    parser.add_argument("--only", choices=("uavs", "ugvs"), help="serve only the UAVs or only the UGVs")
    parser.add_argument("--duration", type=positive_float, metavar="S",
                        help="stop after S simulated seconds (default: run until stopped)")
    parser.add_argument("--signing-key", type=existing_file, metavar="FILE",
                        help="MAVLink 2 signing key (overrides mavlink.signing.key_file)")
    parser.add_argument("--gcs-port", type=_port_or_zero,
                        help="second UDP destination of every vehicle (0: none; default sim.gcs_port, 14550)")


def _speed_arg(text: str) -> float:
    try:
        return parse_speed(text)
    except ValueError:
        raise InputError(f"{text!r}: a speed is a positive number, 0 or 'max'") from None


def _port_or_zero(text: str) -> int:
    port = non_negative_int(text)
    if port > 65535:
        raise InputError(f"{text}: a UDP port is 1-65535 (0: none)")
    return port


def run(args: argparse.Namespace) -> int:
    """``safeland sim``: serve until --duration, Ctrl-C or SIGTERM; returns the exit status."""
    config = load_config(args.config, [f"mavlink.signing.key_file={args.signing_key}"] if args.signing_key else None)
    try:
        faults = FaultPlan.from_mapping(config.sim.faults.model_dump(exclude_defaults=True), args.faults)
    except FaultSpecError as error:
        print(f"safeland sim: --faults: {error}", file=sys.stderr)
        return 2
    stop = {"signal": None}

    def request_stop(signum, _frame):
        stop["signal"] = signum

    previous = {s: signal.signal(s, request_stop) for s in (signal.SIGTERM, signal.SIGINT)}
    server = None
    try:
        try:
            gcs_port = config.sim.gcs_port if args.gcs_port is None else args.gcs_port
            server = SimServer(config, speed=args.speed, faults=faults, only=args.only, gcs_port=gcs_port or None)
        except SigningKeyError as error:
            print(f"safeland sim: {error}", file=sys.stderr)
            return 2
        except (OSError, RuntimeError) as error:  # a UDP port or the Zenoh endpoint already in use: a bad input
            print(f"safeland sim: cannot open the endpoints: {error}", file=sys.stderr)
            return 2
        for v in server.vehicles:
            print(f"UAV sysid {v.sysid}: sending to {', '.join(f'{h}:{p}' for h, p in v.destinations)} "
                  f"from {v.address[0]}:{v.address[1]}", flush=True)
        for r in server.rovers:
            print(f"UGV rover sysid {r.sysid}: sending to {', '.join(f'{h}:{p}' for h, p in r.destinations)}", flush=True)
        if server.mocap is not None:
            print("motion capture on zenoh: " + ", ".join(f"safeland/@v1/mocap/{b}/pose" for b in server.mocap.bodies),
                  flush=True)
        if server.zenoh is not None:
            print(f"UGV state on zenoh {list(config.zenoh.listen)} -> {list(config.zenoh.connect)}: "
                  + ", ".join(f"safeland/@v1/ugv/{g.id}/state" for g in config.ugvs), flush=True)
        print(f"ready: t={server.t:.2f} s, speed {args.speed:g}", flush=True)
        server.run(args.duration, should_stop=lambda: stop["signal"] is not None)
        for sysid, stats in server.link_stats().items():
            log.info("UAV sysid %d link: %s", sysid, stats)
            if server.signing is not None:
                print(f"UAV sysid {sysid}: dropped {stats['rx_bad_signature']} unsigned or wrongly signed frames",
                      flush=True)
        print(f"stopped at t={server.t:.2f} s", flush=True)
        return 0
    finally:
        if server is not None:
            server.close()
        for s, handler in previous.items():
            signal.signal(s, handler)
        for handler in logging.getLogger().handlers:
            handler.flush()


# ---------------------------------------------------------------------- benchmark
def bench_config(n_uavs: int, physics_hz: float | None = None) -> Config:
    """A synthetic scenario: ``n_uavs`` UAVs, each on its own UGV, on a 4 m grid, UGVs driving slowly;
    physics at ``physics_hz`` (None: the config default, ``sim.physics_hz``)."""
    side = max(1, math.ceil(math.sqrt(n_uavs)))
    ugvs = [{"id": k + 1, "start": [4.0 * (k % side), 4.0 * (k // side), 0.1],
             "motion": {"kind": "constant", "velocity": [0.1, 0.0, 0.0]}} for k in range(n_uavs)]
    uavs = [{"id": k + 1, "target_ugv": k + 1, "start_on_ugv": k + 1} for k in range(n_uavs)]
    sim = {} if physics_hz is None else {"physics_hz": physics_hz}
    return parse_config({"name": f"bench{n_uavs}", "sim": sim, "ugvs": ugvs, "uavs": uavs},
                        f"<bench {n_uavs}>")


def bench_sim(n_uavs_list: tuple[int, ...] = (3, 10, 50), sim_seconds: float = 10.0, port_base: int = 24540,
              physics_hz: float | None = None) -> dict:
    """Real-time factor of the MAVLink simulator at full speed with every stream on.

    For each fleet size: a :func:`bench_config` scenario (physics at ``physics_hz``, None: the
    config default) whose UAVs arm and take off at once, run as fast as possible for ``sim_seconds`` simulated seconds with all PX4 streams going
    to UDP ``port_base + i - 1`` (nobody needs to listen), timed from when the compiled physics kernel
    is ready (:meth:`World.wait_for_kernel`: its load from numba's cache is a one-off). Returns ``{"physics_hz": ...,
    "runs": {"3": {"rtf": ..., "wall_s": ..., "sim_s": ..., "physics_share": ...,
    "messages_per_wall_s": ..., "cpu_s": ..., "rtf_cpu": ...}, ...}}``; ``rtf`` is simulated
    seconds per wall second, ``rtf_cpu`` per second of this process's CPU time (what the
    simulator alone would reach on one free core: less sensitive to other load on the machine).
    """
    runs = {}
    for n in n_uavs_list:
        config = bench_config(n, physics_hz)
        physics_hz = config.sim.physics_hz
        server = SimServer(config, speed=math.inf, only="uavs", gcs_port=None, port_base=port_base)
        try:
            for v in server.vehicles:
                v.commander.takeoff(server.t)
                v.commander.arm(server.t)
            server.world.wait_for_kernel()  # a one-off load or compilation, not the simulator's speed
            started, started_cpu = time.perf_counter(), time.process_time()
            server.run(sim_seconds)
            wall, cpu = time.perf_counter() - started, time.process_time() - started_cpu
            sent = sum(v.stats.tx_frames for v in server.vehicles)
            runs[str(n)] = {"n_uavs": n, "sim_s": round(sim_seconds, 3), "wall_s": round(wall, 3),
                            "rtf": round(sim_seconds / wall, 2), "physics_share": round(server.physics_wall_s / wall, 3),
                            "messages_per_wall_s": round(sent / wall), "cpu_s": round(cpu, 3),
                            "rtf_cpu": round(sim_seconds / cpu, 2)}
            log.info("bench sim %d UAVs: %s", n, runs[str(n)])
        finally:
            server.close()
    return {"physics_hz": physics_hz, "tick_s": TICK_S, "runs": runs}
