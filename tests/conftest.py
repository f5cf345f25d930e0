"""Fixtures shared by several test files."""
import math

import pytest

from gcs.config import parse_config
from sim_bridge.server import SimServer
from support.sim import RawGcs, free_port, scenario


@pytest.fixture
def sim():
    """One simulated UAV served as fast as possible, and a raw pymavlink ground station talking to it."""
    port = free_port()
    gcs = RawGcs(port)
    server = SimServer(parse_config(scenario(1, [port])), speed=math.inf, only="uavs", gcs_port=None)
    try:
        yield server, gcs
    finally:
        server.close()
        gcs.close()
