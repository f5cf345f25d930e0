"""Batched log files: whole records, written on flush, on close, or once one has waited max_delay_s."""
import time

import pytest

from gcs.logs.batched import BatchedFile


def test_write_through_by_default(tmp_path):
    out = BatchedFile(tmp_path / "log", "wb")
    out.append(b"one\n")
    assert (tmp_path / "log").read_bytes() == b"one\n"
    out.close()


def test_batched_records_wait_for_flush_and_close(tmp_path):
    path = tmp_path / "log"
    out = BatchedFile(path, "wb", max_delay_s=60.0)
    out.append(b"a\n")
    out.append(b"b\n")
    assert path.read_bytes() == b""
    out.flush()
    assert path.read_bytes() == b"a\nb\n"
    out.append(b"c\n")
    out.close()
    out.close()
    assert path.read_bytes() == b"a\nb\nc\n" and out.records == 3
    with pytest.raises(ValueError, match="closed"):
        out.append(b"d\n")


def test_a_record_waits_at_most_max_delay_s_before_the_next_append_writes_it(tmp_path):
    path = tmp_path / "log"
    with_delay = BatchedFile(path, "wb", max_delay_s=0.05)
    with_delay.append(b"a\n")
    time.sleep(0.06)
    with_delay.append(b"b\n")
    assert path.read_bytes() == b"a\nb\n"
    with_delay.close()


def test_json_lines_serialize_at_flush_and_close_and_ignore_writes_after_close(tmp_path):
    import json

    from gcs.supervisor.recorder import JsonLines

    path = tmp_path / "states.jsonl"
    lines = JsonLines(path)  # write-through file: only the serialization waits
    lines.write({"id": 1, "position": [0.5, 1.0, 0.25]})
    lines.write({"id": 2, "position": [1.5, 2.0, 0.25]})
    assert path.read_bytes() == b"", "records wait for the flush after the setpoints"
    lines.flush()
    assert [json.loads(line)["id"] for line in path.read_text().splitlines()] == [1, 2]
    lines.write({"id": 3})
    lines.close()
    lines.write({"id": 4})
    lines.flush()
    assert [json.loads(line)["id"] for line in path.read_text().splitlines()] == [1, 2, 3]
