"""The law run in the shadow of a log: where the logged commands broke a row, what SafeLand would have sent.

``safeland replay FILE.tlog --shadow CONFIG``: the config's UAVs are matched to the log's
vehicles by MAVLink system id (``uavs[k].mavlink.system_id``, else the UAV id), their UGVs' pads
are the UGVs' logged positions (system ``100 + id`` unless configured) or, for a UGV that does
not move (``motion: constant`` with zero velocity), its configured ``start``. At every control
tick (``control.rate_hz``) from the first velocity setpoint sent to a configured UAV to the last,
while every configured UAV has a logged position, the shadow builds the snapshot the law would
have seen: positions and velocities interpolated from the UAVs' GLOBAL_POSITION_INT (their own
estimates) in the config's world frame; a UAV is controlled while armed and commanded (a velocity
setpoint to it in the last :data:`COMMAND_FRESH_S`). Then, per tick:

- what SafeLand would have commanded: ``SafetyFilter.from_config(config).step(snapshot)``;
- whether the logged command met the law's rows (``SafetyFilter.row_margins``): its landing row,
  the pair rows between commanded UAVs, and the box ``|u| <= sigma``; a row is broken when its
  margin is below ``-ROW_TOLERANCE``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gcs.config import Config, ConstantMotion
from gcs.control.filter import SafetyFilter
from gcs.control.snapshot import Snapshot
from gcs.inputs import InputError
from gcs.logs.audit import LogAudit, VehicleLog

COMMAND_FRESH_S = 0.5
ROW_TOLERANCE = 1e-6
ROVER_SYSID_BASE = 100


def uav_system_ids(config: Config) -> dict[int, int]:
    """MAVLink system id per UAV id: ``uavs[k].mavlink.system_id``, else the UAV id."""
    return {u.id: u.mavlink.system_id or u.id for u in config.uavs}


def ugv_system_ids(config: Config) -> dict[int, int]:
    """MAVLink system id per UGV id: ``ugvs[k].mavlink.system_id``, else ``100 + id``."""
    return {g.id: g.mavlink.system_id or ROVER_SYSID_BASE + g.id for g in config.ugvs}


@dataclass(frozen=True)
class Shadow:
    """The shadow law over T ticks and N configured UAVs (config order).

    t : (T,) s since the log start. logged, law : (T, N, 3) the logged command (NaN where the UAV
    was not commanded) and SafeLand's, world ENU m/s. commanded : (T, N) bool. landing_broken,
    pair_broken, box_broken : (T, N) bool, the logged command broke the UAV's landing row, a
    pair row with another commanded UAV, or the box. worst_margin : (T, N) the smallest margin of
    the rows the logged command was checked against (NaN where not commanded). status : (T, N)
    the law's status names. config_name : the shadow config's ``name``.
    """

    config_name: str
    uav_ids: list[int]
    system_ids: list[int]
    t: np.ndarray
    logged: np.ndarray
    law: np.ndarray
    commanded: np.ndarray
    landing_broken: np.ndarray
    pair_broken: np.ndarray
    box_broken: np.ndarray
    worst_margin: np.ndarray
    status: np.ndarray
    pad_source: dict[int, str]

    @property
    def broken(self) -> np.ndarray:
        """(T, N) bool: the logged command broke any row."""
        return self.landing_broken | self.pair_broken | self.box_broken


def run_shadow(audit: LogAudit, config: Config) -> Shadow:
    """The shadow law of ``config`` over ``audit`` (see the module docstring).

    Raises
    ------
    InputError : a configured UAV is not in the log, has no positions, or is never sent a velocity
        setpoint; a moving UGV has no logged positions.
    """
    system_ids = uav_system_ids(config)
    vehicles = [_vehicle(audit, uav, sid) for uav, sid in system_ids.items()]
    t = _ticks(vehicles, config.control.rate_hz)
    n = len(vehicles)
    position = np.empty((t.size, n, 3))
    velocity = np.empty((t.size, n, 3))
    for k, vehicle in enumerate(vehicles):
        position[:, k], velocity[:, k] = vehicle.track.at(t)
    pad_position, pad_velocity, pad_source = _pads(audit, config, t)
    logged = np.stack([_latest_setpoints(vehicle, t) for vehicle in vehicles], axis=1)
    armed = np.stack([vehicle.state_at(t)[1] for vehicle in vehicles], axis=1)
    commanded = armed & np.isfinite(logged).all(axis=2)
    law = SafetyFilter.from_config(config)
    radius = np.array([u.radius_m for u in config.uavs])
    results = _empty_results(t.size, n)
    touchdown = np.zeros(n, dtype=bool)
    for k in range(t.size):
        snapshot = Snapshot.landing_fleet(t[k], position[k], velocity[k], pad_position[k], pad_velocity[k], radius,
                                          controlled=commanded[k], touchdown=touchdown)
        command = law.step(snapshot)
        touchdown = command.in_touchdown_zone & commanded[k]
        results["law"][k] = command.velocity
        results["status"][k] = command.status_names()
        _check(law, snapshot, np.where(commanded[k][:, None], logged[k], 0.0), commanded[k], results, k)
    return Shadow(config_name=config.name, uav_ids=list(system_ids), system_ids=list(system_ids.values()), t=t,
                  logged=logged,
                  commanded=commanded, pad_source=pad_source, **results)


def _vehicle(audit: LogAudit, uav: int, system_id: int) -> VehicleLog:
    vehicle = audit.vehicles.get(system_id)
    if vehicle is None or vehicle.track is None or vehicle.track.t.size == 0:
        raise InputError(f"{audit.path}: no positions of UAV {uav} (MAVLink system {system_id}) in the log "
                         f"(vehicles: {sorted(audit.vehicles)}); set uavs[k].mavlink.system_id in the shadow config")
    if not vehicle.velocity_setpoints:
        raise InputError(f"{audit.path}: no velocity setpoint was sent to UAV {uav} (system {system_id}): "
                         "there is no logged command to check")
    return vehicle


def _ticks(vehicles: list[VehicleLog], rate_hz: float) -> np.ndarray:
    """Control ticks from the first velocity setpoint to the last, inside every UAV's track."""
    first = min(v.velocity_setpoints[0][0] for v in vehicles)
    last = max(v.velocity_setpoints[-1][0] for v in vehicles)
    first = max(first, *(v.track.t[0] for v in vehicles))
    last = min(last, *(v.track.t[-1] for v in vehicles))
    if last <= first:
        raise InputError("the configured UAVs' tracks do not overlap while they were commanded")
    t = np.arange(first, last, 1.0 / rate_hz)
    known = np.all([np.isfinite(v.track.at(t)[0][:, 0]) for v in vehicles], axis=0)
    return t[known]


def _pads(audit: LogAudit, config: Config, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict[int, str]]:
    """Each UAV's pad position and velocity (T, N, 3) at the ticks, and where each UGV's came from."""
    ugv_sysid = ugv_system_ids(config)
    by_id = {g.id: g for g in config.ugvs}
    position = np.empty((t.size, len(config.uavs), 3))
    velocity = np.empty_like(position)
    source: dict[int, str] = {}
    for k, uav in enumerate(config.uavs):
        ugv = by_id[uav.target_ugv]
        rover = audit.vehicles.get(ugv_sysid[ugv.id])
        if rover is not None and rover.track is not None and rover.track.t.size:
            position[:, k], velocity[:, k] = rover.track.at(t)
            source[ugv.id] = f"logged (system {ugv_sysid[ugv.id]})"
        elif isinstance(ugv.motion, ConstantMotion) and not any(ugv.motion.velocity):
            position[:, k], velocity[:, k] = ugv.start, 0.0
            source[ugv.id] = "config start (a UGV that does not move)"
        else:
            raise InputError(f"UGV {ugv.id} moves ({ugv.motion.kind}) and the log holds no position of it "
                             f"(system {ugv_sysid[ugv.id]}): the shadow law needs its pad")
    return position, velocity, source


def _latest_setpoints(vehicle: VehicleLog, t: np.ndarray) -> np.ndarray:
    """(T, 3) the velocity setpoint last sent to ``vehicle`` before each tick, NaN when none in
    the last :data:`COMMAND_FRESH_S`."""
    sent = np.array(vehicle.velocity_setpoints, dtype=float)
    k = np.searchsorted(sent[:, 0], t, side="right") - 1
    latest = sent[np.clip(k, 0, None), 1:4].copy()
    stale = (k < 0) | (t - sent[np.clip(k, 0, None), 0] > COMMAND_FRESH_S)
    latest[stale] = np.nan
    return latest


def _empty_results(ticks: int, n: int) -> dict[str, np.ndarray]:
    return {"law": np.zeros((ticks, n, 3)), "status": np.empty((ticks, n), dtype=object),
            "landing_broken": np.zeros((ticks, n), dtype=bool), "pair_broken": np.zeros((ticks, n), dtype=bool),
            "box_broken": np.zeros((ticks, n), dtype=bool), "worst_margin": np.full((ticks, n), np.nan)}


def _check(law: SafetyFilter, snapshot: Snapshot, command: np.ndarray, commanded: np.ndarray,
           results: dict[str, np.ndarray], k: int) -> None:
    """Tick ``k``'s row checks of the logged ``command`` (zero where not commanded) into ``results``."""
    margins = law.row_margins(snapshot, command)
    landing = np.where(commanded, margins.landing, np.inf)
    both = commanded[margins.pair_i] & commanded[margins.pair_j]
    pair = np.full(commanded.size, np.inf)
    np.minimum.at(pair, margins.pair_i[both], margins.pair[both])
    np.minimum.at(pair, margins.pair_j[both], margins.pair[both])
    box = np.where(commanded, margins.box, np.inf)
    results["landing_broken"][k] = landing < -ROW_TOLERANCE
    results["pair_broken"][k] = pair < -ROW_TOLERANCE
    results["box_broken"][k] = box < -ROW_TOLERANCE
    worst = np.minimum(np.minimum(landing, pair), box)
    results["worst_margin"][k] = np.where(commanded, worst, np.nan)


def shadow_report(shadow: Shadow) -> dict[str, object]:
    """The ``shadow`` block of ``replay.json``: per UAV, how often and how badly the logged command
    broke a row, and how far it was from SafeLand's."""
    uavs: dict[str, object] = {}
    for k, (uav, sid) in enumerate(zip(shadow.uav_ids, shadow.system_ids)):
        on = shadow.commanded[:, k]
        broken = shadow.broken[:, k] & on
        difference = np.linalg.norm(shadow.logged[on, k] - shadow.law[on, k], axis=1)
        first = np.flatnonzero(broken)
        worst = np.nanargmin(np.where(on, shadow.worst_margin[:, k], np.nan)) if on.any() else None
        uavs[str(uav)] = {
            "system_id": sid,
            "ticks_commanded": int(on.sum()),
            "ticks_breaking_a_row": int(broken.sum()),
            "ticks_breaking": {"landing": int((shadow.landing_broken[:, k] & on).sum()),
                               "pair": int((shadow.pair_broken[:, k] & on).sum()),
                               "box": int((shadow.box_broken[:, k] & on).sum())},
            "first_broken_s": float(shadow.t[first[0]]) if first.size else None,
            "worst_margin": None if worst is None else float(shadow.worst_margin[worst, k]),
            "worst_margin_s": None if worst is None else float(shadow.t[worst]),
            "command_difference_mps": {"median": float(np.median(difference)) if difference.size else None,
                                       "max": float(difference.max()) if difference.size else None},
            "law_fallback_ticks": int(np.isin(shadow.status[on, k], ("landing_relaxed", "collisions_relaxed",
                                                                      "braking")).sum()),
        }
    return {
        "ticks": int(shadow.t.size),
        "from_s": float(shadow.t[0]) if shadow.t.size else None,
        "to_s": float(shadow.t[-1]) if shadow.t.size else None,
        "row_tolerance": ROW_TOLERANCE,
        "pads": {str(g): s for g, s in shadow.pad_source.items()},
        "uavs": uavs,
    }
