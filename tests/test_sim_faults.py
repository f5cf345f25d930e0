"""Fault plans (sim_bridge.faults): the --faults SPEC grammar and what a faulty link does."""
from __future__ import annotations

import numpy as np
import pytest

from sim_bridge.faults import FaultPlan, FaultSpecError, FaultyLink, LinkFaults


def test_spec_sets_defaults_kinds_and_single_links():
    plan = FaultPlan.from_spec("loss=0.05,latency=0.05,jitter=0.02,blackout=10-12,ugv_pause=2:5-8,uav2.noise=0.02,ugv.loss=0.1")
    uav1, uav2 = plan.for_link("uav", 1), plan.for_link("uav", 2)
    assert (uav1.loss, uav1.latency_s, uav1.jitter_s, uav1.blackouts, uav1.noise_m) == (0.05, 0.05, 0.02, ((10.0, 12.0),), 0.0)
    assert uav2.noise_m == 0.02
    ugv2, ugv3 = plan.for_link("ugv", 2), plan.for_link("ugv", 3)
    assert ugv2.loss == 0.1 and ugv2.paused(6.0) and not ugv2.paused(8.0) and not ugv3.paused(6.0)


def test_blackouts_accumulate_and_negative_times_parse():
    plan = FaultPlan.from_spec("blackout=-3--1,uav1.blackout=4-5")
    assert plan.for_link("uav", 1).blackouts == ((-3.0, -1.0), (4.0, 5.0))
    assert plan.for_link("uav", 2).in_blackout(-2.0)


@pytest.mark.parametrize("spec", ["loss=2", "latency=-1", "blackout=5-3", "warp=1", "uavx.loss=0.1", "ugv_pause=5-8", "loss"])
def test_bad_specs_name_the_item(spec):
    with pytest.raises(FaultSpecError, match="fault item"):
        FaultPlan.from_spec(spec)


def test_mapping_form_matches_spec_form():
    mapping = {"loss": 0.05, "blackouts": [[10, 12]], "links": {"uav2": {"noise_m": 0.02}}, "ugv_pauses": {"2": [[5, 8]]}, "seed": 3}
    assert FaultPlan.from_mapping(mapping) == FaultPlan.from_spec("loss=0.05,blackout=10-12,uav2.noise=0.02,ugv_pause=2:5-8,seed=3")


def test_loss_rate_is_close_to_the_setting():
    link = FaultyLink[int](LinkFaults(loss=0.2), np.random.default_rng(1))
    passed = sum(link.offer(0.0, k) for k in range(10000))
    assert 7700 < passed < 8300 and link.dropped == 10000 - passed


def test_latency_holds_packets_until_due_and_blackout_drops():
    link = FaultyLink[str](LinkFaults(latency_s=0.1, jitter_s=0.05, blackouts=((1.0, 2.0),)), np.random.default_rng(0))
    assert not link.offer(0.0, "a")
    assert link.due(0.09) == []
    assert link.due(0.16) == ["a"]
    assert not link.offer(1.5, "b") and link.dropped == 1 and link.due(10.0) == []


def test_no_faults_pass_everything():
    link = FaultyLink[int](LinkFaults(), np.random.default_rng(0))
    assert all(link.offer(float(k), k) for k in range(100)) and not LinkFaults().active


def test_command_line_spec_overrides_the_mapping():
    plan = FaultPlan.from_mapping({"loss": 0.05, "blackouts": [[1, 2]]}, "loss=0.2,blackout=3-4")
    assert plan.for_link("uav", 1).loss == 0.2 and plan.for_link("uav", 1).blackouts == ((1.0, 2.0), (3.0, 4.0))
