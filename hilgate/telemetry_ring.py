"""Telemetry layer, the ring: the cycle's side of the samples and the rows-to-batches step; no Zenoh, no clock.

`SampleRing` is the bounded single-producer / single-consumer ring between the cycle (`reserve`, `commit`:
inside the cycle, never blocking, never allocating) and the publisher thread (`take_rows`); `SampleStream`
turns taken rows into batches on the wire; `executive_fields` / `make_executive_fill` are the standard
sample of an executive. Nothing here waits, logs or reads a clock.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING

import numpy as np

from hilgate.cycle import prefaulted_zeros
from hilgate.errors import ConfigError
from hilgate.executive import Phase
from hilgate.records import FieldSpec
from hilgate.telemetry_codec import BATCH_HEADER, RunClock, SampleLayout, encode_batch, pack_header

if TYPE_CHECKING:
    from hilgate.executive import Executive

_PHASE_CODE = {p: i for i, p in enumerate(Phase)}

Fill = Callable[[dict[str, np.ndarray], int, "Executive"], None]


# -- the ring between the cycle and the publisher thread ---------------------------------------------
class SampleRing:
    """Bounded single-producer / single-consumer ring of packed rows.

    Producer (the cycle): ``slot = reserve()`` (−1 when full), write ``cols[name][slot]``, ``commit(k)``.
    Consumer (the publisher thread): ``take(max_rows, stride)``. `cols` are strided views into the
    packed rows, so a batch is one memory copy. Under the GIL the producer's `head` store after its
    writes and the consumer's `tail` store after its copy keep the two apart without a lock.
    """

    def __init__(self, layout: SampleLayout, capacity: int) -> None:
        if capacity < 1:
            raise ConfigError(f"telemetry queue (={capacity}) must be >= 1")
        self.layout = layout
        self.capacity = capacity
        self.rows = prefaulted_zeros(capacity, layout.dtype)  # (the cycle writes it)
        self.cols: dict[str, np.ndarray] = {name: self.rows[name] for name in layout.names}
        self.cycle = prefaulted_zeros(capacity, np.int64)
        self.head = 0  # written by the producer only
        self.tail = 0  # written by the consumer only

    # producer side (inside the cycle) ------------------------------------------------------------------
    def reserve(self) -> int:
        """The slot to fill, or −1 when the ring is full. Runs inside the cycle."""
        head = self.head
        if head - self.tail >= self.capacity:
            return -1
        return head % self.capacity

    def commit(self, cycle: int) -> None:
        """Publish the reserved slot as cycle `cycle`. Runs inside the cycle."""
        head = self.head
        self.cycle[head % self.capacity] = cycle
        self.head = head + 1

    # consumer side ---------------------------------------------------------------------------------------
    def pending(self) -> int:
        return self.head - self.tail

    def take_rows(self, max_rows: int, stride: int, *,
                  into: Callable[[int], np.ndarray] | None = None) -> tuple[int, int, np.ndarray] | None:
        """Up to `max_rows` oldest rows whose cycles step by `stride`: (first_cycle, count, rows).

        The rows are copied once, into a new array or into ``into(count)`` (an array of `count` rows of the
        layout, e.g. a view into the payload being built). The run stops before the first gap (a dropped
        sample). Returns None when the ring is empty.
        """
        tail = self.tail
        n = min(self.head - tail, max_rows)
        if n <= 0:
            return None
        cap = self.capacity
        i0 = tail % cap
        if i0 + n <= cap:
            cyc = self.cycle[i0:i0 + n]
        else:
            cyc = np.concatenate((self.cycle[i0:], self.cycle[:i0 + n - cap]))
        if n > 1:
            gaps = np.flatnonzero(np.diff(cyc) != stride)
            if gaps.size:
                n = int(gaps[0]) + 1
        first = int(cyc[0])
        out = into(n) if into is not None else np.empty(n, dtype=self.rows.dtype)
        if i0 + n <= cap:
            out[:] = self.rows[i0:i0 + n]
        else:
            k = cap - i0
            out[:k] = self.rows[i0:]
            out[k:] = self.rows[:n - k]
        self.tail = tail + n
        return first, n, out

    def take(self, max_rows: int, stride: int) -> tuple[int, int, bytes] | None:
        """As `take_rows`, the rows as packed bytes."""
        got = self.take_rows(max_rows, stride)
        return None if got is None else (got[0], got[1], got[2].tobytes())


class SampleStream:
    """The publisher thread's side of the ring: rows to batches on the wire (no Zenoh, no clock).

    Converts the rows' `time_s` from the executive's clock to the run's time base (`clock`), numbers the
    batches (`seq`), counts the samples sent (`sent`, the header's `samples_before`) and the samples the
    source did not publish, from the gaps between the cycles it takes (`unpublished`, the header's
    `dropped`: exact, a gap is a sample the cycle dropped or failed to fill). `expect(first_cycle)` is called
    once, at the first cycle, with the first cycle to be sampled.
    """

    def __init__(self, ring: SampleRing, *, batch: int, decimation: int, clock: RunClock) -> None:
        self.ring = ring
        self.layout = ring.layout
        self.batch = batch
        self.decimation = decimation
        self.clock = clock
        self.seq = 0
        self.sent = 0  # samples in the batches made so far (the next batch's samples_before)
        self.next_cycle: int | None = None
        self.unpublished = 0
        self.ended = False

    def expect(self, first_cycle: int) -> None:
        self.next_cycle = first_cycle

    def _gap(self, first: int) -> None:
        nxt = self.next_cycle
        if nxt is not None and first > nxt:
            self.unpublished += (first - nxt) // self.decimation

    def next_batch(self, final: bool) -> tuple[bytearray, int, int] | None:
        """(payload, rows, seq) of the next full batch (any rows left when `final`), or None. The rows are
        copied once, straight into the payload."""
        ring = self.ring
        if not (ring.pending() >= self.batch or (final and ring.pending() > 0)):
            return None
        hb = BATCH_HEADER.size
        row_bytes = self.layout.row_bytes
        buf = bytearray(hb + self.batch * row_bytes)
        got = ring.take_rows(self.batch, self.decimation,
                             into=lambda n: np.frombuffer(buf, dtype=self.layout.dtype, count=n, offset=hb))
        if got is None:
            return None
        first, n, rows = got
        self._gap(first)
        self.clock.to_run_times(rows["time_s"])
        del got, rows  # views into buf: released before buf is cut to size
        if n < self.batch:
            del buf[hb + n * row_bytes:]
        pack_header(buf, self.layout, first_cycle=first, count=n, stride=self.decimation, seq=self.seq,
                    dropped=self.unpublished, samples_before=self.sent)
        self.seq += 1
        self.sent += n
        self.next_cycle = first + n * self.decimation
        return buf, n, self.seq - 1

    def end_marker(self, last_cycle: int) -> bytes:
        """The end of the stream: an empty batch at the next cycle that would have been sampled."""
        end = last_cycle + 1
        end += (-end) % self.decimation
        self._gap(end)
        self.next_cycle = end
        payload = encode_batch(self.layout, b"", first_cycle=end, count=0, stride=self.decimation, seq=self.seq,
                               dropped=self.unpublished, last=True, samples_before=self.sent)
        self.seq += 1
        self.ended = True
        return payload


# -- the executive's standard sample -------------------------------------------------------------------
def executive_fields(n_axes: int) -> list[FieldSpec]:
    """The per-cycle fields `hilgate sim` records (SimRecorder), filled by the default fill."""
    n = n_axes
    return [("cycle", "i8", ()), ("time_s", "f8", ()), ("phase", "u1", ()), ("k_motion", "i8", ()),
            ("theta", "f8", (n,)), ("dtheta", "f8", (n,)), ("torque_cmd", "f8", (n,)),
            ("torque_actual", "f8", (n,)), ("statusword", "u2", (n,)), ("compute_ns", "i8", ())]


def make_executive_fill(names: Iterable[str]) -> Fill:
    """The default fill: writes the `executive_fields` present in `names` from the executive.

    Reads ex.phase, ex.k_motion, ex.torque_command (N·m passed to the master this cycle),
    ex.stats.n / ex.stats.compute_ns, ex.master.position_rad, .velocity_rad_s, .torque_actual_nm,
    .statusword — as SimRecorder does. (`cycle` and `time_s` are written by the publisher from
    on_cycle's arguments.) Other fields are left as they are (zero).
    """
    have = set(names)
    phase = "phase" in have
    k_motion = "k_motion" in have
    torque_cmd = "torque_cmd" in have
    axes = [(col, attr) for col, attr in (("theta", "position_rad"), ("dtheta", "velocity_rad_s"),
                                          ("torque_actual", "torque_actual_nm"), ("statusword", "statusword"))
            if col in have]
    compute = "compute_ns" in have
    codes = _PHASE_CODE

    def fill(cols: dict[str, np.ndarray], i: int, ex: Executive) -> None:
        if phase:
            cols["phase"][i] = codes[ex.phase]
        if k_motion:
            cols["k_motion"][i] = ex.k_motion
        if torque_cmd:
            cols["torque_cmd"][i] = ex.torque_command
        m = ex.master
        for col, attr in axes:
            cols[col][i] = getattr(m, attr)
        if compute:
            st = ex.stats
            n = st.n
            cols["compute_ns"][i] = st.compute_ns[n - 1] if n else 0

    return fill


__all__ = ["Fill", "SampleRing", "SampleStream", "executive_fields", "make_executive_fill"]
