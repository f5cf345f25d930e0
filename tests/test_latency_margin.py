"""The latency margin: link round trips measured with TIMESYNC, collision radii grown by speed x round trip."""
from __future__ import annotations

import time

import numpy as np
import pytest

from gcs.config import load_config, parse_config
from gcs.links.mavlink import MavlinkUavLink
from gcs.links.mock import MockFleet
from gcs.supervisor.loop import Supervisor
from support.paths import config_file
from support.sim import free_port, scenario, start_sim, write_config
from support.waiting import GENEROUS_S

DT = 0.02


def _flying_supervisor(*overrides: str) -> tuple[MockFleet, Supervisor, float]:
    config = load_config(config_file("scenario2"), list(overrides))
    fleet = MockFleet(config)
    supervisor = Supervisor(config, fleet, fleet)
    t = 0.0
    while supervisor.switch_on_time is None or t < supervisor.switch_on_time + 1.0:
        supervisor.tick(t)
        t += DT
    return fleet, supervisor, t


def _radii(supervisor: Supervisor, fleet: MockFleet, t: float) -> tuple[np.ndarray, np.ndarray]:
    states = [fleet.state(u) for u in supervisor.uav_ids]
    snapshot = supervisor._snapshot(t, states, np.ones(len(states), dtype=bool), supervisor._pads(t))
    return snapshot.radius, snapshot.velocity


def test_radius_grows_by_speed_times_the_largest_recent_round_trip():
    fleet, supervisor, t = _flying_supervisor("supervisor.latency_margin_max_m=10")
    for uav_id, trips in zip(supervisor.uav_ids, ([0.10, 0.30, 0.20], [], [0.05])):
        fleet.state(uav_id).round_trips.extend(trips)
    radius, velocity = _radii(supervisor, fleet, t)
    speed = np.minimum(np.linalg.norm(velocity, axis=1), supervisor.config.control.sigma_mps)
    assert speed.min() > 0.05, "the UAVs are moving at switch-on + 1 s"
    np.testing.assert_allclose(radius, 0.25 + supervisor.uncertainty + speed * np.array([0.30, 0.0, 0.05]), rtol=1e-12)


def test_margin_is_capped():
    fleet, supervisor, t = _flying_supervisor("supervisor.latency_margin_max_m=0.01")
    for uav_id in supervisor.uav_ids:
        fleet.state(uav_id).round_trips.append(2.0)
    radius, _ = _radii(supervisor, fleet, t)
    np.testing.assert_allclose(radius, 0.26 + supervisor.uncertainty, rtol=1e-12)


def test_no_margin_when_switched_off():
    fleet, supervisor, t = _flying_supervisor("supervisor.latency_margin=false")
    for uav_id in supervisor.uav_ids:
        fleet.state(uav_id).round_trips.append(0.3)
    radius, _ = _radii(supervisor, fleet, t)
    np.testing.assert_array_equal(radius, 0.25 + supervisor.uncertainty)


TRIPS = 5
SLACK_S = 0.25  # scheduling slack allowed the best of the trips (idle machine: ~5 ms)


@pytest.mark.parametrize("latency_s", [0.0, 0.05])
def test_link_measures_the_round_trip_through_the_simulators_delay_line(tmp_path, latency_s):
    """``safeland sim`` with ``latency=L`` (each way) in real time: every measured round trip is at
    least 2 L, and the best of five is 2 L plus at most one poll period and a generous slack (the
    requests go once a second: a round trip that ran to the next request would be far above it)."""
    port = free_port()
    config_path = write_config(tmp_path, scenario(1, [port]))
    config = parse_config({**scenario(1, [port]), "uavs": [
        {"id": 1, "target_ugv": 1, "start": [0.0, 0.0, 0.0], "mavlink": {"url": f"udpin:127.0.0.1:{port}"}}]})
    sim = start_sim(config_path, "--only", "uavs", "--faults", f"latency={latency_s}")
    link = MavlinkUavLink(config)
    try:
        started = time.monotonic()
        while time.monotonic() - started < GENEROUS_S + TRIPS and len(link.state(1).round_trips) < TRIPS:
            now = time.monotonic() - started
            link.poll(now)
            link.after_setpoints(now)
            time.sleep(DT)
        trips = list(link.state(1).round_trips)
    finally:
        link.close()
        sim.terminate()
        sim.wait(5)
    assert len(trips) >= TRIPS, "TIMESYNC answers arrive"
    assert all(rtt >= 2 * latency_s for rtt in trips), trips
    assert min(trips) <= 2 * latency_s + DT + SLACK_S, trips
