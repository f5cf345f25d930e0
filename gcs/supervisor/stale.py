"""How far a UAV whose telemetry stopped can have gone, from what PX4 does without the supervisor.

A UAV with stale telemetry stays in the law as an obstacle at its last known position, its radius
grown by ``sigma`` times the age of that position (it may be flying anywhere at up to the box's
speed). PX4 bounds that growth: without setpoints it flies on with the last one for
COM_OF_LOSS_T, then its offboard-loss failsafe takes the vehicle, and pre-flight
(:mod:`gcs.supervisor.preflight`) only lets vehicles fly whose failsafe keeps them where they
were: Hold (it brakes at up to MPC_ACC_HOR and hovers) or Land (it brakes, then descends in
place). So the growth is capped at

    reach = s * COM_OF_LOSS_T + s**2 / (2 * MPC_ACC_HOR) (+ its height above the ground, for Land)

with ``s`` the larger of its last measured speed and its last commanded speed (m/s; the command
PX4 flies on with). A UAV whose parameters are not known has no cap.
"""
from __future__ import annotations

import math

import numpy as np

from gcs.links.base import VehicleState
from gcs.supervisor.preflight import OFFBOARD_LOSS_HOLD, OFFBOARD_LOSS_LAND

#: the ground's height in world ENU (m): the mission origin is on the ground
GROUND_Z_M = 0.0


def stale_reach(state: VehicleState, last_setpoint: np.ndarray) -> float:
    """The distance (m) a UAV with stale telemetry can be from its last known position (inf: no bound)."""
    params = state.params
    try:
        loss_t, action, acceleration = params["COM_OF_LOSS_T"], int(params["COM_OBL_RC_ACT"]), params["MPC_ACC_HOR"]
    except KeyError:
        return math.inf
    if action not in (OFFBOARD_LOSS_HOLD, OFFBOARD_LOSS_LAND) or acceleration <= 0 or state.position is None:
        return math.inf
    measured = 0.0 if state.velocity is None else float(np.linalg.norm(state.velocity))
    speed = max(measured, float(np.linalg.norm(last_setpoint)))
    reach = speed * loss_t + speed * speed / (2.0 * acceleration)
    if action == OFFBOARD_LOSS_LAND:
        reach += max(float(state.position[2]) - GROUND_Z_M, 0.0)
    return reach
