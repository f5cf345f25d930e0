"""The ticks log, the run summary and the figures, on small synthetic runs."""
import json

import numpy as np
import pytest

from gcs.config import parse_config
from gcs.logs.ticks import HEADER, TicksWriter, read_ticks
from gcs.report.canvas import time_window
from gcs.report.plots import _trajectories_figure, plot_run
from gcs.report.separation import separation_figure
from gcs.report.summary import summarize, write_summary

DT = 0.1
TICKS = 20


def _config():
    return parse_config({
        "name": "synthetic",
        "control": {"touchdown": {"radius_m": 0.05, "height_m": 0.15, "max_relative_speed_mps": 0.5}},
        "ugvs": [{"id": 1, "start": [0.0, 0.0, 0.1]}, {"id": 2, "start": [10.0, 0.0, 0.1]},
                 {"id": 3, "start": [20.0, 0.0, 0.1]}],
        "uavs": [{"id": 1, "target_ugv": 1, "start_on_ugv": 2, "radius_m": 0.2},
                 {"id": 2, "target_ugv": 2, "start_on_ugv": 3, "radius_m": 0.35},
                 {"id": 3, "target_ugv": 3, "start_on_ugv": 1, "radius_m": 0.25}],
    })


def _write_run(path, t, ids, position, velocity, pad, pad_velocity, h, status, rng=None):
    rng = rng or np.random.default_rng(0)
    n = len(ids)
    with TicksWriter(path) as writer:
        for k in range(t.shape[0]):
            writer.write_tick(t[k], ids, position[k], velocity[k], pad[k], pad_velocity[k],
                              rng.standard_normal((n, 3)), rng.standard_normal((n, 3)), h[k], status[k])
    return read_ticks(path)


@pytest.fixture
def constructed(tmp_path):
    """Three UAVs over static pads 10 m apart, 20 ticks of 0.1 s, with planted events.

    - tick 7: UAV 2 is 0.7 m from UAV 1 (the only close approach);
    - UAV 1: h_l -0.05 at tick 0 (before it is ever positive), a dip to -0.02 at tick 5 far from
      its pad, -0.08 at tick 10 inside its touchdown zone, touchdown at tick 12, then -0.1;
    - UAV 2: a dip to -0.03 at tick 8 close and low over its pad but fast (1 m/s), so outside
      the zone;
    - UAV 3: h_l never positive, no touchdown;
    - status: landing_relaxed at tick 3, braking at tick 4 (two UAVs), UAV 1 idle after landing.
    """
    t = np.arange(TICKS) * DT
    pad = np.tile(np.array([[0.0, 0.0, 0.1], [10.0, 0.0, 0.1], [20.0, 0.0, 0.1]]), (TICKS, 1, 1))
    position = pad + [1.0, 0.0, 1.0]
    velocity = np.zeros((TICKS, 3, 3))
    h = np.tile([0.3, 0.4, -0.01], (TICKS, 1))
    status = [["ok"] * 3 for _ in range(TICKS)]

    position[7, 1] = position[7, 0] + [0.7, 0.0, 0.0]
    h[0, 0] = -0.05
    h[5, 0] = -0.02
    h[10, 0] = -0.08
    position[10, 0] = pad[10, 0] + [0.01, 0.0, 0.05]
    velocity[10, 0] = [0.1, 0.0, 0.0]
    h[12:, 0] = -0.1
    position[12:, 0] = pad[12:, 0] + [0.2, 0.0, 0.0]
    h[8, 1] = -0.03
    position[8, 1] = pad[8, 1] + [0.01, 0.0, 0.05]
    velocity[8, 1] = [0.0, 0.0, -1.0]
    status[3][1] = "landing_relaxed"
    status[4][0] = status[4][2] = "braking"
    for k in range(12, TICKS):
        status[k][0] = "idle"

    table = _write_run(tmp_path / "ticks.csv", t, [1, 2, 3], position, velocity, pad, np.zeros_like(pad), h, status)
    touchdowns = {1: (float(t[12]), 0.012), 2: (1.5, 0.02), 3: None}
    return table, touchdowns, t


# ---------------------------------------------------------------- ticks.csv

def test_ticks_header_is_exactly_the_agreed_one(tmp_path):
    path = tmp_path / "ticks.csv"
    with TicksWriter(path):
        pass
    assert path.read_text() == (
        "t,uav,x,y,z,vx,vy,vz,xd,yd,zd,vxd,vyd,vzd,ux_nom,uy_nom,uz_nom,ux,uy,uz,h_l,status\n")
    assert HEADER == path.read_text().strip()


def test_ticks_round_trip_is_bit_exact(tmp_path):
    rng = np.random.default_rng(7)
    n, ticks = 3, 5
    scale = 10.0 ** rng.integers(-300, 300, (ticks, n, 6, 3))
    vectors = rng.standard_normal((ticks, n, 6, 3)) * scale
    vectors[0, 0, 0] = [0.1, 1.0 / 3.0, -0.0]
    vectors[0, 1, 0] = [5e-324, 1.7976931348623157e308, np.nextafter(1.0, 2.0)]
    h = rng.standard_normal((ticks, n)) / 3.0
    t = np.cumsum(rng.uniform(0.0, 0.1, ticks)) - 0.3
    path = tmp_path / "ticks.csv"
    with TicksWriter(path) as writer:
        for k in range(ticks):
            writer.write_tick(t[k], [4, 2, 9], *(vectors[k, :, g] for g in range(6)), h[k], ["ok", "braking", "idle"])
    table = read_ticks(path)
    per_uav = table.per_uav()
    assert per_uav.uav_ids.tolist() == [4, 2, 9]
    assert per_uav.t.view(np.uint64).tolist() == t.view(np.uint64).tolist()
    for g, name in enumerate(("position", "velocity", "pad_position", "pad_velocity", "nominal", "command")):
        got = getattr(per_uav, name)
        assert got.shape == (ticks, n, 3)
        assert np.array_equal(got.view(np.uint64), np.ascontiguousarray(vectors[:, :, g]).view(np.uint64)), name
    assert np.array_equal(per_uav.h_landing.view(np.uint64), h.view(np.uint64))
    assert per_uav.status[0].tolist() == ["ok", "braking", "idle"]
    assert table.uav.tolist() == [4, 2, 9] * ticks
    assert np.array_equal(table.column("vyd"), vectors[:, :, 3, 1].ravel())
    assert np.array_equal(table.column("h_l"), h.ravel())


def test_ticks_rows_are_on_disk_before_close(tmp_path):
    path = tmp_path / "ticks.csv"
    with TicksWriter(path) as writer:
        writer.write_tick(0.0, [1], *(np.ones((1, 3)),) * 6, np.zeros(1), ["ok"])
        assert len(read_ticks(path)) == 1
        writer.write_tick(0.02, [1], *(np.ones((1, 3)),) * 6, np.zeros(1), ["ok"])
        assert len(read_ticks(path)) == 2


def test_ticks_writer_closes_when_the_block_raises(tmp_path):
    path = tmp_path / "ticks.csv"
    with pytest.raises(RuntimeError, match="boom"):
        with TicksWriter(path) as writer:
            writer.write_tick(0.0, [1, 2], *(np.zeros((2, 3)),) * 6, np.zeros(2), ["ok", "ok"])
            raise RuntimeError("boom")
    assert writer.closed
    assert read_ticks(path).uav.tolist() == [1, 2]
    with pytest.raises(ValueError, match="closed"):
        writer.write_tick(0.02, [1, 2], *(np.zeros((2, 3)),) * 6, np.zeros(2), ["ok", "ok"])


def test_ticks_writer_without_overwrite_keeps_an_earlier_log(tmp_path):
    path = tmp_path / "ticks.csv"
    path.write_text("an earlier run\n")
    with pytest.raises(FileExistsError):
        TicksWriter(path, overwrite=False)
    assert path.read_text() == "an earlier run\n"
    with TicksWriter(path):
        pass
    assert path.read_text() == HEADER + "\n"


@pytest.mark.parametrize("status, shapes", [
    (["ok", "a,b"], ((2, 3), (2,))),
    (["ok", ""], ((2, 3), (2,))),
    (["ok"], ((2, 3), (2,))),
    (["ok", "ok"], ((3, 2), (2,))),
    (["ok", "ok"], ((2, 3), (3,))),
])
def test_write_tick_rejects_bad_rows(tmp_path, status, shapes):
    vector, h = shapes
    with TicksWriter(tmp_path / "ticks.csv") as writer:
        with pytest.raises(ValueError):
            writer.write_tick(0.0, [1, 2], *(np.zeros(vector),) * 6, np.zeros(h), status)
        assert writer.rows_written == 0


def test_read_ticks_rejects_a_foreign_header(tmp_path):
    path = tmp_path / "ticks.csv"
    path.write_text("t,uav,x\n0,1,0\n")
    with pytest.raises(ValueError, match="header"):
        read_ticks(path)


def test_per_uav_rejects_ticks_with_different_uavs(tmp_path):
    path = tmp_path / "ticks.csv"
    with TicksWriter(path) as writer:
        writer.write_tick(0.0, [1, 2], *(np.zeros((2, 3)),) * 6, np.zeros(2), ["ok", "ok"])
        writer.write_tick(0.02, [1, 3], *(np.zeros((2, 3)),) * 6, np.zeros(2), ["ok", "ok"])
    with pytest.raises(ValueError, match="do not all hold"):
        read_ticks(path).per_uav()


# ---------------------------------------------------------------- summary

def test_summary_min_separation_pair_and_time_from_the_table(constructed):
    table, touchdowns, t = constructed
    summary = summarize(table, _config(), touchdowns, qp_stats={})
    assert summary["min_separation_m"] == pytest.approx(0.7, abs=1e-12)
    assert summary["min_separation_ticks_m"] == summary["min_separation_m"]
    assert summary["min_separation_pair"] == [1, 2]
    assert summary["min_separation_time_s"] == t[7]


def test_summary_keeps_a_given_min_separation_and_reports_the_tick_minimum(constructed):
    table, touchdowns, _ = constructed
    summary = summarize(table, _config(), touchdowns, min_separation_m=0.65, qp_stats={})
    assert summary["min_separation_m"] == 0.65
    assert summary["min_separation_ticks_m"] == pytest.approx(0.7, abs=1e-12)


def test_summary_min_h_s_uses_the_config_radii(constructed):
    table, touchdowns, _ = constructed
    summary = summarize(table, _config(), touchdowns, qp_stats={})
    assert summary["min_h_s_m2"] == pytest.approx({
        "1-2": 0.7**2 - (0.2 + 0.35) ** 2,
        "1-3": 20.0**2 - (0.2 + 0.25) ** 2,
        "2-3": 10.0**2 - (0.35 + 0.25) ** 2,
    }, abs=1e-9)


def test_summary_landings(constructed):
    table, touchdowns, t = constructed
    summary = summarize(table, _config(), touchdowns, qp_stats={})
    assert summary["landed"] == {"1": True, "2": True, "3": False}
    assert summary["landing_time_s"] == {"1": t[12], "2": 1.5, "3": None}
    assert summary["touchdown_error_m"] == {"1": 0.012, "2": 0.02, "3": None}


def test_landing_dip_counts_only_after_h_l_is_positive_outside_the_zone_and_before_touchdown(constructed):
    table, touchdowns, _ = constructed
    dips = summarize(table, _config(), touchdowns, qp_stats={})["max_landing_dip_m"]
    # 0.05 (before positive), 0.08 (in the touchdown zone) and 0.1 (after touchdown) are excluded.
    assert dips["1"] == pytest.approx(0.02, abs=1e-15)
    assert dips["3"] is None


def test_landing_dip_close_and_low_but_fast_is_outside_the_zone_and_counts(constructed):
    table, touchdowns, _ = constructed
    dips = summarize(table, _config(), touchdowns, qp_stats={})["max_landing_dip_m"]
    assert dips["2"] == pytest.approx(0.03, abs=1e-15)


def test_landing_dip_without_a_touchdown_counts_the_whole_run(constructed):
    table, touchdowns, _ = constructed
    dips = summarize(table, _config(), {**touchdowns, 1: None}, qp_stats={})["max_landing_dip_m"]
    assert dips["1"] == pytest.approx(0.1, abs=1e-15)


def test_transit_height_counts_far_from_the_pad_after_reaching_the_boundary_and_before_touchdown(tmp_path):
    """UAV 1 is 3 m from its pad (the cone's radius is 1.5 m, so in transit beyond 2 m) at 0.05 m before
    it reaches its boundary (excluded), at 0.9 m then 0.4 m, then 1.9 m from it (not in transit) at 0.1 m,
    and at 0.02 m after touchdown (excluded); UAV 2 never leaves its cone; UAV 3, 2.5 m from its pad at
    0.7 m, stays 1 cm under its boundary (reached: the rows bring h_l up to 0 from below)."""
    t = np.arange(TICKS) * DT
    pad = np.tile(np.array([[0.0, 0.0, 0.1], [10.0, 0.0, 0.1], [20.0, 0.0, 0.1]]), (TICKS, 1, 1))
    position = pad + [1.0, 0.0, 1.0]
    h = np.tile([0.3, 0.4, -0.01], (TICKS, 1))
    position[:, 0] = pad[:, 0] + [3.0, 0.0, 0.9]
    position[0, 0, 2], h[0, 0] = pad[0, 0, 2] + 0.05, -0.9
    position[6, 0, 2] = pad[6, 0, 2] + 0.4
    position[9, 0] = pad[9, 0] + [1.9, 0.0, 0.1]
    position[15:, 0, 2] = pad[15:, 0, 2] + 0.02
    position[:, 2] = pad[:, 2] + [2.5, 0.0, 0.7]
    status = [["ok"] * 3 for _ in range(TICKS)]
    table = _write_run(tmp_path / "ticks.csv", t, [1, 2, 3], position, np.zeros_like(pad), pad, np.zeros_like(pad),
                       h, status)
    heights = summarize(table, _config(), {1: (float(t[15]), 0.01), 2: None, 3: None},
                        qp_stats={})["min_transit_height_m"]
    assert heights["1"] == pytest.approx(0.4, abs=1e-9)
    assert heights["2"] is None
    assert heights["3"] == pytest.approx(0.7, abs=1e-9)


def test_summary_qp_block_counts_fallback_ticks_and_passes_solver_stats(constructed):
    table, touchdowns, _ = constructed
    qp = summarize(table, _config(), touchdowns, qp_stats={"median_solve_us": 42.0, "max_violation": float("nan")})["qp"]
    assert qp == {"ticks": TICKS, "not_ok": 2, "median_solve_us": 42.0, "max_violation": None,
                  "fallback_ticks": {"landing_relaxed": 1, "braking": 1, "collisions_relaxed": 0}}


def test_summary_rejects_touchdowns_of_unknown_uavs(constructed):
    table, touchdowns, _ = constructed
    with pytest.raises(ValueError, match="not in the ticks log"):
        summarize(table, _config(), {**touchdowns, 7: (1.0, 0.0)}, qp_stats={})


def test_write_summary_is_strict_json_equal_to_the_dict(constructed, tmp_path):
    table, touchdowns, _ = constructed
    summary = summarize(table, _config(), touchdowns, min_separation_m=float("inf"),
                        qp_stats={"median_solve_us": np.float64(3.5), "max_violation": np.float32(0.0)})
    path = write_summary(tmp_path / "summary.json", summary)

    def no_constants(name):
        raise AssertionError(f"non-JSON constant {name} in summary.json")

    loaded = json.loads(path.read_text(), parse_constant=no_constants)
    assert loaded == summary
    assert loaded["min_separation_m"] is None
    assert loaded["qp"]["median_solve_us"] == 3.5
    assert not list(tmp_path.glob("*.partial"))


# ---------------------------------------------------------------- figures

FIGURES = ["positions", "separation", "landing_barrier", "commands", "status", "trajectories",
           "landing_barrier_error_frame"]
MAGIC = {"png": b"\x89PNG\r\n\x1a\n", "pdf": b"%PDF", "svg": b"<?xml"}


def _is_figure(path, kind="png"):
    data = path.read_bytes()
    return data.startswith(MAGIC[kind]) and len(data) > 5000


def test_summary_min_distance_per_pair_from_the_ticks_or_the_caller(constructed):
    table, touchdowns, _ = constructed
    summary = summarize(table, _config(), touchdowns, pair_min_distance_m={"1-3": 0.25})
    assert summary["min_distance_m"]["1-2"] == pytest.approx(0.7)
    assert summary["min_distance_m"]["2-3"] == pytest.approx(10.0)
    assert summary["min_distance_m"]["1-3"] == 0.25


def test_plot_run_writes_every_figure(constructed, tmp_path):
    table, touchdowns, _ = constructed
    config = _config()
    summary = summarize(table, config, touchdowns, qp_stats={})
    before = np.linspace(-3.0, 0.0, 16, endpoint=False)
    tracks = {g.id: np.column_stack([before, g.start[0] + 0.2 * before, np.zeros_like(before),
                                     np.full_like(before, 0.1)]) for g in config.ugvs}
    paths = plot_run(table, config, summary, tmp_path / "figures", ugv_tracks=tracks)
    assert [p.name for p in paths] == [f"{name}.png" for name in FIGURES]
    assert all(p.parent == tmp_path / "figures" and _is_figure(p) for p in paths)


@pytest.mark.parametrize("kind", ["pdf", "svg"])
def test_plot_run_writes_vector_figures_in_the_format_asked(constructed, tmp_path, kind):
    table, touchdowns, _ = constructed
    config = _config()
    paths = plot_run(table, config, summarize(table, config, touchdowns), tmp_path, figure_format=kind)
    assert [p.name for p in paths] == [f"{name}.{kind}" for name in FIGURES]
    assert all(_is_figure(p, kind) for p in paths)


def test_plot_run_of_a_20_s_three_uav_50_hz_run_writes_every_figure(tmp_path):
    t = np.arange(0.0, 20.0, 0.02)
    n = 3
    pad = np.zeros((t.size, n, 3))
    pad[:, :, 0] = 0.2 * t[:, None] + np.array([0.0, 1.0, 2.0])
    pad[:, :, 2] = 0.1
    decay = np.exp(-t)[:, None, None]
    position = pad + decay * np.array([[2.0, -2.0, 1.0], [-2.0, 2.0, 1.0], [0.0, 1.0, 1.5]])
    velocity = np.gradient(position, t, axis=0)
    h = position[:, :, 2] - pad[:, :, 2]
    status = [["ok"] * n] * t.size
    table = _write_run(tmp_path / "ticks.csv", t, [1, 2, 3], position, velocity, pad, np.zeros_like(pad), h, status)
    config = _config()
    summary = summarize(table, config, {1: (18.0, 0.01), 2: (19.0, 0.02), 3: None}, qp_stats={})
    paths = plot_run(table, config, summary, tmp_path)
    assert sorted(p.name for p in paths) == sorted(f"{name}.png" for name in FIGURES)
    assert all(_is_figure(p) for p in paths)


def test_time_axes_end_after_the_last_touchdown_or_run_to_the_end():
    t = np.arange(0.0, 20.0, 0.02)
    assert time_window(t, [4.0, 6.0]) == (0.0, 8.0)  # at least 2 s after the last touchdown
    assert time_window(t, [4.0, 16.0]) == (0.0, pytest.approx(18.4))  # 15 % of the time to it
    assert time_window(t, [4.0, None]) == (0.0, pytest.approx(19.98))  # someone did not land
    assert time_window(t, [19.5]) == (0.0, pytest.approx(19.98))  # never past the run


def test_separation_figure_names_the_closest_pair_and_whether_it_broke_its_distance():
    t = np.linspace(0.0, 10.0, 101)
    distance = np.column_stack([2.0 + np.sin(t), 3.0 - 0.25 * t, np.full_like(t, 5.0)])
    figure = separation_figure(t, distance, ["UAVs 1-2", "UAVs 1-3", "UAVs 2-3"], np.array([0.5, 0.6, 0.5]),
                               "pairs", "t (s)")
    title = figure.axes[0].get_title()
    assert "closest: UAVs 1-3, 0.500 m at 10.00 s, BELOW the 0.60 m it must keep" in title
    kept = separation_figure(t, distance[:, [0]], ["UAVs 1-2"], np.array([0.5]), "pairs", "t (s)")
    assert "closest: UAVs 1-2, 1.000 m at 4.70 s, above the 0.50 m it must keep" in kept.axes[0].get_title()


def test_trajectories_in_3d_use_one_scale_for_every_axis(constructed, tmp_path):
    table, touchdowns, _ = constructed
    config = _config()
    figure = _trajectories_figure(table.per_uav(), config, [None] * 3, {})
    ax3d = figure.axes[0]
    spans = np.array([np.ptp(ax3d.get_xlim()), np.ptp(ax3d.get_ylim()), np.ptp(ax3d.get_zlim())])
    box = np.array(ax3d.get_box_aspect())
    np.testing.assert_allclose(box / box[0], spans / spans[0], rtol=1e-6)
