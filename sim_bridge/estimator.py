"""How wrong PX4's EKF2 is: the simulator's estimate errors, per UAV, seeded and deterministic.

Genuine PX4 (v1.17, SIH) flies on and reports an estimate, not the truth. Measured against its
ground truth (``docs/simulator.md`` has the figures, the command and the fit), the errors of a
GPS-positioned vehicle are smooth (second-order Gauss-Markov, :class:`gcs.config.ErrorProcess`)
per axis, larger east than north, with a slow altitude bias that is there from boot, a lag
behind the true motion (0.17 s horizontally, 0.2 s vertically), and one large systematic error:
the *take-off drift*. From the start of PX4's take-off ramp with the vehicle on a surface,
EKF2's altitude climbs at about 0.2 m/s while the vehicle stands still or hovers just above the
surface (it ignores the barometer's negative innovations in ground effect), for as long as it
stays below 0.3 m, at most about 10 s (EKF2's ground-effect timeout; then the barometer pulls it back over several seconds);
once the vehicle is 0.3 m up, the range finder's height resets it. Genuine PX4 taking off at
1 m/s leaves the ground about 2 s into its ramp with its estimate up to 0.5 m high; at 0.6 m/s
the drift's upward velocity eats most of the climb command, the vehicle stands for seconds, and
a client that judges the climb by the estimate sees 0.4 m and more before anything left the
ground.

A UAV positioned by ``external_vision`` (motion capture relayed as ODOMETRY) has only random
errors of the ``external_vision`` sizes (centimetres). The velocity error is the rate of change
of the position error (the lag aside): EKF2's position integrates its velocity between fixes,
so a controller that holds its estimated position still holds it, while the truth wanders by
the position error. All errors are world ENU (m, m/s); :meth:`EstimatorErrors.step` advances
them by one tick.
"""
from __future__ import annotations

import math

import numpy as np

from gcs.config import EstimatorConfig, PositioningErrors

#: the random processes per UAV, in column order
PROCESSES = ("east", "north", "up", "up_bias")
#: time constant (s) of the random errors' growth on leaving a surface and shrinking on resting
REST_TAU_S = 2.0


class EstimatorErrors:
    """Estimate errors of N UAVs (see the module docstring).

    Parameters
    ----------
    config : EstimatorConfig
        ``sim.estimator`` of the scenario.
    positioning : list of str
        ``uavs[k].positioning`` per UAV: ``"gps"`` or ``"external_vision"``.

    Attributes
    ----------
    position_error, velocity_error : ndarray, shape (N, 3)
        Estimate minus truth, world ENU (m, m/s); zero when ``config.enabled`` is false.
    reported : list of PositioningErrors
        Per UAV, the error model of its positioning (``reported_*`` is what PX4 says of it).
    """

    def __init__(self, config: EstimatorConfig, positioning: list[str]):
        n = len(positioning)
        self.count = n
        self.enabled = config.enabled and n > 0
        rows: list[PositioningErrors] = [config.gps if p == "gps" else config.external_vision for p in positioning]
        self.reported = rows
        self.position_error = np.zeros((n, 3))
        self.velocity_error = np.zeros((n, 3))
        self._rng = np.random.default_rng([config.seed, 41])
        process = [[getattr(r, name) for name in PROCESSES] for r in rows]
        sigma = np.array([[p.sigma for p in row] for row in process]).reshape(n, len(PROCESSES))
        omega = np.array([[1.0 / p.tau_s for p in row] for row in process]).reshape(n, len(PROCESSES))
        zeta = np.array([[p.damping for p in row] for row in process]).reshape(n, len(PROCESSES))
        self._damping = 2.0 * zeta * omega
        self._stiffness = omega * omega
        self._drive = sigma * np.sqrt(4.0 * zeta * omega ** 3)
        self._x = self._rng.standard_normal(sigma.shape) * sigma
        self._v = self._rng.standard_normal(sigma.shape) * sigma * omega
        self._lag = np.array([[r.lag_s, r.lag_s, r.up_lag_s] for r in rows]).reshape(n, 3)
        self._rest_factor = np.array([r.rest_factor for r in rows])
        self._gain = self._rest_factor.copy()
        self._gain_rate = np.zeros(n)
        self._drifts = np.array([p == "gps" for p in positioning]) & np.array([r.drift_mps > 0.0 for r in rows], dtype=bool)
        self._drift = {name: np.array([getattr(r, name) for r in rows]) for name in (
            "drift_mps", "drift_spread_mps", "drift_tau_s", "drift_window_s", "restore_tau_s", "release_height_m",
            "release_tau_s")}
        self._drift_position = np.zeros(n)
        self._drift_velocity = np.zeros(n)
        self._drift_rate = np.zeros(n)
        self._takeoff_started = np.full(n, math.nan)
        self._t = 0.0
        if self.enabled:
            self._compose(np.zeros((n, 3)))

    def step(self, dt: float, armed: np.ndarray, taking_off: np.ndarray, resting: np.ndarray, clearance_m: np.ndarray,
             true_velocity: np.ndarray) -> None:
        """Advance every error by ``dt`` s.

        Per UAV (N,): ``armed``; ``taking_off``: PX4's take-off handling ramps its thrust up
        (``TakeoffState.RAMPUP``); ``resting``: the UAV stands on a surface;
        ``clearance_m``: its true height above the surface below (m); ``true_velocity`` (N, 3):
        world ENU (m/s), for the lag.
        """
        if not self.enabled:
            return
        self._t += dt
        noise = self._rng.standard_normal(self._x.shape)
        self._v += (self._drive * math.sqrt(dt)) * noise - (self._damping * self._v + self._stiffness * self._x) * dt
        self._x += self._v * dt
        self._gain_rate = (np.where(armed & ~resting, 1.0, self._rest_factor) - self._gain) / REST_TAU_S
        self._gain += self._gain_rate * dt
        self._step_drift(dt, armed, taking_off, resting, clearance_m)
        self._compose(true_velocity)

    def _step_drift(self, dt: float, armed: np.ndarray, taking_off: np.ndarray, resting: np.ndarray,
                    clearance_m: np.ndarray) -> None:
        d = self._drift
        started = self._takeoff_started
        new = taking_off & resting & self._drifts & np.isnan(started)
        if new.any():
            started[new] = self._t
            draws = self._rng.standard_normal(int(new.sum()))
            self._drift_rate[new] = np.maximum(0.0, d["drift_mps"][new] + d["drift_spread_mps"][new] * draws)
        released = clearance_m > d["release_height_m"]
        with np.errstate(invalid="ignore"):
            active = ~released & (self._t - started < d["drift_window_s"])
        position, velocity = self._drift_position, self._drift_velocity
        velocity += (np.where(active, self._drift_rate, 0.0) - velocity) * (dt / d["drift_tau_s"])
        restoring = ~active & ~released
        velocity[restoring] = -position[restoring] / d["restore_tau_s"][restoring]
        moving = active | restoring
        position[moving] += velocity[moving] * dt
        position[released] *= np.maximum(0.0, 1.0 - dt / d["release_tau_s"][released])
        velocity[released] = -position[released] / d["release_tau_s"][released]
        started[released | ~armed] = math.nan

    def _compose(self, true_velocity: np.ndarray) -> None:
        x, gain = self._x, self._gain[:, None]
        np.multiply(x[:, 0:3], gain, self.position_error)
        self.position_error[:, 2] += x[:, 3] + self._drift_position
        self.position_error -= self._lag * true_velocity
        np.multiply(self._v[:, 0:3], gain, self.velocity_error)
        self.velocity_error += x[:, 0:3] * self._gain_rate[:, None]
        self.velocity_error[:, 2] += self._v[:, 3] + self._drift_velocity
