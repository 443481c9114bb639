"""Fieldbus layer, the master's heartbeat consumer: per node, the last heartbeat seen and its timeout.

`HeartbeatWatch` is told of every heartbeat (`seen(i, now_s)`) and asked once per cycle which nodes just timed
out (`check(now_s)`; `due(now_s)` says whether that check can find any: one comparison in the usual cycle).
Watching starts at the first `check` after `request_arm()` (the master's NMT start): a node silent before that is
not late. The earliest deadline is kept so that the usual cycle costs one comparison. Pure bookkeeping: no bus, no
clock.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

_NEVER = -1.0e300  # "last seen" before any heartbeat


class HeartbeatWatch:
    """Heartbeat consumer state of n nodes. Outputs: `expired` (bool per node), `last_s`, `timeout_s`.

    Inputs: `timeout_s` per node (s), `monitored` per node (False: the node sends no heartbeat)."""

    def __init__(self, timeout_s: Sequence[float], monitored: Sequence[bool]) -> None:
        n = len(timeout_s)
        self.timeout_s = list(timeout_s)
        self.monitored = list(monitored)
        self.last_s = [_NEVER] * n
        self.expired = np.zeros(n, dtype=bool)
        self._expired = [False] * n  # `expired` as Python bools (read in `seen` without a numpy scalar)
        # per node the time its heartbeat is late from: last + timeout while it is monitored and not expired, else
        # inf; `next_deadline` is their minimum once armed (inf before)
        self._deadline_s = [math.inf] * n
        self.armed = False
        self.arm_pending = False
        self.next_deadline = math.inf

    def request_arm(self) -> None:
        """Arm at the next `check` (the first cycle after NMT start)."""
        self.arm_pending = True

    def seen(self, i: int, now_s: float) -> bool:
        """A heartbeat of node i at now_s; returns True when it had expired (it resumed)."""
        self.last_s[i] = now_s
        resumed = self._expired[i]
        if resumed:
            self._expired[i] = False
            self.expired[i] = False
        if self.monitored[i]:
            self._deadline_s[i] = now_s + self.timeout_s[i]
            if self.armed:
                self.next_deadline = min(self._deadline_s)
        return resumed

    def due(self, now_s: float) -> bool:
        """False when `check(now_s)` has nothing to do: no arming requested and no deadline passed."""
        # >=: a node is late when now - last > timeout (in floats), which implies now >= fl(last + timeout), and
        # can hold with equality (the sum rounded up): `>` would hide that timeout for a cycle
        return self.arm_pending or now_s >= self.next_deadline

    def check(self, now_s: float) -> list[int]:
        """Once per cycle (or when `due`): arms if requested; returns the nodes whose heartbeat just timed out."""
        deadline_s = self._deadline_s
        if self.arm_pending:
            self.arm_pending = False
            self.armed = True
            self.last_s = [max(t, now_s) for t in self.last_s]
            for i, last in enumerate(self.last_s):
                deadline_s[i] = last + self.timeout_s[i] if self.monitored[i] and not self._expired[i] else math.inf
            self.next_deadline = min(deadline_s, default=math.inf)
        if not now_s >= self.next_deadline:
            return []
        out = []
        for i, last in enumerate(self.last_s):
            if not self.monitored[i] or self._expired[i]:
                continue
            if now_s - last > self.timeout_s[i]:
                self._expired[i] = True
                self.expired[i] = True
                deadline_s[i] = math.inf
                out.append(i)
        self.next_deadline = min(deadline_s, default=math.inf)
        return out
