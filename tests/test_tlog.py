"""The tlog writer and reader: MAVProxy's format, torn records, unknown messages, threads."""
import os
import struct
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from gcs.logs.tlog import TlogWriter, read_tlog  # noqa: E402

T0 = 1_760_000_000.25


def _packets() -> list[bytes]:
    """A PX4-like HEARTBEAT and GLOBAL_POSITION_INT from system 1, and a GCS setpoint to it."""
    uav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    messages = [
        (uav, uav.heartbeat_encode(2, 12, 29, 0x03040000, 3, 3)),
        (gcs, gcs.set_position_target_local_ned_encode(1000, 1, 1, 1, 3527, 0, 0, 0, 1.5, -0.5, 0.25, 0, 0, 0, 0, 0)),
        (uav, uav.global_position_int_encode(1020, 473977420, 85455940, 489500, 1500, 10, -20, 30, 9000)),
    ]
    buffers = []
    for mav, msg in messages:
        msg.pack(mav)
        buffers.append(msg.get_msgbuf())
    return [bytes(b) for b in buffers]


def _unknown_packet() -> bytes:
    """A HEARTBEAT frame relabelled as message 380, which pymavlink 2.4.50 does not know."""
    frame = bytearray(_packets()[0])
    frame[7:10] = (380).to_bytes(3, "little")
    return bytes(frame)


def _write(path: Path, packets: list[bytes], dt: float = 0.01) -> None:
    with TlogWriter(path) as writer:
        for k, packet in enumerate(packets):
            writer.write(packet, T0 + k * dt)


def test_round_trip_returns_messages_fields_and_stamps(tmp_path):
    path = tmp_path / "flight.tlog"
    _write(path, _packets())
    got = list(read_tlog(path))
    assert [m.get_type() for _, m in got] == ["HEARTBEAT", "SET_POSITION_TARGET_LOCAL_NED", "GLOBAL_POSITION_INT"]
    assert [t for t, _ in got] == pytest.approx([T0, T0 + 0.01, T0 + 0.02], abs=1e-6)
    setpoint, position = got[1][1], got[2][1]
    assert (setpoint.get_srcSystem(), setpoint.target_system, setpoint.type_mask) == (255, 1, 3527)
    assert (setpoint.vx, setpoint.vy, setpoint.vz) == (1.5, -0.5, 0.25)
    assert (position.lat, position.lon, position.alt, position.vz) == (473977420, 85455940, 489500, 30)


def test_records_are_stamp_then_packet(tmp_path):
    path = tmp_path / "flight.tlog"
    packets = _packets()
    _write(path, packets)
    data = path.read_bytes()
    assert data[:8] == struct.pack(">Q", int(round(T0 * 1e6)))
    assert data[8:8 + len(packets[0])] == packets[0]
    assert len(data) == sum(8 + len(p) for p in packets)


def test_mavproxy_mavlogdump_reads_the_file(tmp_path):
    dump = Path(sys.executable).parent / "mavlogdump.py"  # installed with pymavlink, a dependency
    assert dump.is_file(), "pymavlink's mavlogdump.py is missing: a broken install"
    path = tmp_path / "flight.tlog"
    _write(path, _packets())
    result = subprocess.run([sys.executable, str(dump), str(path)], capture_output=True, text=True, timeout=60,
                            env={**os.environ, "MAVLINK20": "1"})
    assert result.returncode == 0, result.stderr
    lines = [line for line in result.stdout.splitlines() if line.strip()]
    assert len(lines) == 3
    assert "HEARTBEAT" in lines[0] and "SET_POSITION_TARGET_LOCAL_NED" in lines[1] and "GLOBAL_POSITION_INT" in lines[2]
    assert "vx : 1.5" in lines[1]


@pytest.mark.parametrize("cut", [1, 3, 8, 12, 20])
def test_a_torn_last_record_loses_only_that_record(tmp_path, cut):
    path = tmp_path / "flight.tlog"
    _write(path, _packets())
    data = path.read_bytes()
    path.write_bytes(data[:-cut])
    got = [m.get_type() for _, m in read_tlog(path)]
    assert got == ["HEARTBEAT", "SET_POSITION_TARGET_LOCAL_NED"]


def test_a_torn_record_inside_the_file_costs_at_most_the_next_record(tmp_path):
    """A writer killed mid-record, then two runs appending to the same file: the torn record's
    claimed length swallows the start of the next one, then the parser resynchronises."""
    path = tmp_path / "flight.tlog"
    packets = _packets()
    _write(path, packets)
    path.write_bytes(path.read_bytes()[:-5])
    _write(path, packets)
    _write(path, packets)
    skipped = Counter()
    got = [m.get_type() for _, m in read_tlog(path, skipped)]
    assert got[:2] == ["HEARTBEAT", "SET_POSITION_TARGET_LOCAL_NED"]
    assert got[-3:] == ["HEARTBEAT", "SET_POSITION_TARGET_LOCAL_NED", "GLOBAL_POSITION_INT"]
    assert len(got) >= 2 + 2 + 3
    assert skipped["BAD_DATA"] >= 1


def test_unknown_messages_are_skipped_and_counted(tmp_path):
    path = tmp_path / "flight.tlog"
    heartbeat, setpoint, position = _packets()
    _write(path, [heartbeat, _unknown_packet(), setpoint, _unknown_packet(), position])
    skipped = Counter()
    got = [m.get_type() for _, m in read_tlog(path, skipped)]
    assert got == ["HEARTBEAT", "SET_POSITION_TARGET_LOCAL_NED", "GLOBAL_POSITION_INT"]
    assert skipped == Counter({"UNKNOWN_380": 2})


def test_empty_file_reads_as_no_messages(tmp_path):
    path = tmp_path / "flight.tlog"
    path.touch()
    assert list(read_tlog(path)) == []


def test_missing_file_raises_at_the_call(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.tlog"):
        read_tlog(tmp_path / "nope.tlog")


def test_every_record_is_on_disk_before_close(tmp_path):
    """Unbuffered writes: what a kill -9 leaves is every record written so far."""
    path = tmp_path / "flight.tlog"
    writer = TlogWriter(path)
    try:
        for k, packet in enumerate(_packets()):
            writer.write(packet, T0 + k)
        assert len(list(read_tlog(path))) == 3
    finally:
        writer.close()


def test_writer_appends_to_an_existing_log(tmp_path):
    path = tmp_path / "flight.tlog"
    _write(path, _packets())
    _write(path, _packets()[:1])
    assert [m.get_type() for _, m in read_tlog(path)][-1] == "HEARTBEAT"
    assert len(list(read_tlog(path))) == 4


def test_writer_closes_on_exception(tmp_path):
    with pytest.raises(RuntimeError):
        with TlogWriter(tmp_path / "flight.tlog") as writer:
            writer.write(_packets()[0], T0)
            raise RuntimeError("boom")
    assert writer.closed
    with pytest.raises(ValueError, match="closed"):
        writer.write(_packets()[0], T0)
    writer.close()


def test_writer_rejects_what_is_not_a_mavlink_packet(tmp_path):
    with TlogWriter(tmp_path / "flight.tlog") as writer:
        with pytest.raises(ValueError, match="not a MAVLink packet"):
            writer.write(b"hello", T0)
        with pytest.raises(ValueError, match="not a MAVLink packet"):
            writer.write(b"", T0)
        with pytest.raises(ValueError, match="Unix time"):
            writer.write(_packets()[0], float("nan"))
        with pytest.raises(ValueError, match="Unix time"):
            writer.write(_packets()[0], float("inf"))
    assert (tmp_path / "flight.tlog").read_bytes() == b""


def test_concurrent_writers_never_interleave_records(tmp_path):
    path = tmp_path / "flight.tlog"
    packets = _packets()
    per_thread = 300
    with TlogWriter(path) as writer:
        def log(packet: bytes) -> None:
            for k in range(per_thread):
                writer.write(packet, time.time())

        threads = [threading.Thread(target=log, args=(p,)) for p in packets]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
    skipped = Counter()
    kinds = Counter(m.get_type() for _, m in read_tlog(path, skipped))
    assert not skipped
    assert kinds == Counter({"HEARTBEAT": per_thread, "SET_POSITION_TARGET_LOCAL_NED": per_thread,
                             "GLOBAL_POSITION_INT": per_thread})


@pytest.mark.parametrize("cut", [1, 5, 8, 9, 13])
def test_a_file_that_starts_inside_a_record_resynchronises_on_the_next(tmp_path, cut):
    path = tmp_path / "flight.tlog"
    _write(path, _packets() * 3)
    path.write_bytes(path.read_bytes()[cut:])
    skipped = Counter()
    got = [m.get_type() for _, m in read_tlog(path, skipped)]
    assert got == ["SET_POSITION_TARGET_LOCAL_NED", "GLOBAL_POSITION_INT"] + ["HEARTBEAT", "SET_POSITION_TARGET_LOCAL_NED",
                                                                             "GLOBAL_POSITION_INT"] * 2
    assert skipped == Counter({"BAD_DATA": 1})


def test_garbage_between_records_costs_nothing_but_itself(tmp_path):
    path = tmp_path / "flight.tlog"
    _write(path, _packets())
    records = path.read_bytes()
    noise = bytes(range(256)) * 4 + b"\xfd\xfe" * 50
    path.write_bytes(noise + records + noise + records)
    skipped = Counter()
    assert len(list(read_tlog(path, skipped))) == 6
    assert skipped == Counter({"BAD_DATA": 2})


def test_a_file_of_garbage_yields_nothing(tmp_path):
    path = tmp_path / "noise.tlog"
    path.write_bytes(bytes((k * 7919) % 251 for k in range(20_000)))
    skipped = Counter()
    assert list(read_tlog(path, skipped)) == []
    assert skipped == Counter({"BAD_DATA": 1})


def test_a_torn_last_record_is_counted(tmp_path):
    path = tmp_path / "flight.tlog"
    _write(path, _packets())
    path.write_bytes(path.read_bytes()[:-4])
    skipped = Counter()
    assert len(list(read_tlog(path, skipped))) == 2
    assert skipped == Counter({"TORN_RECORD": 1})


def test_mavproxy_link_bits_in_the_stamp_are_read_as_microseconds(tmp_path):
    """MAVProxy stores its link number in the stamp's two lowest bits (3: sent by the ground station)."""
    path = tmp_path / "mavproxy.tlog"
    packets = _packets()
    stamp = int(T0 * 1e6)
    path.write_bytes(b"".join(struct.pack(">Q", (stamp + 1000 * k) & ~3 | 3) + p for k, p in enumerate(packets)))
    got = list(read_tlog(path))
    assert [m.get_type() for _, m in got] == ["HEARTBEAT", "SET_POSITION_TARGET_LOCAL_NED", "GLOBAL_POSITION_INT"]
    assert [t for t, _ in got] == pytest.approx([T0, T0 + 0.001, T0 + 0.002], abs=5e-6)
