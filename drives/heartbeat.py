"""Drive side, NMT error control of a slave node: its heartbeat producer (0x1017) and consumers (0x1016).

Part of the CiA-301 slave core (`drives.slave` composes one of each per node). The producer owns the
heartbeat period and the next heartbeat's time (no burst after a pause); the consumers own the consumer
entries, the handlers of the watched heartbeats and their deadlines; a missed heartbeat and its return are
reported to the node (`_connection_lost` / `_connection_restored`), which signals the error and lets its
profile react. They must not react themselves, read no clock (time comes in) and do not log.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

from drives.od import ObjectDictionary, Reader, Writer
from drives.protocol import COB_HEARTBEAT_BASE, EmcyCode, FrameData, Handler, NmtState, SdoAbortCode
from drives.schedule import EPS_S

_MAX_SUB = 127



_HEARTBEAT_BYTES = {s: bytes((s.value,)) for s in NmtState}


class _Node(Protocol):
    """What the heartbeat producer and consumers use of their node (`drives.slave.SlaveNode`)."""

    node_id: int
    od: ObjectDictionary
    nmt_state: NmtState
    counters: Any  # has heartbeat_rx, heartbeat_tx, malformed

    def hook(self, index: int, sub: int, *, reader: Reader | None = None, writer: Writer | None = None,
             attr: str | None = None) -> None: ...

    def _connection_lost(self, code: int, now_s: float) -> None: ...

    def _connection_restored(self, code: int, now_s: float) -> None: ...

    def _refresh_next_event(self) -> None: ...

    def _rebuild_handlers(self) -> None: ...

    def _tx(self, cob_id: int, data: bytes) -> None: ...


class HeartbeatProducer:
    """The node's own heartbeat: the NMT state on 0x700 + node id every 0x1017 ms.

    Inputs: `produce(now_s)` from the node's tick once `next_s` has come, `configure(time_ms, now_s)` after a
    reset and from the SDO writer of 0x1017. Outputs: heartbeat frames through the node, `next_s` (when the
    next is due, minus the deadline margin; inf when not producing).
    """

    __slots__ = ("_node", "_period_s", "_due_s", "next_s")

    def __init__(self, node: _Node) -> None:
        self._node = node
        self._period_s = 0.0
        self._due_s = math.inf
        self.next_s = math.inf

    def install_hooks(self) -> None:
        self._node.hook(0x1017, 0, writer=self._write_time)

    def configure(self, time_ms: int, now_s: float) -> None:
        self._period_s = time_ms * 1e-3
        self._due_s = now_s + self._period_s if time_ms else math.inf
        self.next_s = self._due_s - EPS_S
        self._node._refresh_next_event()

    def produce(self, now_s: float) -> None:
        period = self._period_s
        due = self._due_s + period
        self._due_s = due if due > now_s else now_s + period  # no burst after a long pause
        self.next_s = self._due_s - EPS_S
        node = self._node
        node.counters.heartbeat_tx += 1
        node._tx(COB_HEARTBEAT_BASE + node.node_id, _HEARTBEAT_BYTES[node.nmt_state])

    def _write_time(self, value: int, now_s: float) -> int:
        self.configure(value, now_s)
        return 0


@dataclass(slots=True)
class _Consumer:
    node_id: int
    time_s: float
    deadline_s: float = math.inf  # monitoring starts with the first heartbeat received
    lost: bool = False


class HeartbeatConsumers:
    """The heartbeats one node consumes (0x1016:01..), each with its deadline.

    Inputs: the handlers from `add_handlers` (inside the cycle: a heartbeat frame), `check(now_s)` when
    `deadline_s` has come (from the node's tick), `configure()` after a reset, the SDO writer of 0x1016.
    Outputs: `deadline_s` (the earliest deadline), connection lost / restored (EMCY 0x8130) to the node.
    """

    __slots__ = ("_node", "_od", "_consumers", "deadline_s")

    def __init__(self, node: _Node) -> None:
        self._node = node
        self._od = node.od
        self._consumers: dict[int, _Consumer] = {}  # heartbeat COB-ID -> consumer
        self.deadline_s = math.inf

    def _subs(self) -> range:
        n = 0
        while n < _MAX_SUB and (0x1016, n + 1) in self._od:
            n += 1
        return range(1, n + 1)

    def install_hooks(self) -> None:
        for sub in self._subs():
            self._node.hook(0x1016, sub, writer=self._writer(sub))

    def configure(self) -> None:
        """The consumers from 0x1016 (monitoring of each starts with its first heartbeat)."""
        consumers: dict[int, _Consumer] = {}
        for sub in self._subs():
            value = int(self._od.get(0x1016, sub))
            node, time_ms = (value >> 16) & 0xFF, value & 0xFFFF
            if time_ms and 1 <= node <= 127:
                consumers[COB_HEARTBEAT_BASE + node] = _Consumer(node, time_ms * 1e-3 - EPS_S)
        self._consumers = consumers
        self.deadline_s = math.inf
        self._node._refresh_next_event()

    def add_handlers(self, handlers: dict[int, Handler]) -> None:
        """A handler for each watched heartbeat, into the node's COB-ID -> handler mapping."""
        for cob_id, consumer in self._consumers.items():
            handlers[cob_id] = self._handler(consumer)

    def _handler(self, consumer: _Consumer) -> Handler:
        node = self._node
        counters = node.counters

        def handle(data: FrameData, now_s: float) -> None:
            if len(data) != 1:
                counters.malformed += 1
                return
            counters.heartbeat_rx += 1
            consumer.deadline_s = now_s + consumer.time_s
            consumers = self._consumers.values()
            if consumer.lost:
                consumer.lost = False
                if not any(c.lost for c in consumers):
                    node._connection_restored(EmcyCode.HEARTBEAT, now_s)
            self.deadline_s = min(c.deadline_s for c in consumers)
            node._refresh_next_event()

        return handle

    def check(self, now_s: float) -> None:
        """Every consumer whose deadline has come: lost (an event; monitoring restarts with its next one)."""
        for c in self._consumers.values():
            if now_s >= c.deadline_s:
                c.deadline_s = math.inf
                c.lost = True
                self._node._connection_lost(EmcyCode.HEARTBEAT, now_s)
        self.deadline_s = min((c.deadline_s for c in self._consumers.values()), default=math.inf)

    def _writer(self, sub: int) -> Writer:
        def write(value: int, now_s: float) -> int:
            node, time_ms = (value >> 16) & 0xFF, value & 0xFFFF
            if value >> 24:
                return SdoAbortCode.INVALID_VALUE  # bits 24-31 are reserved
            # CiA 301: an entry with time 0, or node 0 or above 127, is stored and not used (no consumer)
            used = time_ms and 1 <= node <= 127
            for other in self._subs():
                if other == sub:
                    continue
                v = int(self._od.get(0x1016, other))
                if used and v & 0xFFFF and ((v >> 16) & 0xFF) == node:
                    return SdoAbortCode.GENERAL_PARAMETER_INCOMPATIBILITY  # one node monitored twice
            self._od.set(0x1016, sub, value)
            self.configure()
            self._node._rebuild_handlers()
            return 0

        return write
