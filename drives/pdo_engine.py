"""Drive side, the PDO engine of a slave node: RPDOs and TPDOs driven by 0x1400/0x1600 and 0x1800/0x1A00.

Part of the CiA-301 slave core (`drives.slave` composes one per node). It owns the PDO channels, their
configuration over SDO (CiA-301 7.5.2.35-38: COB-ID rules, transmission types, mapping procedure), the
reception of RPDOs (latched until SYNC, or applied at once when asynchronous), the TPDOs of a SYNC and the
event-driven ones. It knows no device profile: the process values come through a `ProcessBinding`
(attributes of an owner object, the dictionary's reader/writer hooks, optional writers of the profile).
What happens on SYNC is planned when the configuration changes, not looked up per frame: `plan()` keeps
the TPDOs sent on every SYNC (type 1) as (COB-ID, packer) and the lone synchronous RPDO's latch in one
attribute. It reads no clock, does not log, and never raises out of a handler for bad input.

The checks of a received RPDO (its length, its deadline: the event timer of an RPDO) are `RpdoChecks`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import can

from drives.od import ObjectDictionary, OdEntry, Reader, Writer, check_range
from drives.pdo import (
    CLASSIC_PDO_BITS,
    FD_PDO_BITS,
    MAX_MAPPED_OBJECTS,
    PdoChannel,
    check_mapping_entry,
    compile_rpdo,
    compile_tpdo,
    mapping_bits,
    tpdo_attribute_packer,
)
from drives.protocol import (
    COB_ID_29BIT_PART,
    COB_ID_EXTENDED,
    COB_ID_INVALID,
    COB_ID_MASK_11BIT,
    COB_ID_NO_RTR,
    EmcyCode,
    FrameData,
    Handler,
    NmtState,
    SdoAbortCode,
    reserved_cob_id,
)
from drives.schedule import EPS_S

_OPERATIONAL = NmtState.OPERATIONAL
_SEND_ERRORS = (can.CanError, OSError, ValueError)

Apply = Callable[[FrameData], None]
# a TPDO sent on every SYNC: (cob_id, pack, values, sample) - the payload is pack(*values(owner)), or sample()
_TpdoPlan = tuple[int, Callable[..., bytes] | None, Callable[[Any], tuple[Any, ...]], Callable[[], bytes]]


def _no_values(owner: Any) -> tuple[Any, ...]:
    return ()


def _no_rtr_reader(e: OdEntry) -> Callable[[], int]:
    """The value of a TPDO COB-ID with bit 30 ("no RTR allowed") set."""
    return lambda: int(e.value) | COB_ID_NO_RTR


@dataclass(frozen=True)
class ProcessBinding:
    """What the PDOs of a node read and write (the device profile's side of the PDO engine).

    `owner`: the object whose attributes hold the process values named by the dictionary's `pdo_attr`
    hooks (a TPDO of such objects is one `attrgetter` and one `pack`). `writer_of(entry)`: the profile's
    writer of an RPDO-mapped object, None for the generic one (range check, the dictionary's writer hook,
    store). `fused_apply(entries)`: a profile's `apply` of a whole RPDO mapping, doing what the writers of
    its objects do in one call (the hot path of a mapping used every cycle), None for the generic one.
    """

    owner: Any
    writer_of: Callable[[OdEntry], Callable[[Any], None] | None] | None = None
    fused_apply: Callable[[list[int]], Apply | None] | None = None


class _Node(Protocol):
    """What the PDO engine uses of its node (`drives.slave.SlaveNode`)."""

    od: ObjectDictionary
    fd: bool
    now_s: float
    nmt_state: NmtState
    counters: Any  # has rpdo_rx, tpdo_tx, ignored, malformed, rpdo_value_rejected, send_errors

    @property
    def silent(self) -> bool: ...

    def hook(self, index: int, sub: int, *, reader: Reader | None = None, writer: Writer | None = None,
             attr: str | None = None) -> None: ...

    def _inputs(self) -> bool: ...

    def _input_failed(self) -> None: ...

    def _outputs(self) -> None: ...

    def _tx_pdo(self, cob_id: int, data: bytes) -> None: ...

    def _send_frame(self, cob_id: int, data: bytes, fd: bool) -> None: ...

    def _rebuild_handlers(self) -> None: ...

    def _refresh_next_event(self) -> None: ...

    def _connection_lost(self, code: int, now_s: float) -> None: ...

    def _connection_restored(self, code: int, now_s: float) -> None: ...

    @property
    def emcy(self) -> _Emcy: ...


class _Emcy(Protocol):
    active_errors: dict[int, int]

    def signal(self, code: int) -> None: ...

    def clear(self, codes: tuple[int, ...] | None = None) -> None: ...


class PdoEngine:
    """The RPDOs and TPDOs of one node.

    Inputs: the RPDO handlers from `rebuild` (inside the cycle), `on_sync()` (a closure made by `plan`: inside
    the cycle, from the node's SYNC consumer in OPERATIONAL, after the inputs were sampled),
    `async_step(now_s)` (from the node's tick while `async_tpdos` is not empty, in OPERATIONAL), `enter_nmt`,
    `configure()` after a reset, and the SDO writers of 0x1400-0x1A03. Outputs: TPDO frames through the node,
    values written through the binding, `async_tpdos` (the node ticks on every poll while there are any).
    """

    __slots__ = (
        "_node", "_od", "_owner", "_writer_of", "_fused_apply", "rpdos", "tpdos", "sync_tpdos", "async_tpdos",
        "every_sync", "on_sync", "latched", "lone", "pending", "checks",
    )

    def __init__(self, node: _Node, process: ProcessBinding) -> None:
        self._node = node
        self._od = od = node.od
        self._owner = process.owner
        self._writer_of = process.writer_of
        self._fused_apply = process.fused_apply
        self.rpdos = [PdoChannel(n, True) for n in range(1, 5) if od.has_index(0x13FF + n)]
        self.tpdos = [PdoChannel(n, False) for n in range(1, 5) if od.has_index(0x17FF + n)]
        self.sync_tpdos: list[PdoChannel] = []
        self.async_tpdos: list[PdoChannel] = []
        # the synchronous TPDOs when every one goes out on every SYNC (transmission type 1) and the node is
        # not silent: sent without the counting of the general loop; None = use the general loop
        self.every_sync: tuple[_TpdoPlan, ...] | None = ()
        self.latched: list[PdoChannel] = []  # synchronous RPDOs with a payload waiting for the SYNC
        # The usual RPDO setup - one synchronous RPDO - is latched in `pending` instead of its channel's
        # `latched` (`lone` is that channel, None otherwise; chosen by `rebuild`).
        self.lone: PdoChannel | None = None
        self.pending: FrameData | None = None
        self.checks = RpdoChecks(node, self.rpdos)
        self.on_sync = self._compile_on_sync(self.every_sync)  # see `plan`

    # ======================================================================================================
    # the cycle
    # ======================================================================================================
    def _transmit_counted(self) -> None:
        """The synchronous TPDOs due at this SYNC (transmission types 0..240; the general case)."""
        node = self._node
        if node.silent:
            return
        for ch in self.sync_tpdos:
            ch.sync_count += 1
            if ch.sync_count >= ch.transmission_type:
                ch.sync_count = 0
                payload = ch.sample()
                if ch.transmission_type == 0:
                    if payload == ch.last_payload:
                        continue
                    ch.last_payload = payload
                node._tx_pdo(ch.cob_id, payload)

    def async_step(self, now_s: float) -> None:
        """Event-driven TPDOs (types 254/255): on a change of their payload, or when their event timer is due;
        never within the inhibit time (inside the cycle, from every tick in OPERATIONAL)."""
        node = self._node
        if not node._inputs():
            node._input_failed()
        for ch in self.async_tpdos:
            if now_s < ch.inhibit_until_s:
                continue
            payload = ch.sample()
            timer_due = now_s >= ch.next_event_s
            if payload != ch.last_payload or timer_due:
                ch.last_payload = payload
                ch.inhibit_until_s = now_s + ch.inhibit_time_100us * 1e-4
                if ch.event_timer_ms:
                    ch.next_event_s = now_s + ch.event_timer_ms * 1e-3 - EPS_S
                node._tx_pdo(ch.cob_id, payload)

    # ======================================================================================================
    # NMT and reconfiguration
    # ======================================================================================================
    def enter_nmt(self, new: NmtState, now_s: float) -> None:
        """A new NMT state: latched RPDOs are dropped; entering OPERATIONAL restarts the TPDOs' counting."""
        for ch in self.rpdos:
            ch.latched = None
        self.latched.clear()
        self.pending = None
        self.checks.disarm()
        if new is _OPERATIONAL:
            for ch in self.tpdos:
                ch.sync_count = 0
                ch.last_payload = None
                ch.inhibit_until_s = -math.inf
                ch.next_event_s = now_s + ch.event_timer_ms * 1e-3 - EPS_S if ch.event_timer_ms else math.inf

    def configure(self) -> None:
        """Every channel from the dictionary (after a reset)."""
        for ch in self.rpdos + self.tpdos:
            self._configure_channel(ch)

    def rebuild(self, handlers: dict[int, Handler]) -> None:
        """After a change of the PDOs: a handler for each valid RPDO into the node's COB-ID -> handler mapping,
        the TPDO lists, the plan."""
        valid_rpdos = [ch for ch in self.rpdos if ch.valid]
        self._choose_lone(valid_rpdos)
        for ch in valid_rpdos:
            handlers[ch.cob_id] = self._handler(ch)
        self.sync_tpdos = [ch for ch in self.tpdos if ch.valid and ch.synchronous]
        self.async_tpdos = [ch for ch in self.tpdos if ch.valid and not ch.synchronous]
        self.plan()

    def plan(self) -> None:
        """Choose how SYNC sends the TPDOs and build `on_sync` (after a change of the TPDOs or of `silent`)."""
        self.every_sync = self._every_sync_plan()
        self.on_sync = self._compile_on_sync(self.every_sync)

    def _every_sync_plan(self) -> tuple[_TpdoPlan, ...] | None:
        """The TPDOs of every SYNC, when none needs counting; None when some do (the general loop)."""
        if self._node.silent:
            return ()
        if all(ch.transmission_type == 1 and ch.sync_count == 0 for ch in self.sync_tpdos):
            # type 1: the general loop counts to 1 and resets the count to 0 on every SYNC: nothing to count.
            # (The mapping and COB-ID of a valid TPDO cannot change without a rebuild, which plans again.)
            return tuple((ch.cob_id, ch.pack, ch.values or _no_values, ch.sample) for ch in self.sync_tpdos)
        return None

    def _compile_on_sync(self, every_sync: tuple[_TpdoPlan, ...] | None) -> Callable[[], None]:
        """`on_sync` for a plan: a closure over what it uses (its node's counters, fd, frame sender)."""
        node = self._node
        owner = self._owner
        counters = node.counters
        fd = node.fd
        send_frame = node._send_frame
        transmit_counted = self._transmit_counted

        def on_sync() -> None:
            """The synchronous TPDOs due at this SYNC, then the RPDOs latched since the last one (inside the
            cycle, from the node's SYNC consumer in OPERATIONAL, after the inputs were sampled)."""
            if every_sync is None:
                transmit_counted()
            else:
                for cob_id, pack, values, sample in every_sync:
                    counters.tpdo_tx += 1
                    send_frame(cob_id, pack(*values(owner)) if pack is not None else sample(), fd)
            pending = self.pending
            if pending is not None:
                self.pending = None
                lone = self.lone
                if lone is not None:  # (always: `pending` is only set while there is a lone RPDO)
                    lone.apply(pending)
            latched = self.latched
            if latched:
                for ch in latched:
                    data = ch.latched
                    ch.latched = None
                    if data is not None:
                        ch.apply(data)
                latched.clear()

        return on_sync

    def _choose_lone(self, valid_rpdos: list[PdoChannel]) -> None:
        """The `pending` latch for a lone synchronous RPDO; a payload latched in the other form moves over, so
        that it is still applied at the next SYNC."""
        lone = valid_rpdos[0] if len(valid_rpdos) == 1 and valid_rpdos[0].synchronous else None
        old = self.lone
        if lone is old:
            return
        if old is not None and self.pending is not None:
            if old.latched is None:
                self.latched.append(old)
            old.latched = self.pending
        self.pending = None
        if lone is not None and lone.latched is not None:
            self.pending = lone.latched
            lone.latched = None
            self.latched.remove(lone)
        self.lone = lone

    def _handler(self, ch: PdoChannel) -> Handler:
        # (a handler is made again whenever the channel's COB-ID or transmission type changes)
        node = self._node
        counters = node.counters
        length = ch.length  # the frame's length on the bus (CAN FD: the mapped bytes padded)
        wrong_length = self.checks.wrong_length
        monitored = ch.event_timer_ms > 0  # (a write of the event timer makes the handler again)
        received = self.checks.received
        if ch is self.lone:

            def latch(data: FrameData, now_s: float) -> None:
                node.now_s = now_s
                if node.nmt_state is not _OPERATIONAL:
                    counters.ignored += 1
                    return
                if (len(data) != length or ch.length_error) and wrong_length(ch, len(data)):
                    return  # too short: not processed
                counters.rpdo_rx += 1
                self.pending = data
                if monitored:
                    received(ch, now_s)

            return latch

        def handle(data: FrameData, now_s: float) -> None:
            node.now_s = now_s
            if node.nmt_state is not _OPERATIONAL:
                counters.ignored += 1
                return
            if (len(data) != length or ch.length_error) and wrong_length(ch, len(data)):
                return  # too short: not processed
            counters.rpdo_rx += 1
            if monitored:
                received(ch, now_s)
            if ch.transmission_type <= 240:
                if ch.latched is None:
                    self.latched.append(ch)
                ch.latched = data
            else:
                ch.apply(data)
                node._outputs()

        return handle

    # ======================================================================================================
    # channels from the dictionary
    # ======================================================================================================
    def _configure_channel(self, ch: PdoChannel) -> None:
        od = self._od
        comm = (0x13FF if ch.receive else 0x17FF) + ch.number
        cob_value = int(od.get(comm, 1))
        ch.cob_id = cob_value & COB_ID_MASK_11BIT
        ch.valid = not cob_value & COB_ID_INVALID
        ch.transmission_type = int(od.get(comm, 2))
        ch.inhibit_time_100us = int(od.get(comm, 3)) if (comm, 3) in od else 0
        ch.event_timer_ms = int(od.get(comm, 5)) if (comm, 5) in od else 0
        ch.sync_start_value = int(od.get(comm, 6)) if (comm, 6) in od else 0
        ch.deadline_s = math.inf
        ch.timed_out = False
        ch.latched = None
        if ch is self.lone:
            self.pending = None
        ch.sync_count = 0
        self._compile(ch)

    def _mapping_entries(self, map_index: int, count: int | None = None) -> list[int]:
        od = self._od
        n = int(od.get(map_index, 0)) if count is None else count
        return [int(od.get(map_index, sub)) for sub in range(1, n + 1)]

    def _compile(self, ch: PdoChannel) -> None:
        od = self._od
        fd = self._node.fd
        map_index = (0x15FF if ch.receive else 0x19FF) + ch.number
        entries = self._mapping_entries(map_index)
        if any(check_mapping_entry(od, v, receive=ch.receive) for v in entries):
            entries = []  # an EDS default that cannot be mapped: the PDO carries nothing
        if ch.receive:
            ch.apply, ch.mapped_length, ch.length = compile_rpdo(od, entries, self._writer, fd=fd)
            fused = self._fused_apply(entries) if self._fused_apply is not None else None
            if fused is not None:
                ch.apply = fused
        else:
            ch.sample, ch.mapped_length, ch.length = compile_tpdo(od, entries, self._owner, self._reader, fd=fd)
            direct = tpdo_attribute_packer(od, entries, fd=fd)
            ch.pack, ch.values = direct if direct is not None else (None, None)

    def _reader(self, e: OdEntry) -> Callable[[], Any]:
        if e.reader is not None:
            return e.reader
        return lambda: e.value

    def _writer(self, e: OdEntry) -> Callable[[Any], None]:
        special = self._writer_of(e) if self._writer_of is not None else None
        if special is not None:
            return special
        node = self._node

        def write(value: Any) -> None:
            if check_range(e, value) or (e.writer is not None and e.writer(value, node.now_s)):
                node.counters.rpdo_value_rejected += 1
                return
            e.value = value

        return write

    # ======================================================================================================
    # object dictionary hooks: 0 (accepted; the dictionary then stores the value) or an abort code
    # ======================================================================================================
    def install_hooks(self) -> None:
        hook = self._node.hook
        for ch in self.rpdos + self.tpdos:
            comm = (0x13FF if ch.receive else 0x17FF) + ch.number
            mapping = (0x15FF if ch.receive else 0x19FF) + ch.number
            if ch.receive:
                hook(comm, 1, writer=self._cob_writer(ch, comm))
            else:
                # No RTR on a TPDO: bit 30 of its COB-ID reads 1 whatever was written (a master that writes it
                # without reads back the truth, as a device without RTR support may answer), transmission
                # types 252/253 are refused and a remote frame on the COB-ID is consumed by nobody. A real Elmo
                # drive answers no remote frame either: its CANopen implementation lists transmission types 0,
                # 1-240, 254 and 255 only, and its own PDO2 defaults (0x400002FF, 0x4000037F) carry bit 30;
                # CiA AN 802 advises against remote frames.
                hook(comm, 1, reader=_no_rtr_reader(self._od.entry(comm, 1)), writer=self._cob_writer(ch, comm))
            hook(comm, 2, writer=self._type_writer(ch))
            for sub in (3, 5, 6):
                hook(comm, sub, writer=self._param_writer(ch, sub))
            hook(mapping, 0, writer=self._map_count_writer(ch, mapping))
            for sub in range(1, MAX_MAPPED_OBJECTS + 1):
                hook(mapping, sub, writer=self._map_entry_writer(ch, mapping))

    def _cob_writer(self, ch: PdoChannel, comm: int) -> Writer:
        def write(value: int, now_s: float) -> int:
            if value & (COB_ID_EXTENDED | COB_ID_29BIT_PART):
                return SdoAbortCode.INVALID_VALUE  # 29-bit CAN-IDs are not supported
            cob_id = value & COB_ID_MASK_11BIT
            valid = not value & COB_ID_INVALID
            if valid and ch.valid and cob_id != ch.cob_id:
                return SdoAbortCode.INVALID_VALUE  # bits 0-29 may not change while the PDO exists
            if valid and reserved_cob_id(cob_id):
                return SdoAbortCode.INVALID_VALUE
            self._od.set(comm, 1, value)
            ch.cob_id, ch.valid = cob_id, valid
            ch.latched = None
            if ch in self.latched:
                self.latched.remove(ch)
            if ch is self.lone:
                self.pending = None
            self._node._rebuild_handlers()
            return 0

        return write

    def _type_writer(self, ch: PdoChannel) -> Writer:
        def write(value: int, now_s: float) -> int:
            if not (value <= 240 or value in (254, 255)):
                return SdoAbortCode.INVALID_VALUE  # 241-251 reserved, 252/253 (RTR only): no RTR (see above)
            ch.transmission_type = value
            ch.sync_count = 0
            self._node._rebuild_handlers()
            return 0

        return write

    def _param_writer(self, ch: PdoChannel, sub: int) -> Writer:
        def write(value: int, now_s: float) -> int:
            if sub == 3:
                if ch.valid and not ch.receive:
                    return SdoAbortCode.INVALID_VALUE  # inhibit time may not change while the TPDO exists
                ch.inhibit_time_100us = value
            elif sub == 5:
                ch.event_timer_ms = value
                ch.next_event_s = now_s + value * 1e-3 - EPS_S if value else math.inf
                if ch.receive:
                    self.checks.timer_written(ch, now_s)
                    self._node._rebuild_handlers()  # (a handler watches its RPDO only while the timer is set)
            else:
                # SYNC start value: 0 or a SYNC counter value 1..240 (241..255 reserved), fixed while the TPDO
                # exists, as the inhibit time (CiA-301 object 1800h; CANopenNode reads it the same way)
                if value > 240 or (ch.valid and not ch.receive):
                    return SdoAbortCode.INVALID_VALUE
                ch.sync_start_value = value
            return 0

        return write

    def _map_count_writer(self, ch: PdoChannel, mapping: int) -> Writer:
        capacity = 0
        while capacity < MAX_MAPPED_OBJECTS and (mapping, capacity + 1) in self._od:
            capacity += 1

        def write(value: int, now_s: float) -> int:
            if ch.valid:
                return SdoAbortCode.CANNOT_TRANSFER_DEVICE_STATE  # destroy the PDO (COB-ID bit 31) first
            if value > capacity:
                return SdoAbortCode.VALUE_TOO_HIGH  # more entries than the EDS has sub-indices for
            entries = self._mapping_entries(mapping, value)
            for v in entries:
                code = check_mapping_entry(self._od, v, receive=ch.receive)
                if code:
                    return code
            if mapping_bits(entries) > (FD_PDO_BITS if self._node.fd else CLASSIC_PDO_BITS):
                return SdoAbortCode.PDO_LENGTH_EXCEEDED
            self._od.set(mapping, 0, value)
            self._compile(ch)
            return 0

        return write

    def _map_entry_writer(self, ch: PdoChannel, mapping: int) -> Writer:
        def write(value: int, now_s: float) -> int:
            if ch.valid or int(self._od.get(mapping, 0)) != 0:
                return SdoAbortCode.CANNOT_TRANSFER_DEVICE_STATE  # set sub-index 0 to 0 first
            return check_mapping_entry(self._od, value, receive=ch.receive)

        return write


class RpdoChecks:
    """The checks of a node's received RPDOs, each an error it signals: their length (EMCY 0x8210, 0x8220:
    `wrong_length`) and their deadline (EMCY 0x8250).

    Deadline monitoring (CiA-301 7.5.2.35: the event timer of an RPDO, 0x1400+n sub-index 5, in ms; 0 = off) is
    armed by the first reception of the RPDO after its timer was written (or after an NMT state change, which
    disarms it). When no reception came for the timer's time (the heartbeat consumer's rule: a gap of the timer or
    more) the RPDO has timed out: EMCY 0x8250 (RPDO timeout) and the profile's reaction to a lost connection (a
    CiA-402 drive: its 0x6007 abort connection option, in OPERATION ENABLED), once for the node while any of its
    RPDOs is timed out; monitoring restarts with the next reception, which clears the error (EMCY 0x0000 when no
    other error stays active), as writing 0 does. The node checks `deadline_s` on its tick (`check` once it has
    come); it is never later than the earliest armed deadline: a reception moves only its channel's deadline, so
    an unmonitored RPDO costs nothing and a monitored one a few attribute stores.
    """

    __slots__ = ("_node", "_rpdos", "deadline_s")

    def __init__(self, node: _Node, rpdos: list[PdoChannel]) -> None:
        self._node = node
        self._rpdos = rpdos
        self.deadline_s = math.inf

    def wrong_length(self, ch: PdoChannel, n: int) -> bool:
        """An RPDO of `n` bytes on a channel that expects `ch.length` (or is signalling a length error): shorter
        than its mapping, it is not processed (EMCY 0x8210, counted malformed: True); longer, its mapped bytes
        are used (EMCY 0x8220); the right length clears the error (CiA-301: the EMCY is signalled once, at the
        change)."""
        code = 0
        if n < ch.mapped_length:
            code = EmcyCode.PDO_LENGTH
        elif n > ch.length:
            code = EmcyCode.PDO_LENGTH_EXCEEDED
        old = ch.length_error
        ch.length_error = code
        emcy = self._node.emcy
        if old and old != code and not any(c.length_error == old for c in self._rpdos):
            emcy.clear((old,))
        if code and code not in emcy.active_errors:
            emcy.signal(code)
        if code == EmcyCode.PDO_LENGTH:
            self._node.counters.malformed += 1
            return True
        return False

    def received(self, ch: PdoChannel, now_s: float) -> None:
        """A monitored RPDO was received (and processed): its deadline moves on; one that had timed out is back."""
        armed = ch.deadline_s != math.inf
        ch.deadline_s = now_s + ch.event_timer_ms * 1e-3 - EPS_S
        if ch.timed_out:
            self._back(ch, now_s)
        if not armed and ch.deadline_s < self.deadline_s:
            self.deadline_s = ch.deadline_s
            self._node._refresh_next_event()

    def check(self, now_s: float) -> None:
        """Every armed RPDO whose deadline has come: timed out; then the earliest deadline again."""
        for ch in self._rpdos:
            if now_s >= ch.deadline_s:
                ch.deadline_s = math.inf
                first = not any(c.timed_out for c in self._rpdos)
                ch.timed_out = True
                if first:
                    self._node._connection_lost(EmcyCode.RPDO_TIMEOUT, now_s)
        self.deadline_s = min((ch.deadline_s for ch in self._rpdos), default=math.inf)

    def disarm(self) -> None:
        """An NMT state change: every RPDO waits for its next reception."""
        for ch in self._rpdos:
            ch.deadline_s = math.inf
        self.deadline_s = math.inf

    def timer_written(self, ch: PdoChannel, now_s: float) -> None:
        """The event timer of `ch` was written: armed again by its next reception; 0 ends a timeout."""
        ch.deadline_s = math.inf
        if not ch.event_timer_ms and ch.timed_out:
            self._back(ch, now_s)

    def _back(self, ch: PdoChannel, now_s: float) -> None:
        ch.timed_out = False
        if not any(c.timed_out for c in self._rpdos):
            self._node._connection_restored(EmcyCode.RPDO_TIMEOUT, now_s)
