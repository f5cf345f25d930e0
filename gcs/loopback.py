"""Loopback ports that are free right now, and a config moved onto them.

For runs that must not meet other SafeLand runs on the same machine (campaign trials run side by
side, benchmarks, tests): every UAV's MAVLink port, every UGV rover's port and the Zenoh
endpoint of a config are replaced by ports that are free on 127.0.0.1 at that moment.
"""
from __future__ import annotations

import contextlib
import socket

import yaml

from gcs.config import Config, dump_config, parse_config


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A port free on 127.0.0.1 right now (UDP by default, TCP with ``socket.SOCK_STREAM``)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def distinct_free_ports(count: int, kind: int = socket.SOCK_DGRAM) -> list[int]:
    """``count`` different ports free on 127.0.0.1 right now: each stays bound until all are chosen
    (one :func:`free_port` after another may return the same port twice)."""
    with contextlib.ExitStack() as held:
        sockets = [held.enter_context(socket.socket(socket.AF_INET, kind)) for _ in range(count)]
        for s in sockets:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in sockets]


def on_free_ports(config: Config) -> Config:
    """``config`` with UAV MAVLink URLs ``udpin:127.0.0.1:PORT``, UGV rover ports and a Zenoh listen
    endpoint on free loopback ports (peer mode), all different; validated again as a whole."""
    ports = iter(distinct_free_ports(len(config.uavs) + len(config.ugvs)))
    uavs = [u.model_copy(update={"mavlink": u.mavlink.model_copy(update={"url": f"udpin:127.0.0.1:{next(ports)}"})})
            for u in config.uavs]
    ugvs = [g.model_copy(update={"mavlink": g.mavlink.model_copy(update={"sim_port": next(ports)})})
            for g in config.ugvs]
    zenoh = config.zenoh.model_copy(update={"listen": [f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"]})
    moved = config.model_copy(update={"uavs": uavs, "ugvs": ugvs, "zenoh": zenoh})
    return parse_config(yaml.safe_load(dump_config(moved)), f"<{config.name} on free loopback ports>")
