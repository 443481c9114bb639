"""Drive side, the SYNC consumer of a slave node: COB-ID 0x1005, the watch from 0x1006, the synchronous step.

Part of the CiA-301 slave core (`drives.slave` composes one per node). It owns the SYNC COB-ID, the SYNC
deadline (a profile's factor times the communication cycle period; none without one; the period itself is
told to the profile) and what a SYNC starts
in OPERATIONAL, in this order: the profile samples its inputs (the state at this SYNC), the PDO engine
sends the synchronous TPDOs and applies the RPDOs latched since the last SYNC, the profile applies its
outputs. A lost SYNC and its return are reported to the node, which signals the error and lets its profile
react. It reads no clock (time comes in), does not log, and never raises out of its handler for bad input.
"""

from __future__ import annotations

import math
from typing import Any, Protocol

from drives.od import ObjectDictionary, Reader, Writer
from drives.protocol import (
    COB_ID_29BIT_PART,
    COB_ID_EXTENDED,
    COB_ID_MASK_11BIT,
    COB_ID_SYNC_GENERATE,
    EmcyCode,
    FrameData,
    NmtState,
    SdoAbortCode,
)
from drives.schedule import EPS_S, TickSchedule

# enum members as module constants: `NmtState.OPERATIONAL` is a class attribute lookup through the enum
# machinery (about 0.1 us in CPython 3.11), too slow for the per-frame paths
_OPERATIONAL = NmtState.OPERATIONAL
_STOPPED = NmtState.STOPPED


class _Pdos(Protocol):
    def on_sync(self) -> None: ...


class _Node(Protocol):
    """What the SYNC consumer uses of its node (`drives.slave.SlaveNode`)."""

    od: ObjectDictionary
    now_s: float
    nmt_state: NmtState
    counters: Any  # has sync_rx, malformed, ignored
    schedule: TickSchedule
    pdo: _Pdos

    def hook(self, index: int, sub: int, *, reader: Reader | None = None, writer: Writer | None = None,
             attr: str | None = None) -> None: ...

    def _inputs(self) -> bool: ...

    def _input_failed(self) -> None: ...

    def _outputs(self) -> None: ...

    def _cycle_period_changed(self, period_s: float) -> None: ...

    def _connection_lost(self, code: int, now_s: float) -> None: ...

    def _connection_restored(self, code: int, now_s: float) -> None: ...

    def _rebuild_handlers(self) -> None: ...

    @property
    def emcy(self) -> _Emcy: ...


class _Emcy(Protocol):
    active_errors: dict[int, int]

    def signal(self, code: int) -> None: ...

    def clear(self, codes: tuple[int, ...] | None = None) -> None: ...


class SyncConsumer:
    """The SYNC of one node.

    Inputs: `on_sync(data, now_s)` for every frame on `cob_id` (inside the cycle), `check(now_s)` from the
    node's tick once `deadline_s` has come, `reset` / `stop` from NMT, the SDO writers of 0x1005 and 0x1006.
    Outputs: `deadline_s` (when SYNC is lost if none comes; inf while not watched: an emulator reads it
    beside the node's `tick_due_s`), connection lost / restored (EMCY 0x8100) to the node, the synchronous
    step of the node's profile and PDO engine. Read by `drives.bank` (which does this step for a plain node):
    `length`, `length_error` (a wrong SYNC length is being signalled), `lost` (a lost SYNC is being signalled),
    `timeout_s` (the watch's period; inf: not watched).
    """

    __slots__ = ("_node", "_od", "cob_id", "length", "deadline_s", "timeout_s", "_timeout_periods", "lost",
                 "length_error")

    def __init__(self, node: _Node, *, timeout_periods: float | None) -> None:
        self._node = node
        self._od = node.od
        self._timeout_periods = timeout_periods  # None: SYNC is not watched
        self.cob_id = 0x080
        # the data length of a SYNC: 1 (the counter) when 0x1019 (synchronous counter overflow value) is 2..240,
        # else 0 (CiA-301 7.2.5); a SYNC of another length is not processed (EMCY 0x8240 while it lasts)
        self.length = 0
        self.length_error = False
        self.timeout_s = math.inf
        self.deadline_s = math.inf
        self.lost = False

    def install_hooks(self) -> None:
        self._node.hook(0x1005, 0, writer=self._write_cob_id)
        self._node.hook(0x1006, 0, writer=self._write_cycle_period)

    def reset(self, now_s: float) -> None:
        """After a reset: the COB-ID and the period from the dictionary, not watching until the first SYNC."""
        self.lost = False
        self.deadline_s = math.inf
        self._configure(now_s)

    def stop(self) -> None:
        """NMT STOPPED: SYNC is not processed, so not watched."""
        self.deadline_s = math.inf

    def _configure(self, now_s: float) -> None:
        od = self._od
        self.cob_id = int(od.get(0x1005, 0)) & COB_ID_MASK_11BIT
        self.length = 1 if (0x1019, 0) in od and 2 <= int(od.get(0x1019, 0)) <= 240 else 0
        period_us = int(od.get(0x1006, 0)) if (0x1006, 0) in od else 0
        self._node._cycle_period_changed(period_us * 1e-6)
        periods = self._timeout_periods
        self.timeout_s = period_us * 1e-6 * periods - EPS_S if period_us and periods is not None else math.inf
        if self.deadline_s != math.inf:  # watching: from now on with the new period
            self.deadline_s = now_s + self.timeout_s
            self._node.schedule.poke = True

    def watch(self, now_s: float) -> None:
        """A SYNC processed at `now_s`: counted, and the watch's deadline moved on (the node's schedule poked
        when that starts the watch, i.e. brings the deadline earlier)."""
        node = self._node
        node.counters.sync_rx += 1
        deadline_s = now_s + self.timeout_s
        if deadline_s < self.deadline_s:
            node.schedule.poke = True
        self.deadline_s = deadline_s

    def on_sync(self, data: FrameData, now_s: float) -> None:
        """A SYNC (inside the cycle): counted and watched; in OPERATIONAL the synchronous step."""
        node = self._node
        counters = node.counters
        if (len(data) != self.length or self.length_error) and self._wrong_length(len(data)):
            return  # not processed
        node.now_s = now_s
        nmt = node.nmt_state
        if nmt is _STOPPED:
            counters.ignored += 1
            return
        self.watch(now_s)
        if self.lost:
            self.lost = False
            node._connection_restored(EmcyCode.COMMUNICATION, now_s)
        if nmt is not _OPERATIONAL:
            return
        if not node._inputs():
            node._input_failed()
        node.pdo.on_sync()
        node._outputs()

    def _wrong_length(self, n: int) -> bool:
        """A SYNC of `n` bytes, or the first right one after a wrong one: a wrong length is not processed and
        signalled once, EMCY 0x8240 (counted malformed: True); the right length clears the error."""
        emcy = self._node.emcy
        if n == self.length:
            self.length_error = False
            emcy.clear((EmcyCode.SYNC_LENGTH,))
            return False
        self._node.counters.malformed += 1
        self.length_error = True
        if EmcyCode.SYNC_LENGTH not in emcy.active_errors:
            emcy.signal(EmcyCode.SYNC_LENGTH)
        return True

    def check(self, now_s: float) -> None:
        """SYNC is lost when its deadline has come (an event; watching restarts with the next SYNC)."""
        if now_s >= self.deadline_s:
            self.deadline_s = math.inf
            self.lost = True
            self._node._connection_lost(EmcyCode.COMMUNICATION, now_s)

    # -- writers: 0 (accepted; the dictionary then stores the value) or an abort code -----------------------
    def _write_cob_id(self, value: int, now_s: float) -> int:
        if value & (COB_ID_SYNC_GENERATE | COB_ID_EXTENDED | COB_ID_29BIT_PART):
            return SdoAbortCode.INVALID_VALUE  # this node cannot produce SYNC; no 29-bit ids
        self._od.set(0x1005, 0, value)
        self._configure(now_s)
        self._node._rebuild_handlers()
        return 0

    def _write_cycle_period(self, value: int, now_s: float) -> int:
        self._od.set(0x1006, 0, value)
        self._configure(now_s)
        return 0
