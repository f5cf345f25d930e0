"""Pre-flight: what a vehicle will do without the supervisor, and whether it is ready to fly.

Before a UAV is armed, :class:`Preflight` reads the PX4 parameters that decide what the vehicle
does on its own (:data:`CHECKED_PARAMS`), sets the config's ``supervisor.px4_params`` first and
reads them back, and waits (at most ``supervisor.preflight_timeout_s``) for PX4's pre-arm checks
to pass (SYS_STATUS's PREARM_CHECK health bit), for a 3D GPS fix on a ``gps`` vehicle, and for a
position estimate whose uncertainty is at most ``supervisor.uncertainty.max_m``. It refuses a
vehicle, with one line naming the parameter or PX4's own words, when flying it would be unsafe:

- COM_OF_LOSS_T above ``supervisor.max_offboard_loss_s``: after a link loss PX4 flies on with
  the last command that long before its failsafe;
- COM_OBL_RC_ACT other than Land (4) or Hold (5): PX4's offboard-loss failsafe would fly the
  vehicle away (Return flies it home across the fleet; Position, Altitude and Manual need a
  pilot and, without RC, end in Return too) or drop it (Terminate, Disarm). The supervisor can
  only keep the others clear of a lost vehicle whose failsafe keeps it where it was;
- MPC_XY_VEL_MAX below ``sigma * sqrt(2)``: PX4 would clip the law's horizontal commands;
- a touchdown descent (``control.touchdown.descent_speed_mps``) slower than 0.9 MPC_LAND_SPEED:
  PX4's land detector needs a commanded descent at least that fast to see a landing
  (``MulticopterLandDetector``), so the vehicle would never be judged landed.

Vertical limits below ``sigma`` (MPC_Z_VEL_MAX_UP / DN) are reported as a warning: PX4 then climbs
or descends more slowly than commanded, which keeps the landing barrier but not the law's model.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from gcs.config import Config, UavConfig
from gcs.links.base import VehicleState

#: the parameters read before arming; the vehicle must report every one
CHECKED_PARAMS = ("COM_OF_LOSS_T", "COM_OBL_RC_ACT", "COM_DISARM_LAND", "MPC_XY_VEL_MAX", "MPC_Z_VEL_MAX_UP",
                  "MPC_Z_VEL_MAX_DN", "MPC_LAND_SPEED", "MPC_ACC_HOR")
#: COM_OBL_RC_ACT values (PX4 commander_params.yaml)
OFFBOARD_LOSS_ACTIONS = {0: "Position mode", 1: "Altitude mode", 2: "Manual", 3: "Return", 4: "Land", 5: "Hold",
                         6: "Terminate", 7: "Disarm"}
#: the offboard-loss actions that keep a lost vehicle where it was (Land descends in place)
BOUNDED_OFFBOARD_LOSS_ACTIONS = {4, 5}
OFFBOARD_LOSS_LAND, OFFBOARD_LOSS_HOLD = 4, 5
#: PX4's land detector sees a commanded descent from this fraction of MPC_LAND_SPEED on
LAND_DETECTOR_DESCENT_FRACTION = 0.9
GPS_FIX_3D = 3
#: how often unanswered parameter reads and sets are sent again (supervisor s)
PARAM_RETRY_S = 1.0
#: a parameter read back this close to the value set counts as set (PX4 stores float32)
PARAM_TOLERANCE = 1e-4


@dataclass
class PreflightReport:
    """What pre-flight found for one vehicle: ``refusal`` (None: ready) and ``warnings``."""

    refusal: str | None = None
    warnings: list[str] = field(default_factory=list)


@dataclass
class Preflight:
    """The pre-flight of one UAV; :meth:`update` once per tick until it returns a report."""

    uav: UavConfig
    config: Config
    started_at: float
    _asked_at: float = -math.inf
    _set_at: float = -math.inf

    @property
    def wanted(self) -> dict[str, float]:
        return dict(self.config.supervisor.px4_params)

    def update(self, state: VehicleState, now: float, uncertainty_m: float, link) -> PreflightReport | None:
        """Ask, set, check; ``None`` while waiting, else the report. ``uncertainty_m`` is the UAV's
        position uncertainty (m, :mod:`gcs.supervisor.uncertainty`); ``link`` the UAV link."""
        cfg = self.config.supervisor
        names = sorted(set(CHECKED_PARAMS) | set(self.wanted))
        missing = [n for n in names if n not in state.params]
        if missing and now - self._asked_at >= PARAM_RETRY_S:
            link.request_params(self.uav.id, missing, now)
            self._asked_at = now
        unset = {n: v for n, v in self.wanted.items()
                 if n in state.params and abs(state.params[n] - v) > PARAM_TOLERANCE * max(1.0, abs(v))}
        if unset and now - self._set_at >= PARAM_RETRY_S:
            for name, value in unset.items():
                link.set_param(self.uav.id, name, value, now)
            self._set_at = now
        if not missing and not unset:
            refusal = self._refusal(state.params)
            if refusal is not None:
                return PreflightReport(refusal=refusal)
            health = self._health(state, uncertainty_m)
            if health is None:
                return PreflightReport(warnings=self._warnings(state.params))
        if now - self.started_at < cfg.preflight_timeout_s:
            return None
        return PreflightReport(refusal=self._timeout_reason(state, now, missing, unset, uncertainty_m))

    def _refusal(self, params: dict[str, float]) -> str | None:
        cfg, control = self.config.supervisor, self.config.control
        loss_t = params["COM_OF_LOSS_T"]
        if loss_t > cfg.max_offboard_loss_s:
            return (f"COM_OF_LOSS_T = {loss_t:g} s: after a link loss PX4 would fly on with the last command that "
                    f"long (at most supervisor.max_offboard_loss_s = {cfg.max_offboard_loss_s:g} s)")
        action = int(params["COM_OBL_RC_ACT"])
        if action not in BOUNDED_OFFBOARD_LOSS_ACTIONS:
            name = OFFBOARD_LOSS_ACTIONS.get(action, "unknown")
            return (f"COM_OBL_RC_ACT = {action} ({name}): on a link loss PX4's failsafe would not keep the vehicle "
                    f"where it was; set it to 5 (Hold) or 4 (Land), e.g. supervisor.px4_params: {{COM_OBL_RC_ACT: 5}}")
        xy_needed = control.sigma_mps * math.sqrt(2.0)
        if params["MPC_XY_VEL_MAX"] < xy_needed:
            return (f"MPC_XY_VEL_MAX = {params['MPC_XY_VEL_MAX']:g} m/s: PX4 would clip the law's horizontal commands "
                    f"(up to {xy_needed:.2f} m/s with control.sigma_mps = {control.sigma_mps:g})")
        descent_needed = LAND_DETECTOR_DESCENT_FRACTION * params["MPC_LAND_SPEED"]
        if control.touchdown.descent_speed_mps < descent_needed:
            return (f"control.touchdown.descent_speed_mps = {control.touchdown.descent_speed_mps:g} m/s is slower than "
                    f"PX4's land detector needs ({LAND_DETECTOR_DESCENT_FRACTION:g} x MPC_LAND_SPEED = "
                    f"{descent_needed:.2f} m/s): it would never judge the vehicle landed")
        return None

    def _warnings(self, params: dict[str, float]) -> list[str]:
        sigma = self.config.control.sigma_mps
        return [f"{name} = {params[name]:g} m/s is below control.sigma_mps = {sigma:g}: PX4 {verb} more slowly than "
                f"the law commands" for name, verb in (("MPC_Z_VEL_MAX_UP", "climbs"), ("MPC_Z_VEL_MAX_DN", "descends"))
                if params[name] < sigma]

    def _health(self, state: VehicleState, uncertainty_m: float) -> str | None:
        """None when the vehicle is ready to arm, else what it is waiting for."""
        if state.prearm_ok is not True:
            return "PX4's pre-arm checks do not pass" if state.prearm_ok is False else "no SYS_STATUS from the vehicle"
        if self.uav.positioning == "gps" and (state.gps_fix_type or 0) < GPS_FIX_3D:
            return f"no 3D GPS fix (fix type {state.gps_fix_type})"
        if not uncertainty_m <= self.config.supervisor.uncertainty.max_m:  # NaN: no estimate yet
            return (f"position uncertainty {uncertainty_m:.2f} m above supervisor.uncertainty.max_m = "
                    f"{self.config.supervisor.uncertainty.max_m:g} m")
        if state.position is None:
            return "no position estimate"
        return None

    def _timeout_reason(self, state: VehicleState, now: float, missing: list[str], unset: dict[str, float],
                        uncertainty_m: float) -> str:
        timeout = self.config.supervisor.preflight_timeout_s
        if missing:
            return f"did not report parameter(s) {', '.join(missing)} within {timeout:g} s"
        if unset:
            return "did not take parameter(s) " + ", ".join(f"{n} = {v:g}" for n, v in unset.items())
        reason = self._health(state, uncertainty_m) or "not ready"
        said = state.warning_since(self.started_at)
        return f"not ready to fly within {timeout:g} s: {reason}" + (f" (PX4: \"{said}\")" if said else "")
