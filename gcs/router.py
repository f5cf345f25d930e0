"""``safeland router CONFIG``: a Zenoh router that authenticates every session and guards the UGV key space.

For deployments where the UGVs and the supervisor all connect to one router (``zenoh.connect``)
instead of to each other. It listens on the config's ``zenoh.connect`` endpoints, requires
``zenoh.auth`` credentials from every session (the dictionary file) and, with ``zenoh.access``,
refuses UGV states and liveliness tokens from every user who is not a UGV publisher (see
:class:`gcs.config.ZenohAccessConfig`). In production the same rules go into ``zenohd``:
``--print-config`` writes the router's Zenoh configuration as JSON (passwords are not in it:
zenohd reads the same dictionary file). Runs until Ctrl-C or SIGTERM; prints ``ready`` once
it is listening.
"""
from __future__ import annotations

import argparse
import json
import signal
import threading
from pathlib import Path

from gcs.config import ConfigError, ZenohConfig, load_config, zenoh_session_config, zenoh_session_settings
from gcs.inputs import config_file


def router_json(cfg: ZenohConfig) -> dict:
    """The router's Zenoh configuration (for zenohd) as nested JSON, without secrets."""
    nested: dict = {}
    for path, value in zenoh_session_settings(cfg, "router", with_secrets=False).items():
        *parents, leaf = path.split("/")
        node = nested
        for key in parents:
            node = node.setdefault(key, {})
        node[leaf] = value
    return nested


def _router_zenoh(config_path: Path, overrides: list[str]) -> ZenohConfig:
    cfg = load_config(config_path, overrides).zenoh
    if not cfg.connect:
        raise ConfigError(f"{config_path}: zenoh.connect: the router listens there; it is empty")
    return cfg


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("config", type=config_file, help="scenario: a YAML file or the name of a shipped one")
    parser.add_argument("--set", action="append", default=[], metavar="PATH=VALUE", help="override a config field")
    parser.add_argument("--print-config", action="store_true", help="print the router's Zenoh config (JSON) and exit")


def run(args: argparse.Namespace) -> int:
    cfg = _router_zenoh(args.config, args.set)
    if args.print_config:
        print(json.dumps(router_json(cfg), indent=2))
        return 0
    import zenoh

    stop = threading.Event()
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        with zenoh.open(zenoh_session_config(cfg, "router")):
            print(f"ready: Zenoh router on {', '.join(cfg.connect)}", flush=True)
            stop.wait()
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    return 0
