"""Run records: round trip, batching, and a truncated file (as after SIGKILL) reported, not hidden."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hilgate.errors import ConfigError
from hilgate.records import EventLog, RecordWriter, RunDirBusyError, claim_run_dir, load_run

REPO = Path(__file__).resolve().parents[2]

FIELDS = [("cycle", "i8", ()), ("theta", "f8", (9,)), ("ok", "u1", ())]


def _write(d: Path, n: int, batch: int) -> RecordWriter:
    w = RecordWriter(d, FIELDS, batch_rows=batch, header={"rig": "t"})
    for k in range(n):
        w.cols["cycle"][w.i] = k
        w.cols["theta"][w.i] = np.arange(9) * 0.1 * k
        w.cols["ok"][w.i] = k % 2
        w.commit()
    return w


def test_round_trip(tmp_path: Path) -> None:
    w = _write(tmp_path, 25, batch=10)
    w.close()
    rec = load_run(tmp_path)
    assert rec.truncated_bytes == 0
    assert rec.header["rig"] == "t"
    np.testing.assert_array_equal(rec["cycle"], np.arange(25))
    np.testing.assert_allclose(rec["theta"][7], np.arange(9) * 0.7)
    assert rec.fields == ["cycle", "theta", "ok"]


def test_header_types_name_their_byte_order_and_decode_without_numpy(tmp_path: Path) -> None:
    """record.json's types are explicit (`<i8`, `<f8`, `|u1`): a reader that is not numpy (struct here) decodes
    record.bin from the header alone, rows packed back to back."""
    import struct

    _write(tmp_path, 3, batch=10).close()
    header = json.loads((tmp_path / "record.json").read_text())
    assert [f[1] for f in header["fields"]] == ["<i8", "<f8", "|u1"]
    codes = {"<i8": "q", "<f8": "d", "|u1": "B"}
    fmt = "<" + "".join(f"{int(np.prod(shape))}{codes[t]}" for _, t, shape in header["fields"])
    assert struct.calcsize(fmt) == header["row_bytes"]
    rows = list(struct.iter_unpack(fmt, (tmp_path / "record.bin").read_bytes()))
    assert [r[0] for r in rows] == [0, 1, 2] and rows[2][1:10] == tuple(np.arange(9) * 0.1 * 2)
    assert [r[10] for r in rows] == [0, 1, 0]


def test_batches_are_on_disk_before_close(tmp_path: Path) -> None:
    w = _write(tmp_path, 25, batch=10)
    # not closed: two full batches are written (by the writer thread, within a millisecond), the open one is not
    w.wait_written()
    rec = load_run(tmp_path)
    assert len(rec.rows) == 20
    w.close()
    assert len(load_run(tmp_path).rows) == 25


def test_partial_row_is_reported(tmp_path: Path) -> None:
    _write(tmp_path, 10, batch=10).close()
    raw = (tmp_path / "record.bin").read_bytes()
    (tmp_path / "record.bin").write_bytes(raw[:-5])
    rec = load_run(tmp_path)
    assert len(rec.rows) == 9
    assert rec.truncated_bytes == rec.rows.dtype.itemsize - 5


def test_not_a_record_is_refused(tmp_path: Path) -> None:
    (tmp_path / "record.json").write_text(json.dumps({"format": "other"}))
    (tmp_path / "record.bin").write_bytes(b"")
    with pytest.raises(ValueError, match="not a hilgate run record"):
        load_run(tmp_path)


def test_last_row_is_the_bytes_of_the_row_committed_last_also_right_after_a_flush(tmp_path: Path) -> None:
    w = RecordWriter(tmp_path, [("cycle", "i8", ()), ("q", "f8", (3,))], batch_rows=2)
    for k in range(3):
        w.cols["cycle"][w.i] = k
        w.cols["q"][w.i] = (k, k + 0.5, -k)
        w.commit()
        row = np.frombuffer(w.last_row().tobytes(), dtype=w.dtype)[0]
        assert int(row["cycle"]) == k and tuple(row["q"]) == (k, k + 0.5, -k)
    w.close()
    assert load_run(tmp_path)["cycle"].tolist() == [0, 1, 2]


# -- claiming an output directory ----------------------------------------------------------------------------
_HOLDER = ("import sys, time\n"
           "from hilgate.records import claim_run_dir\n"
           "claim = claim_run_dir(sys.argv[1])\n"
           "print('HELD', flush=True)\n"
           "time.sleep(120)\n")


def _child(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, *args], stdout=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(REPO)})


def test_a_second_run_into_the_same_directory_is_refused_naming_the_holder(tmp_path: Path) -> None:
    holder = _child("-c", _HOLDER, str(tmp_path))
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "HELD"
        with pytest.raises(RunDirBusyError) as err:
            claim_run_dir(tmp_path)
        assert isinstance(err.value, ConfigError)
        text = str(err.value)
        assert str(tmp_path) in text and f"pid {holder.pid}" in text and "claim_run_dir" in text
    finally:
        holder.kill()  # SIGKILL: the holder cannot clean up; its lock dies with it
        holder.wait(10)
    with claim_run_dir(tmp_path) as claim:
        assert claim.path == tmp_path
        held = json.loads(claim.lock_path.read_text())
        assert held["pid"] == os.getpid() and held["argv"]
        with pytest.raises(RunDirBusyError, match=f"pid {os.getpid()}"):
            claim_run_dir(tmp_path)  # also within one process
    again = claim_run_dir(tmp_path)  # released by the with block
    again.release()
    again.release()  # safe twice


def test_claim_creates_the_directory(tmp_path: Path) -> None:
    d = tmp_path / "a" / "b"
    with claim_run_dir(d) as claim:
        assert d.is_dir() and claim.lock_path.parent == d


# -- events.jsonl -------------------------------------------------------------------------------------------
_APPENDER = ("import sys\n"
             "from hilgate.records import EventLog\n"
             "log = EventLog(sys.argv[1])\n"
             "name = sys.argv[2]\n"
             "for i in range(int(sys.argv[3])):\n"
             "    log.write({'writer': name, 'i': i, 'pad': 'x' * (i * 37 % 9000), 'text': 'a\\nb'})\n"
             "log.close()\n")


def test_two_processes_appending_never_interleave_or_cut_a_line(tmp_path: Path) -> None:
    path = tmp_path / "events.jsonl"
    n = 1500
    writers = [_child("-c", _APPENDER, str(path), name, str(n)) for name in ("a", "b")]
    for w in writers:
        assert w.wait(60) == 0
    lines = path.read_bytes().split(b"\n")
    assert lines[-1] == b""
    events = [json.loads(line) for line in lines[:-1]]  # every line parses: none cut, none interleaved
    for name in ("a", "b"):
        mine = [e for e in events if e["writer"] == name]
        assert [e["i"] for e in mine] == list(range(n))
        assert all(e["pad"] == "x" * (e["i"] * 37 % 9000) and e["text"] == "a\nb" for e in mine)


def test_event_log_appends_whole_lines_that_load_run_reads(tmp_path: Path) -> None:
    _write(tmp_path, 3, batch=10).close()
    with EventLog(tmp_path / "events.jsonl") as log:
        log.write({"type": "phase", "phase": "running", "cycle": 0})
        log.write({"type": "fault", "cycle": 2, "code": 0x8611})
    with EventLog(tmp_path / "events.jsonl") as log:  # a second writer appends, it does not truncate
        log.write({"type": "phase", "phase": "done", "cycle": 3})
    assert [e["type"] for e in load_run(tmp_path).events or []] == ["phase", "fault", "phase"]
    log.close()  # safe after the with block
