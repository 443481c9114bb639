"""Fieldbus layer, the master's receive side: every frame from the buses to the image, an inbox or an event.

`Receiver.drain(now_s)` reads every bus once (`receive_all`, the transport's batch interface) and routes
each frame by bus and COB-ID: a TPDO is one length check and one slice copy into the process image (and
marks its slot fresh in the TPDO ages); an SDO response goes to its node's inbox while the configuration
stage is open; a heartbeat or boot-up message updates the node's NMT state and the heartbeat consumer; an
EMCY becomes an event. Anything else is counted (`unexpected`, `malformed`, `sdo_strays`) and dropped; a CAN FD
frame on a classical CAN bus (`classic_buses`) is not received at all (`fd_frames_ignored`), as by its controller.
Never raises; never reads a clock.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import can

from hilgate.canframe import frame_id
from hilgate.fieldbus.axis_spec import PdoNode
from hilgate.fieldbus.codec import (
    MalformedFrameError,
    NmtState,
    decode_heartbeat,
    emcy_cob_id,
    heartbeat_cob_id,
    sdo_response_cob_id,
)
from hilgate.fieldbus.emcy import EmcyEvent, decode_emcy_event
from hilgate.fieldbus.events import BootUpEvent, HeartbeatResumedEvent, MasterEvent, NmtStateEvent
from hilgate.fieldbus.heartbeat import HeartbeatWatch
from hilgate.fieldbus.pdo import ProcessImage, TpdoAges

# route kinds of non-PDO frames, and what _dispatch makes of a frame
_EMCY, _HEARTBEAT, _SDO = 1, 2, 3
_UNEXPECTED, _MALFORMED = 1, 2


class Receiver:
    """Routing of received frames for the nodes of one master.

    Outputs: `nmt_state`, `last_emcy` (per node), `booted` (nodes seen booting since `expect_boot` was
    set), the SDO inboxes `inbox[i]`, events through `event`, counters. `sdo_open` lets SDO responses in;
    `active` (NMT started) makes a node's change of NMT state an event."""

    def __init__(self, nodes: Sequence[PdoNode], io: Mapping[str, Any], image: ProcessImage, ages: TpdoAges,
                 heartbeats: HeartbeatWatch, *, counters: dict[str, int],
                 event: Callable[[MasterEvent], None], classic_buses: Sequence[str] = ()) -> None:
        self.nodes = tuple(nodes)
        n = len(self.nodes)
        self.counters = counters
        self._event = event
        self.ages = ages
        self.heartbeats = heartbeats
        self.nmt_state: list[NmtState | None] = [None] * n
        self.last_emcy: list[EmcyEvent | None] = [None] * n
        self.inbox: list[deque[bytes]] = [deque(maxlen=64) for _ in range(n)]
        self.booted: set[int] = set()
        self.expect_boot = False
        self.sdo_open = False
        self.active = False
        self.nmt_reported: list[NmtState | None] = [None] * n  # last state reported while active
        # After NMT start, a node's heartbeats sent before it took the start still say PRE-OPERATIONAL;
        # across processes (and on a real bus) they can arrive in the first cycles. Until `grace_until_s` (the
        # first cycle after the start plus the longest heartbeat timeout) such reports are not events
        # (counted in `stale_nmt_reports`); a node that really stayed pre-operational sends no TPDO and faults
        # on the missing-TPDO check, and its first heartbeat after the window is reported.
        self.grace_s = max((x.heartbeat_timeout_ms for x in self.nodes), default=0) * 1e-3
        self.grace_until_s = -1.0e300
        # per bus: (its receive_all, non-PDO routes, TPDO spans by COB-ID: (image buffer, slice of it, size,
        # frame_size, slot), classic: a classical CAN bus, whose controllers cannot receive CAN FD frames)
        self._plan: list[tuple[Callable[[], list[can.Message]], dict[int, tuple[int, int]],
                               dict[int, tuple[bytearray, slice, int, int, int]], bool]] = []
        classic = set(classic_buses)
        for name, bus_io in io.items():
            routes: dict[int, tuple[int, int]] = {}
            for i, node in enumerate(self.nodes):
                if node.bus == name:
                    routes[emcy_cob_id(node.node_id)] = (_EMCY, i)
                    routes[heartbeat_cob_id(node.node_id)] = (_HEARTBEAT, i)
                    routes[sdo_response_cob_id(node.node_id)] = (_SDO, i)
            spans: dict[int, tuple[bytearray, slice, int, int, int]] = {}
            for cob, slot in image.tpdo_routes.get(name, {}).items():
                buffer, start, end, size, frame_size = image.tx_span(slot)
                spans[cob] = (buffer, slice(start, end), size, frame_size, slot)
            self._plan.append((bus_io.receive_all, routes, spans, name in classic))

    def start_grace(self, now_s: float) -> None:
        """NMT start went out; `now_s` is the time of the first cycle after it."""
        self.grace_until_s = now_s + self.grace_s

    def drain(self, now_s: float) -> bool:
        """Every frame waiting on every bus; returns True when a TPDO was stored."""
        n_rx = n_tpdo = n_unexpected = n_malformed = n_fd = 0
        ages = self.ages
        stamps = ages.stamps
        stamp = ages.stamp
        for receive_all, routes, spans, classic in self._plan:
            try:
                msgs = receive_all()
            except (can.CanError, OSError):
                self.counters["receive_errors"] += 1
                continue
            n_rx += len(msgs)
            for msg in msgs:
                if classic and msg.is_fd:  # a classic controller never receives it (an emulated bus may carry it)
                    n_fd += 1
                    continue
                span = spans.get(msg.arbitration_id)
                if span is not None and not (msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id):
                    data = msg.data  # a TPDO: one length check, one copy into the image
                    buffer, where, size, frame_size, slot = span
                    n = len(data)
                    if n == size:
                        buffer[where] = data
                    elif n == frame_size:  # CAN FD padding to the next valid data length
                        buffer[where] = data[:size]
                    else:
                        n_malformed += 1
                        continue
                    n_tpdo += 1
                    stamps[slot] = stamp  # fresh this collect (TpdoAges.end counts the slots marked)
                    continue
                verdict = self._dispatch(routes, frame_id(msg), bytes(msg.data), now_s)
                if verdict:
                    if verdict == _UNEXPECTED:
                        n_unexpected += 1
                    else:
                        n_malformed += 1
        counters = self.counters
        if n_tpdo:
            counters["tpdo_rx"] += n_tpdo
        if n_rx:
            counters["frames_rx"] += n_rx
        if n_unexpected:
            counters["unexpected"] += n_unexpected
        if n_malformed:
            counters["malformed"] += n_malformed
        if n_fd:
            counters["fd_frames_ignored"] += n_fd
        return n_tpdo > 0

    def _dispatch(self, routes: dict[int, tuple[int, int]], can_id: int, data: bytes, now_s: float) -> int:
        """A frame that is not a TPDO: SDO response, heartbeat / boot-up, EMCY. Returns 0 (taken),
        _UNEXPECTED or _MALFORMED."""
        route = routes.get(can_id)
        if route is None:
            return _UNEXPECTED
        kind, i = route
        if kind == _SDO:
            if self.sdo_open and len(data) == 8:
                self.inbox[i].append(data)
                self.counters["sdo_rx"] += 1
                return 0
            if self.sdo_open:
                return _MALFORMED
            self.counters["sdo_strays"] += 1
            return _UNEXPECTED
        if kind == _HEARTBEAT:
            return 0 if self._on_heartbeat(i, data, now_s) else _MALFORMED
        try:
            event = decode_emcy_event(self.nodes[i].node_id, data, now_s)
        except MalformedFrameError:
            return _MALFORMED
        self.counters["emcy_rx"] += 1
        self.last_emcy[i] = event
        self._event(event)
        return 0

    def _on_heartbeat(self, i: int, data: bytes, now_s: float) -> bool:
        try:
            state = decode_heartbeat(data)
        except MalformedFrameError:
            return False
        node = self.nodes[i]
        self.counters["heartbeat_rx"] += 1
        if state is NmtState.BOOT_UP:
            self.counters["boot_ups"] += 1
            self.booted.add(i)
            self._event(BootUpEvent(now_s, node.node_id, node.name, self.expect_boot))
            self.nmt_state[i] = NmtState.PRE_OPERATIONAL  # a node enters pre-operational after boot-up
        else:
            self.nmt_state[i] = state
            if self.active and state is not self.nmt_reported[i]:
                if state is NmtState.PRE_OPERATIONAL and now_s <= self.grace_until_s:
                    self.counters["stale_nmt_reports"] += 1  # sent before the node took the NMT start
                else:
                    self.nmt_reported[i] = state
                    if state is not NmtState.OPERATIONAL:
                        self._event(NmtStateEvent(now_s, node.node_id, node.name, state))
        if self.heartbeats.seen(i, now_s):
            self._event(HeartbeatResumedEvent(now_s, node.node_id, node.name))
        return True
