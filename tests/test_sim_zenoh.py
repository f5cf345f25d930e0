"""UGVs over Zenoh (and as MAVLink rovers), seen from another process.

Every UGV's state arrives at the configured rate with the documented schema, stamped with
simulated time; a ``ugv_pause`` fault leaves a gap (stale state) while the liveliness token
stays; the token disappears when the simulator stops. The rover HEARTBEAT and
GLOBAL_POSITION_INT arrive on the rover's port.
"""
from __future__ import annotations

import json
import socket
import threading
import time

import pytest
import zenoh
from pymavlink.dialects.v20 import development as mavlink

from sim_bridge.ugv_endpoints import SCHEMA, SCHEMA_VERSION
from support.sim import free_port, free_ports, scenario, start_sim, stop_sim, write_config
from support.waiting import GENEROUS_S, wait_until


def subscriber_session(port: int):
    """The supervisor's side: it listens, the simulator connects to it (no connect-retry race)."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    conf.insert_json5("transport/link/tx/lease", "1000")
    return zenoh.open(conf)


@pytest.mark.slow
def test_ugv_state_rate_schema_pause_liveliness_and_rover(tmp_path):
    zport = free_port(socket.SOCK_STREAM)
    ports = free_ports(4)
    rover_ports = ports[2:]
    data = scenario(2, ports[:2], ugv_ports=rover_ports, ugv_motion={"kind": "constant", "velocity": [0.5, 0.0, 0.0]})
    data["zenoh"] = {"listen": [], "connect": [f"tcp/127.0.0.1:{zport}"], "publish_hz": 20.0}
    rover = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rover.bind(("127.0.0.1", rover_ports[0]))
    rover.settimeout(0.2)
    samples: dict[str, list[dict]] = {}
    alive: list[tuple[str, str]] = []
    lock = threading.Lock()

    def on_state(sample):
        with lock:
            samples.setdefault(str(sample.key_expr), []).append(json.loads(sample.payload.to_bytes()))

    def on_alive(sample):
        with lock:
            alive.append((str(sample.key_expr), str(sample.kind)))

    def simulated_past(t: float) -> bool:
        """Both UGVs' states have arrived up to simulated time ``t``."""
        with lock:
            return all(any(s["t"] >= t for s in samples.get(f"safeland/@v1/ugv/{k}/state", [])) for k in (1, 2))

    keys = ("safeland/@v1/ugv/1/alive", "safeland/@v1/ugv/2/alive")

    def tokens_gone() -> bool:
        with lock:
            return all((k, "SampleKind.DELETE") in alive for k in keys)

    session = subscriber_session(zport)
    try:
        session.declare_subscriber("safeland/@v1/ugv/*/state", on_state)
        session.liveliness().declare_subscriber("safeland/@v1/ugv/*/alive", on_alive, history=True)
        proc = start_sim(write_config(tmp_path, data), "--only", "ugvs", "--faults", "ugv_pause=2:2-3")
        try:
            assert wait_until(lambda: simulated_past(4.05)), "the UGV states of 4 simulated seconds arrive"
            rover_msgs = []
            parser = mavlink.MAVLink(None)
            deadline = time.monotonic() + GENEROUS_S
            while time.monotonic() < deadline and len({m.get_type() for m in rover_msgs}) < 2:
                try:
                    rover_msgs.extend(parser.parse_buffer(rover.recv(4096)) or [])
                except socket.timeout:
                    pass
        finally:
            assert stop_sim(proc) == 0
        assert wait_until(tokens_gone), "the liveliness tokens go with the simulator"
        with lock:
            got = {k: list(v) for k, v in samples.items()}
            events = list(alive)
    finally:
        rover.close()
        session.close()

    one, two = got["safeland/@v1/ugv/1/state"], got["safeland/@v1/ugv/2/state"]
    first = one[0]
    assert first["schema"] == SCHEMA and first["version"] == SCHEMA_VERSION and first["id"] == 1
    assert set(first) >= {"t", "seq", "position_enu_m", "velocity_enu_mps", "pad_radius_m", "pad_height_m"}
    assert first["velocity_enu_mps"] == [0.5, 0.0, 0.0] and first["pad_height_m"] == 0.1
    t1 = [s["t"] for s in one if 1.0 <= s["t"] <= 4.0]
    assert 18.0 * 3.0 <= len(t1) <= 21.0 * 3.0 + 1, len(t1)  # 20 Hz in simulated time
    assert all(b > a for a, b in zip(t1, t1[1:]))
    x = {round(s["t"], 2): s["position_enu_m"][0] for s in one}
    assert abs(x[3.0] - x[1.0] - 1.0) < 1e-6  # 0.5 m/s for 2 s of simulated time, on a 20 Hz grid
    paused = [s["t"] for s in two if 2.0 <= s["t"] < 3.0]
    assert not paused and [s for s in two if 3.0 <= s["t"] <= 4.0]
    assert all((k, "SampleKind.PUT") in events for k in keys), events
    assert all((k, "SampleKind.DELETE") in events for k in keys), events
    hb = [m for m in rover_msgs if m.get_type() == "HEARTBEAT"]
    assert hb and hb[0].type == mavlink.MAV_TYPE_GROUND_ROVER and hb[0].get_srcSystem() == 101
    assert [m for m in rover_msgs if m.get_type() == "GLOBAL_POSITION_INT"]


def test_ugv_publications_are_spread_over_the_period():
    """Ten UGVs at 20 Hz on the 100 Hz tick grid: each publishes every 50 ms, two per tick, never all
    ten at once (a subscriber of a real fleet does not get bursts of every UGV's sample)."""
    import numpy as np

    from gcs.config import parse_config
    from sim_bridge.faults import FaultPlan
    from sim_bridge.ugv_endpoints import UgvZenohPublisher

    config = parse_config(scenario(10, free_ports(10)))
    publisher = UgvZenohPublisher(config.zenoh, config.ugvs, FaultPlan(), np.random.default_rng(0))
    try:
        per_tick, position, velocity = [], np.zeros((10, 3)), np.zeros((10, 3))
        for tick in range(110):
            before = publisher.published
            publisher.publish(tick * 0.01, position, velocity)
            per_tick.append(publisher.published - before)
        assert per_tick[10:] == [2] * 100, per_tick  # over 1 s: 200 samples, each UGV at 20 Hz
        assert set(publisher._seq) == {21, 22}, "the later phases start up to one period later"
    finally:
        publisher.close()
