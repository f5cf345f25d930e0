"""Figures of one test-bed flight (genuine PX4 or ``safeland sim``), from what it left on disk.

A flight folder (``support.px4_flight.write_verdict``) holds ``verdict.json``, ``truth.npz``
(true trajectories, ``time.monotonic()`` s, world ENU m) and the supervisor's run folder
(``events.jsonl`` on the supervisor's clock, ``clock.json`` pairing that clock with the
monotonic and unix clocks, ``flight.tlog`` with every message by unix receive time). From them:

- take-off time per UAV: from the supervisor's arm command (phase ``arm`` -> ``takeoff``) to
  the true height first 0.5 m above its start (s);
- estimate error p95: GLOBAL_POSITION_INT (what the supervisor flies on) against the truth
  interpolated at its receive time, horizontal and vertical (m), armed samples only;
- landing error: the true touchdown distance from the pad centre (``verdict.json``, m);
- separation: the true smallest distance between two UAVs (``verdict.json``, m).

``python -m support.flight_figures LABEL=FOLDER ...`` (from ``tests/``) prints one Markdown
table row per folder.
"""
from __future__ import annotations

import json
import os
import sys
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
import pymap3d
import yaml
from pymavlink import mavutil

#: a UAV this much above its start (true, m) has taken off
LIFTED_M = 0.5


def _armed_windows(events: list[dict]) -> dict[int, tuple[float, float]]:
    """Per UAV, (arm, end) on the supervisor's clock: from the arm phase to disarm or the last event."""
    windows: dict[int, list[float]] = {}
    for e in events:
        uav = e.get("uav")
        if uav is None or "to" not in e:
            continue
        if e["to"] == "arm":
            windows[uav] = [e["time"], np.inf]
        elif uav in windows and e["to"] in ("disarm", "landed", "failed"):
            windows[uav][1] = min(windows[uav][1], e["time"])
    return {uav: (a, b) for uav, (a, b) in windows.items()}


def figures(folder: Path) -> dict:
    """The figures of the flight in ``folder`` (see the module docstring)."""
    verdict = json.loads((folder / "verdict.json").read_text())
    config = yaml.safe_load((folder / "flight-config.yaml").read_text())
    origin = config["origin"]
    lat0, lon0, alt0 = origin["lat_deg"], origin["lon_deg"], origin["alt_m"]
    run = folder / "run"
    clock = json.loads((run / "clock.json").read_text())
    speed = float(clock.get("speed", 1.0))
    events = [json.loads(line) for line in (run / "events.jsonl").read_text().splitlines() if line.strip()]
    truth = np.load(folder / "truth.npz")
    system_of = {u["id"]: u["mavlink"].get("system_id") or u["id"] for u in config["uavs"]}

    def monotonic(t_supervisor: float) -> float:
        return clock["monotonic_s"] + t_supervisor / speed

    takeoff = {}
    windows = _armed_windows(events)
    for uav, (armed, _) in windows.items():
        t, p = truth[f"uav{uav}_t"], truth[f"uav{uav}_position"]
        start = monotonic(armed)
        before = p[t <= start]
        ground = before[-1, 2] if len(before) else p[0, 2]
        lifted = np.flatnonzero((t > start) & (p[:, 2] > ground + LIFTED_M))
        takeoff[uav] = float(t[lifted[0]] - start) if lifted.size else None

    horizontal, vertical = [], []
    uav_of = {s: u for u, s in system_of.items()}
    log = mavutil.mavlink_connection(str(run / "flight.tlog"))
    while (msg := log.recv_match(type="GLOBAL_POSITION_INT")) is not None:
        uav = uav_of.get(msg.get_srcSystem())
        if uav not in windows:
            continue
        t_mono = msg._timestamp - clock["unix_s"] + clock["monotonic_s"]
        a, b = windows[uav]
        if not monotonic(a) <= t_mono <= monotonic(b):
            continue
        t, p = truth[f"uav{uav}_t"], truth[f"uav{uav}_position"]
        if not t[0] <= t_mono <= t[-1]:
            continue
        true = [np.interp(t_mono, t, p[:, k]) for k in range(3)]
        e, n, u = pymap3d.geodetic2enu(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3, lat0, lon0, alt0)
        horizontal.append(float(np.hypot(e - true[0], n - true[1])))
        vertical.append(float(abs(u - true[2])))
    p95 = (lambda x: float(np.percentile(x, 95)) if x else None)
    return {"takeoff_s": takeoff, "estimate_p95_m": (p95(horizontal), p95(vertical)),
            "touchdown_error_m": {int(k): v for k, v in verdict["touchdown_error_m"].items()},
            "min_separation_m": verdict["min_separation_m"], "phases": verdict["phases"], "status": verdict["status"]}


def row(label: str, f: dict) -> str:
    """One Markdown table row of :func:`figures`."""
    def spread(values) -> str:
        v = [x for x in values if x is not None]
        return f"{min(v):.2f}-{max(v):.2f}" if v else "none"
    h, v = f["estimate_p95_m"]
    landed = sum(1 for p in f["phases"].values() if p == "landed")
    return (f"| {label} | {landed}/{len(f['phases'])} | {spread(f['takeoff_s'].values())} | "
            f"{h:.2f} / {v:.2f} | {spread(f['touchdown_error_m'].values())} | {f['min_separation_m']:.2f} |")


def main(argv: list[str]) -> int:
    print("| flight | landed | take-off s | estimate error p95 m (horizontal / vertical) | landing error m | "
          "min separation m |")
    print("|---|---|---|---|---|---|")
    for arg in argv:
        label, _, folder = arg.partition("=")
        print(row(label, figures(Path(folder))))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
