"""The supervisor's Zenoh UGV source over real Zenoh sessions on loopback."""
import json
import socket
import time

import numpy as np
import pytest

zenoh = pytest.importorskip("zenoh")

from gcs.config import load_config, zenoh_session_config
from gcs.links.zenoh_ugv import ZenohUgvSource
from gcs.loopback import free_port


def _port() -> int:
    return free_port(socket.SOCK_STREAM)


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
    assert sum(source.rejections.values()) == source.rejected
    assert {"time stamp in the future", "position jump beyond the UGV's speed",
            "sequence number went backwards"} <= set(source.rejections)
    ugv_side.put(key, _state(1, 5, time.monotonic() - start, (1.05, 2.0, 0.1)))
    assert _wait(source, start, lambda: source.latest(1).position[0] == pytest.approx(1.05))


def test_liveliness_token_loss_is_seen(pair):
    ugv_side, source, start = pair
    token = ugv_side.liveliness().declare_token("safeland/@v1/ugv/2/alive")
    time.sleep(0.5)
    assert _wait(source, start, lambda: source.alive(2))
    token.undeclare()
    assert _wait(source, start, lambda: not source.alive(2))


def _credentials(tmp_path, user: str) -> dict:
    """``zenoh.auth`` for ``user`` of a dictionary with four users (password = user name + "-pw")."""
    (tmp_path / "users.txt").write_text("".join(f"{u}:{u}-pw\n" for u in ("router", "ugv", "supervisor", "operator")))
    (tmp_path / f"{user}.password").write_text(f"{user}-pw\n")
    return {"user": user, "password_file": str(tmp_path / f"{user}.password"),
            "dictionary_file": str(tmp_path / "users.txt")}


def _zenoh(cfg, listen: list[str], auth: dict | None, access: dict | None = None):
    from gcs.config import ZenohConfig

    return ZenohConfig.model_validate({**cfg.model_dump(), "listen": listen, "auth": auth, "access": access})


def _injects_ugv_1(session, source, start, attempts: int = 15) -> bool:
    """Whether states of UGV 1 put by ``session`` reach ``source`` (one put every 0.2 s, at most ``attempts``)."""
    for seq in range(attempts):
        session.put("safeland/@v1/ugv/1/state", _state(1, seq, time.monotonic() - start, (5.0, 5.0, 0.1)))
        if _wait(source, start, lambda: source.latest(1) is not None, seconds=0.2):
            return True
    return False


@pytest.mark.parametrize("supervisor_has_auth", [True, False])
def test_an_impostor_without_credentials_cannot_inject_states(tmp_path, supervisor_has_auth):
    """A peer without credentials takes the UGV endpoint and publishes: with ``zenoh.auth`` the
    supervisor refuses its session and receives nothing (without auth, the control case, it would
    take the impostor's state)."""
    endpoint = f"tcp/127.0.0.1:{_port()}"
    config = load_config("configs/scenario2.yaml", [f"zenoh.listen=[{endpoint}]"])
    auth = _credentials(tmp_path, "supervisor") if supervisor_has_auth else None
    config = config.model_copy(update={"zenoh": _zenoh(config.zenoh, [endpoint], auth)})
    impostor = zenoh.open(zenoh_session_config(_zenoh(config.zenoh, [endpoint], None), "ugv"))
    start = time.monotonic()
    source = ZenohUgvSource(config, clock=lambda: time.monotonic() - start)
    try:
        assert _injects_ugv_1(impostor, source, start) is not supervisor_has_auth
    finally:
        source.close()
        impostor.close()


@pytest.mark.parametrize("access_control", [True, False])
def test_only_listed_ugv_publishers_get_states_through_the_router(tmp_path, access_control):
    """The UGV side (user ``ugv``), an ``operator`` and the supervisor are clients of one router
    (``safeland router``'s session) and the first two publish UGV states. With
    ``zenoh.access.ugv_publishers: [ugv]`` the router drops the operator's; without it (the
    control case) the operator's reach the supervisor."""
    router_endpoint = f"tcp/127.0.0.1:{_port()}"
    base = load_config("configs/scenario2.yaml", [f"zenoh.connect=[{router_endpoint}]", "zenoh.mode=client"]).zenoh
    access = {"ugv_publishers": ["ugv"]} if access_control else None
    sessions = [zenoh.open(zenoh_session_config(_zenoh(base, [], _credentials(tmp_path, user), access), role))
                for user, role in (("router", "router"), ("ugv", "ugv"), ("operator", "ugv"))]
    router, ugv_side, operator = sessions
    config = load_config("configs/scenario2.yaml").model_copy(
        update={"zenoh": _zenoh(base, [], _credentials(tmp_path, "supervisor"))})
    start = time.monotonic()
    source = ZenohUgvSource(config, clock=lambda: time.monotonic() - start)
    try:
        assert _injects_ugv_1(operator, source, start) is not access_control
        ugv_side.put("safeland/@v1/ugv/2/state", _state(2, 100, time.monotonic() - start, (1.0, 2.0, 0.1)))
        assert _wait(source, start, lambda: source.latest(2) is not None), "the UGV's own states arrive"
        np.testing.assert_allclose(source.latest(2).position, [1.0, 2.0, 0.1])
    finally:
        source.close()
        for session in reversed(sessions):
            session.close()


def test_access_control_without_auth_is_a_config_error():
    from gcs.config import ConfigError

    with pytest.raises(ConfigError, match="access"):
        load_config("configs/scenario2.yaml", ['zenoh.access={"ugv_publishers": ["ugv"]}', "zenoh.connect=[tcp/127.0.0.1:7448]"])


def test_safeland_router_prints_its_zenoh_config_and_runs_until_sigterm(tmp_path):
    import subprocess
    import sys

    import yaml

    endpoint = f"tcp/127.0.0.1:{_port()}"
    data = yaml.safe_load(open("configs/scenario2.yaml"))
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
