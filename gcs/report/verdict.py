"""Whether a run did its job: every UAV landed, and no two UAVs came closer than their radii allow.

A run fails when a UAV did not land, or when some pair's smallest centre distance fell below
the sum of the two UAVs' ``radius_m`` (``2r`` for equal radii). :func:`run_failures` reads
both from a run's ``summary.json`` content (:func:`gcs.report.summary.summarize`) and returns
one line per failure; ``safeland simulate``, ``supervise`` and ``demo`` print them on stderr
and exit with status 1 when there is any. :func:`model_mismatch` says when the law's model
does not fit the vehicle it is run on.
"""
from __future__ import annotations

from collections.abc import Mapping

from gcs.config import Config

FAILED = 1
"""Exit status of a run that did not do its job (a UAV not landed, a pair too close)."""


def run_failures(summary: Mapping[str, object], config: Config) -> list[str]:
    """One line per failure of the run summarized by ``summary`` (empty: the run did its job):
    :func:`landing_failures`, then :func:`separation_failures`."""
    return landing_failures(summary) + separation_failures(summary, config)


def landing_failures(summary: Mapping[str, object]) -> list[str]:
    """One line per UAV that did not land (``summary["landed"]``)."""
    return [f"UAV {uav} did not land" for uav, landed in summary.get("landed", {}).items() if not landed]


def separation_failures(summary: Mapping[str, object], config: Config) -> list[str]:
    """One line per pair whose smallest centre distance (``summary["min_distance_m"]``, m) fell
    below the sum of the config's ``radius_m`` of its two UAVs."""
    radius = {u.id: u.radius_m for u in config.uavs}
    failures = []
    for pair, distance in summary.get("min_distance_m", {}).items():
        i, j = (int(u) for u in pair.split("-"))
        required = radius[i] + radius[j]
        if distance is not None and distance < required:
            failures.append(f"UAVs {i} and {j} came {distance:.3f} m apart, closer than {required:.3f} m "
                            f"(the sum of their radius_m)")
    return failures


def model_mismatch(config: Config, dynamics: str) -> str | None:
    """A warning when the law's barrier order does not fit ``dynamics`` (``kinematic`` or ``quadrotor``).

    Order 1 (the paper's law) assumes the vehicle follows its velocity command at once, which a
    quadrotor's velocity loop does not; order 2 assumes a lag of ``tau_s`` that a kinematic
    vehicle does not have, and over-commands it.
    """
    order = config.control.barrier.order
    if order == 1 and dynamics == "quadrotor":
        return ("control.barrier.order 1 (the paper's law) assumes the vehicle follows its command at once; "
                "the quadrotor's velocity loop lags, so separation can be lost (order 2 models the lag)")
    if order == 2 and dynamics == "kinematic":
        return ("control.barrier.order 2 models a velocity-loop lag of tau_s that the kinematic vehicle does not "
                "have; it over-commands it (order 1 fits kinematic dynamics)")
    return None
