"""Executive layer, the cycle loop: one loop for every rig, with the clock as a strategy; no robot, no bus.

`run_cycles(ex, clock, ...)` drives an `Executive` cycle after cycle until it is DONE or a cycle limit:
the clock says when cycle k starts and how late it is, the executive does the cycle's work, the `peer`
(the far side of the bus, when it runs in this thread or must be waited for) is polled after SYNC and
after the RPDOs. Two clocks:

- `LockstepClock`: simulated time start + k·T, no sleeping; `lateness_s(k)` (fault injection: the CPU
  taken away) makes cycle k start that much late in simulated time (never before the previous cycle's
  start plus T/4), counted exactly as a real overrun would be.
- `RealtimeClock`: absolute monotonic deadlines on the grid k·T from the start; after a stall longer than
  a period the missed periods are skipped, not made up back to back (a burst of SYNCs, every one an
  overrun): the next cycle starts at once, on the grid, counts as one overrun of its lateness from the
  first missed deadline, and the skipped periods are counted in `stats.skipped_periods`.
Between cycles the loop gives the executive its idle time (`idle()`, work that must not run in a cycle):
in lockstep after each cycle, in realtime before the wait for the next deadline when at least
`RealtimeClock.idle_margin_s` is left.

Also here: `CycleStats` (per-cycle timings, preallocated), `LoopResult`, and `realtime_setup` (SCHED_FIFO,
affinity, mlockall where permitted).
"""

from __future__ import annotations

import gc
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from hilgate.errors import LifecycleError


class Peer(Protocol):
    """What runs on the far side of the bus in this thread (emulated drives + plant), or a link that
    waits for another process's frames; None when nothing needs to be polled."""

    def poll(self, now_s: float) -> int: ...


class Cycled(Protocol):
    """What the loop drives (hilgate.executive.Executive): the two halves of a cycle and its statistics."""

    stats: CycleStats

    @property
    def done(self) -> bool: ...

    def begin_cycle(self, now_s: float) -> None: ...

    def finish_cycle(self, now_s: float, *, lateness_ns: int = 0) -> None: ...


class CycleClock(Protocol):
    """When each cycle starts. `begin(k)` blocks (realtime) until cycle k is due and returns its time and
    lateness; `end(k, stats)` runs after the cycle (realtime: the skip after a stall)."""

    period_s: float

    def begin(self, k: int) -> tuple[float, int]: ...

    def end(self, k: int, stats: CycleStats) -> None: ...


class LockstepClock:
    """Simulated time: cycle k starts at start_s + k·T (or later, by `lateness_s(k)`)."""

    kind = "lockstep"

    def __init__(self, *, period_s: float, start_s: float,
                 lateness_s: Callable[[int], float] | None = None) -> None:
        self.period_s = period_s
        self.start_s = start_s
        self._lateness_s = lateness_s
        self._last = -math.inf

    def begin(self, k: int) -> tuple[float, int]:
        now = self.start_s + k * self.period_s
        if self._lateness_s is None:
            return now, 0
        due = now
        now = max(due + max(0.0, self._lateness_s(k)), self._last + 0.25 * self.period_s)
        self._last = now
        return now, round((now - due) * 1e9)

    def end(self, k: int, stats: CycleStats) -> None:
        return None


class RealtimeClock:
    """Absolute monotonic deadlines t0 + grid·T; `now_s` of a cycle is start_s + (its wall time - t0).

    `monotonic_ns` and `sleep` are the clock read and the sleep (time.monotonic_ns and time.sleep; a test
    passes a simulated pair to check the stall handling without depending on the machine's scheduling)."""

    kind = "realtime"
    idle_margin_s = 250e-6  # the idle work runs only when at least this much is left before the deadline

    def __init__(self, *, period_s: float, start_s: float, monotonic_ns: Callable[[], int] = time.monotonic_ns,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        self.period_s = period_s
        self.period_ns = round(period_s * 1e9)
        self._now_ns = monotonic_ns
        self._sleep = sleep
        self.idle: Callable[[], None] | None = None  # set by run_cycles: the executive's idle work
        self.start_s = start_s
        self._t0: int | None = None
        self._grid = 0  # the deadline of the next cycle is t0 + grid T (grid = k unless periods were skipped)
        self._behind_ns = 0  # how far the first missed deadline lies before that one

    def begin(self, k: int) -> tuple[float, int]:
        if self._t0 is None:
            self._t0 = self._now_ns()
        t0 = self._t0
        deadline = t0 + self._grid * self.period_ns
        if self.idle is not None and deadline - self._now_ns() > self.idle_margin_s * 1e9:
            self.idle()
        while True:
            now_ns = self._now_ns()
            if now_ns >= deadline:
                break
            remaining = deadline - now_ns
            if remaining > 200_000:
                self._sleep((remaining - 150_000) / 1e9)
        return self.start_s + (now_ns - t0) / 1e9, now_ns - deadline + self._behind_ns

    def end(self, k: int, stats: CycleStats) -> None:
        assert self._t0 is not None  # begin() ran
        self._grid += 1
        current = (self._now_ns() - self._t0) // self.period_ns  # the period the clock is in now
        if current > self._grid:
            skipped = current - self._grid
            stats.skipped_periods += skipped
            self._behind_ns = skipped * self.period_ns
            self._grid = current
        else:
            self._behind_ns = 0


def cycle_clock(kind: str, *, period_s: float, start_s: float,
                lateness_s: Callable[[int], float] | None = None) -> LockstepClock | RealtimeClock:
    """The clock of a rig's `executive.clock` ("lockstep" or "realtime"). Raises LifecycleError otherwise;
    `lateness_s` exists only in lockstep (in realtime the lateness is the machine's own)."""
    if kind == "lockstep":
        return LockstepClock(period_s=period_s, start_s=start_s, lateness_s=lateness_s)
    if kind == "realtime":
        if lateness_s is not None:
            raise LifecycleError("lateness injection needs the lockstep clock")
        return RealtimeClock(period_s=period_s, start_s=start_s)
    raise LifecycleError(f"unknown clock '{kind}' (lockstep or realtime)")


def prefaulted_zeros(shape: int | tuple[int, ...], dtype: Any) -> np.ndarray:
    """Zeros whose memory pages are all written now, for memory that a cycle fills. `np.zeros` of a large array
    gets pages that the kernel maps only at their first write: each 4 KiB page of it would cost a page fault inside
    some cycle (a few µs, tens in a virtual machine), as a real-time loop must not."""
    arr = np.empty(shape, dtype=dtype)
    arr.view(np.uint8).fill(0)
    return arr


@dataclass
class CycleStats:
    """Per-cycle timings, preallocated; summarised in µs by `summary()`."""

    capacity: int
    compute_ns: np.ndarray = field(init=False)
    period_ns: np.ndarray = field(init=False)
    lateness_ns: np.ndarray = field(init=False)
    split_ns: dict[str, np.ndarray] = field(init=False, default_factory=dict)
    n: int = 0
    idle_ns: int = 0  # time given to the idle work between cycles (Executive.idle), in total
    overruns: int = 0
    consecutive_overruns: int = 0
    skipped_periods: int = 0  # realtime: periods without a cycle after a stall (RealtimeClock)

    def __post_init__(self) -> None:
        self.compute_ns = prefaulted_zeros(self.capacity, np.int64)
        self.period_ns = prefaulted_zeros(self.capacity, np.int64)
        self.lateness_ns = prefaulted_zeros(self.capacity, np.int64)

    def split(self, name: str) -> np.ndarray:
        arr = self.split_ns.get(name)
        if arr is None:
            arr = self.split_ns[name] = prefaulted_zeros(self.capacity, np.int64)
        return arr

    def record(self, *, compute_ns: int, lateness_ns: int, period_ns: int, frames_ns: int, task_ns: int,
               task_timings_ns: dict[str, int] | None) -> None:
        """One cycle's timings (ignored once `capacity` cycles are recorded); `task_timings_ns` None: the task
        did not run (its splits are 0 this cycle)."""
        i = self.n
        if i >= self.capacity:
            return
        self.compute_ns[i] = compute_ns
        self.lateness_ns[i] = lateness_ns
        self.period_ns[i] = period_ns
        splits = self.split_ns
        frames = splits.get("frames")
        if frames is None:  # the first cycle: the two splits every cycle has, first in the summary
            frames = self.split("frames")
        frames[i] = frames_ns
        task = splits.get("task")
        if task is None:
            task = self.split("task")
        task[i] = task_ns
        if task_timings_ns is not None:
            for name, ns in task_timings_ns.items():
                arr = splits.get(name)
                if arr is None:
                    arr = self.split(name)
                arr[i] = ns
        self.n = i + 1

    def summary(self) -> dict[str, Any]:
        n = self.n

        def pct(a: np.ndarray) -> dict[str, float]:
            if n == 0:
                return {}
            x = a[:n] / 1000.0
            return {"min": float(x.min()), "median": float(np.median(x)), "p99": float(np.percentile(x, 99)),
                    "p99_9": float(np.percentile(x, 99.9)), "max": float(x.max())}

        out: dict[str, Any] = {"cycles": n, "overruns": self.overruns, "skipped_periods": self.skipped_periods,
                               "compute_us": pct(self.compute_ns), "period_us": pct(self.period_ns[1:n + 1]
                                                                                  if n > 1 else self.period_ns),
                               "lateness_us": pct(self.lateness_ns)}
        out["split_us"] = {k: pct(v) for k, v in self.split_ns.items()}
        out["idle_us_per_cycle"] = self.idle_ns / 1000.0 / max(1, n)
        return out


@dataclass
class LoopResult:
    cycles: int
    wall_s: float
    sim_s: float


def run_cycles(ex: Cycled, clock: CycleClock, *, peer: Peer | None, max_cycles: int, gc_off: bool = True,
               on_progress: Callable[[int], None] | None = None,
               post_cycle: Callable[[int, float], bool] | None = None) -> LoopResult:
    """Drive the executive until it is DONE or `max_cycles` pass; returns how many cycles ran.

    Per cycle: `clock.begin(k)`, SYNC, `peer.poll`, the rest of the cycle, `peer.poll`, `post_cycle(k, now)`
    (e.g. a far-side fault check; returning False stops after this cycle), `clock.end(k)`; the executive's
    `idle()` (if it has one) after each cycle in lockstep, in the slack before the deadline in realtime
    (`RealtimeClock.idle`). With `gc_off`
    the garbage collector is off during the loop (collected before it). `on_progress(k)` every 200 cycles.
    """
    was_gc = gc.isenabled()
    if gc_off:
        gc.collect()
        gc.disable()
    wall0 = time.perf_counter()
    k = 0
    stats = ex.stats
    idle: Callable[[], None] | None = getattr(ex, "idle", None)
    idle_in_clock = hasattr(clock, "idle")
    if idle_in_clock:
        clock.idle = idle  # type: ignore[attr-defined]
    try:
        while k < max_cycles and not ex.done:
            now, late_ns = clock.begin(k)
            ex.begin_cycle(now)
            if peer is not None:
                peer.poll(now)
            ex.finish_cycle(now, lateness_ns=late_ns)
            if peer is not None:
                peer.poll(now)
            go_on = post_cycle is None or post_cycle(k, now)
            k += 1
            if not go_on:
                break
            if on_progress is not None and k % 200 == 0:
                on_progress(k)
            if idle is not None and not idle_in_clock:
                idle()
            clock.end(k - 1, stats)
    finally:
        if idle_in_clock:
            clock.idle = None  # type: ignore[attr-defined]
        if gc_off and was_gc:
            gc.enable()
    return LoopResult(cycles=k, wall_s=time.perf_counter() - wall0, sim_s=k * clock.period_s)


def realtime_setup(*, priority: int, cpu_affinity: Sequence[int], lock_memory: bool) -> list[str]:
    """Ask for SCHED_FIFO, CPU affinity and mlockall where permitted; returns warnings for what was refused."""
    warnings: list[str] = []
    if cpu_affinity:
        try:
            os.sched_setaffinity(0, set(cpu_affinity))
        except (OSError, ValueError) as err:
            warnings.append(f"CPU affinity {list(cpu_affinity)} refused: {err}")
    if priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except (OSError, AttributeError) as err:
            warnings.append(f"SCHED_FIFO priority {priority} refused ({err}); running with normal scheduling")
    if lock_memory:
        try:
            import ctypes

            libc = ctypes.CDLL("libc.so.6", use_errno=True)
            if libc.mlockall(3) != 0:  # MCL_CURRENT | MCL_FUTURE
                warnings.append(f"mlockall refused: {os.strerror(ctypes.get_errno())}")
        except OSError as err:
            warnings.append(f"mlockall unavailable: {err}")
    return warnings
