"""Records layer, the run recorder: the executive hook that writes a run record and its event log while the gateway
runs. It must not run inside the timed compute (the executive calls its hooks after the cycle's statistics), must
not write, flush, encode or allocate inside a cycle (it only copies the cycle's values into the record's
preallocated row; the RecordWriter's thread writes the batches, and the frame log is encoded in the loop's idle time
between cycles, `on_idle`), and it knows no machine: the columns are the fieldbus values, the task's own
(`record_fields`) and whatever the runner adds.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hilgate import compiled
from hilgate.executive import Executive, Fault, Phase
from hilgate.record_kernels import BUS_FIELDS, BUS_KINDS, pack_bus, row_plan
from hilgate.records import EventLog, FieldSpec, FrameLog, RecordWriter

FRAME_LOG_DRAIN_CYCLES = 8  # cycles between the frame log's drains (`RunRecorder.on_idle`)


class RunRecorder:
    """Executive hook: one record row per cycle (fieldbus values, the task's estimate and reference, and the
    `extra` columns, e.g. the plant's truth in a simulation), and `events.jsonl`: every fault (`"type":
    "fault"`, with its cycle, time, source, cause, node, code) and every executive event (phase, reaction,
    quick-stopped, emcy, ...), one JSON object a line, written and flushed when it happens, so that a killed
    gateway leaves them all on disk (events are rare: a phase change, a fault). `frame_log` (optional) is
    drained between cycles (`on_idle`: in realtime in the slack before the next deadline), never in a cycle,
    once every `frame_log_drain_cycles` cycles (default FRAME_LOG_DRAIN_CYCLES: a drain's own cost is paid once
    for them, where the idle work is on the lockstep loop's path; the lines are the same: the frames of a drain
    are written in their time order, and the log writes 64 KiB at a time anyway), and at the end (`close`).
    Inputs: `on_cycle` / `on_fault` (outside the timed compute). Outputs: the files, `faults`, `ns` (time
    spent filling rows), `idle_ns` (time spent draining the frame log between cycles)."""

    def __init__(self, out: Path, task: Any, master: Any, *, frame_log: FrameLog | None, header: dict[str, Any],
                 extra_fields: Sequence[FieldSpec] = (),
                 extra_fill: Callable[[dict[str, np.ndarray], int], None] | None = None,
                 frame_log_drain_cycles: int | None = None) -> None:
        n = len(master.position_rad)
        fields = [("cycle", "i8", ()), ("time_s", "f8", ()), ("phase", "u1", ()), ("k_motion", "i8", ()),
                  ("theta", "f8", (n,)), ("dtheta", "f8", (n,)), ("torque_cmd", "f8", (n,)),
                  ("torque_actual", "f8", (n,)), ("statusword", "u2", (n,)), ("compute_ns", "i8", ())]
        fields += task.record_fields()
        fields += list(extra_fields)
        # the "phase" column is an index into phase_codes
        self.writer = RecordWriter(out, fields, header={"phase_codes": [p.value for p in Phase], **header})
        self.task = task
        # extra_fill fills the extra columns only: with none there is nothing to call
        self._extra_fill = extra_fill if extra_fields else None
        self.frame_log = frame_log
        every = FRAME_LOG_DRAIN_CYCLES if frame_log_drain_cycles is None else frame_log_drain_cycles
        if every < 1:
            raise ValueError(f"frame_log_drain_cycles (={every}) must be >= 1")
        self.frame_log_drain_cycles = every
        self.faults: list[Fault] = []
        self._phase_code = {p: i for i, p in enumerate(Phase)}
        # The compiled row fill (the same bytes as fill_row): the fieldbus columns in one call, the task's in
        # one more when it has a `record_packer`. A source of a type the kernels were not compiled for (a
        # TypeError from the dispatcher) turns it off for the rest of the run (`fast_fill` False, counted).
        compiled.compile_all(("hilgate.record_kernels",))
        dtype = self.writer.dtype
        self._bus_off = row_plan(dtype, BUS_FIELDS, BUS_KINDS)
        packer = getattr(task, "record_packer", None)
        self._task_pack: Callable[[np.ndarray, int], None] | None = packer(dtype) if packer is not None else None
        self.fast_fill = True
        self.fast_fill_fallbacks = 0
        self._phase: Phase | None = None
        self._phase_i = 0
        events_path = Path(out) / "events.jsonl"
        events_path.unlink(missing_ok=True)  # one file per run (EventLog appends)
        self._events = EventLog(events_path)  # each event one whole line, one write() on an O_APPEND file
        self._events_seen = 0
        self.event_write_errors = 0  # events that could not be appended to events.jsonl

    ns = 0
    idle_ns = 0
    _idle_calls = 0  # on_idle calls since the frame log's last drain

    def on_cycle(self, k: int, now_s: float, ex: Executive) -> None:
        t0 = time.perf_counter_ns()
        if len(ex.events) != self._events_seen:
            self._write_events(ex.events)
        w = self.writer
        if self.fast_fill:
            try:
                self.pack_row(w.row_bytes, w.i, ex)
            except TypeError:  # a source array of another dtype or layout: the field-by-field fill from now on
                self.fast_fill = False
                self.fast_fill_fallbacks += 1
                self.fill_row(w.cols, w.i, ex)
        else:
            self.fill_row(w.cols, w.i, ex)
        w.commit()
        self.ns += time.perf_counter_ns() - t0

    def pack_row(self, rows: np.ndarray, i: int, ex: Executive) -> None:
        """`fill_row` compiled: row i of a batch's bytes (`rows`, one row a line), the same bytes."""
        m = ex.master
        phase = ex.phase
        if phase is not self._phase:
            self._phase = phase
            self._phase_i = self._phase_code[phase]
        stats = ex.stats
        n = stats.n - 1
        pack_bus(rows, i, self._bus_off, ex.k, ex.last_now_s, self._phase_i, ex.k_motion,
                 stats.compute_ns[n] if n >= 0 else 0, m.position_rad, m.velocity_rad_s, ex.torque_command,
                 m.torque_actual_nm, m.statusword)
        if self._task_pack is not None:
            self._task_pack(rows, i)
        else:
            self.task.fill_record(self.writer.cols, i)
        if self._extra_fill is not None:
            self._extra_fill(self.writer.cols, i)

    def on_idle(self) -> None:
        """Between cycles (the loop's idle time): every `frame_log_drain_cycles` calls, take the frames seen since
        the last drain into the frame log."""
        if self.frame_log is not None:
            self._idle_calls += 1
            if self._idle_calls < self.frame_log_drain_cycles:
                return
            self._idle_calls = 0
            t0 = time.perf_counter_ns()
            self.frame_log.drain()
            self.idle_ns += time.perf_counter_ns() - t0

    def fill_row(self, c: dict[str, np.ndarray], i: int, ex: Executive) -> None:
        """One row of the record (and of the telemetry samples) for the cycle just finished."""
        k = ex.k
        now_s = ex.last_now_s
        m = ex.master
        c["cycle"][i] = k
        c["time_s"][i] = now_s
        c["phase"][i] = self._phase_code[ex.phase]
        c["k_motion"][i] = ex.k_motion
        c["theta"][i] = m.position_rad
        c["dtheta"][i] = m.velocity_rad_s
        c["torque_cmd"][i] = ex.torque_command
        c["torque_actual"][i] = m.torque_actual_nm
        c["statusword"][i] = m.statusword
        n = ex.stats.n - 1
        c["compute_ns"][i] = ex.stats.compute_ns[n] if n >= 0 else 0
        self.task.fill_record(c, i)
        if self._extra_fill is not None:
            self._extra_fill(c, i)

    def on_fault(self, fault: Fault) -> None:
        self.faults.append(fault)
        if not self._events.closed:
            self._append([{"type": "fault", **fault.as_dict()}])

    def _write_events(self, events: list[dict[str, Any]]) -> None:
        if self._events.closed:
            return
        new = events[self._events_seen:]
        self._events_seen = len(events)
        self._append([{"type": e.get("event", "event"), **e} for e in new])

    def _append(self, events: list[dict[str, Any]]) -> None:
        """Into events.jsonl; a failing write (disk full) is counted, never raised into the cycle."""
        try:
            self._events.write_many(events)
        except (OSError, ValueError):
            self.event_write_errors += len(events)

    def close(self, ex: Executive | None = None, *, interrupted_by: str | None = None) -> None:
        """Flush and close. The header then says `"closed": true` (every row is written; a killed run's header
        does not), `"complete"`: the run ended by itself (the trajectory's end or a fault), not because
        `interrupted_by` a signal (then `"interrupted_by": "SIGINT"`, and the record covers the run up to it)."""
        if ex is not None and len(ex.events) != self._events_seen:
            self._write_events(ex.events)
        if self._events.closed:
            return
        self._events.close()
        self.writer.close()
        self.writer.update_header(closed=True, complete=interrupted_by is None, interrupted_by=interrupted_by,
                                  rows=self.writer.rows_written)
        if self.frame_log is not None:
            self.frame_log.close()
