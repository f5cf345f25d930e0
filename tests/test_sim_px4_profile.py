"""The judge: shared/tools/px4_profile.py flies a simulated UAV through its ~95 s sequence and
compares it with the genuine PX4 SITL recording: no categorical mismatch, every number within
the probe's tolerances. Left out of the stream comparison: the three message types pymavlink
2.4.50 cannot encode (LINK_NODE_STATUS, TIME_ESTIMATE_TO_TARGET, CURRENT_EVENT_SEQUENCE)."""
from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from support.paths import shared_folder
from support.sim import free_port, scenario, start_sim, stop_sim, write_config

SHARED = shared_folder()
PROBE = SHARED / "tools" / "px4_profile.py"
REFERENCE = SHARED / "reference" / "px4-sih-profile.json"
IGNORED = "LINK_NODE_STATUS,TIME_ESTIMATE_TO_TARGET,CURRENT_EVENT_SEQUENCE"
STARVED = ("\nThis pattern (a failsafe in the unsupported-frame phase, steps without samples) is the probe "
           "starved of CPU: it pauses its 20 Hz setpoints for its step fits (~0.15 s idle) right before "
           "0.8 s of ignored setpoints, so on a busy machine any PX4-faithful vehicle trips COM_OF_LOSS_T. "
           "Run it on an idle machine.")


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="the simulator's AUTO.LAND lands too slowly: contact to landed 6.2-6.8 s against "
                   "genuine PX4's 1.4-3.3 s (its thrust-based land detector, docs/simulator.md)")
@pytest.mark.skipif(not PROBE.exists() or not REFERENCE.exists(), reason="shared/ (probe and PX4 reference) not beside the repo")
def test_px4_profile_matches_genuine_px4(tmp_path):
    for attempt in range(2):  # a second run only when the first shows the probe starved of CPU
        out = _probe(tmp_path / f"attempt{attempt}")
        summary = re.search(r"summary: (\d+) matched, (\d+) categorical mismatches, (\d+) numbers out of tolerance",
                            out.stdout)
        assert summary, out.stdout + out.stderr
        starved = "unsupported_frame.reacted" in out.stdout or "(missing)" in out.stdout
        conforming = out.returncode == 0 and summary.group(2) == "0" and summary.group(3) == "0"
        if conforming or not starved:
            break
    hint = STARVED if starved else ""
    assert out.returncode == 0 and summary.group(2) == "0", out.stdout + hint
    assert summary.group(3) == "0", out.stdout + hint


def _probe(folder: Path) -> subprocess.CompletedProcess:
    """One probe run against a fresh simulated UAV."""
    folder.mkdir()
    port = free_port()
    data = scenario(1, [port])
    data["ugvs"][0]["start"] = [10.0, 10.0, 0.1]
    proc = start_sim(write_config(folder, data), "--only", "uavs")
    try:
        return subprocess.run([sys.executable, str(PROBE), "--url", f"udpin:127.0.0.1:{port}", "--out",
                               str(folder / "profile.json"), "--compare", str(REFERENCE), "--ignore-msgs", IGNORED,
                               "--quiet"], capture_output=True, text=True, timeout=180)
    finally:
        assert stop_sim(proc) == 0
