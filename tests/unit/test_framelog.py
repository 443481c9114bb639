"""The candump frame log: format read back by python-can's own log reader, and the batched, compiled log against
the former one (tests/oracles/frame_log.py)."""

from __future__ import annotations

import itertools
import random
import re
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hilgate import records
from hilgate.framelog_kernels import STAMP_LIMIT, render
from hilgate.records import FrameLog
from hilgate.transport import LoopbackBus, LoopbackListener, make_message
from tests.oracles.frame_log import FrameLog as OracleFrameLog


def test_candump_log_round_trips_through_python_can(tmp_path: Path) -> None:
    tx = LoopbackBus("t-log")
    listener = LoopbackBus("t-log")
    tx.set_clock(lambda: 1.25)
    log = FrameLog(tmp_path / "frames.log", {"t-log": listener})
    tx.send(make_message(0x080, b""))
    tx.send(make_message(0x201, bytes([0x0F, 0x00, 0x10, 0x27])))
    tx.send(make_message(0x181, bytes(range(12)), fd=True, bitrate_switch=True))
    log.close()
    tx.shutdown()
    msgs = list(can.LogReader(str(tmp_path / "frames.log")))
    assert [m.arbitration_id for m in msgs] == [0x080, 0x201, 0x181]
    assert bytes(msgs[1].data) == bytes([0x0F, 0x00, 0x10, 0x27])
    assert msgs[2].is_fd and msgs[2].bitrate_switch and bytes(msgs[2].data) == bytes(range(12))
    assert all(m.timestamp == 1.25 for m in msgs) and msgs[0].channel == "t-log"
    assert log.frames == 3


def test_frames_of_several_channels_are_logged_in_time_order(tmp_path: Path) -> None:
    """As `candump -L any` logs them: by timestamp across the channels, frames of one instant in channel order."""
    now = [0.0]
    names = ("t-a", "t-b")
    txs = [LoopbackBus(n) for n in names]
    listeners = {n: LoopbackBus(n) for n in names}
    for tx in txs:
        tx.set_clock(lambda: now[0])
    log = FrameLog(tmp_path / "frames.log", listeners)
    for t, bus, can_id in ((0.0, 0, 0x080), (0.0, 1, 0x080), (0.5, 0, 0x181), (1.0, 1, 0x182), (1.0, 0, 0x183),
                           (1.5, 0, 0x184)):
        now[0] = t
        txs[bus].send(make_message(can_id, b"\x01"))
    log.drain()  # one drain over frames of both channels
    log.close()
    for tx in txs:
        tx.shutdown()
    msgs = list(can.LogReader(str(tmp_path / "frames.log")))
    assert [(m.timestamp, m.channel, m.arbitration_id) for m in msgs] == [
        (0.0, "t-a", 0x080), (0.0, "t-b", 0x080), (0.5, "t-a", 0x181), (1.0, "t-a", 0x183), (1.0, "t-b", 0x182),
        (1.5, "t-a", 0x184)]


CANDUMP_LINE = re.compile(  # candump -L: (%010lu.%06lu) channel id#data | id##Fdata | id#R[dlc]
    r"^\(\d{10}\.\d{6}\) \S+ (?:[0-9A-F]{3}|[0-9A-F]{8})"
    r"(?:#(?:[0-9A-F]{2}){0,8}|#R[0-8]?|##[0-9A-F](?:[0-9A-F]{2}){0,64})$")


def test_lines_are_written_as_candump_writes_them(tmp_path: Path) -> None:
    """Seconds zero-padded to ten digits, microseconds to six (candump's `(%010lu.%06lu)`)."""
    tx = LoopbackBus("t-fmt")
    listener = LoopbackBus("t-fmt")
    tx.set_clock(lambda: 1.25)
    log = FrameLog(tmp_path / "frames.log", {"leg1": listener})
    tx.send(make_message(0x080, b""))
    tx.send(make_message(0x181, bytes(range(12)), fd=True, bitrate_switch=True))
    log.close()
    tx.shutdown()
    lines = (tmp_path / "frames.log").read_text().splitlines()
    assert lines == ["(0000000001.250000) leg1 080#", "(0000000001.250000) leg1 181##1000102030405060708090A0B"]
    assert all(CANDUMP_LINE.match(line) for line in lines)


def test_extended_remote_and_error_frames_are_logged_as_such(tmp_path: Path) -> None:
    """Not as standard data frames: an extended id in eight hex digits, a remote frame as `#R` with its DLC,
    an error frame with CAN_ERR_FLAG in its id (as candump writes them; python-can reads each back)."""
    tx = LoopbackBus("t-kinds")
    listener = LoopbackBus("t-kinds")
    tx.set_clock(lambda: 2.0)
    log = FrameLog(tmp_path / "frames.log", {"t-kinds": listener})
    tx.send(can.Message(arbitration_id=0x1ABCDE01, data=b"\x01\x02", is_extended_id=True))
    tx.send(can.Message(arbitration_id=0x181, data=bytes(12), is_extended_id=True, is_fd=True))
    tx.send(can.Message(arbitration_id=0x201, is_remote_frame=True, dlc=4, is_extended_id=False))
    tx.send(can.Message(arbitration_id=0x080, is_remote_frame=True, dlc=0, is_extended_id=False))
    tx.send(can.Message(arbitration_id=0x000, is_error_frame=True, is_extended_id=False))
    log.close()
    tx.shutdown()
    lines = (tmp_path / "frames.log").read_text().splitlines()
    assert [line.split(" ", 2)[2] for line in lines] == [
        "1ABCDE01#0102", "00000181##0" + "00" * 12, "201#R4", "080#R", "20000080#"]
    assert all(CANDUMP_LINE.match(line) for line in lines)
    msgs = list(can.LogReader(str(tmp_path / "frames.log")))
    assert [(m.arbitration_id, m.is_extended_id) for m in msgs[:2]] == [(0x1ABCDE01, True), (0x181, True)]
    assert msgs[2].is_remote_frame and msgs[2].dlc == 4 and msgs[3].is_remote_frame and msgs[3].dlc == 0
    assert msgs[4].is_error_frame


def _candump_line(t: float, channel: str, msg: can.Message) -> str:
    """One frame as `candump -L` writes it, spelled out field by field (the reference for the log's fast path)."""
    seconds = f"{t:017.6f}"
    if msg.is_error_frame:
        ident = f"{0x2000_0000 | ((msg.arbitration_id & 0x1FFF_FFFF) or 0x80):08X}"
    elif msg.is_extended_id:
        ident = f"{msg.arbitration_id:08X}"
    else:
        ident = f"{msg.arbitration_id:03X}"
    digits = "".join(f"{b:02X}" for b in msg.data)
    if msg.is_remote_frame:
        body = "#R" + (f"{msg.dlc:X}" if 0 < msg.dlc <= 8 else "")
    elif msg.is_fd and not msg.is_error_frame:
        body = f"##{(1 if msg.bitrate_switch else 0) + (2 if msg.error_state_indicator else 0):X}{digits}"
    else:
        body = "#" + digits
    return f"({seconds}) {channel} {ident}{body}"


def _random_frame(rng: random.Random) -> can.Message:
    kind = rng.randrange(6)
    if kind == 0:  # the hot path's frames
        fd = rng.random() < 0.5
        return make_message(rng.choice([0x080, 0x181, 0x201, 0x77F]), rng.randbytes(rng.choice([0, 1, 4, 8, 12] if fd
                                                                                             else [0, 1, 4, 8])),
                            fd=fd, bitrate_switch=rng.random() < 0.7)
    fd = kind == 1
    ext = rng.random() < 0.4
    common: dict[str, Any] = {
        "arbitration_id": rng.randrange(1 << 29 if ext else 1 << 11), "is_extended_id": ext, "is_fd": fd,
        "bitrate_switch": fd and rng.random() < 0.5, "error_state_indicator": fd and rng.random() < 0.5}
    if kind == 2:
        return can.Message(is_remote_frame=True, dlc=rng.randrange(9), **common)
    if kind == 3:
        return can.Message(is_error_frame=True, data=rng.randbytes(rng.randrange(9)), **common)
    return can.Message(data=rng.randbytes(rng.choice([0, 3, 8, 12, 64] if fd else [0, 3, 8])), **common)


@pytest.mark.parametrize("seed", range(12))
def test_log_matches_candump_line_by_line_in_time_order(tmp_path: Path, seed: int) -> None:
    """Every kind of frame (FD flags, extended, remote with and without DLC, error), drains of one instant and of
    several (out of order within a channel, 0.0 and -0.0, several channels), compared with the lines spelled out
    field by field and sorted by time the way candump's `any` log is (stable: frames of one instant in channel
    order, a channel's frames in arrival order)."""
    rng = random.Random(seed)
    names = ["leg1", "b", "x-y"][: 1 + seed % 3]
    txs = {n: LoopbackBus(f"t-ref-{seed}-{n}") for n in names}
    listeners = {n: LoopbackBus(f"t-ref-{seed}-{n}") for n in names}
    log = FrameLog(tmp_path / "frames.log", listeners)
    expected: list[str] = []
    t = 0.25
    for _ in range(60):
        mode = rng.random()
        drained: list[tuple[float, str]] = []
        per_channel: dict[str, list[tuple[float, str]]] = {n: [] for n in names}
        for _ in range(rng.randrange(0, 25)):
            name = rng.choice(names)
            msg = _random_frame(rng)
            stamp = (t if mode < 0.5 else rng.choice([0.0, -0.0, t, 5e-7, 123456.0000005]) if mode < 0.7
                     else t + rng.random() * 1e-3)
            txs[name].set_clock(lambda s=stamp: s)  # type: ignore[misc]
            txs[name].send(msg)
            per_channel[name].append((stamp, _candump_line(stamp, name, msg)))
        for name in names:
            drained += per_channel[name]
        if sum(1 for lines in per_channel.values() if lines) > 1:
            drained.sort(key=lambda item: item[0])
        expected += [line for _t, line in drained]
        log.drain()
        t += rng.choice([0.0005, 1.0000001])
    log.close()
    for tx in txs.values():
        tx.shutdown()
    written = (tmp_path / "frames.log").read_text().splitlines()
    assert written == expected
    assert log.frames == len(expected)
    assert all(CANDUMP_LINE.match(line) for line in written if not line.startswith("(-"))
    assert len(list(can.LogReader(str(tmp_path / "frames.log")))) == len(expected)


# -- the batched, compiled log against the former one (tests/oracles/frame_log.py) --------------------------------
_IDS = (0x000, 0x080, 0x181, 0x201, 0x581, 0x601, 0x701, 0x7FF)
_STAMPS = st.one_of(
    st.sampled_from([0.0, -0.0, 5e-7, 0.0078125, 0.0234375, 1.0000005, 123456.0000005, -1.25, 2.0**31 - 1e-7,
                     2.0**31, -(2.0**31), 1e12, float("inf"), float("-inf"), float("nan")]),
    st.floats(-1e6, 1e6, allow_nan=False), st.floats(allow_nan=True, allow_infinity=True),
    st.integers(0, 2**40).map(lambda k: k / 2**20))  # binary fractions: ties at the sixth decimal


@st.composite
def _frames(draw: st.DrawFn) -> can.Message:
    """A frame of any kind: plain (the hot path's), extended, CAN FD with its flags (as bools or as ints), remote
    with any DLC, error, empty or not."""
    kind = draw(st.sampled_from(["plain", "plain", "plain", "extended", "fd", "remote", "error"]))
    flag = st.sampled_from([False, True, 0, 1])
    if kind == "plain":
        fd = draw(st.booleans())
        return make_message(draw(st.sampled_from(_IDS)), draw(st.binary(max_size=64 if fd else 8)), fd=fd,
                            bitrate_switch=draw(st.booleans()))
    ext = kind == "extended" or draw(st.booleans())
    can_id = draw(st.integers(0, (1 << 29) - 1) if ext else st.sampled_from(_IDS))
    msg = can.Message(arbitration_id=can_id, is_extended_id=ext, data=draw(st.binary(max_size=64)),
                      check=False)
    flags: Any = msg  # the flags as bools or as ints: a frame's attributes are whatever its maker set
    flags.is_fd = draw(flag) if kind in ("fd", "error") else False
    flags.bitrate_switch = draw(flag)
    flags.error_state_indicator = draw(flag)
    if kind == "remote":
        msg.is_remote_frame = True
        msg.dlc = draw(st.integers(0, 15))
    msg.is_error_frame = kind == "error"
    return msg


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                 HealthCheck.too_slow])
@given(drains=st.lists(st.lists(st.tuples(st.integers(0, 2), _frames(), _STAMPS, st.booleans()), max_size=30),
                       min_size=1, max_size=12),
       write_bytes=st.sampled_from([1, 200, 5000, 1 << 16]))
def test_log_is_byte_for_byte_the_former_one(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                             drains: list[list[tuple[int, can.Message, float, bool]]],
                                             write_bytes: int) -> None:
    """Any frames in any drains (channels interleaved; one instant, several, 0.0 and -0.0, ties at the sixth
    decimal, 68 years and more, inf and NaN; the drain's stamp repeated or not), written in one batch or many:
    the file is the former log's, byte for byte, on a listener endpoint as on a plain one."""
    monkeypatch.setattr(records, "FRAME_LOG_WRITE_BYTES", write_bytes)
    out = tmp_path / f"run{next(_RUNS)}"
    out.mkdir()
    names = ["leg1", "b", "x-y"]
    chans = {n: f"t-eq-{out.name}-{n}" for n in names}
    txs = {n: LoopbackBus(chans[n]) for n in names}
    new = FrameLog(out / "new.log", {n: LoopbackListener(chans[n]) for n in names})
    logs: list[Any] = [OracleFrameLog(out / "old.log", {n: LoopbackBus(chans[n]) for n in names}), new,
                       FrameLog(out / "new-plain.log", {n: LoopbackBus(chans[n]) for n in names})]
    for drain in drains:
        first = drain[0][2] if drain else 0.0
        for ch, msg, stamp, same in drain:
            t = first if same else stamp
            txs[names[ch]].set_clock(lambda t=t: t)  # type: ignore[misc]
            txs[names[ch]].send(msg)
        for log in logs:
            log.drain()
    for log in logs:
        log.close()
    for tx in txs.values():
        tx.shutdown()
    old = (out / "old.log").read_bytes()
    assert (out / "new.log").read_bytes() == old
    assert (out / "new-plain.log").read_bytes() == old
    assert new.frames == new.frames_written == sum(len(d) for d in drains)


_RUNS = itertools.count()


@settings(max_examples=200, deadline=None)
@given(st.lists(st.one_of(_STAMPS.filter(lambda t: abs(t) < STAMP_LIMIT),
                          st.floats(-STAMP_LIMIT, STAMP_LIMIT, exclude_max=True, exclude_min=True)),
                min_size=1, max_size=40))
def test_the_kernel_writes_stamps_as_python_formats_them(stamps: list[float]) -> None:
    """Below STAMP_LIMIT the kernel formats every time stamp itself, rounded as `%.6f` rounds it (to nearest, ties
    to even, from the double's exact value), the sign of -0.0 kept; stamps repeated or not."""
    n = len(stamps)
    text = b" a 080#"
    out = np.zeros(n * 40, dtype=np.uint8)
    size = render(out, np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64), np.frombuffer(b"", dtype=np.uint8),
                  np.array(stamps, dtype=np.float64), np.frombuffer(text, dtype=np.uint8),
                  np.array([0, len(text)], dtype=np.int64), np.array([n], dtype=np.int64),
                  np.zeros(1, dtype=np.uint8), np.zeros(n, dtype=np.int64))
    assert bytes(out[:size]).decode().splitlines() == [f"({t:017.6f}) a 080#" for t in stamps]


def test_the_kernel_leaves_stamps_it_cannot_write_to_python() -> None:
    out = np.zeros(100, dtype=np.uint8)
    for t in (STAMP_LIMIT, -STAMP_LIMIT, float("nan"), float("inf")):
        size = render(out, np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.int64),
                      np.frombuffer(b"", dtype=np.uint8), np.array([t]), np.frombuffer(b"#", dtype=np.uint8),
                      np.array([0, 1], dtype=np.int64), np.array([1], dtype=np.int64), np.zeros(1, dtype=np.uint8),
                      np.zeros(1, dtype=np.int64))
        assert size == -1 and not out.any()


def test_a_killed_run_loses_no_more_than_the_write_threshold(tmp_path: Path) -> None:
    """The log holds frames, not text, between writes: after every drain, what is not in the file yet is less
    than FRAME_LOG_WRITE_BYTES of text (what a 64 KiB write buffer held), and the frames held are written
    whole, in order."""
    tx = LoopbackBus("t-kill")
    log = FrameLog(tmp_path / "frames.log", {"leg1": LoopbackListener("t-kill")})
    reference = OracleFrameLog(tmp_path / "ref.log", {"leg1": LoopbackBus("t-kill")})
    now = [0.0]
    tx.set_clock(lambda: now[0])
    expected = 0
    for k in range(3000):
        now[0] = k * 0.0005
        tx.send_many([make_message(0x181 + j, bytes(range(12)), fd=True, bitrate_switch=True) for j in range(3)])
        log.drain()
        reference.drain()
        expected += 3
        on_disk = (tmp_path / "frames.log").stat().st_size
        assert 0 <= len_text(expected) - on_disk < records.FRAME_LOG_WRITE_BYTES
    assert log.frames_written > 0
    written = (tmp_path / "frames.log").read_bytes()
    log.close()
    reference.close()
    tx.shutdown()
    full = (tmp_path / "frames.log").read_bytes()
    assert full.startswith(written) and written.endswith(b"\n") and full == (tmp_path / "ref.log").read_bytes()


def len_text(frames: int) -> int:
    """Bytes of `frames` lines of the kill test: `(0000000000.000000) leg1 181##1` and 24 digits, a newline."""
    return frames * (19 + len(" leg1 181##1") + 24 + 1)


def test_a_listener_endpoint_takes_every_frame_at_once_and_sends_nothing() -> None:
    tx = LoopbackBus("t-listen")
    rx = LoopbackListener("t-listen")
    other = LoopbackBus("t-listen")
    msgs = [make_message(0x181 + i, bytes([i])) for i in range(5)]
    tx.send(msgs[0])
    tx.send_many(msgs[1:])
    assert rx.received == msgs and rx.pending == 5
    assert rx.pending == 5 and rx.recv(0) is msgs[0] and rx.take_all() == msgs[1:] and rx.take_all() == []
    assert rx.receive_all() == [] and rx.recv(0.01) is None and rx.rx_queue is None
    with pytest.raises(can.CanOperationError, match="does not send"):
        rx.send(msgs[0])
    with pytest.raises(can.CanOperationError, match="does not send"):
        rx.send_many(msgs)
    assert other.receive_all() == msgs  # the other endpoints still get every frame
    for bus in (tx, rx, other):
        bus.shutdown()
