"""The supervisor's Zenoh UGV source over real Zenoh sessions on loopback."""
import json
import socket
import time

import numpy as np
import pytest
import zenoh

from gcs.config import load_config, zenoh_session_config
from gcs.links.zenoh_ugv import ZenohUgvSource
from gcs.loopback import distinct_free_ports, free_port
from support.paths import config_file
from support.waiting import GENEROUS_S

SCENARIO2 = config_file("scenario2")


def _port() -> int:
    return free_port(socket.SOCK_STREAM)


def _state(ugv_id, seq, t, position, velocity=(0.2, 0.0, 0.0)):
    return json.dumps({"schema": "safeland/ugv_state", "version": 1, "id": ugv_id, "seq": seq, "t": t,
                       "position_enu_m": list(position), "velocity_enu_mps": list(velocity),
                       "pad_radius_m": 0.3, "pad_height_m": 0.1}).encode()


@pytest.fixture
def pair():
    config = load_config(SCENARIO2, [f"zenoh.listen=[tcp/127.0.0.1:{_port()}]"])
    ugv_side = zenoh.open(zenoh_session_config(config.zenoh, "ugv"))
    start = time.monotonic()
    source = ZenohUgvSource(config, clock=lambda: time.monotonic() - start)
    yield ugv_side, source, start
    source.close()
    ugv_side.close()


def _wait(source, start, until, seconds=GENEROUS_S):
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        source.poll(time.monotonic() - start)
        if until():
            return True
        time.sleep(0.02)
    return False


def _connect(ugv_side, source, start, ugv_id: int = 3) -> None:
    """Put states of UGV ``ugv_id`` until the first one arrives: the sessions are connected then."""
    assert _injects(ugv_side, source, start, ugv_id, GENEROUS_S), "the sessions connect"


def test_good_states_arrive_and_bad_ones_are_counted_not_used(pair):
    ugv_side, source, start = pair
    key = "safeland/@v1/ugv/1/state"
    _connect(ugv_side, source, start)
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
    assert sum(source.rejections.values()) == source.rejected
    assert {"time stamp in the future", "position jump beyond the UGV's speed",
            "sequence number went backwards"} <= set(source.rejections)
    ugv_side.put(key, _state(1, 5, time.monotonic() - start, (1.05, 2.0, 0.1)))
    assert _wait(source, start, lambda: source.latest(1).position[0] == pytest.approx(1.05))


def test_liveliness_token_loss_and_return_are_seen(pair):
    """A UGV never heard of counts as alive; its token's loss is seen, and so is its new token."""
    ugv_side, source, start = pair
    token = ugv_side.liveliness().declare_token("safeland/@v1/ugv/2/alive")
    _connect(ugv_side, source, start)
    token.undeclare()
    assert _wait(source, start, lambda: not source.alive(2))
    token = ugv_side.liveliness().declare_token("safeland/@v1/ugv/2/alive")
    assert _wait(source, start, lambda: source.alive(2))
    token.undeclare()


def _credentials(tmp_path, user: str) -> dict:
    """``zenoh.auth`` for ``user`` of a dictionary with four users (password = user name + "-pw")."""
    (tmp_path / "users.txt").write_text("".join(f"{u}:{u}-pw\n" for u in ("router", "ugv", "supervisor", "operator")))
    (tmp_path / f"{user}.password").write_text(f"{user}-pw\n")
    return {"user": user, "password_file": str(tmp_path / f"{user}.password"),
            "dictionary_file": str(tmp_path / "users.txt")}


def _zenoh(cfg, listen: list[str], auth: dict | None, access: dict | None = None):
    from gcs.config import ZenohConfig

    return ZenohConfig.model_validate({**cfg.model_dump(), "listen": listen, "auth": auth, "access": access})


def _injects(session, source, start, ugv_id: int, seconds: float) -> bool:
    """Whether states of UGV ``ugv_id`` put by ``session`` (one every 0.1 s) reach ``source`` within ``seconds``."""
    deadline = time.monotonic() + seconds
    for seq in range(int(seconds / 0.1) + 1):
        session.put(f"safeland/@v1/ugv/{ugv_id}/state", _state(ugv_id, seq, time.monotonic() - start, (5.0, 5.0, 0.1)))
        if _wait(source, start, lambda: source.latest(ugv_id) is not None, seconds=0.1):
            return True
        if time.monotonic() > deadline:
            break
    return False


def _reached_in(session, source, start, ugv_id: int) -> float:
    """Wall seconds until states of UGV ``ugv_id`` put by ``session`` reach ``source`` (fails after GENEROUS_S)."""
    started = time.monotonic()
    assert _injects(session, source, start, ugv_id, GENEROUS_S), f"states of UGV {ugv_id} never arrive"
    return time.monotonic() - started


#: a negative check lasts this many times as long as the positive control took, and at least this long (s)
NEGATIVE_FACTOR, NEGATIVE_LEAST_S = 5.0, 3.0


@pytest.mark.parametrize("supervisor_has_auth", [True, False])
def test_an_impostor_without_credentials_cannot_inject_states(tmp_path, supervisor_has_auth):
    """A peer without credentials takes one UGV endpoint and publishes UGV 1; the genuine UGV side
    (with credentials) listens on another and publishes UGV 2. Once UGV 2's states arrive (the
    supervisor's session is up), the impostor's do not with ``zenoh.auth``, for five times as
    long as the genuine ones took; without auth (the control case) they arrive."""
    impostor_endpoint, genuine_endpoint = (f"tcp/127.0.0.1:{p}" for p in distinct_free_ports(2, socket.SOCK_STREAM))
    config = load_config(SCENARIO2)
    auth = _credentials(tmp_path, "supervisor") if supervisor_has_auth else None
    config = config.model_copy(update={"zenoh": _zenoh(config.zenoh, [impostor_endpoint, genuine_endpoint], auth)})
    impostor = zenoh.open(zenoh_session_config(_zenoh(config.zenoh, [impostor_endpoint], None), "ugv"))
    genuine = zenoh.open(zenoh_session_config(_zenoh(config.zenoh, [genuine_endpoint], auth and _credentials(
        tmp_path, "ugv")), "ugv"))
    start = time.monotonic()
    source = ZenohUgvSource(config, clock=lambda: time.monotonic() - start)
    try:
        took = _reached_in(genuine, source, start, 2)
        window = max(NEGATIVE_LEAST_S, NEGATIVE_FACTOR * took)
        assert _injects(impostor, source, start, 1, window if supervisor_has_auth else GENEROUS_S) \
            is not supervisor_has_auth
    finally:
        source.close()
        genuine.close()
        impostor.close()


@pytest.mark.parametrize("access_control", [True, False])
def test_only_listed_ugv_publishers_get_states_through_the_router(tmp_path, access_control):
    """The UGV side (user ``ugv``), an ``operator`` and the supervisor are clients of one router
    (``safeland router``'s session) and the first two publish UGV states. With
    ``zenoh.access.ugv_publishers: [ugv]`` the router drops the operator's; without it (the
    control case) the operator's reach the supervisor."""
    router_endpoint = f"tcp/127.0.0.1:{_port()}"
    base = load_config(SCENARIO2, [f"zenoh.connect=[{router_endpoint}]", "zenoh.mode=client"]).zenoh
    access = {"ugv_publishers": ["ugv"]} if access_control else None
    sessions = [zenoh.open(zenoh_session_config(_zenoh(base, [], _credentials(tmp_path, user), access), role))
                for user, role in (("router", "router"), ("ugv", "ugv"), ("operator", "ugv"))]
    router, ugv_side, operator = sessions
    config = load_config(SCENARIO2).model_copy(
        update={"zenoh": _zenoh(base, [], _credentials(tmp_path, "supervisor"))})
    start = time.monotonic()
    source = ZenohUgvSource(config, clock=lambda: time.monotonic() - start)
    try:
        took = _reached_in(ugv_side, source, start, 2)  # the UGV's own states arrive
        window = max(NEGATIVE_LEAST_S, NEGATIVE_FACTOR * took)
        assert _injects(operator, source, start, 1, window if access_control else GENEROUS_S) is not access_control
    finally:
        source.close()
        for session in reversed(sessions):
            session.close()


def test_access_control_without_auth_is_a_config_error():
    from gcs.config import ConfigError

    with pytest.raises(ConfigError, match="access"):
        load_config(SCENARIO2, ['zenoh.access={"ugv_publishers": ["ugv"]}', "zenoh.connect=[tcp/127.0.0.1:7448]"])


def test_safeland_router_prints_its_zenoh_config_and_runs_until_sigterm(tmp_path):
    import subprocess
    import sys

    import yaml

    endpoint = f"tcp/127.0.0.1:{_port()}"
    data = yaml.safe_load(open(SCENARIO2))
    data["zenoh"] = {"mode": "client", "connect": [endpoint], "auth": _credentials(tmp_path, "router"),
                     "access": {"ugv_publishers": ["ugv"]}}
    path = tmp_path / "router.yaml"
    path.write_text(yaml.safe_dump(data))
    cli = [sys.executable, "-m", "gcs.cli", "router", str(path)]
    printed = json.loads(subprocess.run(cli + ["--print-config"], capture_output=True, text=True, check=True).stdout)
    assert printed["mode"] == "router" and printed["listen"]["endpoints"] == [endpoint]
    assert printed["access_control"]["subjects"][0]["usernames"] == ["router", "supervisor", "operator"]
    assert "password" not in json.dumps(printed)
    router = subprocess.Popen(cli, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert router.stdout.readline().startswith("ready"), router.stderr.read()
        router.terminate()
        assert router.wait(10) == 0
    finally:
        if router.poll() is None:
            router.kill()
