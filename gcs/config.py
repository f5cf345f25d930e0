"""One configuration schema for every ``safeland`` command.

A config is a YAML file validated with pydantic. Every model forbids unknown keys, every
number must be finite, and the cross-checks (a UAV's target UGV exists, no two UAVs share a
pad, UAV ids are unique) run before anything starts. :func:`load_config` raises
:class:`ConfigError` naming the file and the field; the CLI turns it into exit status 2.

Frames and units: positions and velocities are world ENU (x east, y north, z up) in metres
and metres per second around the geodetic ``origin``; times are seconds of simulated time
with ``t = 0`` at controller switch-on.
"""
from __future__ import annotations

import math
import re
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal, Union

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

Vec3 = tuple[float, float, float]
PositiveFloat = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]
FiniteVec3 = tuple[Finite, Finite, Finite]


class ConfigError(Exception):
    """A config that cannot be used: names the file and the field."""


class Strict(BaseModel):
    """Base model: unknown keys are errors, NaN and inf are rejected."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


class Origin(Strict):
    """Geodetic mission origin of the world ENU frame (WGS-84 degrees, metres AMSL)."""

    lat_deg: Annotated[float, Field(ge=-90.0, le=90.0)] = 47.397742
    lon_deg: Annotated[float, Field(ge=-180.0, le=180.0)] = 8.545594
    alt_m: Finite = 488.0


RECOVERY_BOX_FACTOR = 2.0
"""``recovery_speed_mps`` is at most ``sigma_mps`` over this: a UAV climbing back to its landing boundary is asked
for at most ``sigma_mps / 2`` beyond its own climb (``gcs.control.rows``)."""


class BarrierConfig(Strict):
    """Parameters of the landing and collision barriers (``eq:lcbf``, ``eq:scbf``).

    ``order: 1`` is the paper's law (``h' >= -rho h``); ``order: 2`` imposes every barrier at
    relative degree two on the velocity-loop model ``v' = (u - v)/tau``:
    ``h'' + (k1 + k2) h' + k1 k2 h >= 0``. ``tau_fast_ratio`` (order 2, in ``(0, 1]``): the
    vehicles' true lag may be as short as this fraction of their ``tau_s`` (a fast rise before
    a slow creep, as PX4's velocity loop has); every row then holds for any lag in that range
    (``gcs.control.rows``). 1 trusts ``tau_s`` exactly.

    ``landing_shape`` is the landing boundary ``e_z = f(d)`` over each UAV's pad
    (``gcs.control.barriers``): ``bowl`` rises from zero on the pad's axis to ``clearance_m`` (m
    above the pad) at ``cone_radius_m`` (m from the axis) and stays there beyond, so a UAV transits
    at least that high and descends only over its pad; ``paper`` is the paper's
    ``alpha beta d exp(-alpha d)`` (``alpha`` in 1/m, ``beta`` in m), which falls back to zero far
    from the pad. ``recovery_speed_mps``: how fast (m/s, relative to the pad) a UAV below its
    boundary, as one that starts on another UGV or on the ground, is asked to climb back to it;
    at most ``sigma_mps / 2`` so that the climb fits the box.
    """

    order: Literal[1, 2] = 2
    landing_shape: Literal["paper", "bowl"] = "bowl"
    clearance_m: PositiveFloat = 1.0
    cone_radius_m: PositiveFloat = 1.5
    recovery_speed_mps: PositiveFloat = 1.0
    alpha: PositiveFloat = 2.0
    beta: PositiveFloat = 1.0
    rho_l: PositiveFloat = 10.0
    rho_s: PositiveFloat = 10.0
    k1: PositiveFloat = 3.0
    k2: PositiveFloat = 3.0
    tau_fast_ratio: Annotated[float, Field(gt=0.0, le=1.0)] = 1.0
    axis_epsilon_m: PositiveFloat = 1e-3
    radius_margin_m: NonNegFloat = 0.0


class TouchdownConfig(Strict):
    """The touchdown zone: where the landing row is dropped and the UAV descends onto its pad.

    A UAV is in the zone when it is closer than ``radius_m`` to its pad's vertical axis, lower
    than ``height_m`` above the pad and slower than ``max_relative_speed_mps`` relative to it.
    In the zone the nominal vertical command relative to the pad is at most
    ``-descent_speed_mps``; the default is PX4's MPC_LAND_SPEED, since PX4's land detector sees a
    landing only under a commanded descent of at least 0.9 MPC_LAND_SPEED. ``height_m`` is at
    least ``descent_speed_mps / kp`` by default, so that over the pad the command descends at
    ``descent_speed_mps`` or faster at every estimated height: a vehicle resting on its pad while
    its estimate reads it 0.2-0.3 m higher still pushes down hard enough for PX4 to see it land;
    ``radius_m`` likewise covers a vehicle that set down off-centre on a 0.3 m pad. A UAV in the zone stays in it while closer than ``exit_radius_m`` to
    the axis and lower than ``exit_height_m`` (hysteresis).
    """

    radius_m: PositiveFloat = 0.2
    height_m: PositiveFloat = 0.35
    max_relative_speed_mps: PositiveFloat = 0.25
    descent_speed_mps: PositiveFloat = 0.7
    exit_radius_m: PositiveFloat = 0.3
    exit_height_m: PositiveFloat = 0.5

    @model_validator(mode="after")
    def _exit_outside_entry(self) -> "TouchdownConfig":
        if self.exit_radius_m < self.radius_m or self.exit_height_m < self.height_m:
            raise ValueError("exit_radius_m and exit_height_m must be at least radius_m and height_m")
        return self


class VehicleClassConfig(Strict):
    """The vehicles the law is kept safe for (order 2; ``docs/lag-class.md``).

    ``tau_max_s`` (s): every UAV's velocity loop is a first-order lag ``v' = (u - v) / tau``, the same
    ``tau`` on every axis and for every UAV, anywhere in ``[0, tau_max_s]`` (0: a kinematic vehicle).
    When set, the order-2 rows are built for ``tau_max_s`` and each is also held to the order-1 row on
    the command (``gcs.control.rows``); the UAVs' ``tau_s`` and ``barrier.tau_fast_ratio`` are then not
    used by the law. ``None``: the law models each UAV's ``tau_s`` (with ``tau_fast_ratio``). Dead time
    is not part of the class (``docs/lag-class.md``).
    """

    tau_max_s: PositiveFloat | None = None


class ControlConfig(Strict):
    """The supervisor's law: nominal tracking, safety filter, rate.

    ``nominal_turn_deg``: the tracking command ``kp (p_target - p)`` is turned clockwise (seen from
    above) by this angle in its horizontal plane, so that UAVs meeting head-on pass each other
    (``gcs.control.nominal``); 0 is the paper's command. ``climb_band_m`` (m): a UAV more than this
    below its landing boundary gets no horizontal tracking command (it climbs first, as the rows ask),
    and the full one from the boundary up, linearly in between; 0 is the paper's command.
    """

    rate_hz: PositiveFloat = 50.0
    kp: PositiveFloat = 2.0
    nominal_turn_deg: Annotated[float, Field(ge=0.0, le=45.0, allow_inf_nan=False)] = 15.0
    climb_band_m: NonNegFloat = 0.05
    sigma_mps: PositiveFloat = 2.0
    solver: Literal["daqp", "osqp"] = "daqp"
    pruning: bool = True
    barrier: BarrierConfig = BarrierConfig()
    touchdown: TouchdownConfig = TouchdownConfig()
    vehicle_class: VehicleClassConfig = VehicleClassConfig()

    @model_validator(mode="after")
    def _vehicle_class_on_the_lag_aware_law(self) -> "ControlConfig":
        if self.vehicle_class.tau_max_s is not None and (self.barrier.order != 2 or self.barrier.tau_fast_ratio != 1.0):
            raise ValueError("vehicle_class.tau_max_s needs barrier.order 2 and barrier.tau_fast_ratio 1 "
                             "(the class covers every lag in [0, tau_max_s])")
        return self

    @model_validator(mode="after")
    def _recovery_inside_the_box(self) -> "ControlConfig":
        if self.barrier.recovery_speed_mps * RECOVERY_BOX_FACTOR > self.sigma_mps:
            raise ValueError(f"barrier.recovery_speed_mps must be at most sigma_mps / {RECOVERY_BOX_FACTOR:g} "
                             f"({self.sigma_mps / RECOVERY_BOX_FACTOR:g} m/s), so that the climb back to the "
                             "landing boundary fits the box")
        return self


class ConstantMotion(Strict):
    """UGV moving at a constant world ENU velocity (m/s)."""

    kind: Literal["constant"] = "constant"
    velocity: FiniteVec3 = (0.0, 0.0, 0.0)


class SinusoidMotion(Strict):
    """Per-axis velocity ``v = c + a cos(w t + phi)`` (m/s, rad/s, rad; t simulated time)."""

    kind: Literal["sinusoid"] = "sinusoid"
    c: FiniteVec3 = (0.0, 0.0, 0.0)
    a: FiniteVec3 = (0.0, 0.0, 0.0)
    w: FiniteVec3 = (0.0, 0.0, 0.0)
    phi: FiniteVec3 = (0.0, 0.0, 0.0)


class WaypointMotion(Strict):
    """UGV driving through ``points`` (world ENU, m) in order at ``speed_mps``; ``loop`` repeats."""

    kind: Literal["waypoints"] = "waypoints"
    points: list[FiniteVec3] = Field(min_length=1)
    speed_mps: PositiveFloat = 0.5
    loop: bool = False


Motion = Annotated[Union[ConstantMotion, SinusoidMotion, WaypointMotion], Field(discriminator="kind")]


class MavlinkEndpoint(Strict):
    """How the supervisor reaches one vehicle, and how the simulator serves it.

    ``url`` is a pymavlink connection string for the supervisor (default: PX4 SITL's
    ``udpin:0.0.0.0:14540+i-1``); ``sim_port`` is the UDP port the simulated vehicle sends to.
    ``local_origin_enu``: where this vehicle's LOCAL_POSITION_NED origin lies in the world ENU
    frame (m); when set, the supervisor uses LOCAL_POSITION_NED for position and velocity,
    otherwise GLOBAL_POSITION_INT through the mission origin.
    """

    system_id: Annotated[int, Field(ge=1, le=255)] | None = None
    url: str | None = None
    sim_port: Annotated[int, Field(ge=1, le=65535)] | None = None
    local_origin_enu: FiniteVec3 | None = None

    @field_validator("url")
    @classmethod
    def _connection_string(cls, url: str | None) -> str | None:
        if url is None or _SERIAL_DEVICE.match(url):
            return url
        match = _NETWORK_URL.match(url)
        if match is None or not 1 <= int(match.group(2)) <= 65535:
            raise ValueError(f"{url!r} is not a connection string: expected udpin:HOST:PORT, udpout:HOST:PORT, "
                             "udp:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT (PORT 1-65535) or a serial device "
                             "such as /dev/ttyACM0")
        return url


_NETWORK_URL = re.compile(r"^(udpin|udpout|udp|udpbcast|tcpin|tcp):[^:\s]*:(\d{1,5})$")
_SERIAL_DEVICE = re.compile(r"^(/dev/\S+|COM\d+)$")
"""pymavlink connection strings the links open (``mavutil.mavlink_connection``)."""


class UgvConfig(Strict):
    """One ground vehicle with a landing pad on top.

    ``start`` is the pad-centre position (world ENU, m) at ``sim.start_time_s``; its z is the
    pad's top surface, the landing spot ``p_d``.
    """

    id: Annotated[int, Field(ge=1)]
    start: FiniteVec3
    pad_radius_m: PositiveFloat = 0.3
    max_speed_mps: PositiveFloat = 1.5
    motion: Motion = ConstantMotion()
    mavlink: MavlinkEndpoint = MavlinkEndpoint()


#: a motion-capture body name: one Zenoh key chunk, no wildcards or separators
MOCAP_BODY_PATTERN = r"^[A-Za-z0-9_-]{1,64}$"


class UavConfig(Strict):
    """One UAV: where it starts, which UGV it must land on, its safety radius and lag.

    ``start_on_ugv`` puts it on that UGV's pad at ``sim.start_time_s``; otherwise ``start``
    (world ENU, m) is used. ``tau_s`` is the velocity-loop time constant of the lag-aware law
    (s): one number, or ``[horizontal, vertical]`` (identify it with ``safeland identify``).
    ``positioning`` is how the vehicle knows where it is: ``gps`` (PX4's EKF2 on GPS and the
    barometer, errors of tens of centimetres; the supervisor reads GLOBAL_POSITION_INT) or
    ``external_vision`` (motion capture relayed to PX4 as ODOMETRY, centimetres; the supervisor
    reads LOCAL_POSITION_NED, which is then in the motion-capture frame, the world frame; see
    docs/positioning.md). ``mocap_body`` is the UAV's rigid-body name on the motion-capture key
    space (default ``uav<id>``).
    """

    id: Annotated[int, Field(ge=1)]
    target_ugv: Annotated[int, Field(ge=1)]
    start_on_ugv: Annotated[int, Field(ge=1)] | None = None
    start: FiniteVec3 | None = None
    radius_m: PositiveFloat = 0.25
    tau_s: PositiveFloat | tuple[PositiveFloat, PositiveFloat] = 0.5
    positioning: Literal["gps", "external_vision"] = "gps"
    mocap_body: Annotated[str, Field(pattern=MOCAP_BODY_PATTERN)] | None = None
    mavlink: MavlinkEndpoint = MavlinkEndpoint()

    @model_validator(mode="after")
    def _one_start(self) -> "UavConfig":
        if (self.start is None) == (self.start_on_ugv is None):
            raise ValueError("give exactly one of 'start' or 'start_on_ugv'")
        if self.positioning == "external_vision" and self.mavlink.local_origin_enu is not None:
            raise _FieldError("mavlink.local_origin_enu", "an external_vision UAV's local frame is the "
                              "motion-capture frame, the world frame: leave local_origin_enu out")
        return self

    @property
    def body(self) -> str:
        """Its rigid-body name on the motion-capture key space (``mocap_body``, else ``uav<id>``)."""
        return self.mocap_body or f"uav{self.id}"


PositiveVec3 = tuple[PositiveFloat, PositiveFloat, PositiveFloat]


class AttitudeGainsConfig(Strict):
    """Geometric attitude controller gains per body axis x, y, z (``M = -k_r e_R - k_w e_W``).

    ``k_r`` in N m/rad, ``k_w`` in N m s/rad. The default puts roll and pitch at a critically
    damped 20 rad/s on the Pelican's inertia (0.01 kg m^2), the attitude bandwidth of a PX4
    multicopter. The paper's ``K1 = K2 = 0.5 I`` puts an attitude pole near 1 rad/s, and
    RotorS's Pelican gains (1, 1, 0.035 / 0.22, 0.22, 0.01) one near 6 rad/s: with either, the
    attitude lag makes the UAVs orbit their pads on the landing boundary (see docs/law.md).
    """

    k_r: PositiveVec3 = (4.0, 4.0, 0.2)
    k_w: PositiveVec3 = (0.4, 0.4, 0.08)


Window = tuple[Finite, Finite]


class LinkFaultsConfig(Strict):
    """Faults of one simulator link (simulated seconds, metres); see ``sim_bridge.faults``."""

    loss: Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)] = 0.0
    latency_s: NonNegFloat = 0.0
    jitter_s: NonNegFloat = 0.0
    blackouts: list[Window] = []
    noise_m: NonNegFloat = 0.0
    pauses: list[Window] = []

    @field_validator("blackouts", "pauses")
    @classmethod
    def _ordered(cls, windows: list[Window]) -> list[Window]:
        for a, b in windows:
            if not a < b:
                raise ValueError(f"window {a}-{b}: the start must come before the end")
        return windows


class FaultsConfig(LinkFaultsConfig):
    """Defaults for every simulator link; ``links`` overrides by kind (``uav``, ``ugv``) or vehicle
    (``uav2``); ``ugv_pauses`` pauses a UGV's Zenoh publication (stale state); ``seed`` makes
    runs repeatable. ``safeland sim --faults SPEC`` applies on top."""

    links: dict[Annotated[str, Field(pattern=r"^(uav|ugv)\d*$")], LinkFaultsConfig] = {}
    ugv_pauses: dict[int, list[Window]] = {}
    seed: int = 0


class ErrorProcess(Strict):
    """One axis of an estimate error: a second-order Gauss-Markov process, white noise through
    ``e'' + 2 damping e' / tau_s + e / tau_s^2``, scaled to the stationary standard deviation
    ``sigma`` (m, or m/s for a velocity error); ``tau_s`` (s) is the inverse of its natural
    frequency. Smooth, as EKF2's errors are (its autocorrelation is 0.5 about ``1.5 tau_s`` on).
    """

    sigma: NonNegFloat
    tau_s: PositiveFloat
    damping: Annotated[float, Field(gt=0.0, le=1.0, allow_inf_nan=False)] = 0.7


class PositioningErrors(Strict):
    """The estimate errors of one kind of positioning, world ENU (m, m/s, s).

    Position error per axis: ``east``, ``north``, ``up`` plus the slow ``up_bias`` (the
    barometer's drift, which EKF2 follows), less the lag (``lag_s`` horizontally, ``up_lag_s``
    vertically) times the true velocity. The velocity error is the rate of change of the
    position error (lag aside), as in EKF2, whose position integrates its velocity between
    fixes: a controller that holds its estimated position still holds it. While the vehicle
    rests on a surface the random parts shrink to ``rest_factor`` of their size (EKF2 at rest),
    with time constant 2 s.

    The take-off drift (``drift_*``; GPS positioning only): from the start of PX4's take-off
    ramp with the vehicle on a surface, EKF2 ignores the barometer's negative innovations (ground effect)
    and its altitude climbs at ``drift_mps`` (mean; ``drift_spread_mps`` between take-offs),
    reached with time constant ``drift_tau_s``, for as long as the vehicle stays lower than
    ``release_height_m`` above the surface,
    at most ``drift_window_s`` after the ramp's start (EKF2's ground-effect timeout);
    then the barometer pulls it back with time constant ``restore_tau_s``. A vehicle higher than
    ``release_height_m`` above the surface below has the range finder's height: the drift then
    decays with ``release_tau_s``. ``reported_eph_m`` / ``reported_epv_m`` are what PX4 reports
    as its accuracy (ESTIMATOR_STATUS, ODOMETRY covariance), ``reported_epv_rest_m`` the
    vertical one while disarmed: PX4 under-reports its altitude error.
    """

    east: ErrorProcess
    north: ErrorProcess
    up: ErrorProcess
    up_bias: ErrorProcess
    lag_s: NonNegFloat = 0.0
    up_lag_s: NonNegFloat = 0.0
    rest_factor: Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)] = 1.0
    drift_mps: NonNegFloat = 0.0
    drift_spread_mps: NonNegFloat = 0.0
    drift_tau_s: PositiveFloat = 1.0
    drift_window_s: NonNegFloat = 0.0
    restore_tau_s: PositiveFloat = 7.0
    release_height_m: NonNegFloat = 0.3
    release_tau_s: PositiveFloat = 0.3
    reported_eph_m: PositiveFloat = 0.29
    reported_epv_m: PositiveFloat = 0.034
    reported_epv_rest_m: PositiveFloat = 0.07


#: fitted to genuine PX4 v1.17 SIH (docs/simulator.md)
GPS_ERRORS = PositioningErrors(
    east=ErrorProcess(sigma=0.17, tau_s=1.9), north=ErrorProcess(sigma=0.115, tau_s=2.2),
    up=ErrorProcess(sigma=0.15, tau_s=2.6), up_bias=ErrorProcess(sigma=0.17, tau_s=60.0, damping=1.0),
    lag_s=0.17, up_lag_s=0.2, rest_factor=0.3,
    drift_mps=0.2, drift_spread_mps=0.05, drift_tau_s=1.0, drift_window_s=10.0, restore_tau_s=7.0,
    release_height_m=0.3, release_tau_s=0.3, reported_eph_m=0.29, reported_epv_m=0.034, reported_epv_rest_m=0.07)
#: the README's motion-capture figures (2-8 cm); PX4's reported accuracy under vision is not measured
EXTERNAL_VISION_ERRORS = PositioningErrors(
    east=ErrorProcess(sigma=0.02, tau_s=1.0), north=ErrorProcess(sigma=0.02, tau_s=1.0),
    up=ErrorProcess(sigma=0.035, tau_s=1.0), up_bias=ErrorProcess(sigma=0.0, tau_s=60.0, damping=1.0),
    reported_eph_m=0.03, reported_epv_m=0.035, reported_epv_rest_m=0.035)


class EstimatorConfig(Strict):
    """The simulator's model of PX4's estimate (EKF2): every position and velocity a simulated
    vehicle reports (GLOBAL_POSITION_INT, LOCAL_POSITION_NED, ODOMETRY, ALTITUDE, VFR_HUD, ...)
    and flies on is the truth plus these errors, per ``uavs[k].positioning``: ``gps`` (fitted to
    genuine PX4 on GPS and barometer: tens of centimetres, see docs/simulator.md) or
    ``external_vision`` (motion capture: centimetres). ``enabled: false`` reports the truth (the
    paper's assumption). ``seed`` makes the errors repeatable.
    """

    enabled: bool = True
    seed: int = 0
    gps: PositioningErrors = GPS_ERRORS
    external_vision: PositioningErrors = EXTERNAL_VISION_ERRORS


class SimConfig(Strict):
    """The bundled simulator and the offline harness.

    ``physics_hz`` is the rigid-body step rate, Hz (the flight-stack controllers run on the same
    grid, at most every step, at most 250 Hz). The default 200 Hz is what PX4's own SIH
    integrates at (200-250 Hz), and its 5 ms step divides the MAVLink simulator's 10 ms tick
    (which that simulator requires: its 100 Hz streams are sent on the tick grid); with the rotor forces taken at their
    mean over each step it follows a velocity step within about 1 % of a 4 kHz step (the
    earlier 500 Hz did as well without that averaging) in 2 steps per 10 ms instead of 5.
    """

    dynamics: Literal["kinematic", "quadrotor"] = "quadrotor"
    velocity_loop: Literal["paper", "px4"] = "paper"
    kv: PositiveFloat = 2.0
    attitude: AttitudeGainsConfig = AttitudeGainsConfig()
    physics_hz: Annotated[float, Field(ge=100.0, allow_inf_nan=False)] = 200.0
    start_time_s: Annotated[float, Field(le=0.0, allow_inf_nan=False)] = 0.0
    duration_s: PositiveFloat = 20.0
    command_latency_s: NonNegFloat = 0.0
    faults: FaultsConfig = FaultsConfig()
    estimator: EstimatorConfig = EstimatorConfig()
    gcs_port: Annotated[int, Field(ge=1, le=65535)] | None = 14550


class ZenohAuthConfig(Strict):
    """Zenoh user/password authentication (``transport/auth/usrpwd``).

    Every SafeLand session presents ``user`` with the password stored in ``password_file`` and
    accepts peers listed in ``dictionary_file`` (lines ``user:password``); a session without
    valid credentials cannot connect, so it can neither read nor inject UGV states.
    """

    user: str = Field(min_length=1)
    password_file: str
    dictionary_file: str


class ZenohAccessConfig(Strict):
    """Access control for the UGV key space, enforced by the Zenoh router (``safeland router``).

    Zenoh's user/password authentication is checked by the side that accepts a connection, so
    access rules that name users belong on the router every session connects to (zenohd in
    production). There, only peers authenticated (``zenoh.auth``) as one of ``ugv_publishers``
    may put, delete or hold liveliness tokens under ``safeland/@v1/ugv/**``; every other user of
    the dictionary is refused those messages, everything else is allowed.
    """

    ugv_publishers: list[Annotated[str, Field(min_length=1)]] = Field(min_length=1)


class ZenohConfig(Strict):
    """Zenoh session settings: peer mode, no multicast, explicit endpoints.

    ``mode: peer`` (default): the UGV side listens on ``listen`` and the supervisor connects
    there; both also connect to ``connect``. ``mode: client``: every session is a client of the
    router(s) at ``connect`` (zenohd, or ``safeland router``) and nobody listens; Zenoh routers
    route between clients, not between peers. ``lease_ms`` bounds how long a silent peer goes
    unnoticed.
    ``auth`` (optional) requires user/password authentication of every peer; ``access``
    (optional, needs ``auth`` and a ``connect`` endpoint for the router) restricts who may publish
    UGV states (enforced by ``safeland router``).
    """

    mode: Literal["peer", "client"] = "peer"
    listen: list[str] = ["tcp/127.0.0.1:7447"]
    connect: list[str] = []
    lease_ms: Annotated[int, Field(ge=100)] = 1000
    publish_hz: Annotated[float, Field(ge=1.0, allow_inf_nan=False)] = 20.0
    auth: ZenohAuthConfig | None = None
    access: ZenohAccessConfig | None = None

    @model_validator(mode="after")
    def _cross_checks(self) -> "ZenohConfig":
        if self.access is not None and self.auth is None:
            raise _FieldError("access", "access control matches authenticated users: set zenoh.auth too")
        if self.mode == "client" and not self.connect:
            raise _FieldError("connect", "a client needs a router to connect to")
        if self.access is not None and not self.connect:
            raise _FieldError("access", "access control is enforced by a router: set zenoh.connect to its endpoint")
        return self


class SigningConfig(Strict):
    """MAVLink 2 signing: ``key_file`` holds the 32-byte secret (raw or 64 hex characters)."""

    key_file: str | None = None


class MavlinkConfig(Strict):
    """Settings shared by every MAVLink link of SafeLand: ``system_id`` is the supervisor's own
    MAVLink system id (component 190, MAV_COMP_ID_MISSIONPLANNER); QGroundControl is 255, so the
    default 245 lets both talk to the same vehicles."""

    system_id: Annotated[int, Field(ge=1, le=255)] = 245
    signing: SigningConfig = SigningConfig()


class PositionUncertaintyConfig(Strict):
    """How far a UAV may truly be from where its estimate puts it (m); its collision radius grows
    by this, so that the true separation keeps ``2r`` (``gcs.supervisor.uncertainty``).

    Horizontally ``max(scale * pos_horiz_accuracy, floor[0])``, vertically
    ``max(scale * pos_vert_accuracy, floor[1])`` from PX4's ESTIMATOR_STATUS, combined as the
    length of the two. The floors are per positioning mode: PX4 reports its accuracy as about
    the median error and under-reports the vertical one, so the floors are the largest errors
    measured on genuine PX4 (docs/px4.md): under GPS 0.7 m horizontally and 1.1 m vertically (the
    altitude of a vehicle resting on the ground or taking off). A UAV whose uncertainty is above
    ``max_m`` at pre-flight is refused.
    """

    scale: PositiveFloat = 2.5
    gps_floor_m: tuple[NonNegFloat, NonNegFloat] = (0.7, 1.1)
    external_vision_floor_m: tuple[NonNegFloat, NonNegFloat] = (0.06, 0.08)
    max_m: PositiveFloat = 1.5


class SupervisorConfig(Strict):
    """The live supervisor (``safeland supervise`` / ``demo``): links, timeouts, failsafes.

    ``link``: ``pymavlink`` (default) or ``mavsdk``. ``ugv_source``: ``zenoh`` (default) or
    ``mavlink`` (the UGVs' GLOBAL_POSITION_INT). Data older than ``telemetry_timeout_s`` (UAVs)
    or ``ugv_timeout_s`` (UGVs) is stale. ``hold_height_m``: height above a stale pad's last
    known position at which its UAV waits. ``approach_height_m``: the nominal command tracks a
    point this high above its pad until the UAV is in its touchdown zone, so that the UAV comes
    over the pad first and then descends vertically (0, the default, tracks the pad itself as the
    paper does; with GPS positioning, whose altitude may be 0.8 m off, a UAV following the
    landing boundary down would meet the ground before it reaches the pad's axis: set it, with
    ``control.touchdown.height_m`` above it, see docs/px4.md). Commands wait ``command_timeout_s`` for their
    COMMAND_ACK and are sent at most ``command_attempts`` times. ``speed`` runs the supervisor's
    clock that many times faster than the wall clock (to pair with ``safeland sim --speed``).

    Pre-flight: each vehicle's parameters that decide what PX4 does without the supervisor are
    read (and ``px4_params`` set first: PX4 keeps them; by default the offboard-loss action Hold,
    COM_OBL_RC_ACT = 5, which keeps a vehicle whose link is lost where it was; ``{}`` leaves the
    vehicle's parameters alone), and the supervisor waits at most ``preflight_timeout_s``
    for PX4's pre-arm checks to pass and its position estimate to be good enough
    (``uncertainty.max_m``); a vehicle that fails is refused with PX4's reason. An offboard-loss
    timeout (COM_OF_LOSS_T) above ``max_offboard_loss_s`` is refused: the vehicle would fly on
    with its last command that long.

    Take-off: a climb at ``takeoff_speed_mps`` (PX4 leaves the ground reliably from about
    1 m/s) until PX4's land detector says IN_AIR and the UAV has climbed ``takeoff_height_m``;
    a UAV not airborne ``takeoff_timeout_s`` after arming is reported and kept out of the law.
    Touchdown is PX4's land detector's ON_GROUND over the pad (within its radius plus the
    UAV's horizontal uncertainty), then PX4's own disarm (or the supervisor's). A UAV not down
    ``landing_timeout_s`` after the law took it over is held (AUTO.LOITER) and reported failed.

    ``latency_margin``: grow each UAV's collision radius by the distance it covers at its
    measured speed during one measured link round trip (the dead time the law does not model;
    see :mod:`gcs.supervisor.loop`), at most ``latency_margin_max_m``.
    """

    link: Literal["pymavlink", "mavsdk"] = "pymavlink"
    ugv_source: Literal["zenoh", "mavlink"] = "zenoh"
    telemetry_timeout_s: PositiveFloat = 0.5
    ugv_timeout_s: PositiveFloat = 0.5
    hold_height_m: PositiveFloat = 1.5
    approach_height_m: NonNegFloat = 0.0
    preflight_timeout_s: PositiveFloat = 30.0
    px4_params: dict[Annotated[str, Field(pattern=r"^[A-Z0-9_]{1,16}$")], Finite] = {"COM_OBL_RC_ACT": 5.0}
    max_offboard_loss_s: PositiveFloat = 2.0
    stream_before_offboard_s: NonNegFloat = 1.0
    command_timeout_s: PositiveFloat = 1.0
    command_attempts: Annotated[int, Field(ge=1, le=10)] = 3
    resume_hold_s: NonNegFloat = 1.0
    takeoff_height_m: PositiveFloat = 1.0
    takeoff_speed_mps: Annotated[float, Field(gt=0.3, allow_inf_nan=False)] = 1.0
    takeoff_timeout_s: PositiveFloat = 15.0
    start_timeout_s: PositiveFloat = 60.0
    landing_timeout_s: PositiveFloat = 45.0
    speed: PositiveFloat = 1.0
    latency_margin: bool = True
    latency_margin_max_m: NonNegFloat = 0.2
    uncertainty: PositionUncertaintyConfig = PositionUncertaintyConfig()


class MocapConfig(Strict):
    """Motion capture for ``external_vision`` UAVs (``gcs.mocap`` defines the key space).

    The supervisor subscribes to every such UAV's body and relays its newest pose to the vehicle
    as ODOMETRY at most ``relay_hz`` times a second, each pose once; a pose that arrived more
    than ``timeout_s`` ago (supervisor clock, s) is stale and never relayed. Its Zenoh session
    is the supervisor's (``zenoh``) and also connects to ``connect``: the endpoints where
    motion-capture bridges listen in peer mode (in client mode they reach it through the
    router). ``publish_hz``: the rate of the simulator's motion capture (its own truth).
    """

    timeout_s: PositiveFloat = 0.1
    relay_hz: Annotated[float, Field(ge=1.0, le=500.0, allow_inf_nan=False)] = 50.0
    publish_hz: Annotated[float, Field(ge=1.0, le=500.0, allow_inf_nan=False)] = 50.0
    connect: list[str] = []


ZenohRole = Literal["ugv", "supervisor", "router"]


def zenoh_session_settings(cfg: ZenohConfig, role: ZenohRole, with_secrets: bool = True) -> dict[str, object]:
    """The Zenoh settings of one SafeLand session, as ``{json5 path: value}``.

    No multicast or gossip scouting. In peer mode the UGV side (the simulator, or real UGVs)
    listens on ``cfg.listen`` and the supervisor connects to those endpoints; both also connect
    to ``cfg.connect``. In client mode both only connect to ``cfg.connect``. The ``router`` role
    (``safeland router``) listens on ``cfg.connect``, in router mode, and enforces ``cfg.access``.
    Shared by every Zenoh session of SafeLand so all sides agree on scouting, lease and
    authentication.
    ``with_secrets=False`` leaves out the user and password (what may be printed).
    """
    client = cfg.mode == "client" and role != "router"
    listen = {"ugv": [] if client else list(cfg.listen), "supervisor": [], "router": list(cfg.connect)}[role]
    connect = {"ugv": list(cfg.connect), "router": [],
               "supervisor": list(cfg.connect) if client else list(cfg.listen) + list(cfg.connect)}[role]
    settings: dict[str, object] = {
        "mode": "router" if role == "router" else cfg.mode,
        "listen/endpoints": listen,
        "connect/endpoints": connect,
        "scouting/multicast/enabled": False,
        "scouting/gossip/enabled": False,
        "transport/link/tx/lease": int(cfg.lease_ms),
    }
    if cfg.auth is not None:
        settings["transport/auth/usrpwd/dictionary_file"] = cfg.auth.dictionary_file
        if with_secrets:
            try:
                password = Path(cfg.auth.password_file).read_text().strip()
            except OSError as error:
                raise ConfigError(f"zenoh.auth.password_file: cannot read {cfg.auth.password_file}: "
                                  f"{error.strerror}") from None
            settings["transport/auth/usrpwd/user"] = cfg.auth.user
            settings["transport/auth/usrpwd/password"] = password
    if cfg.access is not None and role == "router":
        settings["access_control"] = router_access_control(cfg)
    return settings


def zenoh_session_config(cfg: ZenohConfig, role: ZenohRole):
    """A ``zenoh.Config`` holding :func:`zenoh_session_settings`."""
    import json

    import zenoh

    conf = zenoh.Config()
    for path, value in zenoh_session_settings(cfg, role).items():
        conf.insert_json5(path, json.dumps(value))
    return conf


UGV_KEY_SPACE = "safeland/@v1/ugv/**"


def dictionary_users(cfg: ZenohConfig) -> list[str]:
    """The user names of ``zenoh.auth.dictionary_file`` (lines ``user:password``)."""
    path = cfg.auth.dictionary_file
    try:
        lines = Path(path).read_text().splitlines()
    except OSError as error:
        raise ConfigError(f"zenoh.auth.dictionary_file: cannot read {path}: {error.strerror}") from None
    return [line.split(":", 1)[0].strip() for line in lines if ":" in line]


def router_access_control(cfg: ZenohConfig) -> dict:
    """Zenoh's ``access_control`` block for the router (see :class:`ZenohAccessConfig`).

    Default allow; the users of the dictionary who are not UGV publishers are denied puts,
    deletes and liveliness tokens on the UGV key space coming into the router (they may still
    subscribe: the supervisor is one of them).
    Zenoh subjects cannot say "everyone but", hence the explicit list of the others.
    """
    others = [u for u in dictionary_users(cfg) if u not in cfg.access.ugv_publishers]
    acl = {"enabled": True, "default_permission": "allow", "rules": [], "subjects": [], "policies": []}
    if others:
        acl["rules"] = [{"id": "no-ugv-states", "permission": "deny", "flows": ["ingress"],
                         "messages": ["put", "delete", "liveliness_token"], "key_exprs": [UGV_KEY_SPACE]}]
        acl["subjects"] = [{"id": "not-ugv-publishers", "usernames": others}]
        acl["policies"] = [{"id": "ugv-key-space", "rules": ["no-ugv-states"], "subjects": ["not-ugv-publishers"]}]
    return acl


class Config(Strict):
    """A whole SafeLand scenario: vehicles, law, simulator."""

    name: str = "scenario"
    origin: Origin = Origin()
    control: ControlConfig = ControlConfig()
    sim: SimConfig = SimConfig()
    zenoh: ZenohConfig = ZenohConfig()
    supervisor: SupervisorConfig = SupervisorConfig()
    mavlink: MavlinkConfig = MavlinkConfig()
    mocap: MocapConfig = MocapConfig()
    ugvs: list[UgvConfig] = Field(min_length=1)
    uavs: list[UavConfig] = Field(min_length=1)

    @field_validator("ugvs", "uavs")
    @classmethod
    def _unique_ids(cls, vehicles: list) -> list:
        ids = [v.id for v in vehicles]
        duplicates = sorted({i for i in ids if ids.count(i) > 1})
        if duplicates:
            raise ValueError(f"duplicate id(s) {duplicates}")
        return vehicles

    @model_validator(mode="after")
    def _cross_checks(self) -> "Config":
        ugv_ids = {g.id for g in self.ugvs}
        targets: dict[int, int] = {}
        for k, uav in enumerate(self.uavs):
            if uav.target_ugv not in ugv_ids:
                raise _FieldError(f"uavs.{k}.target_ugv", f"UGV {uav.target_ugv} does not exist (UGVs: {sorted(ugv_ids)})")
            if uav.start_on_ugv is not None and uav.start_on_ugv not in ugv_ids:
                raise _FieldError(f"uavs.{k}.start_on_ugv", f"UGV {uav.start_on_ugv} does not exist")
            if uav.target_ugv in targets:
                raise _FieldError(
                    f"uavs.{k}.target_ugv",
                    f"UGV {uav.target_ugv} is already the pad of UAV {targets[uav.target_ugv]}: one UAV per pad",
                )
            targets[uav.target_ugv] = uav.id
        bodies: dict[str, int] = {}
        for k, uav in enumerate(self.uavs):
            if uav.positioning != "external_vision":
                continue
            if uav.body in bodies:
                raise _FieldError(f"uavs.{k}.mocap_body", f"body {uav.body!r} is already UAV {bodies[uav.body]}'s")
            bodies[uav.body] = uav.id
        return self

    def external_vision_uavs(self) -> list[UavConfig]:
        """The UAVs positioned by motion capture, in config order."""
        return [u for u in self.uavs if u.positioning == "external_vision"]

    def uav_index(self) -> dict[int, int]:
        """Map UAV id to its array index (config order)."""
        return {u.id: k for k, u in enumerate(self.uavs)}

    def ugv_index(self) -> dict[int, int]:
        """Map UGV id to its array index (config order)."""
        return {g.id: k for k, g in enumerate(self.ugvs)}


class _FieldError(ValueError):
    """A cross-check failure tied to a field path."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field = field


def _format_validation_error(path: str, error: ValidationError) -> str:
    lines = [f"{path}: invalid config"]
    for item in error.errors():
        location = ".".join(str(part) for part in item["loc"])
        message = item["msg"]
        context = item.get("ctx", {}).get("error")
        if isinstance(context, _FieldError):  # raised by a nested model: its field is relative to it
            location = ".".join(part for part in (location, context.field) if part)
            message = str(context).split(": ", 1)[1]
        field = location or "(top level)"
        lines.append(f"  {field}: {message}")
    return "\n".join(lines)


def parse_config(data: object, source: str = "<config>") -> Config:
    """Validate an already-parsed mapping; raise :class:`ConfigError` naming ``source``."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a mapping at the top level, got {type(data).__name__}")
    try:
        return Config.model_validate(data)
    except ValidationError as error:
        raise ConfigError(_format_validation_error(source, error)) from None


def load_config(path: str | Path, overrides: list[str] | None = None) -> Config:
    """Read and validate a YAML config; raise :class:`ConfigError` naming the file and field.

    ``overrides`` are ``path=value`` assignments (dotted path into the mapping, list items by
    index, value parsed as YAML, e.g. ``control.barrier.order=1`` or ``uavs.0.tau_s=0.25``),
    applied to the raw mapping before validation so that a bad value is reported like a bad file.
    """
    path = Path(path)
    try:
        with open(path, encoding="utf-8") as stream:  # the stream's name goes into YAML's error marks
            data = yaml.safe_load(stream)
    except OSError as error:
        raise ConfigError(f"{path}: cannot read: {error.strerror}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text file (not UTF-8)") from None
    except yaml.YAMLError as error:
        raise ConfigError(f"{path}: not valid YAML: {_yaml_problem(error)}") from None
    if isinstance(data, dict):
        for assignment in overrides or []:
            apply_override(data, assignment, str(path))
    return parse_config(data, str(path))


def _yaml_problem(error: yaml.YAMLError) -> str:
    """A YAML error as one line: where (line and column, from 1) and what."""
    mark = getattr(error, "problem_mark", None)
    problem = getattr(error, "problem", None) or str(error).splitlines()[0]
    return problem if mark is None else f"line {mark.line + 1}, column {mark.column + 1}: {problem}"


def with_overrides(config: Config, overrides: list[str], source: str = "--set") -> Config:
    """``config`` with ``path=value`` assignments applied (as :func:`load_config`), validated again."""
    if not overrides:
        return config
    data = _plain(config.model_dump(mode="json"))
    for assignment in overrides:
        apply_override(data, assignment, source)
    return parse_config(data, source)


def apply_override(data: dict, assignment: str, source: str) -> None:
    """Set one ``path=value`` in the raw config mapping ``data`` (in place)."""
    if "=" not in assignment:
        raise ConfigError(f"{source}: override {assignment!r} is not of the form path=value")
    path, text = assignment.split("=", 1)
    keys = path.strip().split(".")
    node: object = data
    for depth, key in enumerate(keys[:-1]):
        node = _child(node, key, keys[: depth + 1], source, create=True)
    last = keys[-1]
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError as error:
        raise ConfigError(f"{source}: override {assignment!r}: the value is not valid YAML: "
                          f"{_yaml_problem(error)}") from None
    if isinstance(node, list):
        node[_index(node, last, keys, source)] = value
    elif isinstance(node, dict):
        node[last] = value
    else:
        raise ConfigError(f"{source}: {path}: cannot set a field inside a {type(node).__name__}")


def _child(node: object, key: str, trail: list[str], source: str, create: bool) -> object:
    if isinstance(node, list):
        return node[_index(node, key, trail, source)]
    if isinstance(node, dict):
        if key not in node or node[key] is None:
            if not create:
                raise ConfigError(f"{source}: {'.'.join(trail)}: no such field")
            node[key] = {}
        return node[key]
    raise ConfigError(f"{source}: {'.'.join(trail)}: not a mapping or list")


def _index(node: list, key: str, trail: list[str], source: str) -> int:
    try:
        index = int(key)
    except ValueError:
        raise ConfigError(f"{source}: {'.'.join(trail)}: expected a list index") from None
    if not -len(node) <= index < len(node):
        raise ConfigError(f"{source}: {'.'.join(trail)}: index {index} out of range ({len(node)} items)")
    return index


def dump_config(config: Config) -> str:
    """The config as YAML text that :func:`load_config` reads back to an equal config."""
    return yaml.safe_dump(_plain(config.model_dump(mode="json")), sort_keys=False)


def _plain(value: object) -> object:
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError("non-finite value in config")
    return value


# ----------------------------------------------------------------------------- signing keys
# MAVLink 2 message signing: the key file holds the 32-byte secret, raw or as 64 hexadecimal
# characters. Signing timestamps (10 microsecond units since 2015-01-01) must strictly increase
# per link across restarts (mavlink.io message-signing guide), so the newest one used is kept
# beside the key in ``<key_file>.timestamp`` and a restarted process starts above it, or above
# the clock if that is later. The supervisor and the simulator both use this.

SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01T00:00:00Z


class SigningKeyError(ValueError):
    """A key file that cannot be used."""


@dataclass(frozen=True)
class SigningKey:
    """A signing secret and where its timestamp persists."""

    secret: bytes
    timestamp_file: Path

    @classmethod
    def load(cls, key_file: str | Path) -> "SigningKey":
        path = Path(key_file)
        try:
            raw = path.read_bytes()
        except OSError as error:
            raise SigningKeyError(f"{path}: cannot read the signing key: {error.strerror}") from None
        text = raw.strip()
        if len(text) == 64:
            try:
                secret = bytes.fromhex(text.decode("ascii"))
            except (UnicodeDecodeError, ValueError):
                raise SigningKeyError(f"{path}: 64 characters but not hexadecimal") from None
        elif len(raw) == 32:
            secret = raw
        else:
            raise SigningKeyError(f"{path}: a signing key is 32 bytes or 64 hexadecimal characters")
        return cls(secret=secret, timestamp_file=path.with_name(path.name + ".timestamp"))

    def initial_timestamp(self) -> int:
        """Above both the clock and the newest timestamp used before (10 us units since 2015)."""
        clock = int((time.time() - SIGNING_EPOCH_UNIX_S) * 100_000)
        try:
            stored = int(self.timestamp_file.read_text().strip())
        except (OSError, ValueError):
            stored = 0
        return max(clock, stored + 1)

    def save_timestamp(self, timestamp: int) -> None:
        """Keep the newest timestamp used, for the next start."""
        try:
            previous = int(self.timestamp_file.read_text().strip())
        except (OSError, ValueError):
            previous = 0
        self.timestamp_file.write_text(f"{max(previous, int(timestamp))}\n")
