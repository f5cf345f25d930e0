"""``safeland campaign``: one trial through the full MAVLink and Zenoh loop, its record and its overrides."""
from __future__ import annotations

import json
import signal
import subprocess
from pathlib import Path

import pytest
import yaml

from support.live import CLI, loopback_config, wait_for_law_ticks, wait_for_phase


@pytest.mark.slow
def test_one_trial_is_flown_recorded_and_summarized_with_its_overrides(tmp_path):
    out, report = tmp_path / "runs", tmp_path / "campaign.json"
    done = subprocess.run(CLI + ["campaign", "--trials", "1", "--uavs", "2", "--timeout", "90",
                                 "--set", "supervisor.latency_margin_max_m=0.1", "--out", str(out),
                                 "--json", str(report)], capture_output=True, text=True, timeout=300)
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
    assert 0.0 < trial["simulator_pace"] < 1.5  # simulated seconds per supervisor second (a busy machine: less)
    assert campaign["summary"]["simulator_pace_min"] == trial["simulator_pace"]
    assert campaign["summary"]["trials_simulator_behind"] == int(trial["simulator_pace"] < 0.95)
    flown = yaml.safe_load((out / "trial-0.yaml").read_text())  # the config the trial flew, overrides in it
    assert flown["supervisor"]["latency_margin_max_m"] == 0.1
    assert flown["control"]["barrier"]["tau_fast_ratio"] == 0.28
    assert (out / "trial-0" / "flight.tlog").stat().st_size > 0


def _children(pid: int) -> set[int]:
    """Process ids whose parent is ``pid`` (from /proc)."""
    found = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            found.add(int(stat.parent.name))
    return found


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.slow
@pytest.mark.parametrize("command", ["campaign", "demo"])
def test_sigterm_ends_the_running_flight_cleanly_and_leaves_no_process(tmp_path, command):
    """SIGTERM to ``safeland campaign`` or ``demo``: its simulator and supervisor stop, no new trial starts, exit 130."""
    out = tmp_path / "runs"
    args = (["campaign", "--trials", "3", "--uavs", "2", "--jobs", "1", "--out", str(out)] if command == "campaign"
            else ["demo", str(loopback_config(tmp_path)), "--no-live", "--out", str(out)])
    process = subprocess.Popen(CLI + args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    run_dir = out / "trial-0" if command == "campaign" else out
    try:
        assert wait_for_phase(run_dir, "landing", 120), "the flight never started"
        assert wait_for_law_ticks(run_dir, 20), "the law never ran"  # so that there is a summary to write
        children = _children(process.pid)
        assert len(children) == 2  # the simulator and the supervisor
        process.send_signal(signal.SIGTERM)
        assert process.wait(60) == 130, process.stderr.read()[-2000:]
        assert not any(_alive(pid) for pid in children)
        if command == "campaign":
            assert not (out / "trial-1").exists()
        summary = json.loads(((out / "trial-0") if command == "campaign" else out).joinpath("summary.json").read_text())
        assert not all(summary["landed"].values())  # stopped mid-landing, and its logs closed on the way out
    finally:
        if process.poll() is None:
            process.kill()


def test_simulator_pace_is_simulated_time_over_supervisor_time_for_the_slowest_ugv(tmp_path):
    from gcs.campaign import simulator_pace

    states = tmp_path / "ugv_states.jsonl"
    lines = [json.dumps({"arrived": a, "id": 1, "t": 10.0 + a}) for a in (1.0, 4.0, 11.0)]
    lines += [json.dumps({"arrived": a, "id": 2, "t": 10.0 + 0.7 * a}) for a in (1.0, 11.0)]
    states.write_text("\n".join(lines) + '\n{"arrived": 12.0, "id"')  # a torn last line
    assert simulator_pace(states) == pytest.approx(0.7)
    assert simulator_pace(states, least_span_s=20.0) is None
    assert simulator_pace(tmp_path / "missing.jsonl") is None


@pytest.mark.parametrize("paces, flown, rerun", [([1.0], 1, 0), ([0.7, 1.0], 2, 1), ([0.7, 0.6, 0.9], 2, 1),
                                                 ([None], 1, 0)])
def test_a_trial_whose_simulator_fell_behind_is_flown_again_at_most_reruns_times(paces, flown, rerun):
    import threading

    from gcs.campaign import fly_until_paced

    attempts = []

    def fly(number):
        attempts.append(number)
        return {"simulator_pace": paces[number], "min_separation_m": 0.6 + number, "landed": {"1": True}}

    record = fly_until_paced(fly, reruns=1, speed=1.0, stop=threading.Event())
    assert attempts == list(range(flown))
    assert record["simulator_pace"] == paces[flown - 1]
    assert [e["simulator_pace"] for e in record["earlier_attempts"]] == paces[:rerun]


def test_the_summary_counts_trials_flown_again_and_what_their_earlier_attempts_came_to():
    from gcs.campaign import summarize_campaign

    def record(separation, pace, earlier=()):
        return {"landed": {"1": True}, "min_separation_m": separation, "simulator_pace": pace,
                "failsafe_events": [], "inputs": {}, "earlier_attempts": list(earlier)}

    trials = [record(0.9, 1.0), record(0.8, 0.99, [{"simulator_pace": 0.7, "min_separation_m": 0.45,
                                                     "landed": {"1": False}}]), record(0.7, 0.8)]
    summary = summarize_campaign(trials, speed=1.0)
    assert summary["min_separation_m"]["min"] == 0.7 and summary["trials_under_0_5_m"] == 0
    assert summary["trials_rerun_behind"] == 1 and summary["earlier_attempts_min_separation_m"] == 0.45
    assert summary["trials_simulator_behind"] == 1 and summary["simulator_pace_min"] == 0.8
