"""The bowl-shaped landing boundary in closed loop: climbing back to it from below, transiting high, landing.

A UAV that starts below its boundary (on another UGV, on the ground far from its pad) is asked by its
landing row to climb at the recovery speed, inside the box: the QP stays feasible (no fallback tick)
and the nominal command, which tracks the pad at pad height, does not climb by itself.
"""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.config import ControlConfig, parse_config, with_overrides
from gcs.control.filter import per_axis_tau
from gcs.control.rows import LawGains, landing_rows
from gcs.harness import run_closed_loop
from gcs.logs.ticks import read_ticks
from gcs.scenarios import circle_swap_scenario

SIGMA = 2.0
RECOVERY = ControlConfig().barrier.recovery_speed_mps


def _climbing_fleet(order: int, dynamics: str) -> dict:
    """UAV 1 rides UGV 2 (moving at 0.5 m/s) and must land on UGV 1, 8 m away; UAV 2 stands on the ground
    8 m on the other side of UGV 1 and must land on UGV 2: both start about a clearance below their boundaries."""
    return {
        "name": f"climb-order{order}-{dynamics}",
        "control": {"barrier": {"order": order}},
        "sim": {"dynamics": dynamics, "duration_s": 20.0},
        "ugvs": [{"id": 1, "start": [0.0, 0.0, 0.1]},
                 {"id": 2, "start": [8.0, 0.0, 0.1], "motion": {"kind": "constant", "velocity": [0.0, 0.5, 0.0]}}],
        "uavs": [{"id": 1, "target_ugv": 1, "start_on_ugv": 2, "tau_s": [0.8, 0.5]},
                 {"id": 2, "target_ugv": 2, "start": [-8.0, 0.0, 0.0], "tau_s": [0.8, 0.5]}],
    }


@pytest.mark.parametrize("order, dynamics", [(1, "kinematic"), (2, "quadrotor")])  # each order on the vehicle it models
def test_uavs_below_their_boundary_are_climbed_back_by_the_rows_inside_the_box(tmp_path, order, dynamics):
    config = parse_config(_climbing_fleet(order, dynamics), "climbing fleet")
    barrier = config.control.barrier
    summary = run_closed_loop(config, tmp_path, dynamics=dynamics, plots=False).summary
    ticks = read_ticks(tmp_path / "ticks.csv").per_uav()
    assert np.isin(ticks.status, ["ok", "idle"]).all(), "a fallback fired: a row did not fit the box"
    assert ticks.h_landing[0].max() < -0.9 * barrier.clearance_m  # both start about a clearance below
    for k in range(2):
        h = ticks.h_landing[:, k]
        far_below = h < -0.6  # order 2 starts braking the climb earlier, as its lag asks
        assert far_below.sum() > 10
        pad_vz = ticks.pad_velocity[far_below, k, 2]
        climb, nominal_climb = ticks.command[far_below, k, 2] - pad_vz, ticks.nominal[far_below, k, 2] - pad_vz
        assert climb.min() >= 0.45 * RECOVERY, "the rows ask for the recovery climb"
        assert (climb - nominal_climb).min() >= 0.25, "the nominal command (to pad height) would not climb as fast"
        horizontal = ticks.nominal[far_below, k, :2] - ticks.pad_velocity[far_below, k, :2]
        assert np.abs(horizontal).max() < 1e-9, "far below its boundary the nominal has no horizontal tracking"
        assert ticks.command[:, k, 2].max() <= SIGMA / 2 + RECOVERY + 1e-9
        reached = np.flatnonzero(h >= -0.02)
        assert reached.size and ticks.t[reached[0]] <= 3.0
        assert np.diff(h[:reached[0]]).min() >= -1e-4, "h rises all the way up"
        e = ticks.position[:, k] - ticks.pad_position[:, k]
        far = (np.arange(h.size) >= reached[0]) & (np.hypot(e[:, 0], e[:, 1]) > barrier.cone_radius_m + 0.5)
        assert far.sum() > 20 and e[far, 2].min() >= barrier.clearance_m - 0.05, "transit stays at the clearance"
    assert all(summary["landed"].values()), summary["landing_time_s"]
    assert summary["min_separation_m"] >= 0.5


@settings(max_examples=200, deadline=None)
@given(x=st.floats(-4.0, 4.0), y=st.floats(-4.0, 4.0), depth=st.floats(1e-3, 3.0), climb=st.floats(0.0, 1.0),
       pad_speed=st.floats(0.0, 1.0), heading=st.floats(0.0, 2 * np.pi), tau_z=st.floats(0.05, 2.0),
       order=st.sampled_from([1, 2]))
def test_a_uav_below_its_boundary_can_meet_its_landing_row_inside_the_box(x, y, depth, climb, pad_speed, heading,
                                                                          tau_z, order):
    """Below the boundary and climbing at up to the recovery speed (with the horizontal velocity of its pad),
    a UAV's landing row asks for no more than the box gives; a recovery rate linear in ``h`` would not fit
    (``rho_l |h|`` is 10 m/s a clearance below)."""
    control = ControlConfig()
    barrier = control.barrier.model_copy(update={"order": order})
    tau = per_axis_tau(np.array([[0.8, tau_z]]))
    gains = LawGains.of(control.model_copy(update={"barrier": barrier}), tau)
    pad = np.array([[0.0, 0.0, 0.1]])
    pad_velocity = pad_speed * np.array([[np.cos(heading), np.sin(heading), 0.0]])
    e = np.array([[x, y, 0.0]])
    e[0, 2] = gains.shape.boundary(np.hypot(x, y)) - depth
    velocity = pad_velocity + [[0.0, 0.0, climb * RECOVERY]]
    rows = landing_rows(gains, pad + e, velocity, pad, pad_velocity, np.zeros((1, 3)))
    assert rows.h[0] == pytest.approx(-depth)
    assert rows.lb[0] <= SIGMA * np.abs(rows.a[0]).sum() - 0.1 * np.abs(rows.a[0, 2]), "no command in the box meets it"
    if order == 1 and depth > 0.5:
        linear = landing_rows(LawGains.of(control.model_copy(update={"barrier": barrier}), tau).__class__(
            **{**gains.__dict__, "recovery_speed": 1e9}), pad + e, velocity, pad, pad_velocity, np.zeros((1, 3)))
        assert linear.lb[0] > SIGMA * np.abs(linear.a[0]).sum()


@pytest.mark.parametrize("shape", ["paper", "bowl"])
def test_two_uavs_swapping_ends_8_m_apart_transit_at_the_clearance_only_under_the_bowl(tmp_path, shape):
    """The paper's boundary lets UAVs swapping ends fly at pad height far from their pads; the bowl holds them
    within 5 cm of its clearance there (``min_transit_height_m``), and both land."""
    config = with_overrides(circle_swap_scenario(2, radius_m=4.0), [f"control.barrier.landing_shape={shape}"])
    summary = run_closed_loop(config, tmp_path, dynamics="quadrotor", plots=False).summary
    lowest = min(summary["min_transit_height_m"].values())
    if shape == "bowl":
        assert lowest >= config.control.barrier.clearance_m - 0.05
    else:
        assert lowest < 0.05
    assert all(summary["landed"].values()) and summary["min_separation_m"] >= 0.5


def test_climb_gate_scales_the_horizontal_tracking_between_the_band_and_the_boundary():
    from gcs.control.nominal import climb_gate, nominal_command
    h = np.array([-1.0, -0.05, -0.025, 0.0, 0.3, -1.0])
    applies = np.array([True, True, True, True, True, False])
    gate = climb_gate(h, 0.05, applies)
    np.testing.assert_allclose(gate, [0.0, 0.0, 0.5, 1.0, 1.0, 1.0])
    np.testing.assert_array_equal(climb_gate(h, 0.0, applies), np.ones(6))
    position, target = np.zeros((6, 3)), np.tile([1.0, 2.0, 3.0], (6, 1))
    command = nominal_command(2.0, position, target, np.full((6, 3), 0.1), horizontal_gate=gate)
    np.testing.assert_allclose(command[:, :2], 0.1 + 2.0 * gate[:, None] * [1.0, 2.0])
    np.testing.assert_allclose(command[:, 2], 6.1)  # the vertical tracking is not gated
