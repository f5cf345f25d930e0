"""The snapshot log and ``safeland replay``: exact round trips, replay of a synthetic run, tlog rebuild."""
import dataclasses
import json
import os
from pathlib import Path

import numpy as np
import pymap3d
import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from gcs.bench import fleet_states  # noqa: E402
from gcs.cli import main  # noqa: E402
from gcs.config import dump_config, load_config  # noqa: E402
from gcs.control.filter import SafetyFilter  # noqa: E402
from gcs.control.snapshot import Snapshot  # noqa: E402
from gcs.logs.audit import audit_report, read_log, separations  # noqa: E402
from gcs.logs.snapshots import SnapshotLog, read_snapshot_header, read_snapshots  # noqa: E402
from gcs.logs.ticks import TicksWriter  # noqa: E402
from gcs.logs.tlog import TlogWriter  # noqa: E402

SCENARIO = Path(__file__).resolve().parents[1] / "configs" / "scenario1.yaml"
IDS = [1, 2, 3]
T0 = 1_760_000_000.0


@pytest.fixture(scope="module")
def config():
    return load_config(SCENARIO)


@pytest.fixture(scope="module")
def states():
    return fleet_states(3, 20)


def _write_run(run: Path, config, states, alter=None) -> None:
    """A run folder as the supervisor leaves it: config.yaml, snapshots.jsonl, ticks.csv.

    ``alter(k, velocity, statuses)`` may change what is logged as sent at tick ``k``.
    """
    run.mkdir(parents=True, exist_ok=True)
    (run / "config.yaml").write_text(dump_config(config))
    law = SafetyFilter.from_config(config)
    with SnapshotLog(run / "snapshots.jsonl", IDS) as log, TicksWriter(run / "ticks.csv") as ticks:
        for k, snap in enumerate(states):
            command = law.step(snap)
            velocity, statuses = command.velocity.copy(), command.status_names()
            if alter is not None:
                alter(k, velocity, statuses)
            log.write(snap, velocity, statuses)
            ticks.write_tick(snap.t, IDS, snap.position, snap.velocity, snap.pad_position, snap.pad_velocity,
                             command.nominal, velocity, command.h_landing, statuses)


def _replay(run: Path, *extra: str) -> tuple[int, dict]:
    code = main(["replay", str(run), *extra])
    report_path = run / "replay.json"
    return code, json.loads(report_path.read_text()) if report_path.is_file() else {}


def _same(a: Snapshot, b: Snapshot) -> bool:
    for f in dataclasses.fields(Snapshot):
        x, y = np.asarray(getattr(a, f.name)), np.asarray(getattr(b, f.name))
        if x.dtype != y.dtype or x.shape != y.shape or not np.array_equal(x, y, equal_nan=x.dtype.kind == "f"):
            return False
    return True


# ---------------------------------------------------------------------- snapshot log
def test_snapshot_log_round_trip_is_bit_exact(tmp_path, states):
    path = tmp_path / "snapshots.jsonl"
    rng = np.random.default_rng(3)
    sent = [rng.standard_normal((3, 3)) / 3.0 for _ in states]
    statuses = [["ok", "braking", "idle"]] * len(states)
    with SnapshotLog(path, IDS) as log:
        for snap, velocity, names in zip(states, sent, statuses):
            log.write(snap, velocity, names)
    assert read_snapshot_header(path).uav_ids == IDS
    back = list(read_snapshots(path))
    assert len(back) == len(states)
    for (snap, velocity, names), original, v in zip(back, states, sent):
        assert _same(snap, original)
        assert velocity.dtype == np.float64 and np.array_equal(velocity, v)
        assert names == ["ok", "braking", "idle"]


def test_snapshot_log_keeps_non_finite_numbers(tmp_path, states):
    path = tmp_path / "snapshots.jsonl"
    position = states[0].position.copy()
    position[1, 2] = np.nan
    broken = dataclasses.replace(states[0], position=position, t=float("inf"))
    with SnapshotLog(path, IDS) as log:
        log.write(broken, np.zeros((3, 3)), ["braking"] * 3)
    (snap, _, _), = read_snapshots(path)
    assert _same(snap, broken) and not snap.is_finite()


def test_snapshot_log_header_comes_first(tmp_path, states):
    path = tmp_path / "snapshots.jsonl"
    with SnapshotLog(path, IDS) as log:
        log.write(states[0], np.zeros((3, 3)), ["ok"] * 3)
    assert json.loads(path.read_text().splitlines()[0]) == {"schema": "safeland/snapshots", "version": 1,
                                                            "uav_ids": IDS}


@pytest.mark.parametrize("cut, kept", [(1, 5), (2, 4), (40, 4), (400, 4)])
def test_a_torn_last_line_loses_only_that_tick(tmp_path, states, cut, kept):
    """Cut by one character only the line break is gone: the tick itself is complete and kept."""
    path = tmp_path / "snapshots.jsonl"
    with SnapshotLog(path, IDS) as log:
        for snap in states[:5]:
            log.write(snap, np.zeros((3, 3)), ["ok"] * 3)
    path.write_text(path.read_text()[:-cut])
    back = list(read_snapshots(path))
    assert len(back) == kept
    assert all(_same(s, o) for (s, _, _), o in zip(back, states))


def test_a_malformed_line_inside_the_log_is_an_error_naming_it(tmp_path, states):
    path = tmp_path / "snapshots.jsonl"
    with SnapshotLog(path, IDS) as log:
        for snap in states[:3]:
            log.write(snap, np.zeros((3, 3)), ["ok"] * 3)
    lines = path.read_text().splitlines(keepends=True)
    lines[2] = lines[2][:50] + "\n"
    path.write_text("".join(lines))
    with pytest.raises(ValueError, match=r"snapshots.jsonl:3"):
        list(read_snapshots(path))


def test_snapshot_log_rejects_wrong_shapes_and_foreign_files(tmp_path, states):
    path = tmp_path / "snapshots.jsonl"
    with SnapshotLog(path, IDS) as log:
        with pytest.raises(ValueError, match="velocity setpoint"):
            log.write(states[0], np.zeros((2, 3)), ["ok"] * 3)
        with pytest.raises(ValueError, match="statuses"):
            log.write(states[0], np.zeros((3, 3)), ["ok"])
    with pytest.raises(ValueError, match="closed"):
        log.write(states[0], np.zeros((3, 3)), ["ok"] * 3)
    other = tmp_path / "other.jsonl"
    other.write_text('{"schema": "something/else"}\n')
    with pytest.raises(ValueError, match="not a safeland/snapshots header"):
        read_snapshot_header(other)


# ---------------------------------------------------------------------- replay of a run folder
def test_replay_reproduces_the_logged_setpoints(tmp_path, config, states):
    run = tmp_path / "run"
    _write_run(run, config, states)
    code, report = _replay(run, "--no-plots")
    assert code == 0
    assert report["source"] == "run_dir" and report["uav_ids"] == IDS
    assert report["ticks"] == len(states)
    assert report["max_setpoint_diff"] <= 1e-12
    assert all(d <= 1e-12 for d in report["max_setpoint_diff_per_uav"].values())
    assert report["status_mismatches"] == 0 and report["non_finite_sent"] == 0
    assert "tlog" not in report and "plots" not in report


def test_replay_detects_an_altered_setpoint(tmp_path, config, states):
    def nudge(k, velocity, statuses):
        if k == 7:
            velocity[1, 2] += 1e-3

    run = tmp_path / "run"
    _write_run(run, config, states, alter=nudge)
    code, report = _replay(run, "--no-plots")
    assert code == 0
    assert report["max_setpoint_diff"] == pytest.approx(1e-3, rel=1e-9)
    assert report["max_setpoint_diff_at"] == {"t": states[7].t, "uav": 2}
    assert report["max_setpoint_diff_per_uav"]["2"] == pytest.approx(1e-3, rel=1e-9)
    assert report["max_setpoint_diff_per_uav"]["1"] <= 1e-12 and report["max_setpoint_diff_per_uav"]["3"] <= 1e-12


def test_replay_counts_status_mismatches(tmp_path, config, states):
    def relabel(k, velocity, statuses):
        if k in (3, 4):
            statuses[0] = "braking"

    run = tmp_path / "run"
    _write_run(run, config, states, alter=relabel)
    _, report = _replay(run, "--no-plots")
    assert report["status_mismatches"] == 2
    assert report["status_mismatches_per_uav"] == {"1": 2, "2": 0, "3": 0}


def test_replay_redraws_the_plots_without_a_summary(tmp_path, config, states):
    run = tmp_path / "run"
    out = tmp_path / "out"
    _write_run(run, config, states)
    code, _ = _replay(run, "--out", str(out))
    assert code == 0
    report = json.loads((out / "replay.json").read_text())
    assert not (run / "replay.json").exists()
    assert report["plot_summary"].startswith("recomputed")
    names = sorted(Path(p).name for p in report["plots"])
    assert names == sorted(f"{name}.png" for name in ("positions", "separation", "landing_barrier", "commands",
                                                       "status", "trajectories", "landing_barrier_error_frame"))
    assert all((out / n).stat().st_size > 1000 for n in names)


def test_replay_without_the_snapshot_log_exits_2_naming_it(tmp_path, config, states, capsys):
    run = tmp_path / "run"
    _write_run(run, config, states)
    (run / "snapshots.jsonl").unlink()
    code, report = _replay(run)
    assert code == 2 and report == {}
    assert "not a SafeLand run folder (no snapshots.jsonl" in capsys.readouterr().err


def test_replay_without_a_config_exits_2_naming_it(tmp_path, config, states, capsys):
    run = tmp_path / "run"
    _write_run(run, config, states)
    (run / "config.yaml").unlink()
    assert _replay(run, "--no-plots")[0] == 2
    assert "config.yaml: missing" in capsys.readouterr().err


def test_replay_with_a_bad_config_exits_2_naming_the_field(tmp_path, config, states, capsys):
    run = tmp_path / "run"
    _write_run(run, config, states)
    bad = tmp_path / "bad.yaml"
    bad.write_text(dump_config(config).replace("sigma_mps: 2.0", "sigma_mps: -1.0"))
    assert _replay(run, "--no-plots", "--config", str(bad))[0] == 2
    err = capsys.readouterr().err
    assert "bad.yaml" in err and "sigma_mps" in err


def test_replay_with_a_config_for_other_uavs_exits_2(tmp_path, config, states, capsys):
    run = tmp_path / "run"
    _write_run(run, config, states)
    other = tmp_path / "other.yaml"
    other.write_text(dump_config(config).replace("- id: 3\n  target_ugv: 3", "- id: 4\n  target_ugv: 3"))
    assert _replay(run, "--no-plots", "--config", str(other))[0] == 2
    assert "snapshots.jsonl: the logged UAVs [1, 2, 3] are not the UAVs [1, 2, 4]" in capsys.readouterr().err


def test_replay_of_a_missing_path_exits_2(tmp_path, capsys):
    assert main(["replay", str(tmp_path / "nowhere")]) == 2
    assert "nowhere: no such run folder or tlog file" in capsys.readouterr().err


# ---------------------------------------------------------------------- a tlog, synthetic
UAV_ENU = {1: (1.0, 2.0, 3.0), 2: (-4.0, 0.5, 1.25), 3: (10.0, -20.0, 0.5)}
UGV_ENU = {1: (-2.0, 2.0, 0.1), 3: (2.0, -2.0, 0.1)}
MAV_TYPE_QUADROTOR, MAV_TYPE_GROUND_ROVER, MAV_TYPE_GCS = 2, 10, 6
MAV_AUTOPILOT_PX4, MAV_AUTOPILOT_INVALID = 12, 8


def _gpi(mav, config, enu, vel_enu, boot_ms):
    o = config.origin
    lat, lon, alt = pymap3d.enu2geodetic(*enu, o.lat_deg, o.lon_deg, o.alt_m)
    ve, vn, vu = vel_enu
    return mav.global_position_int_encode(boot_ms, int(round(lat * 1e7)), int(round(lon * 1e7)),
                                          int(round(alt * 1000)), 0, int(round(vn * 100)), int(round(ve * 100)),
                                          int(round(-vu * 100)), 65535)


def _write_tlog(path: Path, config, with_ugvs: bool) -> None:
    """Per UAV a PX4 HEARTBEAT (OFFBOARD, armed), 3 GLOBAL_POSITION_INT and 4 setpoints from the
    GCS (one ignores velocity); the GCS's own HEARTBEAT; per UGV a rover HEARTBEAT and 3 positions."""
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    with TlogWriter(path) as writer:
        def put(mav, msg, t):
            msg.pack(mav)
            writer.write(msg.get_msgbuf(), t)

        put(gcs, gcs.heartbeat_encode(MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, 4), T0 - 0.5)
        for k in range(3):
            for uav, enu in UAV_ENU.items():
                mav = mavlink.MAVLink(None, srcSystem=uav, srcComponent=1)
                put(mav, mav.heartbeat_encode(MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, 145, 0x00060000, 4), T0 + 0.1 * k)
                put(mav, _gpi(mav, config, enu, (0.5, -0.25, 0.1 * uav), 100 * k), T0 + 0.1 * k)
                speed = 0.5 * uav
                # ENU (speed, 0, speed/2) as NED (0, speed, -speed/2), velocity only
                put(gcs, gcs.set_position_target_local_ned_encode(100 * k, uav, 1, 1, 3527, 0, 0, 0, 0.0, speed,
                                                                  -speed / 2, 0, 0, 0, 0, 0), T0 + 0.1 * k + 0.01)
            if with_ugvs:
                for ugv, enu in UGV_ENU.items():
                    mav = mavlink.MAVLink(None, srcSystem=100 + ugv, srcComponent=1)
                    put(mav, mav.heartbeat_encode(MAV_TYPE_GROUND_ROVER, MAV_AUTOPILOT_PX4, 1, 0, 3), T0 + 0.1 * k)
                    put(mav, _gpi(mav, config, enu, (0.2, 0.0, 0.0), 100 * k), T0 + 0.1 * k + 0.02)
        for uav in UAV_ENU:
            put(gcs, gcs.set_position_target_local_ned_encode(0, uav, 1, 1, 3527 | 8 | 16 | 32, 1, 2, 3, 9, 9, 9,
                                                              0, 0, 0, 0, 0), T0 + 1.0)


def _origin(config):
    return config.origin.lat_deg, config.origin.lon_deg, config.origin.alt_m


def test_audit_converts_positions_and_setpoints_to_world_enu(tmp_path, config):
    path = tmp_path / "flight.tlog"
    _write_tlog(path, config, with_ugvs=True)
    audit = read_log(path, _origin(config))
    assert sorted(audit.vehicles) == [1, 2, 3, 101, 103] and audit.other_systems == {255: 13}
    for uav, enu in UAV_ENU.items():
        vehicle = audit.vehicles[uav]
        np.testing.assert_allclose(vehicle.track.position, np.tile(enu, (3, 1)), atol=0.02)  # 1e-7 deg is ~1 cm
        np.testing.assert_allclose(vehicle.track.velocity, np.tile((0.5, -0.25, 0.1 * uav), (3, 1)), atol=1e-12)
        assert vehicle.setpoints == 4 and len(vehicle.velocity_setpoints) == 3
        np.testing.assert_allclose([s[1:] for s in vehicle.velocity_setpoints], np.tile((0.5 * uav, 0.0, 0.25 * uav),
                                                                                        (3, 1)), atol=1e-6)
        assert vehicle.heartbeats[0][1:] == ("OFFBOARD", True)
    np.testing.assert_allclose(audit.vehicles[103].track.position[0], UGV_ENU[3], atol=0.02)
    assert audit.aircraft() == [1, 2, 3], "rovers are not among the aircraft"


def test_audit_separations_name_the_closest_pair(tmp_path, config):
    path = tmp_path / "flight.tlog"
    _write_tlog(path, config, with_ugvs=True)
    audit = read_log(path, _origin(config))
    report = audit_report(audit, separations(audit), 0.5)["separation"]
    assert report["aircraft"] == [1, 2, 3]
    expected = np.linalg.norm(np.subtract(UAV_ENU[1], UAV_ENU[2]))
    assert report["closest"]["pair"] == [1, 2] and report["closest"]["min_m"] == pytest.approx(expected, abs=0.03)
    assert report["pairs"]["1-3"]["below_required"] is False


def test_replay_of_a_tlog_alone_needs_no_config(tmp_path, config, capsys):
    path = tmp_path / "flight.tlog"
    _write_tlog(path, config, with_ugvs=False)
    assert main(["replay", str(path), "--origin", ",".join(map(str, _origin(config)))]) == 0
    out = tmp_path / "flight-replay"
    report = json.loads((out / "replay.json").read_text())
    assert report["source"] == "tlog" and report["origin"]["from"] == "--origin"
    assert sorted(report["vehicles"]) == ["1", "2", "3"]
    for uav in UAV_ENU:
        entry = report["vehicles"][str(uav)]
        assert (entry["type"], entry["autopilot"], entry["positions"]) == ("QUADROTOR", "PX4", 3)
        assert (entry["setpoints"]["count"], entry["setpoints"]["velocity"]) == (4, 3)
        assert entry["setpoints"]["from_systems"] == {"255": 4}
        assert entry["setpoints"]["max_speed_mps"] == pytest.approx(0.5 * uav * np.sqrt(1.25), rel=1e-6)
    assert sorted(p.name for p in out.glob("log_*.png")) == ["log_modes.png", "log_separation.png",
                                                             "log_trajectories.png"]
    assert "closest systems 1-2" in capsys.readouterr().out


def test_replay_of_a_run_folder_audits_its_flight_tlog(tmp_path, config, states):
    run = tmp_path / "run"
    _write_run(run, config, states)
    _write_tlog(run / "flight.tlog", config, with_ugvs=False)
    code, report = _replay(run, "--no-plots")
    assert code == 0
    assert report["tlog"]["origin"]["from"] == "the run's config"
    assert report["tlog"]["vehicles"]["1"]["setpoints"]["count"] == 4
