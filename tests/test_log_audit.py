"""The audit of MAVLink logs that SafeLand did not write: genuine PX4 flown by pymavlink, and a MAVProxy tlog.

The logs and SIH's ground truth are in ``tests/data`` (``tests/support/record_px4_logs.py``
recorded them from genuine PX4 v1.17 SITL).
"""
import csv
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from gcs.cli import main
from gcs.config import load_config
from gcs.logs.audit import audit_report, read_log, separations
from gcs.logs.shadow import run_shadow, shadow_report

DATA = Path(__file__).resolve().parent / "data"
CROSSING = DATA / "px4-two-crossing.tlog"
SHADOW = DATA / "px4-two-crossing-shadow.yaml"
MAVPROXY = DATA / "mavproxy-px4-takeoff-land.tlog"
PX4_UNKNOWN_IDS = {"UNKNOWN_8", "UNKNOWN_380", "UNKNOWN_410", "UNKNOWN_411"}


@pytest.fixture(scope="module")
def crossing():
    config = load_config(SHADOW)
    return read_log(CROSSING, (config.origin.lat_deg, config.origin.lon_deg, config.origin.alt_m), "the test")


def _truth(audit) -> dict[int, np.ndarray]:
    """SIH's true positions per system id: rows ``[t since the log start, x, y, z]``."""
    rows = list(csv.DictReader(open(DATA / "px4-two-crossing.truth.csv")))
    return {sid: np.array([[float(r["unix_s"]) - audit.start_unix_s, float(r["x"]), float(r["y"]), float(r["z"])]
                           for r in rows if int(r["system_id"]) == sid]) for sid in audit.vehicles}


def _modes(vehicle) -> list[tuple[str, bool]]:
    changes = []
    for _, mode, armed in vehicle.heartbeats:
        if not changes or changes[-1] != (mode, armed):
            changes.append((mode, armed))
    return changes


def test_vehicles_are_found_by_their_heartbeats_with_px4_mode_names(crossing):
    assert sorted(crossing.vehicles) == [4, 5]
    assert crossing.other_systems.keys() == {255}, "the client that flew them is not a vehicle"
    assert PX4_UNKNOWN_IDS <= set(crossing.skipped), "PX4's messages pymavlink does not know are skipped, counted"
    for vehicle in crossing.vehicles.values():
        changes = _modes(vehicle)
        names = [mode for k, (mode, _) in enumerate(changes) if k == 0 or mode != changes[k - 1][0]]
        assert names == ["AUTO.LOITER", "OFFBOARD", "AUTO.LAND", "OFFBOARD"], "PX4 returns to OFFBOARD once disarmed"
        assert changes[0] == ("AUTO.LOITER", False) and changes[-1] == ("OFFBOARD", False)
        assert ("OFFBOARD", True) in changes and ("AUTO.LAND", True) in changes
        assert [s for _, s in vehicle.landed_states] == ["ON_GROUND", "IN_AIR", "LANDING", "ON_GROUND"]
        assert vehicle.setpoints == len(vehicle.velocity_setpoints) > 150
        assert dict(vehicle.setpoint_senders) == {255: vehicle.setpoints}


def test_trajectories_follow_px4s_ground_truth_within_its_estimation_error(crossing):
    """GLOBAL_POSITION_INT is PX4's EKF2 estimate: within a metre of SIH's truth (PX4 README: p95 0.6-0.8 m)."""
    for sid, truth in _truth(crossing).items():
        inside = (truth[:, 0] > 0.0) & (truth[:, 0] < crossing.duration_s)
        estimate, _ = crossing.vehicles[sid].track.at(truth[inside, 0])
        error = np.linalg.norm(estimate - truth[inside, 1:], axis=1)
        assert np.isfinite(error).all() and error.size > 300
        assert np.percentile(error, 95) < 1.0, f"system {sid}"
        assert truth[inside, 3].max() > 2.0, "it flew"


def test_the_closest_approach_is_found_when_and_between_whom(crossing):
    report = audit_report(crossing, separations(crossing), 0.5)["separation"]
    closest = report["closest"]
    assert closest["pair"] == [4, 5] and not closest["below_required"]
    truth = _truth(crossing)
    t = np.arange(5.0, 30.0, 0.05)
    true_distance = np.linalg.norm(np.column_stack([np.interp(t, truth[4][:, 0], truth[4][:, a]) -
                                                    np.interp(t, truth[5][:, 0], truth[5][:, a]) for a in (1, 2, 3)]),
                                   axis=1)
    assert closest["t_s"] == pytest.approx(t[np.argmin(true_distance)], abs=0.5)
    assert closest["min_m"] == pytest.approx(true_distance.min(), abs=0.5), "estimates against the truth"


def test_the_shadow_law_finds_the_pair_rows_the_logged_commands_broke_while_closing(crossing):
    config = load_config(SHADOW)
    shadow = run_shadow(crossing, config)
    report = shadow_report(shadow)
    closest_t = audit_report(crossing, separations(crossing), 0.5)["separation"]["closest"]["t_s"]
    for k, uav in enumerate(("1", "2")):
        entry = report["uavs"][uav]
        assert entry["ticks_breaking"]["pair"] > 0
        broken = shadow.t[shadow.pair_broken[:, k]]
        assert closest_t - 3.0 < broken[0] < closest_t, "while they closed, before the closest approach"
        assert entry["ticks_breaking"]["box"] == 0, "the logged 1 m/s is inside the box"
    assert np.abs(shadow.law).max() <= config.control.sigma_mps + 1e-6, "SafeLand's commands stay in the box"
    assert report["pads"] == {"2": "config start (a UGV that does not move)", "1": "config start (a UGV that does not move)"}


def test_replay_cli_audits_a_genuine_px4_log_with_a_shadow_law(tmp_path, capsys):
    log = tmp_path / CROSSING.name
    shutil.copy(CROSSING, log)
    assert main(["replay", str(log), "--shadow", str(SHADOW), "--format", "svg"]) == 0
    out = tmp_path / "px4-two-crossing-replay"
    report = json.loads((out / "replay.json").read_text())
    assert report["origin"]["from"] == "the shadow config" and report["shadow"]["config"] == "px4-two-crossing-shadow"
    assert sorted(p.name for p in out.glob("log_*")) == ["log_modes.svg", "log_separation.svg", "log_shadow.svg",
                                                         "log_trajectories.svg"]
    assert "closest systems 4-5" in capsys.readouterr().out


def test_a_mavproxy_tlog_is_audited_with_mavproxy_itself_left_out(tmp_path):
    log = tmp_path / MAVPROXY.name
    shutil.copy(MAVPROXY, log)
    assert main(["replay", str(log), "--out", str(tmp_path / "audit")]) == 0
    report = json.loads((tmp_path / "audit" / "replay.json").read_text())
    assert list(report["vehicles"]) == ["1"] and report["other_systems"].keys() == {"255"}
    assert report["origin"]["from"] == "HOME_POSITION of system 1"
    vehicle = report["vehicles"]["1"]
    assert [m["mode"] for m in vehicle["modes"]] == ["AUTO.LOITER", "AUTO.LOITER", "AUTO.TAKEOFF", "AUTO.LOITER",
                                                     "AUTO.LAND", "AUTO.LOITER"]
    assert [m["armed"] for m in vehicle["modes"]] == [False, True, True, True, True, False]
    assert [s["state"] for s in vehicle["landed_states"]] == ["ON_GROUND", "TAKEOFF", "IN_AIR", "LANDING", "ON_GROUND"]
    assert {"command": "NAV_TAKEOFF", "result": "ACCEPTED"}.items() <= next(
        a for a in vehicle["acks"] if a["command"] == "NAV_TAKEOFF").items()
    assert any(s["text"] == "Disarmed by landing" for s in vehicle["statustexts"])
    assert 2.0 < vehicle["height_range_m"][1] < 3.2, "MAV_CMD_NAV_TAKEOFF to 2.5 m, as PX4 estimated it"
    assert report["separation"]["closest"] is None and vehicle["setpoints"]["count"] == 0


def test_a_log_that_starts_inside_a_record_is_audited_from_the_next_one(tmp_path):
    log = tmp_path / "cut.tlog"
    log.write_bytes(MAVPROXY.read_bytes()[37:])
    assert main(["replay", str(log), "--no-plots", "--out", str(tmp_path / "audit")]) == 0
    report = json.loads((tmp_path / "audit" / "replay.json").read_text())
    assert report["skipped_messages"]["BAD_DATA"] == 1 and list(report["vehicles"]) == ["1"]
