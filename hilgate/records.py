"""Records layer: the per-cycle run record and the CAN frame log; must not run inside the timed compute.

A run record is two files in the output directory:
- `record.json`: the header — format version, the numpy dtype of one row (`fields`), rate, and anything
  the run adds (configuration digest, platform, controller);
- `record.bin`: rows of that dtype, appended in batches, each written whole by a writer thread as soon as
  it is full, so a run killed with SIGKILL loses the batch that was open (and the one just closed, in the
  millisecond its write takes). `load_run(dir)` reads it back and says whether
  the file ended on a partial row (`RunRecord.truncated_bytes`).

The frame log is candump's log format (`(seconds.micro) channel id#data`, the seconds zero-padded to ten
digits and the microseconds to six as `candump -L` writes them; `id##Fdata` for CAN FD with F the flags
nibble, `id#R` for a remote frame, 8 hex digits for an extended id), readable by `can.LogReader` /
`canplayer`; its channels are named after the rig's buses (`leg1`, ...). The log holds the frames of several
cycles and writes them when their text may reach FRAME_LOG_WRITE_BYTES (64 KiB), so a run killed with SIGKILL
loses at most that much of the log's end, as a 64 KiB write buffer would.

`claim_run_dir(out_dir)` takes an exclusive lock on an output directory for one run (a second run into the
same directory is refused, naming the holder; the lock dies with its process). `EventLog` appends events to
`events.jsonl`, one whole line per write(), so that lines are never cut or interleaved, also by two writers.
"""

from __future__ import annotations

import contextlib
import fcntl
import functools
import io
import json
import os
import queue
import struct
import sys
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np

from hilgate.canframe import batch_io
from hilgate.cycle import prefaulted_zeros
from hilgate.errors import ConfigError

RECORD_FORMAT = "hilgate-run-record"
RECORD_VERSION = 1

FieldSpec = tuple[str, str, tuple[int, ...]]  # name, numpy dtype string, shape ((), (9,), ...)


def make_dtype(fields: Iterable[FieldSpec]) -> np.dtype:
    return np.dtype([(name, dt, shape) if shape else (name, dt) for name, dt, shape in fields])


class RecordWriter:
    """Appends rows to record.bin in batches, written off the caller's thread. Filled by field (cheap inside
    a run loop): `cols[name][i]` for the current row `i`, then `commit()`. The batch is one packed structured
    array (`rows`; `cols` are its field views), preallocated; when it is full, `commit` hands it to the
    writer thread (a bounded queue of filled batches) and goes on in a free preallocated one (`spare_batches`
    of them; one more is allocated, and counted in `batches_allocated`, only if the writer falls that far
    behind), so the caller never writes, flushes or allocates. The writer thread writes each batch whole, with
    one unbuffered write (the GIL is released while it runs), so a run killed with SIGKILL loses the open
    batch and, in the millisecond after a batch closed, that batch; every row before is on disk.
    `background=False` writes in `flush` instead. `row_bytes` is the open batch's bytes (one row a line: a
    compiled fill writes row `i` there instead of by field). `last_row()` is the row committed last (until the next fill
    overwrites it), e.g. for a telemetry sample of the same layout. `close()` writes what is left and joins
    the thread; `rows_written` is final then."""

    def __init__(self, out_dir: str | Path, fields: Iterable[FieldSpec], *, batch_rows: int = 1000,
                 header: dict[str, Any] | None = None, background: bool = True, spare_batches: int = 3) -> None:
        self.dir = Path(out_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.fields = list(fields)
        self.dtype = make_dtype(self.fields)
        self.batch_rows = batch_rows
        self.i = 0
        self._last = -1
        self.rows_written = 0
        self.batches_allocated = 0
        self.write_errors: list[str] = []
        hdr = {"format": RECORD_FORMAT, "version": RECORD_VERSION,
               "fields": [[n, np.dtype(d).str, list(s)] for n, d, s in self.fields], "row_bytes": self.dtype.itemsize,
               "batch_rows": batch_rows}
        hdr.update(header or {})
        self.header = hdr
        (self.dir / "record.json").write_text(json.dumps(hdr, indent=1, default=str))
        self._fh: IO[bytes] | None = (self.dir / "record.bin").open("wb", buffering=0)  # noqa: SIM115 - close()
        self._free: list[_Batch] = [self._new_batch() for _ in range(max(0, spare_batches))]
        self._use(self._new_batch())
        self._last_bytes = self._row_bytes
        self._queue: queue.Queue[tuple[_Batch, int] | None] | None = None
        self._thread: threading.Thread | None = None
        if background:
            self._queue = queue.Queue(maxsize=max(1, spare_batches) + 1)
            self._thread = threading.Thread(target=self._write_loop, name=f"record-writer {self.dir.name}",
                                            daemon=True)
            self._thread.start()

    def _new_batch(self) -> _Batch:
        rows = prefaulted_zeros(self.batch_rows, self.dtype)  # (a cycle fills it)
        return _Batch(rows, rows.view(np.uint8).reshape(self.batch_rows, self.dtype.itemsize),
                      {name: rows[name] for name, _dt, _shape in self.fields})

    def _use(self, batch: _Batch) -> None:
        self._batch = batch
        self.rows = batch.rows
        self.cols: dict[str, np.ndarray] = batch.cols
        self._row_bytes = batch.row_bytes
        self.row_bytes = batch.row_bytes  # the open batch's bytes, one row a line (for compiled row fills)

    def commit(self) -> None:
        self._last = self.i
        self._last_bytes = self._row_bytes
        self.i += 1
        if self.i == self.batch_rows:
            self.flush()

    def last_row(self) -> np.ndarray:
        """The bytes of the row committed last (the first row before any commit): a uint8 view of length
        `dtype.itemsize` into its batch, valid until the next fill (copying it is one memcpy; a structured
        np.void would be copied field by field)."""
        return self._last_bytes[self._last if self._last >= 0 else 0]

    def flush(self) -> None:
        """Hand the rows committed so far to the writer (background) or write them (background=False)."""
        n = self.i
        if self._fh is None or n == 0:
            return
        batch = self._batch
        if self._queue is None:
            self._write(batch, n)
        else:
            self._queue.put((batch, n))  # bounded: blocks only if every spare batch is still queued
            if not self._free:
                self._free.append(self._new_batch())
                self.batches_allocated += 1
        self._use(self._free.pop())
        self.i = 0

    def _write(self, batch: _Batch, n: int) -> None:
        fh = self._fh
        if fh is None:
            return
        try:
            fh.write(batch.row_bytes[:n].data)
            self.rows_written += n
        except OSError as err:
            self.write_errors.append(str(err))

    def _write_loop(self) -> None:
        q = self._queue
        assert q is not None
        while True:
            item = q.get()
            if item is not None:
                batch, n = item
                self._write(batch, n)
                if batch is not self._batch:
                    self._free.append(batch)
            q.task_done()
            if item is None:
                return

    def wait_written(self) -> None:
        """Block until every batch handed to the writer thread is on disk (for readers of a running record)."""
        if self._queue is not None:
            self._queue.join()

    def update_header(self, **extra: Any) -> None:
        self.header.update(extra)
        (self.dir / "record.json").write_text(json.dumps(self.header, indent=1, default=str))

    def close(self) -> None:
        """Write the open batch, stop the writer thread, close the file."""
        if self._fh is None:
            return
        self.flush()
        if self._queue is not None and self._thread is not None:
            self._queue.put(None)
            self._thread.join()
            self._queue = None
        self._fh.close()
        self._fh = None


@dataclass
class _Batch:
    """One preallocated batch of rows: the structured array, its bytes per row and its field views."""

    rows: np.ndarray
    row_bytes: np.ndarray
    cols: dict[str, np.ndarray]


@dataclass
class RunRecord:
    """A run record read back: `rows` is a numpy structured array (one row per cycle)."""

    header: dict[str, Any]
    rows: np.ndarray
    truncated_bytes: int  # bytes of a partial last row (a run killed mid-write); 0 when complete
    events: list[dict[str, Any]] | None = None  # events.jsonl beside the record, when present

    @property
    def complete(self) -> bool:
        """True when the writer closed the record (a killed run's header lacks `complete: true`)."""
        return self.header.get("complete") is True

    def __getitem__(self, name: str) -> np.ndarray:
        return self.rows[name]

    @property
    def fields(self) -> list[str]:
        return list(self.rows.dtype.names or ())


def load_run(out_dir: str | Path) -> RunRecord:
    """Read a run record written by RecordWriter (or by `hilgate record`).

    Raises ValueError naming the file when the header is not a hilgate run record or its version is newer.
    """
    d = Path(out_dir)
    header = json.loads((d / "record.json").read_text())
    if header.get("format") != RECORD_FORMAT:
        raise ValueError(f"{d / 'record.json'}: not a hilgate run record (format={header.get('format')!r})")
    if int(header.get("version", 0)) > RECORD_VERSION:
        raise ValueError(f"{d / 'record.json'}: record version {header['version']} is newer than {RECORD_VERSION}")
    dtype = make_dtype((n, dt, tuple(s)) for n, dt, s in header["fields"])
    raw = (d / "record.bin").read_bytes()
    whole = len(raw) // dtype.itemsize
    rows = np.frombuffer(raw[: whole * dtype.itemsize], dtype=dtype).copy()
    events = None
    ev_path = d / "events.jsonl"
    if ev_path.exists():
        events = []
        for line in ev_path.read_text().splitlines():
            if line.strip():
                try:
                    events.append(json.loads(line))
                except json.JSONDecodeError:
                    break  # a line cut by a kill: what came before it is intact
    return RunRecord(header=header, rows=rows, truncated_bytes=len(raw) - whole * dtype.itemsize, events=events)


CAN_ERR_FLAG = 0x2000_0000  # linux/can.h: the id of an error frame carries this flag and its error class
CAN_ERR_BUSERROR = 0x0000_0080


_STAMP = "({:017.6f})".format  # candump's (%010lu.%06lu)

def candump_prefix(channel: str, can_id: int, fd: bool, brs: bool, esi: bool, extended: bool, error: bool) -> str:
    """` channel ID#` as candump writes it: 3 hex digits for a standard id, 8 for an extended one; an error frame's
    id is CAN_ERR_FLAG with its error class (a bus error when the frame names none, as python-can writes and reads
    it); `##F` for CAN FD with F the flags nibble."""
    if error:
        return f" {channel} {CAN_ERR_FLAG | (can_id & 0x1FFF_FFFF or CAN_ERR_BUSERROR):08X}#"
    ident = f"{can_id:08X}" if extended else f"{can_id:03X}"
    if fd:
        return f" {channel} {ident}##{(1 if brs else 0) | (2 if esi else 0):X}"
    return f" {channel} {ident}#"


# The frame log writes when the text it holds may reach this many bytes (an upper bound: stamps of 19 characters,
# every line prefix as long as the longest): a run killed with SIGKILL loses at most that much of the log's end,
# as a 64 KiB write buffer would.
FRAME_LOG_WRITE_BYTES = 1 << 16


class FrameLog:
    """candump-format log of every frame seen on a set of in-process channels (an extra bus endpoint each).

    A drain (between cycles) takes every frame off the buses and keeps of each only what its line needs, as
    plain numbers: its kind (the cached text of its line between the time stamp and the data: channel, id,
    flags; a remote frame's whole text), its time stamp, and its data bytes (one bytes object per drain, so a
    message is not held after the drain that took it). A frame of a kind seen before on its channel costs a
    dict look-up by id and a check of its flags. When the text held may reach FRAME_LOG_WRITE_BYTES (and in
    `flush`, `close`), the held frames are written: every line (its time stamp, its kind's text, its data as
    upper-case hex) in the time order of its drain, by one compiled call (hilgate.framelog_kernels.render),
    then one unbuffered write. The lines are those candump writes, in the
    order of the module docstring. `frames` counts the frames taken, `frames_written` those in the file."""

    def __init__(self, path: str | Path, buses: dict[str, Any]) -> None:
        from hilgate import compiled, framelog_kernels  # numba: only when a run logs its frames

        compiled.compile_all(("hilgate.framelog_kernels",))
        self._render = framelog_kernels.render
        self._render_python = framelog_kernels.render_python
        self._stamp_max = framelog_kernels.STAMP_MAX  # bytes of a stamp text at most, as the kernel writes it
        self._fh: IO[bytes] | None = Path(path).open("wb", buffering=0)  # noqa: SIM115 - closed by close()
        # the channel names are encoded as a text file opened with the defaults would encode them
        self._encoding = io.TextIOWrapper(io.BytesIO()).encoding
        self._buses = buses  # the channel name written in the log -> a LoopbackBus endpoint that only listens
        self.frames = 0
        self.frames_written = 0
        # per channel: what takes its frames, the kind of its plain data frames by id (the flags is_fd and
        # bitrate_switch that kind was made for, the kind), and what finds the kind of any other frame (cached by
        # its attributes)
        self._plan: list[tuple[Callable[[], list[Any]], _PlainKinds, Callable[[Any], int]]] = []
        for channel, bus in buses.items():
            plain = _PlainKinds()
            self._plan.append((batch_io(bus).receive_all, plain, functools.partial(self._kind, channel, plain, {})))
        self._remote = False  # set by _kind: the drain's frames include a remote frame
        self._remote_kind: list[bool] = []  # per kind: a remote frame's (its line has no data)
        self._kind_of_text: dict[str, int] = {}
        self._kind_texts: list[str] = []
        self._kind_arrays: tuple[np.ndarray, np.ndarray] | None = None
        self._line_bound = 0  # bytes of a line without its data digits at most
        # held frames: per frame its kind, time stamp and data length; per drain its data bytes, its end (frames
        # held) and whether it spans several channels (then sorted by time)
        self._kinds: list[int] = []
        self._stamps: list[float] = []
        self._lengths: list[int] = []
        self._chunks: list[bytes] = []
        self._ends: list[int] = []
        self._by_time: list[bool] = []
        self._held_bytes = 0  # an upper bound of the held frames' text
        self._out = np.empty(0, dtype=np.uint8)
        self._order = np.empty(0, dtype=np.int64)

    def drain(self) -> None:
        """Take every frame received since the last call (outside the timed compute); written when the text held
        may reach FRAME_LOG_WRITE_BYTES."""
        kinds = self._kinds
        stamps = self._stamps
        taken: list[Any] = []  # the drain's frames, channel after channel
        held = len(kinds)
        channels = 0
        self._remote = False
        try:
            for take, plain, kind_of in self._plan:
                msgs = take()
                if not msgs:
                    continue
                channels += 1
                # a plain data frame of a kind seen on this channel: the kind its id had, when its flags are the same
                kinds += [known[2] if ((known := plain[m.arbitration_id])[0] is m.is_fd
                                       and known[1] is m.bitrate_switch
                                       and not (m.error_state_indicator or m.is_extended_id or m.is_error_frame
                                                or m.is_remote_frame))
                          else kind_of(m) for m in msgs]
                taken += msgs
            # (comprehensions over all the drain's frames: an attrgetter map reads a slot through the type's
            # dictionary, some 40% more instructions a frame than the comprehension's specialized read)
            stamps += [m.timestamp for m in taken]
            datas = [m.data for m in taken]
            if self._remote:  # a remote frame's line has no data digits, whatever data it carries
                self._remove_remote_data(datas, held)
            chunk = b"".join(datas)
        except BaseException:  # a frame that cannot be logged: this drain's frames are dropped, as before
            del kinds[held:], stamps[held:]
            raise
        n = len(kinds) - held
        if not n:
            return
        self._lengths += map(len, datas)
        self._chunks.append(chunk)
        self._ends.append(len(kinds))
        self._by_time.append(channels > 1)
        self.frames += n
        self._held_bytes += n * self._line_bound + 2 * len(chunk)
        if self._held_bytes >= FRAME_LOG_WRITE_BYTES:
            self.flush()

    def _remove_remote_data(self, datas: list[Any], held: int) -> None:
        """No data for the remote frames of the drain (frames `held`.. of the held ones, `datas` theirs)."""
        for i, kind in enumerate(self._kinds[held:]):
            if self._remote_kind[kind]:
                datas[i] = b""

    def _kind(self, channel: str, plain: _PlainKinds, other: dict[tuple[Any, ...], int], msg: Any) -> int:
        """The kind of a frame that is not a known plain data frame of its channel (cached for a data frame)."""
        key = (msg.arbitration_id, msg.is_fd, msg.bitrate_switch, msg.error_state_indicator, msg.is_extended_id,
               msg.is_error_frame)
        if msg.is_remote_frame:  # the text holds the DLC: never cached by attributes
            self._remote = True
            return self._kind_id(candump_prefix(channel, *key) + (f"R{msg.dlc:X}" if 0 < msg.dlc <= 8 else "R"), True)
        kind = other.get(key)
        if kind is None:
            kind = other[key] = self._kind_id(candump_prefix(channel, *key))
        if not (msg.error_state_indicator or msg.is_extended_id or msg.is_error_frame):
            plain[msg.arbitration_id] = (msg.is_fd, msg.bitrate_switch, kind)
        return kind

    def _kind_id(self, text: str, remote: bool = False) -> int:
        kind = self._kind_of_text.get(text)
        if kind is None:
            size = len(text.encode(self._encoding))  # raises here for a channel name the encoding cannot write
            kind = self._kind_of_text[text] = len(self._kind_texts)
            self._kind_texts.append(text)
            self._remote_kind.append(remote)
            self._kind_arrays = None
            self._line_bound = max(self._line_bound, self._stamp_max + size + 1)
        return kind

    def flush(self) -> None:
        """Write every frame taken so far (one write)."""
        n = len(self._kinds)
        fh = self._fh
        if not n or fh is None:
            return
        stamps = np.frombuffer(_pack("d", self._stamps), dtype=np.float64)
        data = b"".join(self._chunks)
        if self._kind_arrays is None:
            encoded = [t.encode(self._encoding) for t in self._kind_texts]
            kind_off = np.zeros(len(encoded) + 1, dtype=np.int64)
            np.cumsum([len(t) for t in encoded], out=kind_off[1:])
            self._kind_arrays = (np.frombuffer(b"".join(encoded), dtype=np.uint8), kind_off)
        kind_text, kind_off = self._kind_arrays
        bound = n * self._line_bound + 2 * len(data)
        if self._out.size < bound:
            self._out = np.empty(max(bound, 2 * self._out.size), dtype=np.uint8)
        if self._order.size < n:
            self._order = np.empty(max(n, 2 * self._order.size), dtype=np.int64)
        size = self._render(self._out, np.frombuffer(_pack("q", self._kinds), dtype=np.int64),
                            np.frombuffer(_pack("q", self._lengths), dtype=np.int64),
                            np.frombuffer(data, dtype=np.uint8), stamps, kind_text, kind_off,
                            np.frombuffer(_pack("q", self._ends), dtype=np.int64),
                            np.frombuffer(bytes(self._by_time), dtype=np.uint8),
                            self._order)
        if size >= 0:
            text: Any = self._out.data[:size]
        else:  # a time stamp of 68 years or more, inf or NaN: written by Python, as it always was
            text = self._render_python(self._kinds, self._lengths, data, self._stamps,
                                       [_STAMP(t) for t in self._stamps], self._kind_texts, self._ends,
                                       self._by_time).encode(self._encoding)
        self._kinds.clear()
        self._stamps.clear()
        self._lengths.clear()
        self._chunks.clear()
        self._ends.clear()
        self._by_time.clear()
        self._held_bytes = 0
        while text:  # FileIO: one write, unless the disk takes less (then OSError when it takes nothing)
            written = fh.write(text)
            if not written:
                raise OSError(f"{fh.name}: frame log write took no bytes (disk full?)")
            text = text[written:]
        self.frames_written += n

    def close(self) -> None:
        self.drain()
        self.flush()
        if self._fh is not None:
            self._fh.close()
            self._fh = None
        for bus in self._buses.values():
            bus.shutdown()


def _pack(code: str, values: list[Any]) -> bytes:
    """`values` as native int64 ("q") or float64 ("d") bytes: a struct packs a list 2-4 times faster than numpy
    or array.array convert it."""
    return struct.pack(f"{len(values)}{code}", *values)


_MISSING = object()  # no frame's flag is this object


class _PlainKinds(dict[Any, tuple[Any, Any, int]]):
    """A channel's plain data frames (standard id, no error, remote or ESI flag): id -> (is_fd, bitrate_switch,
    kind) of the last such frame of that id. An id not seen yet gives flags that no frame has."""

    __slots__ = ()

    def __missing__(self, key: Any) -> tuple[Any, Any, int]:
        return (_MISSING, _MISSING, -1)


# -- one run per output directory ------------------------------------------------------------------------------
RUN_LOCK_NAME = ".hilgate-run.lock"


class RunDirBusyError(ConfigError):
    """An output directory is claimed by a run still going on (its pid and command line in the message).

    Example: `hilgate sim --out out/x` while another `hilgate sim --out out/x` runs. The CLI exits 2; choose
    another directory or wait for the holder to finish (a killed holder leaves no lock behind).
    """


def _command_line() -> list[str]:
    try:  # the whole command line (sys.argv lacks the interpreter and `-c` code)
        raw = Path("/proc/self/cmdline").read_bytes()
        return [a.decode(errors="replace") for a in raw.split(b"\0") if a]
    except OSError:
        return [sys.executable, *sys.argv]


class RunDirClaim:
    """An exclusive claim on a run's output directory: an flock on `<dir>/.hilgate-run.lock`, which holds the
    holder's pid, command line and start time. `release()` (safe twice) or leave the `with` block; the lock
    also goes when the process dies, however it dies. The lock file stays (unlocked) after a release."""

    def __init__(self, path: Path, lock_path: Path, fd: int) -> None:
        self.path = path
        self.lock_path = lock_path
        self._fd: int | None = fd

    @property
    def held(self) -> bool:
        return self._fd is not None

    def release(self) -> None:
        fd, self._fd = self._fd, None
        if fd is not None:
            with contextlib.suppress(OSError):
                fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)

    def __enter__(self) -> RunDirClaim:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.release()

    def __del__(self) -> None:  # a claim dropped without release: do not keep the descriptor open
        self.release()


def claim_run_dir(path: str | Path) -> RunDirClaim:
    """Claim output directory `path` (created if needed) for this process.

    Raises RunDirBusyError (a ConfigError) naming the directory and the holder's pid and command line when
    another claim holds it, in this process or another; OSError when the directory cannot be created.
    """
    d = Path(path)
    d.mkdir(parents=True, exist_ok=True)
    lock = d / RUN_LOCK_NAME
    fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        holder = _read_holder(lock)
        who = (f"pid {holder.get('pid')} ({' '.join(map(str, holder.get('argv') or []))[:300]!r}, since "
               f"{holder.get('started_utc', '?')})") if holder else "another process (holder unknown)"
        raise RunDirBusyError(f"{d}: output directory is in use by {who}: wait for that run to end or choose "
                              "another output directory") from None
    info = {"pid": os.getpid(), "argv": _command_line(),
            "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    os.ftruncate(fd, 0)
    os.pwrite(fd, (json.dumps(info) + "\n").encode(), 0)
    return RunDirClaim(d, lock, fd)


def _read_holder(lock: Path) -> dict[str, Any]:
    for _ in range(20):  # the holder writes its name right after taking the lock
        try:
            d = json.loads(lock.read_text() or "null")
        except (OSError, ValueError):
            d = None
        if isinstance(d, dict):
            return d
        time.sleep(0.005)
    return {}


# -- events.jsonl -------------------------------------------------------------------------------------------------
class EventLog:
    """Appends events to a JSON-lines file (`events.jsonl`): each event is one line written by ONE write() on
    a descriptor opened O_APPEND, so the kernel places every line whole at the end of the file: lines are
    never interleaved or cut, even with two writers (two processes, or a writer and its restarted
    successor). Nothing is buffered in the process: a line is in the file when `write` returns (a killed
    writer loses nothing it wrote); `fsync=True` also makes it durable against a crash of the machine.
    Raises OSError (disk full: a short write is reported, not completed by a second, interleavable write).
    """

    def __init__(self, path: str | Path, *, fsync: bool = False) -> None:
        self.path = Path(path)
        self._fsync = fsync
        self._fd: int | None = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND | os.O_CLOEXEC, 0o644)
        self.lines = 0

    def write(self, event: dict[str, Any]) -> None:
        """Append one event as one line (JSON with no raw newline; non-JSON values as their str())."""
        self.write_many((event,))

    def write_many(self, events: Iterable[dict[str, Any]]) -> None:
        """Append several events, each one line, all in one write()."""
        if self._fd is None:
            raise ValueError(f"{self.path}: event log is closed")
        data = "".join(json.dumps(e, default=str, separators=(",", ":")) + "\n" for e in events).encode()
        if not data:
            return
        n = os.write(self._fd, data)
        if n != len(data):
            raise OSError(f"{self.path}: short write ({n} of {len(data)} bytes): disk full?")
        if self._fsync:
            os.fsync(self._fd)
        self.lines += data.count(b"\n")

    def close(self) -> None:
        fd, self._fd = self._fd, None
        if fd is not None:
            os.close(fd)

    @property
    def closed(self) -> bool:
        return self._fd is None

    def __enter__(self) -> EventLog:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()
