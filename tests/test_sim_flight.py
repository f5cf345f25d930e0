"""Flights through the whole in-process stack (MAVLink in, World physics, MAVLink out), ticked by
hand at full speed: setpoint type masks and frames, and landing on a moving UGV's pad."""
from __future__ import annotations

import math


from gcs.config import parse_config
from sim_bridge.server import SimServer
from support.sim import RawGcs, free_port, scenario

VEL_YAW = 2503       # velocity + yaw (what MAVSDK sends)
POS_YAW = 0b1001_1111_1000  # position + yaw
NAN = float("nan")


def fly(server, gcs, seconds, setpoint=None, every=5):
    got = []
    for k in range(round(seconds / 0.01)):
        if setpoint is not None and k % every == 0:
            gcs.send(setpoint)
        server.tick()
        got.extend(gcs.drain())
    return got


def last(got, name):
    return [m for m in got if m.get_type() == name][-1]


def sp(gcs, frame, mask, pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0), yaw=0.0):
    return gcs.mav.set_position_target_local_ned_encode(0, 1, 1, frame, mask, *pos, *vel, 0.0, 0.0, 0.0, yaw, 0.0)


def take_off(server, gcs):
    gcs.drain()
    fly(server, gcs, 0.1)
    climb = sp(gcs, 1, VEL_YAW, vel=(0.0, 0.0, -1.0))
    fly(server, gcs, 1.0, climb)
    gcs.send(gcs.mav.command_long_encode(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0))
    gcs.send(gcs.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    fly(server, gcs, 7.0, climb)



def test_position_setpoint_flies_to_the_point_and_holds(sim):
    server, gcs = sim
    take_off(server, gcs)
    got = fly(server, gcs, 15.0, sp(gcs, 1, POS_YAW, pos=(3.0, -2.0, -4.0)))
    p = last(got, "LOCAL_POSITION_NED")
    assert abs(p.x - 3.0) < 0.2 and abs(p.y + 2.0) < 0.2 and abs(p.z + 4.0) < 0.2
    assert math.hypot(p.vx, p.vy) < 0.2


def test_body_ned_velocity_follows_the_heading(sim):
    server, gcs = sim
    take_off(server, gcs)
    got = fly(server, gcs, 4.0, sp(gcs, 1, VEL_YAW, yaw=math.pi / 2))  # face east, hover
    assert abs(last(got, "ATTITUDE").yaw - math.pi / 2) < 0.15
    got = fly(server, gcs, 6.0, sp(gcs, 8, VEL_YAW, vel=(1.0, 0.0, 0.0), yaw=math.pi / 2))
    p = last(got, "LOCAL_POSITION_NED")
    assert p.vy > 0.7 and abs(p.vx) < 0.2  # body forward = east


def test_yaw_rate_setpoint_turns(sim):
    server, gcs = sim
    take_off(server, gcs)
    mask = 0b0101_1100_0111  # velocity + yaw rate
    start = last(fly(server, gcs, 0.1), "ATTITUDE").yaw
    setpoint = gcs.mav.set_position_target_local_ned_encode(0, 1, 1, 1, mask, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0.5)
    end = last(fly(server, gcs, 2.0, setpoint), "ATTITUDE").yaw
    turned = (end - start + math.pi) % (2 * math.pi) - math.pi
    assert 0.7 < turned < 1.1  # 0.5 rad/s for 2 s, with the yaw loop's lag


def test_lands_on_a_moving_pad_and_disarms_relative_to_it():
    port = free_port()
    gcs = RawGcs(port)
    data = scenario(1, [port], ugv_motion={"kind": "constant", "velocity": [0.3, 0.0, 0.0]})
    data["uavs"][0] = {"id": 1, "target_ugv": 1, "start_on_ugv": 1, "mavlink": {"sim_port": port}}
    server = SimServer(parse_config(data), speed=math.inf, only="uavs", gcs_port=None)
    try:
        got = fly(server, gcs, 1.0)
        assert last(got, "EXTENDED_SYS_STATE").landed_state == 1  # riding the pad at 0.3 m/s: on ground
        take_off(server, gcs)
        w = server.world
        got = []
        for k in range(1500):  # a minimal supervisor: track the pad (ENU -> NED), descend at 0.4 m/s
            if k % 5 == 0:
                pad, uav, pad_v = w.ugv_position[0], w.uav_position[0], w.ugv_velocity[0]
                ve, vn = pad_v[0] + 1.0 * (pad[0] - uav[0]), pad_v[1] + 1.0 * (pad[1] - uav[1])
                gcs.send(sp(gcs, 1, VEL_YAW, vel=(vn, ve, 0.4)))
            server.tick()
            got.extend(gcs.drain())
            if not server.vehicles[0].commander.armed:
                break
        states = [m.landed_state for m in got if m.get_type() == "EXTENDED_SYS_STATE"]
        assert 1 in states and w.contact[0] == 0  # on UGV 1's pad, riding it
        assert not server.vehicles[0].commander.armed
        assert any(m.get_type() == "STATUSTEXT" and m.text.startswith("Disarmed by landing") for m in got)
    finally:
        server.close()
        gcs.close()
