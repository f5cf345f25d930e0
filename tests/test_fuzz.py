"""Bad input never crashes anything: property-based fuzzing of every decoder and loader."""
import json
import os
import socket
import time

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from gcs.config import ConfigError, load_config, parse_config
from gcs.links.mavlink import MavlinkUavLink
from gcs.links.zenoh_ugv import RejectedState, decode_ugv_state
from gcs.loopback import distinct_free_ports
from support.paths import config_file
from support.waiting import wait_until

VALID_STATE = {"schema": "safeland/ugv_state", "version": 1, "id": 2, "seq": 3, "t": 1.5,
               "position_enu_m": [1.0, 2.0, 0.1], "velocity_enu_mps": [0.2, 0.0, 0.0],
               "pad_radius_m": 0.3, "pad_height_m": 0.1}
SCENARIO2_TEXT = config_file("scenario2").read_text()
json_values = st.recursive(st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
                           lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner,
                                                                                      max_size=4), max_leaves=10)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200))
def test_ugv_decoder_rejects_random_bytes_cleanly(payload):
    try:
        state = decode_ugv_state(payload)
    except RejectedState:
        return
    assert np.isfinite(state["position"]).all() and np.isfinite(state["velocity"]).all()


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(sorted(VALID_STATE)), json_values)
def test_ugv_decoder_survives_any_field_replaced(field, value):
    data = dict(VALID_STATE, **{field: value})
    try:
        payload = json.dumps(data, allow_nan=True).encode()
    except (ValueError, TypeError):
        return
    try:
        state = decode_ugv_state(payload, key_id=2)
    except RejectedState:
        return
    assert np.isfinite(state["position"]).all() and np.isfinite(state["velocity"]).all() and state["id"] == 2


def test_ugv_decoder_rejects_nan_and_wrong_ids():
    for bad in ({"position_enu_m": [float("nan"), 0, 0]}, {"velocity_enu_mps": [0, float("inf"), 0]},
                {"version": 2}, {"schema": "other"}, {"position_enu_m": [1, 2]}):
        payload = json.dumps(dict(VALID_STATE, **bad)).encode()
        try:
            decode_ugv_state(payload, key_id=2)
        except RejectedState:
            continue
        raise AssertionError(f"accepted {bad}")
    try:
        decode_ugv_state(json.dumps(VALID_STATE).encode(), key_id=3)
    except RejectedState:
        return
    raise AssertionError("accepted a state whose id does not match its key")


def _paths(node, prefix=()):
    if isinstance(node, dict):
        for key, value in node.items():
            yield from _paths(value, prefix + (key,))
    elif isinstance(node, list):
        for k, value in enumerate(node):
            yield from _paths(value, prefix + (k,))
    yield prefix


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_config_loader_gives_a_config_or_a_config_error(data):
    raw = yaml.safe_load(SCENARIO2_TEXT)
    paths = [p for p in _paths(raw) if p]
    path = data.draw(st.sampled_from(paths))
    node = raw
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = data.draw(json_values)
    try:
        config = parse_config(raw, "fuzzed.yaml")
    except ConfigError as error:
        assert str(error).startswith("fuzzed.yaml")
        return
    assert config.uavs and config.ugvs


def test_config_loader_names_the_file_for_unreadable_yaml(tmp_path):
    bad = tmp_path / "broken.yaml"
    bad.write_text("uavs: [1, 2\n")
    try:
        load_config(bad)
    except ConfigError as error:
        assert "broken.yaml" in str(error)
        return
    raise AssertionError("broken YAML accepted")


def _valid_packets():
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    heartbeat = mav.heartbeat_encode(2, 12, 29, 0x03040000, 3).pack(mav)
    position = mav.global_position_int_encode(1000, 473977420, 85455940, 488100, 100, 10, -20, 30, 0).pack(mav)
    ack = mav.command_ack_encode(176, 0).pack(mav)
    return [heartbeat, position, ack]


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.one_of(st.binary(min_size=1, max_size=120),
                          st.tuples(st.sampled_from(range(3)), st.integers(0, 200), st.integers(0, 255))),
                min_size=1, max_size=20))
def test_mavlink_link_survives_random_and_mutated_datagrams(datagrams):
    ports = distinct_free_ports(3)
    port = ports[0]
    config = load_config(config_file("scenario1"), [f"uavs.{k}.mavlink.url=udpin:127.0.0.1:{p}"
                                                    for k, p in enumerate(ports)] + ["uavs.0.positioning=gps"])
    link = MavlinkUavLink(config)  # a gps UAV: positions from GLOBAL_POSITION_INT
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        packets = _valid_packets()
        for item in datagrams:
            if isinstance(item, tuple):
                which, offset, value = item
                packet = bytearray(packets[which])
                packet[offset % len(packet)] = value
                item = bytes(packet)
            sender.sendto(item, ("127.0.0.1", port))
        for packet in packets:
            sender.sendto(packet, ("127.0.0.1", port))
        state = link.state(1)
        wait_until(lambda: link.poll(time.monotonic()) or state.position is not None, period_s=0.01)
        assert state.position is not None, "the valid packets after the garbage were not read"
        assert np.isfinite(state.position).all() and np.isfinite(state.velocity).all()
        assert state.mode == "AUTO.LOITER"
    finally:
        sender.close()
        link.close()
