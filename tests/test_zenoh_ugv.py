"""The supervisor's Zenoh UGV source over real Zenoh sessions on loopback."""
import json
import socket
import time

import numpy as np
import pytest

zenoh = pytest.importorskip("zenoh")

from gcs.config import load_config, zenoh_session_config
from gcs.links.zenoh_ugv import ZenohUgvSource


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _state(ugv_id, seq, t, position, velocity=(0.2, 0.0, 0.0)):
    return json.dumps({"schema": "safeland/ugv_state", "version": 1, "id": ugv_id, "seq": seq, "t": t,
                       "position_enu_m": list(position), "velocity_enu_mps": list(velocity),
                       "pad_radius_m": 0.3, "pad_height_m": 0.1}).encode()


@pytest.fixture
def pair():
    config = load_config("configs/scenario2.yaml", [f"zenoh.listen=[tcp/127.0.0.1:{_port()}]"])
    ugv_side = zenoh.open(zenoh_session_config(config.zenoh, "ugv"))
    start = time.monotonic()
    source = ZenohUgvSource(config, clock=lambda: time.monotonic() - start)
    yield ugv_side, source, start
    source.close()
    ugv_side.close()


def _wait(source, start, until, seconds=3.0):
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        source.poll(time.monotonic() - start)
        if until():
            return True
        time.sleep(0.02)
    return False


def test_good_states_arrive_and_bad_ones_are_counted_not_used(pair):
    ugv_side, source, start = pair
    key = "safeland/@v1/ugv/1/state"
    time.sleep(0.5)  # let the sessions connect
    t0 = time.monotonic() - start
    ugv_side.put(key, _state(1, 0, t0, (1.0, 2.0, 0.1)))
    assert _wait(source, start, lambda: source.latest(1) is not None)
    np.testing.assert_allclose(source.latest(1).position, [1.0, 2.0, 0.1])
    bad = [b"not json", _state(1, 1, t0 + 0.05, (float("nan"), 2.0, 0.1)), _state(2, 2, t0 + 0.05, (0, 0, 0.1)),
           _state(1, 3, t0 + 5.0, (1.01, 2.0, 0.1)),  # stamp far in the future
           _state(1, 4, t0 + 0.1, (9.0, 2.0, 0.1)),  # 8 m in 0.1 s
           _state(1, 0, t0 + 0.1, (1.02, 2.0, 0.1))]  # sequence number back to 0
    for payload in bad:
        ugv_side.put(key, payload)
    assert _wait(source, start, lambda: source.rejected >= len(bad))
    np.testing.assert_allclose(source.latest(1).position, [1.0, 2.0, 0.1])
    ugv_side.put(key, _state(1, 5, time.monotonic() - start, (1.05, 2.0, 0.1)))
    assert _wait(source, start, lambda: source.latest(1).position[0] == pytest.approx(1.05))


def test_liveliness_token_loss_is_seen(pair):
    ugv_side, source, start = pair
    token = ugv_side.liveliness().declare_token("safeland/@v1/ugv/2/alive")
    time.sleep(0.5)
    assert _wait(source, start, lambda: source.alive(2))
    token.undeclare()
    assert _wait(source, start, lambda: not source.alive(2))


def test_a_publisher_without_credentials_cannot_inject_states(tmp_path):
    (tmp_path / "users.txt").write_text("safeland:s3cret\n")
    (tmp_path / "password").write_text("s3cret\n")
    auth = {"user": "safeland", "password_file": str(tmp_path / "password"),
            "dictionary_file": str(tmp_path / "users.txt")}
    endpoint = f"tcp/127.0.0.1:{_port()}"
    config = load_config("configs/scenario2.yaml", [f"zenoh.listen=[{endpoint}]", f"zenoh.auth={json.dumps(auth)}"])
    ugv_side = zenoh.open(zenoh_session_config(config.zenoh, "ugv"))
    rogue = zenoh.open(zenoh_session_config(config.zenoh.model_copy(update={"auth": None}), "supervisor"))
    start = time.monotonic()
    source = ZenohUgvSource(config, clock=lambda: time.monotonic() - start)
    try:
        time.sleep(0.5)
        rogue.put("safeland/@v1/ugv/1/state", _state(1, 0, 0.0, (5.0, 5.0, 0.1)))
        assert not _wait(source, start, lambda: source.latest(1) is not None, seconds=1.0)
        ugv_side.put("safeland/@v1/ugv/1/state", _state(1, 1, time.monotonic() - start, (1.0, 2.0, 0.1)))
        assert _wait(source, start, lambda: source.latest(1) is not None)
        np.testing.assert_allclose(source.latest(1).position, [1.0, 2.0, 0.1])
    finally:
        source.close()
        rogue.close()
        ugv_side.close()
