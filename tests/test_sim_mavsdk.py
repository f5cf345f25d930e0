"""MAVSDK (asyncio API, in-process) flies simulated UAVs as it would fly PX4.

Connect, see an autopilot in HOLD with a position and ``health_all_ok``; arm, climb and fly a
velocity setpoint in OFFBOARD: the position moves in the commanded direction at the commanded
speed within 10 % (measured late in the leg: PX4's own response creeps to the command over
many seconds); ``Offboard.stop()`` holds; ``Action.land()`` lands and disarms. Alone, and two
UAVs at once in one Mavsdk instance. The simulator runs at 3x; the leg is timed by the
vehicle's own (simulated) clock, so a loaded machine that cannot keep the pace skews nothing.
"""
from __future__ import annotations

import asyncio
import math
import time

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync

from support.sim import free_ports, scenario, start_sim, stop_sim, write_config
from support.waiting import GENEROUS_S

SPEED = 3.0
LEG_S = 20.0  # simulated seconds of the horizontal leg
MEASURE_FROM_S = 14.0


async def wait_for(predicate, timeout_s: float, period_s: float = 0.05):
    """Poll an async predicate until true; False after ``timeout_s`` wall seconds."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if await predicate():
            return True
        await asyncio.sleep(period_s)
    return False


async def fly(system, north: float, east: float, origin_lat: float) -> dict:
    """The whole sequence for one system; returns what was measured."""
    tel, action, offboard = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
    out = {"health_ok": await wait_for(tel.health_all_ok, GENEROUS_S)}
    await wait_for(lambda: _mode_known(tel), GENEROUS_S)
    out["mode_at_connect"] = await tel.flight_mode()
    position = await tel.position()
    out["lat_error_deg"] = abs(position.latitude_deg - origin_lat)
    await action.arm()
    await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, -1.0, 0.0))
    await offboard.start()
    out["climbed"] = await wait_for(lambda: _below(tel, -2.0), GENEROUS_S)
    await offboard.set_velocity_ned(VelocityNedYaw(north, east, 0.0, 0.0))
    samples = []
    started = await sim_time(tel)
    deadline = time.monotonic() + 4 * GENEROUS_S
    while (elapsed := await sim_time(tel) - started) < LEG_S and time.monotonic() < deadline:
        pv = await tel.position_velocity_ned()
        samples.append((elapsed, pv.position.north_m, pv.position.east_m))
        await asyncio.sleep(0.1 / SPEED)
    late = [s for s in samples if s[0] >= MEASURE_FROM_S]
    dt = late[-1][0] - late[0][0]
    out["velocity"] = ((late[-1][1] - late[0][1]) / dt, (late[-1][2] - late[0][2]) / dt)
    await offboard.stop()
    out["hold"] = await wait_for(lambda: _mode_is(tel, FlightMode.HOLD), GENEROUS_S)
    held = await sim_time(tel)
    while await sim_time(tel) - held < 4.0:
        await asyncio.sleep(0.1)
    pv = await tel.position_velocity_ned()
    out["hold_speed"] = math.hypot(pv.velocity.north_m_s, pv.velocity.east_m_s)
    await action.land()
    out["disarmed"] = await wait_for(lambda: _not(tel.armed), 2 * GENEROUS_S)
    out["landed_state"] = await tel.landed_state()
    return out


async def sim_time(tel) -> float:
    """The vehicle's simulated time (s since boot), from HIGHRES_IMU.time_usec: immune to pacing lag."""
    return (await tel.imu()).timestamp_us * 1e-6


async def _below(tel, down_m: float) -> bool:
    return (await tel.position_velocity_ned()).position.down_m < down_m


async def _mode_known(tel) -> bool:
    return await tel.flight_mode() != FlightMode.UNKNOWN


async def _mode_is(tel, mode) -> bool:
    return await tel.flight_mode() == mode


async def _not(coroutine_fn) -> bool:
    return not await coroutine_fn()


async def connect(ports: list[int]):
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    for port in ports:
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
    deadline = time.monotonic() + GENEROUS_S
    systems = []
    while time.monotonic() < deadline:
        systems = [s for s in await mavsdk.get_systems() if await s.has_autopilot()]
        if len(systems) == len(ports):
            break
        await asyncio.sleep(0.1)
    return mavsdk, {await s.get_system_id(): s for s in systems}


def check(result: dict, north: float, east: float) -> None:
    assert result["mode_at_connect"] == FlightMode.HOLD
    assert result["health_ok"] and result["lat_error_deg"] < 1e-4 and result["climbed"]
    vn, ve = result["velocity"]
    commanded = math.hypot(north, east)
    assert abs(math.hypot(vn, ve) - commanded) <= 0.1 * commanded, result["velocity"]
    assert (vn * north + ve * east) / (math.hypot(vn, ve) * commanded) > math.cos(math.radians(5.0))
    assert result["hold"] and result["hold_speed"] < 0.3
    assert result["disarmed"] and result["landed_state"] == LandedState.ON_GROUND


def run_flights(tmp_path, legs: list[tuple[float, float]]) -> list[dict]:
    ports = free_ports(len(legs))
    data = scenario(len(legs), ports)
    proc = start_sim(write_config(tmp_path, data), "--only", "uavs", "--speed", str(SPEED))

    async def main():
        mavsdk, systems = await connect(ports)
        try:
            assert sorted(systems) == list(range(1, len(legs) + 1))
            return await asyncio.wait_for(
                asyncio.gather(*(fly(systems[k + 1], n, e, 47.397742) for k, (n, e) in enumerate(legs))), 10 * GENEROUS_S)
        finally:
            mavsdk.destroy()

    try:
        return asyncio.run(main())
    finally:
        assert stop_sim(proc) == 0


@pytest.mark.slow
def test_mavsdk_flies_one_uav_offboard_holds_and_lands(tmp_path):
    (result,) = run_flights(tmp_path, [(1.0, 0.0)])
    check(result, 1.0, 0.0)


@pytest.mark.slow
def test_mavsdk_flies_two_uavs_at_once(tmp_path):
    results = run_flights(tmp_path, [(0.0, 1.0), (0.7, -0.7)])
    check(results[0], 0.0, 1.0)
    check(results[1], 0.7, -0.7)
