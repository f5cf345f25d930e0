"""Every bad input gets one line on stderr naming what is wrong, and exit status 2, never a traceback.

One table: ``(argv, expected exit status, words the stderr line must hold)``. ``{name}`` in an
argument is a path or port the ``inputs`` fixture prepares (a file, a folder holding a run, a
UDP port in use, ...). Each row runs ``safeland`` in this process.
"""
import os
import socket
import subprocess
import sys

import pytest

from gcs.cli import main
from gcs.config import dump_config, load_config
from gcs.inputs import bundled_config
from support.paths import REPO

SHIPPED = "scenario1"
CROSSING = REPO / "tests" / "data" / "px4-two-crossing.tlog"

CASES = [
    # the command line itself
    ([], 2, ["the following arguments are required: COMMAND"]),
    (["frobnicate"], 2, ["invalid choice: 'frobnicate'"]),
    (["simulate"], 2, ["safeland simulate", "required: config"]),
    # configs: by name or path
    (["simulate", "nosuch"], 2, ["nosuch: no such file, and no shipped config of that name", "scenario2-px4"]),
    (["simulate", "missing/dir/x.yaml"], 2, ["missing/dir/x.yaml: cannot read: No such file or directory"]),
    (["simulate", "{folder}"], 2, ["cannot read: Is a directory"]),
    (["simulate", "{binary}"], 2, ["binary.yaml: not a text file"]),
    (["simulate", "{yaml_syntax}"], 2, ["syntax.yaml: not valid YAML: line 2, column 6: mapping values are not allowed"]),
    (["simulate", "{bad_field}"], 2, ["field.yaml: invalid config", "uavs.0.radius_m"]),
    (["simulate", SHIPPED, "--set", "control.rate_hz"], 2, ["override 'control.rate_hz' is not of the form path=value"]),
    (["simulate", SHIPPED, "--set", "control.nope=1"], 2, ["control.nope: Extra inputs are not permitted"]),
    (["simulate", SHIPPED, "--set", "uavs.9.tau_s=1"], 2, ["uavs.9: index 9 out of range (3 items)"]),
    (["simulate", SHIPPED, "--set", "control.rate_hz=[1"], 2, ["the value is not valid YAML", "line 1, column 3"]),
    (["simulate", SHIPPED, "--set", "control.rate_hz=-3"], 2, ["control.rate_hz", "greater than 0"]),
    (["simulate", SHIPPED, "--set", "uavs.0.mavlink.url=bogus:xyz"], 2,
     ["uavs.0.mavlink.url", "'bogus:xyz' is not a connection string"]),
    # simulate's options
    (["simulate", SHIPPED, "--duration", "-5"], 2, ["argument --duration: -5 is not above 0"]),
    (["simulate", SHIPPED, "--duration", "0"], 2, ["argument --duration: 0 is not above 0"]),
    (["simulate", SHIPPED, "--duration", "abc"], 2, ["argument --duration: 'abc' is not a number"]),
    (["simulate", SHIPPED, "--duration", "nan"], 2, ["argument --duration: 'nan' is not a finite number"]),
    (["simulate", SHIPPED, "-v", "--duration", "inf"], 2, ["'inf' is not a finite number"]),
    (["simulate", SHIPPED, "--out", "{file}"], 2, ["argument --out", "a_file: exists and is not a folder"]),
    (["simulate", SHIPPED, "--out", "{file}/run"], 2, ["argument --out", "is a file, not a folder"]),
    (["simulate", SHIPPED, "--dynamics", "rocket"], 2, ["argument --dynamics: invalid choice: 'rocket'"]),
    (["simulate", SHIPPED, "--format", "jpg"], 2, ["argument --format: invalid choice: 'jpg'"]),
    # scenario
    (["scenario", "random", "--uavs", "0"], 2, ["argument --uavs: 0 is not at least 1"]),
    (["scenario", "random", "--uavs", "1"], 2, ["argument --uavs: 1: a random scenario needs at least 2 UAV-UGV pairs"]),
    (["scenario", "random", "--uavs", "3", "--out", "missing/dir/x.yaml"], 2,
     ["argument --out: missing/dir/x.yaml: the folder missing/dir does not exist"]),
    (["scenario", "random", "--uavs", "3", "--out", "{folder}"], 2, ["is a folder, expected a file name"]),
    (["scenario", "random", "--uavs", "3", "--spacing", "-1"], 2, ["argument --spacing: -1 is not above 0"]),
    (["scenario", "random", "--uavs", "3", "--seed", "-2"], 2, ["argument --seed: -2 is below 0"]),
    # bench
    (["bench", "filter", "--uavs", "abc"], 2, ["argument --uavs: 'abc' is not an integer"]),
    (["bench", "filter", "--uavs", "3,1"], 2, ["argument --uavs: 3,1: 1 is below 2"]),
    (["bench", "filter", "--uavs", ","], 2, ["expected comma-separated integers"]),
    (["bench", "filter", "--solvers", "gurobi"], 2, ["argument --solvers", "daqp, osqp"]),
    (["bench", "filter", "--orders", "3"], 2, ["argument --orders", "expected comma-separated words of 1, 2"]),
    (["bench", "filter", "--ticks", "0"], 2, ["argument --ticks: 0 is not at least 1"]),
    (["bench", "filter", "--tau-fast-ratio", "1.5"], 2, ["tau_fast_ratio must be in (0, 1], got 1.5"]),
    (["bench", "sim", "--json", "missing/dir/x.json"], 2, ["the folder missing/dir does not exist"]),
    (["bench", "supervisor", "--seconds", "-1"], 2, ["argument --seconds: -1 is not above 0"]),
    # supervise, demo, sim, router: files, ports, keys, run folders
    (["supervise", SHIPPED, "--set", "uavs.0.mavlink.url=udpin:127.0.0.1:{udp_in_use}", "--out", "{new_run}"], 2,
     ["cannot open the vehicle links: UAV 1: cannot open udpin:127.0.0.1:", "Address already in use"]),
    (["supervise", SHIPPED, "--signing-key", "missing.key"], 2, ["argument --signing-key: missing.key: no such file"]),
    (["supervise", SHIPPED, "--signing-key", "{short_key}", "--out", "{new_run}"], 2,
     ["short.key: a signing key is 32 bytes or 64 hexadecimal characters"]),
    (["supervise", SHIPPED, "--out", "{run}"], 2, ["holds a run; choose another --out"]),
    (["supervise", SHIPPED, "--run-dir", "{run}"], 2, ["holds a run; choose another --out"]),
    (["supervise", SHIPPED, "--speed", "0"], 2, ["argument --speed: 0 is not above 0"]),
    (["demo", "--speed", "-1"], 2, ["argument --speed: -1 is not above 0"]),
    (["demo", "--out", "{run}"], 2, ["holds a run; choose another --out"]),
    (["demo", "nosuch", "--no-live"], 2, ["nosuch: no such file, and no shipped config"]),
    (["sim", SHIPPED, "--gcs-port", "70000"], 2, ["argument --gcs-port: 70000: a UDP port is 1-65535 (0: none)"]),
    (["sim", SHIPPED, "--speed", "fast"], 2, ["argument --speed: 'fast': a speed is a positive number, 0 or 'max'"]),
    (["sim", SHIPPED, "--faults", "loss=2"], 2, ["--faults"]),
    (["sim", "{zenoh_in_use}", "--only", "ugvs", "--duration", "1"], 2,
     ["cannot open the endpoints: zenoh: cannot open a session listening on", "Address already in use"]),
    (["sim", SHIPPED, "--signing-key", "{short_key}"], 2, ["short.key: a signing key is 32 bytes"]),
    (["router", SHIPPED], 2, ["zenoh.connect: the router listens there; it is empty"]),
    (["router", "{unreadable_password}"], 2, ["zenoh.auth.password_file: cannot read", "No such file or directory"]),
    # replay: run folders and logs of the wrong kind
    (["replay", "nowhere"], 2, ["nowhere: no such run folder or tlog file"]),
    (["replay", "{folder}"], 2, ["not a SafeLand run folder (no snapshots.jsonl"]),
    (["replay", "{bad_field}"], 2, ["field.yaml: not a MAVLink log: no complete record in it"]),
    (["replay", "{garbage}"], 2, ["garbage.tlog: not a MAVLink log", "BAD_DATA"]),
    (["replay", "{empty}"], 2, ["empty.tlog: not a MAVLink log: no complete record in it"]),
    (["replay", "{truncated}"], 2, ["truncated.tlog: not a MAVLink log", "TORN_RECORD"]),
    (["replay", "{crossing}", "--config", SHIPPED], 2, ["--config is for a run folder; a tlog takes --shadow CONFIG"]),
    (["replay", "{crossing}", "--origin", "47.3,8.5"], 2, ["argument --origin: '47.3,8.5': expected LAT,LON,ALT"]),
    (["replay", "{crossing}", "--origin", "95,8.5,400"], 2, ["latitude within +-90"]),
    (["replay", "{crossing}", "--shadow", SHIPPED], 2,
     ["no positions of UAV 1 (MAVLink system 1) in the log (vehicles: [4, 5])"]),
    (["replay", "{crossing}", "--radius", "0"], 2, ["argument --radius: 0 is not above 0"]),
    # campaign, identify, study
    (["campaign", "--faults", "loss=2"], 2, ["argument --faults: 'loss=2'"]),
    (["campaign", "--jobs", "0"], 2, ["argument --jobs: 0 is not at least 1"]),
    (["campaign", "--trials", "-1"], 2, ["argument --trials: -1 is not at least 1"]),
    (["campaign", "--uavs", "1"], 2, ["at least 2 UAV-UGV pairs"]),
    (["identify", SHIPPED, "--step", "0"], 2, ["argument --step: 0 is not above 0"]),
    (["study", "all"], 2, ["argument table: invalid choice: 'all'"]),
    (["study", "law", "--out", "{folder}"], 2, ["argument --out", "is a folder, expected a file name"]),
    (["study", "robustness", "--seeds", "5-3"], 2, ["--seeds: expected N >= 0 or 0 <= A <= B, got '5-3'"]),
    (["study", "robustness", "--dead-time", "2"], 2, ["--dead-time must be in [0, 1] s"]),
    (["study", "robustness", "--cells", "{folder}"], 2, ["argument --cells", "is a folder, expected a file name"]),
    (["bench", "filter", "--tau-max", "1", "--tau-fast-ratio", "0.5"], 2, ["--tau-max needs --tau-fast-ratio 1"]),
]


@pytest.fixture
def inputs(tmp_path):
    """The paths and ports the table refers to; sockets held open for the test."""
    folder = tmp_path / "a_folder"
    folder.mkdir()
    (tmp_path / "a_file").write_text("x")
    run = tmp_path / "a_run"
    run.mkdir()
    (run / "config.yaml").write_text("name: x\n")
    (tmp_path / "binary.yaml").write_bytes(bytes(range(256)))
    (tmp_path / "syntax.yaml").write_text("name: x\n  bad: [1, 2\n")
    shipped = bundled_config(SHIPPED).read_text()
    (tmp_path / "field.yaml").write_text(shipped.replace("radius_m: 0.25", "radius_m: -0.25", 1))
    (tmp_path / "short.key").write_bytes(b"0123456789")
    (tmp_path / "garbage.tlog").write_bytes(bytes((k * 7919) % 251 for k in range(20_000)))
    (tmp_path / "empty.tlog").write_bytes(b"")
    (tmp_path / "truncated.tlog").write_bytes(CROSSING.read_bytes()[:5])
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    udp.bind(("127.0.0.1", 0))
    tcp = socket.socket()
    tcp.bind(("127.0.0.1", 0))
    tcp.listen()
    config = load_config(bundled_config(SHIPPED), [f"zenoh.listen=[tcp/127.0.0.1:{tcp.getsockname()[1]}]"])
    (tmp_path / "zenoh.yaml").write_text(dump_config(config))
    auth = load_config(bundled_config(SHIPPED), ["zenoh.connect=[tcp/127.0.0.1:1]", "zenoh.auth.user=u",
                                                 f"zenoh.auth.password_file={tmp_path / 'no-password'}",
                                                 f"zenoh.auth.dictionary_file={tmp_path / 'no-dictionary'}"])
    (tmp_path / "auth.yaml").write_text(dump_config(auth))
    names = {"folder": folder, "file": tmp_path / "a_file", "run": run, "new_run": tmp_path / "new_run",
             "binary": tmp_path / "binary.yaml", "yaml_syntax": tmp_path / "syntax.yaml",
             "bad_field": tmp_path / "field.yaml", "short_key": tmp_path / "short.key",
             "garbage": tmp_path / "garbage.tlog", "empty": tmp_path / "empty.tlog",
             "truncated": tmp_path / "truncated.tlog", "crossing": CROSSING, "udp_in_use": udp.getsockname()[1],
             "zenoh_in_use": tmp_path / "zenoh.yaml", "unreadable_password": tmp_path / "auth.yaml"}
    cwd = os.getcwd()
    os.chdir(tmp_path)  # relative names ("missing/dir", "nowhere") resolve here, outside the repository
    try:
        yield {k: str(v) for k, v in names.items()}
    finally:
        os.chdir(cwd)
        udp.close()
        tcp.close()


@pytest.mark.parametrize("argv, status, words", CASES, ids=[" ".join(c[0]) or "(nothing)" for c in CASES])
def test_a_bad_input_is_one_line_on_stderr_and_exit_2(inputs, capsys, argv, status, words):
    code = main([word.format(**inputs) for word in argv])
    out, err = capsys.readouterr()
    assert code == status, err
    assert "Traceback" not in err
    assert len(err.strip().splitlines()) == 1, err
    for word in words:
        assert word in err
    assert out == "", "nothing on stdout for a bad input"


def test_version_and_help_are_plain_text():
    done = subprocess.run([sys.executable, "-m", "gcs.cli", "--version"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and done.stdout.strip().startswith("safeland 0.")
    for command in ("simulate", "sim", "supervise", "demo", "replay", "identify", "study", "scenario", "bench",
                    "campaign", "router"):
        done = subprocess.run([sys.executable, "-m", "gcs.cli", command, "--help"], capture_output=True, text=True,
                              timeout=60)
        assert done.returncode == 0, done.stderr
        for markup in ("``", ":mod:", ":class:", ":func:", ":meth:", ":data:"):
            assert markup not in done.stdout, f"{command} --help shows {markup}"
        assert "-v, --verbose" in done.stdout, f"{command} takes -v after the command"
