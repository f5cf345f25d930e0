"""The setpoint guard: no non-finite, out-of-box or row-breaking command reaches the wire.

The guard (:mod:`gcs.supervisor.guard`) is tested on crafted ticks, then with unsafe commands
injected past the filter (:mod:`support.unsafe`) on the mocked link and in a live run against
``safeland sim`` (the setpoints as its tlog has them); the links' own check
(:func:`gcs.links.base.setpoint_on_wire`) on what a MAVLink link puts on a socket.
"""
from __future__ import annotations

import dataclasses
import os
import socket

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs.config import load_config
from gcs.control.filter import SafetyFilter, uav_tau
from gcs.control.rows import landing_rows
from gcs.control.snapshot import (STATUS_BRAKING, STATUS_COLLISIONS_RELAXED, STATUS_LANDING_RELAXED, STATUS_OK,
                                  Snapshot)
from gcs.links.mavlink import MavlinkUavLink
from gcs.links.mock import MockFleet
from gcs.logs.tlog import TlogWriter
from gcs.supervisor.guard import SetpointGuard
from gcs.supervisor.loop import Supervisor
from support.live import loopback_config, sent_setpoints, start_sim, stop, tail
from support.paths import config_file
from support.unsafe import KINDS, UnsafeInjector

SIGMA = 2.0


def _law(n_uavs: int) -> tuple[SafetyFilter, SetpointGuard]:
    """The law of the PX4 configs (order 2, the lag range) for ``n_uavs`` UAVs of the configs' lag, and its guard."""
    config = load_config(config_file("scenario2-px4"))
    law = SafetyFilter(config.control, uav_tau(config)[:1].repeat(n_uavs, axis=0))
    return law, SetpointGuard(config.control, law.gains)


def _head_on(gap_m: float = 1.0, speed: float = 0.5) -> Snapshot:
    """Two UAVs 2 m up, ``gap_m`` apart on the x axis, closing at ``speed`` each; pads far below each."""
    position = np.array([[0.0, 0.0, 2.0], [gap_m, 0.0, 2.0]])
    velocity = np.array([[speed, 0.0, 0.0], [-speed, 0.0, 0.0]])
    pads = np.array([[-3.0, 0.0, 0.1], [3.0 + gap_m, 0.0, 0.1]])
    return Snapshot.landing_fleet(0.0, position, velocity, pads, np.zeros((2, 3)), np.full(2, 0.25))


def test_box_check_blocks_nan_infinity_and_anything_beyond_sigma():
    _, guard = _law(5)
    setpoints = np.array([[np.nan, 0, 0], [0, np.inf, 0], [0, 0, -SIGMA - 1e-6], [SIGMA, -SIGMA, SIGMA], [0, 0, 0]])
    assert guard.outside_box(setpoints).tolist() == [True, True, True, False, False]


def test_the_filters_own_commands_pass_and_the_nominal_head_on_breaks_both_pair_rows():
    law, guard = _law(2)
    snap = _head_on()
    command = law.step(snap)
    assert command.status.tolist() == [STATUS_OK] * 2 and command.pairs.tolist() == [[0, 1]], "the pair row is kept"
    assert not guard.breaks_promise(command.velocity, snap, command).any()
    closing = np.array([[SIGMA, 0.0, 0.0], [-SIGMA, 0.0, 0.0]])
    assert guard.breaks_promise(closing, snap, command).tolist() == [True, True]
    relaxed = command._replace(status=np.full(2, STATUS_LANDING_RELAXED, dtype=np.int8))
    assert guard.breaks_promise(closing, snap, relaxed).tolist() == [True, True], "collision rows stay hard"
    anything = command._replace(status=np.full(2, STATUS_COLLISIONS_RELAXED, dtype=np.int8))
    assert not guard.breaks_promise(closing, snap, anything).any(), "collisions_relaxed promises the box only"
    braking = command._replace(status=np.full(2, STATUS_BRAKING, dtype=np.int8))
    assert guard.breaks_promise(command.velocity, snap, braking).tolist() == [True, True], "braking is zero"
    assert not guard.breaks_promise(np.zeros((2, 3)), snap, braking).any()


def test_a_broken_landing_row_is_blocked_only_where_the_status_promises_it():
    law, guard = _law(1)
    position = np.array([[0.0, 0.0, 0.6]])
    snap = Snapshot.landing_fleet(0.0, position, np.array([[0.0, 0.0, -1.0]]), np.array([[0.3, 0.0, 0.1]]),
                                  np.zeros((1, 3)), np.full(1, 0.25))
    command = law.step(snap)
    assert command.status.tolist() == [STATUS_OK] and not command.in_touchdown_zone[0]
    rows = landing_rows(law.gains, snap.position, snap.velocity, snap.pad_position, snap.pad_velocity,
                        snap.pad_acceleration)
    down = -SIGMA * np.sign(rows.a)
    assert (rows.a * down).sum() < rows.lb[0] - 1e-3, "the row can be broken inside the box"
    assert not guard.breaks_promise(command.velocity, snap, command).any()
    assert guard.breaks_promise(down, snap, command).tolist() == [True]
    relaxed = command._replace(status=np.array([STATUS_LANDING_RELAXED], dtype=np.int8))
    assert not guard.breaks_promise(down, snap, relaxed).any(), "landing_relaxed may break its landing row"
    stale_pad = dataclasses.replace(snap, landing=np.zeros(1, dtype=bool))
    assert not guard.breaks_promise(down, stale_pad, command).any(), "no landing row without a fresh pad"


def _mocked_run(injector_every: int = 4, t_max: float = 40.0):
    config = load_config(config_file("scenario2-px4"))
    fleet = MockFleet(config)
    supervisor = Supervisor(config, fleet, fleet)
    injector = UnsafeInjector(supervisor.filter, every=injector_every).install()
    sent, deliver = [], fleet.send_velocity

    def send_velocity(uav_id, velocity, yaw, now):
        sent.append((now, uav_id, np.array(velocity, dtype=float)))
        deliver(uav_id, velocity, yaw, now)

    fleet.send_velocity = send_velocity
    t = 0.0
    while t < t_max and not supervisor.done:
        supervisor.tick(t)
        t += 1.0 / config.control.rate_hz
    return config, supervisor, injector, sent


def _blocked_at(injection, sent_at_tick: dict[int, np.ndarray], law_at_tick: np.ndarray, uav_ids) -> set[int]:
    """UAV indices that got a zero setpoint at the injection's tick where the law's was not zero."""
    return {k for k, uav in enumerate(uav_ids) if uav in sent_at_tick and not sent_at_tick[uav].any()
            and law_at_tick[k].any()}


def test_unsafe_commands_injected_past_the_filter_never_reach_the_mocked_link():
    """Each injected setpoint goes out as zero; the guard stops nothing else but the UAVs that share
    a collision row with it (when the injected one breaks that row too)."""
    config, supervisor, injector, sent = _mocked_run()
    kinds = [i.kind for i in injector.injections]
    assert all(kinds.count(kind) >= 3 for kind in KINDS), kinds
    velocities = np.array([v for _, _, v in sent])
    assert np.isfinite(velocities).all() and np.abs(velocities).max() <= config.control.sigma_mps
    ticks: dict[float, dict[int, np.ndarray]] = {}
    for now, uav, velocity in sent:
        ticks.setdefault(round(now, 9), {})[uav] = velocity
    blocked = 0
    for injection in injector.injections:
        at_tick = ticks[round(supervisor.switch_on_time + injection.t, 9)]
        assert not at_tick[supervisor.uav_ids[injection.uav]].any(), injection
        stopped = _blocked_at(injection, at_tick, injector.law_velocity[injection.t], supervisor.uav_ids)
        assert stopped - {injection.uav} <= injection.partners, (injection, stopped)
        blocked += len(stopped | {injection.uav})
    assert supervisor.stats.unsafe_setpoints_blocked == blocked, "nothing is blocked at the other ticks"
    assert all(m.phase.value == "landed" for m in supervisor.missions), "zero instead of each is still a landing"


def test_the_run_folder_logs_the_guarded_setpoint_not_the_injected_one(tmp_path):
    from gcs.logs.snapshots import read_snapshots
    from gcs.supervisor.recorder import RunRecorder

    config = load_config(config_file("scenario2-px4"))
    fleet = MockFleet(config)
    supervisor = Supervisor(config, fleet, fleet, recorder=RunRecorder(tmp_path / "run", config))
    injector = UnsafeInjector(supervisor.filter, every=4).install()
    t = 0.0
    try:
        while t < 40.0 and not supervisor.done:
            supervisor.tick(t)
            t += 1.0 / config.control.rate_hz
    finally:
        supervisor.close(plots=False)
    logged = {round(snap.t, 9): velocity for snap, velocity, _ in read_snapshots(tmp_path / "run" / "snapshots.jsonl")}
    assert injector.injections
    for injection in injector.injections:
        assert np.array_equal(logged[round(injection.t, 9)][injection.uav], np.zeros(3))


@pytest.mark.slow
def test_unsafe_commands_injected_past_the_filter_never_reach_the_wire_of_a_live_run(tmp_path, monkeypatch):
    """The supervisor in this process (pymavlink link, Zenoh UGVs) against ``safeland sim`` at 2x:
    every setpoint in the run's tlog is finite and inside the box, and at every injected tick the
    injected UAV's setpoint on the wire is zero."""
    from gcs.supervisor.main import supervise

    injectors: list[UnsafeInjector] = []
    made = SafetyFilter.from_config.__func__

    def from_config(cls, config, **overrides):
        law = made(cls, config, **overrides)
        injectors.append(UnsafeInjector(law, every=6).install())
        return law

    monkeypatch.setattr(SafetyFilter, "from_config", classmethod(from_config))
    config_path = loopback_config(tmp_path, "scenario2-px4", "supervisor.speed=2.0")
    sim = start_sim(config_path, tmp_path / "sim.out", tmp_path / "sim.err", 2.0)
    try:
        status, supervisor = supervise(load_config(config_path), tmp_path / "run", duration_s=240.0)
    finally:
        stop(sim)
    assert status == 0, tail(tmp_path / "sim.err")
    (injector,) = injectors
    kinds = [i.kind for i in injector.injections]
    assert all(kind in kinds for kind in KINDS), kinds
    wire = sent_setpoints(tmp_path / "run" / "flight.tlog")
    velocities = np.array([s.velocity_enu for s in wire])
    assert np.isfinite(velocities).all() and np.abs(velocities).max() <= supervisor.config.control.sigma_mps + 1e-6
    uav_of = {u.mavlink.system_id or u.id: u.id for u in supervisor.config.uavs}
    blocked = 0
    for injection in injector.injections:
        boot_ms = int((supervisor.switch_on_time + injection.t) * 1000)
        at_tick = {uav_of[s.target_system]: s.velocity_enu for s in wire if abs(s.time_boot_ms - boot_ms) <= 1}
        assert not at_tick[supervisor.uav_ids[injection.uav]].any(), (injection, at_tick)
        stopped = _blocked_at(injection, at_tick, injector.law_velocity[injection.t], supervisor.uav_ids)
        assert stopped - {injection.uav} <= injection.partners, (injection, stopped)
        blocked += len(stopped | {injection.uav})
    assert supervisor.stats.unsafe_setpoints_blocked == blocked, "nothing is blocked at the other ticks"


def test_the_mavlink_link_puts_zero_on_the_wire_for_a_non_finite_or_out_of_box_setpoint(tmp_path):
    receiver = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    receiver.bind(("127.0.0.1", 0))
    receiver.settimeout(30.0)
    config = load_config(config_file("scenario1"), [f"uavs.0.mavlink.url=udpout:127.0.0.1:{receiver.getsockname()[1]}"]
                         + [f"uavs.{k}.mavlink.url=udpout:127.0.0.1:{receiver.getsockname()[1]}" for k in (1, 2)])
    tlog = TlogWriter(tmp_path / "flight.tlog")
    link = MavlinkUavLink(config, tlog=tlog)
    parser = mavlink.MAVLink(None)
    sigma = config.control.sigma_mps
    try:
        cases = [(np.array([np.nan, 0.0, 0.0]), 0.0), (np.array([0.0, np.inf, 0.0]), 0.0),
                 (np.array([0.0, 0.0, sigma + 1e-6]), 0.0), (np.array([0.5, 0.0, 0.0]), np.nan),
                 (np.array([0.5, -0.25, 1.0]), 0.0)]
        for velocity, yaw in cases:
            link.send_velocity(1, velocity, yaw, 1.0)
        on_wire = [parser.decode(bytearray(receiver.recv(2048))) for _ in cases]
        link.after_setpoints(1.0)
        assert link.setpoints_refused == 4
        assert [(m.vx, m.vy, m.vz, m.yaw) for m in on_wire[:4]] == [(0.0, 0.0, 0.0, pytest.approx(np.pi / 2))] * 4
        assert (on_wire[4].vx, on_wire[4].vy, on_wire[4].vz) == (-0.25, 0.5, -1.0)  # ENU (0.5, -0.25, 1) as NED
    finally:
        link.close()
        tlog.close()
        receiver.close()
    logged = [s.velocity_enu.tolist() for s in sent_setpoints(tmp_path / "flight.tlog")]
    assert logged == [[0.0, 0.0, 0.0]] * 4 + [[0.5, -0.25, 1.0]]
