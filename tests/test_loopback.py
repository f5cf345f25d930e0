"""Configs moved onto free loopback ports: no two of a config's ports are the same."""
from gcs.loopback import on_free_ports
from gcs.scenarios import random_scenario


def test_a_config_on_free_ports_never_uses_one_port_twice():
    config = on_free_ports(random_scenario(60, 0))
    ports = [int(u.mavlink.url.rsplit(":", 1)[1]) for u in config.uavs] + [g.mavlink.sim_port for g in config.ugvs]
    assert len(set(ports)) == len(ports) == 120
