"""``safeland campaign``: one trial through the full MAVLink and Zenoh loop, its record and its overrides."""
from __future__ import annotations

import json
import subprocess

import pytest
import yaml

from test_supervisor_live import CLI


@pytest.mark.slow
def test_one_trial_is_flown_recorded_and_summarized_with_its_overrides(tmp_path):
    out, report = tmp_path / "runs", tmp_path / "campaign.json"
    done = subprocess.run(CLI + ["campaign", "--trials", "1", "--uavs", "2", "--timeout", "90",
                                 "--set", "supervisor.latency_margin_max_m=0.1", "--out", str(out),
                                 "--json", str(report)], capture_output=True, text=True, timeout=150)
    assert done.returncode == 0, done.stderr[-2000:]
    campaign = json.loads(report.read_text())
    trial = campaign["trials"][0]
    assert trial["seed"] == 0 and trial["exit_status"] == 0
    assert trial["landed"] == {"1": True, "2": True}, trial["not_landed"]
    assert trial["min_separation_m"] >= 0.5
    assert trial["max_latency_margin_m"] <= 0.1 + 1e-9
    assert set(trial["inputs"]) >= {"uav_dropped", "ugv_received", "ugv_rejected", "setpoints_blocked"}
    assert campaign["summary"]["trials"] == 1 and campaign["summary"]["landing_success_rate"] == 1.0
    assert campaign["summary"]["min_separation_m"]["min"] == trial["min_separation_m"]
    flown = yaml.safe_load((out / "trial-0.yaml").read_text())  # the config the trial flew, overrides in it
    assert flown["supervisor"]["latency_margin_max_m"] == 0.1
    assert flown["control"]["barrier"]["tau_fast_ratio"] == 0.28
    assert (out / "trial-0" / "flight.tlog").stat().st_size > 0
