"""Executive layer, fault rules: the checks the executive applies every cycle; pure, no bus, no clock.

- `LossWindow`: the frame-loss tolerance (missing TPDOs per node in a sliding window of cycles);
- `StoppingPointGuard`: an axis whose stopping point leaves its limits (the quick stop must start before
  the limit, not at it);
- `classify_event`: what a fieldbus event means for the executive (kind, text, fault or not, code), and
  `event_fields` what its event carries as fields (an EMCY's code and error register).
Each check returns what it found; the executive records the fault and reacts. Nothing here raises inside
the cycle.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from typing import Any

import numpy as np

from hilgate.errors import LifecycleError
from hilgate.fieldbus import events as fe
from hilgate.fieldbus.codec import NmtState


class LossWindow:
    """Per node: cycles without a fresh TPDO within the last `window_cycles` cycles.

    `add(k, missed)` (a bool array, one per node) once per cycle in which some node missed; `worst()`
    returns (node index, count) of the node with most misses in the window. `missed_total` counts every
    node-cycle without a fresh TPDO."""

    def __init__(self, n_nodes: int, *, window_cycles: int, max_missed: int) -> None:
        if window_cycles < 1 or max_missed < 0:
            raise LifecycleError(f"tpdo_loss_window_cycles (={window_cycles}) must be >= 1 and "
                                 f"tpdo_loss_max (={max_missed}) >= 0")
        self.window_cycles = window_cycles
        self.max_missed = max_missed
        self._events: deque[tuple[int, np.ndarray]] = deque()
        self._counts = np.zeros(n_nodes, dtype=np.int64)

    def clear(self) -> None:
        self._events.clear()
        self._counts[:] = 0

    def add(self, k: int, missed: np.ndarray) -> None:
        self._events.append((k, missed))
        self._counts += missed

    def worst(self, k: int) -> tuple[int, int]:
        """(node index, misses in the window ending at cycle k); (0, 0) when nothing was missed."""
        q = self._events
        if not q:
            return 0, 0
        horizon = k - self.window_cycles
        while q and q[0][0] <= horizon:
            self._counts -= q.popleft()[1]
        i = int(self._counts.argmax())
        return i, int(self._counts[i])


class StoppingPointGuard:
    """An axis is stopped before its limit: its stopping point x + v (t_r + |v| / 2a) — the position after the
    reaction time `reaction_s` at the measured velocity plus the braking distance at `deceleration` — must
    stay inside [lo, hi]. With `lookahead_s` instead: the position extrapolated that far ahead (no braking
    term). `check(position, velocity)` returns the index of the first axis whose stopping point is outside (NaN
    compares false: an axis without a position yet is not judged), or None: one compiled call
    (hilgate.guard_kernels.first_past_stop, compiled here before any cycle)."""

    def __init__(self, limits: np.ndarray, *, reaction_s: float, deceleration: float,
                 lookahead_s: float | None = None) -> None:
        if lookahead_s is not None:
            reaction_s, deceleration = lookahead_s, math.inf
        if not (reaction_s >= 0.0 and deceleration > 0.0):
            raise LifecycleError(f"limit_reaction_s (={reaction_s}) must be >= 0 and "
                                 f"limit_deceleration_rad_s2 (={deceleration}) > 0")
        lim = np.asarray(limits, dtype=float)
        if lim.ndim != 2 or lim.shape[1] != 2 or not (lim[:, 0] < lim[:, 1]).all():
            raise LifecycleError(f"position_limits_rad must be (n, 2) with low < high, got {lim!r}")
        self.limits = lim
        self.reaction_s = float(reaction_s)
        self.deceleration = float(deceleration)
        self._settings = np.concatenate(([self.reaction_s, 0.5 / self.deceleration], lim.ravel()))
        from hilgate import compiled, guard_kernels  # numba: only when a run guards its axes

        compiled.compile_all(("hilgate.guard_kernels",))
        self._first_past_stop = guard_kernels.first_past_stop
        self._f64 = compiled.f64

    def check(self, position: np.ndarray | Sequence[float], velocity: np.ndarray | Sequence[float]) -> int | None:
        try:
            i = self._first_past_stop(position, velocity, self._settings)
        except TypeError:  # not float64 arrays (the master's are): converted
            i = self._first_past_stop(self._f64(position), self._f64(velocity), self._settings)
        if i == -2:
            raise ValueError(f"limit guard of {len(self.limits)} axes given {len(position)} positions and "
                             f"{len(velocity)} velocities")
        return None if i < 0 else i

    def describe(self, i: int, position: float, velocity: float) -> str:
        lo, hi = self.limits[i].tolist()
        return (f"at {math.degrees(position):.2f} deg, {math.degrees(velocity):.1f} deg/s cannot stop inside its "
                f"limits [{math.degrees(lo):.1f}, {math.degrees(hi):.1f}] deg (reaction "
                f"{self.reaction_s * 1000:.0f} ms, braking {self.deceleration:g} rad/s^2)")


def event_fields(ev: Any) -> dict[str, Any]:
    """The fields of a fieldbus event that its executive event carries besides its text: for an EMCY, `code`
    (the error code, 0 for an error reset) and `error_register`, and `manufacturer` (hex); {} otherwise."""
    if isinstance(ev, fe.EmcyEvent):
        return {"code": int(ev.error_code), "error_register": int(ev.error_register),
                "manufacturer": ev.manufacturer.hex()}
    return {}


def classify_event(ev: Any) -> tuple[str, str, bool, int | None]:
    """(kind, text, is_fault, error code) of a fieldbus event (hilgate.fieldbus.events)."""
    axis = getattr(ev, "axis", "") or f"node {ev.node_id}"
    if isinstance(ev, fe.EmcyEvent):
        if ev.is_reset:
            return "emcy", f"node {ev.node_id}: EMCY error reset", False, 0
        return ("emcy", f"node {ev.node_id}: EMCY 0x{ev.error_code:04X} {ev.name} (error register "
                f"0x{ev.error_register:02X}, manufacturer {ev.manufacturer.hex()})", True, ev.error_code)
    if isinstance(ev, fe.HeartbeatTimeoutEvent):
        return ("heartbeat", f"{axis} (node {ev.node_id}): no heartbeat for {ev.now_s - ev.last_seen_s:.3f} s "
                f"(timeout {ev.timeout_s:.3f} s)", True, None)
    if isinstance(ev, fe.BootUpEvent):
        return ("boot-up", f"{axis} (node {ev.node_id}) booted" + ("" if ev.expected else " unexpectedly (reset)"),
                not ev.expected, None)
    if isinstance(ev, fe.NmtStateEvent):
        return ("nmt", f"{axis} (node {ev.node_id}) reports NMT state {ev.state.name}",
                ev.state is not NmtState.OPERATIONAL, None)
    if isinstance(ev, fe.StateChangeEvent):
        return ("state", f"{axis} (node {ev.node_id}): {ev.old.name} -> {ev.new.name} "
                f"(statusword 0x{ev.statusword:04X})", False, None)
    if isinstance(ev, fe.HeartbeatResumedEvent):
        return "heartbeat-resumed", f"{axis} (node {ev.node_id}): heartbeat resumed", False, None
    return type(ev).__name__, repr(ev), False, None
