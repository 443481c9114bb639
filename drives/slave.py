"""Drive side, the CiA-301 slave core: one emulated CANopen slave node, under every device profile.

It owns the NMT slave (state machine, boot-up, resets), the SDO server's frames, the frames out and the
schedule of the node's deadlines (`tick_due_s`), and composes the other CiA-301 services, one object each: the
SYNC consumer and its watch (`drives.sync`), the heartbeat producer and consumers (`drives.heartbeat`), the EMCY
producer with the error register and history (`drives.emcy`) and the PDO engine (`drives.pdo_engine`). A
device profile (the CiA-402 servo drive in `drives.drive`, the CiA-406 encoder in `drives.encoder`)
subclasses `SlaveNode` and fills in its profile hooks; it never handles NMT, SYNC, SDO, heartbeat, EMCY or PDO
frames itself. Written from CiA-301, never from `hilgate.fieldbus`; it reads no clock (time comes in as
`now_s`), does not log, and never raises out of `on_frame`/`tick`/a handler for bad input (bad frames are
counted).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import can

from drives.emcy import EmergencyProducer
from drives.heartbeat import HeartbeatConsumers, HeartbeatProducer
from drives.od import ObjectDictionary, Reader, Writer
from drives.pdo_engine import PdoEngine, ProcessBinding
from drives.protocol import (
    COB_HEARTBEAT_BASE,
    COB_NMT,
    COB_SDO_RX_BASE,
    COB_SDO_TX_BASE,
    EmcyCode,
    FrameData,
    Handler,
    NmtCommand,
    NmtState,
)
from drives.schedule import EPS_S, TickSchedule
from drives.sdo_server import SdoServer
from drives.sync import SyncConsumer
from drives.templates import load_template
from hilgate.canframe import Frame
from hilgate.errors import ConfigError

_BOOTUP = b"\x00"
# enum members as module constants: `NmtState.OPERATIONAL` is a class attribute lookup through the enum
# machinery (about 0.1 us in CPython 3.11), too slow for the per-frame paths
_OPERATIONAL = NmtState.OPERATIONAL
_STOPPED = NmtState.STOPPED
_PRE_OPERATIONAL = NmtState.PRE_OPERATIONAL
_SEND_ERRORS = (can.CanError, OSError, ValueError)



def new_tx_message(cob_id: int, data: bytes, fd: bool) -> can.Message:
    """The frame a node sends: what `can.Message(arbitration_id=cob_id, data=data, is_extended_id=False,
    is_fd=fd, bitrate_switch=fd)` holds, `is_rx` False, without the class's keyword parsing and checks."""
    msg = Frame(cob_id, bytearray(data), fd, fd)
    msg.is_rx = False
    return msg


@dataclass(slots=True)
class SlaveCounters:
    """Frames and events of one node (plain ints; the hot path increments attributes)."""

    sync_rx: int = 0
    rpdo_rx: int = 0
    tpdo_tx: int = 0
    sdo_requests: int = 0
    sdo_aborts_sent: int = 0
    nmt_rx: int = 0
    heartbeat_rx: int = 0
    heartbeat_tx: int = 0
    emcy_tx: int = 0
    unexpected: int = 0  # a frame on a COB-ID this node does not consume
    malformed: int = 0  # a frame on a consumed COB-ID with a wrong length or content
    ignored: int = 0  # a well-formed frame not processed in this NMT state (e.g. a PDO in pre-operational)
    rpdo_value_rejected: int = 0  # a mapped value out of its range (dropped)
    send_errors: int = 0
    fd_frames_ignored: int = 0  # a CAN FD frame on the bus of a classic node (its controller cannot take it)

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


def _no_inputs() -> bool:
    return True


def _no_outputs() -> None:
    return None


class SlaveNode:
    """One emulated CANopen slave (CiA-301) on one CAN bus; a device profile subclasses it.

    Inputs: `on_frame(can_id, data, now_s)` for every frame the bus delivers, or the `handlers()` an emulator
    dispatches to (inside the cycle); `tick(now_s)` once per poll (inside the cycle: heartbeat, timeouts, the
    profile's timed work). Outputs: frames through `send(msg)`. Test hook: `set_silent(flag)`.

    Constructor arguments: `node_id` 1..127; `od` a template `ObjectDictionary` (copied for this node), a
    `canopen.ObjectDictionary` or an EDS path; `send` e.g. `bus.send`; `fd` send PDOs as CAN FD frames (and
    allow PDOs up to 64 bytes); `counters` the profile's `SlaveCounters`; `process` what the PDOs read and
    write (`ProcessBinding`); `sync_timeout_periods` SYNC is lost when none came for this many 0x1006 periods
    (None: SYNC is not watched); `sdo_timeout_s` a segmented SDO transfer is aborted after this silence.
    Raises ConfigError for an invalid node id.

    Profile hooks (override): `_reset_application`, `_application_timer`, `_profile_tick`,
    `_cycle_period_changed`, `_react_to_connection_loss`, `_keeps_communication_errors`, `_errors_changed`;
    and the attributes `_inputs` (sample the process inputs on SYNC: False when the sensor failed),
    `_input_failed`, `_outputs` (apply the process outputs after the RPDOs of a SYNC), `_application_deadline_s`
    (when `_application_timer` is due), `_busy` (the profile needs a tick on every poll).
    """

    # Slots: a compact object, read on every SYNC; the attributes the SYNC path uses come first, in the order
    # it uses them, so that they share few cache lines (the plant's stepping evicts them between cycles).
    # Every attribute set in __init__ must be listed here.
    __slots__ = (
        "counters", "now_s", "nmt_state", "schedule", "_inputs", "pdo", "send", "fd", "_outputs", "tick_due_s",
        # the others
        "node_id", "od", "on_routes_changed", "_silent", "_powered", "_application_deadline_s", "_busy", "_sdo",
        "_sdo_tx_cob", "_handlers", "sync", "heartbeat", "emcy", "consumers", "_next_event_s",
    )

    def __init__(
        self,
        node_id: int,
        od: ObjectDictionary | str | Path | Any,
        send: Callable[[can.Message], None],
        *,
        fd: bool,
        counters: SlaveCounters,
        process: ProcessBinding,
        sync_timeout_periods: float | None,
        sdo_timeout_s: float,
    ) -> None:
        if not 1 <= node_id <= 127:
            raise ConfigError(f"node_id (={node_id}) must be in [1...127]")
        self.node_id = node_id
        self.od = _template(od).copy_for(node_id)
        # where frames go out (the emulator points it at a batch while the node handles a SYNC: see
        # DriveEmulator); a method of the node never keeps it beyond one frame
        self.send = send
        self.fd = fd
        self.counters = counters
        self.on_routes_changed: Callable[[], None] | None = None  # set by DriveEmulator
        self.now_s = 0.0  # time of the last frame or tick (see `latest_time_s`)
        self.schedule = TickSchedule()  # replaced by the emulator's
        self.nmt_state = NmtState.INITIALISING
        self._silent = False
        self._powered = False
        # profile hooks with their defaults (see the class docstring)
        self._inputs: Callable[[], bool] = _no_inputs
        self._outputs: Callable[[], None] = _no_outputs
        self._application_deadline_s = math.inf
        self._busy = False
        # communication
        self._sdo = SdoServer(self.od, timeout_s=sdo_timeout_s - EPS_S)
        self._sdo_tx_cob = COB_SDO_TX_BASE + node_id
        self._handlers: dict[int, Handler] = {}
        self.sync = SyncConsumer(self, timeout_periods=sync_timeout_periods)
        self.heartbeat = HeartbeatProducer(self)
        self.emcy = EmergencyProducer(self)
        self.consumers = HeartbeatConsumers(self)
        self.pdo = PdoEngine(self, process)
        self._next_event_s = -math.inf  # the first tick powers the node on
        # tick() has nothing to do before this time but watch SYNC (`sync.deadline_s`): the rare deadlines;
        # -inf while the profile is busy, an event-driven TPDO needs every tick, or before power-on. The
        # emulator compares both, and calls tick() only when one is due; every change that can bring work
        # earlier pokes the schedule. (The SYNC deadline moves on every SYNC: published apart, it needs no
        # recomputation of this one.)
        self.tick_due_s = -math.inf
        self._install_communication_hooks()

    # ======================================================================================================
    # public interface
    # ======================================================================================================
    def power_on(self, now_s: float) -> None:
        """Switch the node on: initialise, send the boot-up message, enter PRE-OPERATIONAL."""
        self._powered = True
        self.now_s = now_s
        self._powering_on(now_s)
        self._reset_node(now_s)
        self._refresh_next_event()

    @property
    def powered(self) -> bool:
        return self._powered

    @property
    def latest_time_s(self) -> float:
        """The latest time the node knows: its last frame or tick, or its emulator's last poll."""
        t = self.schedule.now_s
        return t if t > self.now_s else self.now_s

    def on_frame(self, can_id: int, data: FrameData, now_s: float, *, is_fd: bool = False) -> None:
        """Handle one received frame (inside the cycle; never raises for bad input). A CAN FD frame (`is_fd`)
        reaches a classic node (`fd` False) only as a frame its controller cannot receive: counted, ignored."""
        self.now_s = now_s
        if is_fd and not self.fd:
            self.counters.fd_frames_ignored += 1
            return
        handler = self._handlers.get(can_id)
        if handler is None:
            self.counters.unexpected += 1
            return
        handler(data, now_s)

    def tick(self, now_s: float) -> None:
        """Time-based work (inside the cycle): heartbeat, SYNC/heartbeat/SDO timeouts, the profile's work.

        Before `tick_due_s` it only notes the time in `now_s` (the emulator then skips the call: its
        `schedule.now_s` says the time instead, see `latest_time_s`)."""
        self.now_s = now_s
        if now_s >= self.sync.deadline_s:
            self.sync.check(now_s)
        if now_s >= self._next_event_s:
            self._timed_events(now_s)
        if self._busy:
            self._profile_tick(now_s)
        if self.pdo.async_tpdos and self.nmt_state is _OPERATIONAL:
            self.pdo.async_step(now_s)
        self._refresh_due()

    def receive_cob_ids(self) -> frozenset[int]:
        """COB-IDs this node consumes now (changes with 0x1005, 0x1016, RPDO COB-IDs)."""
        return frozenset(self._handlers)

    def handlers(self) -> dict[int, Handler]:
        """COB-ID -> handler(data, now_s): what `on_frame` dispatches to (the emulator calls them directly).

        The mapping is replaced (never mutated) when the COB-IDs change; `on_routes_changed` is called then.
        """
        return self._handlers

    @property
    def sync_cob_id(self) -> int:
        """The SYNC COB-ID this node consumes (0x1005 bits 0-10)."""
        return self.sync.cob_id

    def set_silent(self, silent: bool) -> None:
        """Test hook: a silent node sends nothing (dead, seen from the bus); it still processes frames."""
        self._silent = bool(silent)
        self.pdo.plan()

    @property
    def silent(self) -> bool:
        return self._silent

    @property
    def active_errors(self) -> dict[int, int]:
        """Error code -> its 0x1001 bits, for every error active now."""
        return self.emcy.active_errors

    @property
    def error_register(self) -> int:
        return int(self.od.get(0x1001, 0))

    # ======================================================================================================
    # profile hooks (defaults: a node without an application)
    # ======================================================================================================
    def _powering_on(self, now_s: float) -> None:
        """Profile hook: the supply comes on (before the reset node that follows)."""

    def _reset_application(self, now_s: float) -> None:
        """Profile hook: NMT reset node, after the dictionary took its power-on values."""

    def _application_timer(self, now_s: float) -> None:
        """Profile hook: `_application_deadline_s` has come."""

    def _profile_tick(self, now_s: float) -> None:
        """Profile hook: every tick while `_busy`."""

    def _input_failed(self) -> None:
        """Profile hook: `_inputs()` reported a failed sensor on a SYNC."""

    def _cycle_period_changed(self, period_s: float) -> None:
        """Profile hook: the communication cycle period 0x1006 (s; 0 = not set) was configured or reset."""

    def _react_to_connection_loss(self, code: int, now_s: float, *, signalled: bool) -> None:
        """Profile hook: SYNC or the master's heartbeat was lost (`signalled`: the error is signalled already),
        or an NMT command stops the communication (stop, reset communication; nothing signalled)."""

    def _keeps_communication_errors(self) -> bool:
        """Profile hook: a communication error stays active although the connection is back (e.g. a fault)."""
        return False

    def _errors_changed(self) -> None:
        """Profile hook: an error became active or was cleared (after the EMCY went out)."""

    # ======================================================================================================
    # deadlines
    # ======================================================================================================
    def _refresh_due(self) -> None:
        """Recompute `tick_due_s` (after any change of a deadline, the profile's work, the NMT state or the
        TPDOs), poking the schedule when it came earlier."""
        if self._busy or not self._powered or (self.pdo.async_tpdos and self.nmt_state is _OPERATIONAL):
            due_s = -math.inf
        else:
            due_s = self._next_event_s
        earlier = due_s < self.tick_due_s
        self.tick_due_s = due_s
        if earlier:
            self.schedule.poke = True

    def _timed_events(self, now_s: float) -> None:
        if not self._powered:
            self.power_on(now_s)
            return
        if now_s >= self.heartbeat.next_s:
            self.heartbeat.produce(now_s)
        if now_s >= self.consumers.deadline_s:
            self.consumers.check(now_s)
        if now_s >= self._sdo.deadline_s:
            response = self._sdo.check_timeout(now_s)
            if response is not None:
                self.counters.sdo_aborts_sent += 1
                self._tx(self._sdo_tx_cob, response)
        if now_s >= self.pdo.checks.deadline_s:
            self.pdo.checks.check(now_s)
        if now_s >= self._application_deadline_s:
            self._application_deadline_s = math.inf
            self._application_timer(now_s)
        self._refresh_next_event()

    def _refresh_next_event(self) -> None:
        """Earliest of the rare deadlines (the SYNC deadline, which moves every cycle, is checked apart)."""
        self._next_event_s = min(self.heartbeat.next_s, self.consumers.deadline_s, self._sdo.deadline_s,
                                 self.pdo.checks.deadline_s, self._application_deadline_s)
        self._refresh_due()

    # ======================================================================================================
    # NMT slave
    # ======================================================================================================
    def _on_nmt(self, data: FrameData, now_s: float) -> None:
        if len(data) != 2:
            self.counters.malformed += 1
            return
        command, node = data[0], data[1]
        if node not in (0, self.node_id):
            return  # for another node: a well-formed frame that does not concern us
        self.counters.nmt_rx += 1
        nmt = self.nmt_state
        if command == NmtCommand.START_REMOTE_NODE:
            if nmt is not _OPERATIONAL:
                self._enter_nmt(_OPERATIONAL, now_s)
        elif command == NmtCommand.STOP_REMOTE_NODE:
            if nmt is not _STOPPED:
                self._react_to_connection_loss(EmcyCode.COMMUNICATION, now_s, signalled=False)
                self._enter_nmt(_STOPPED, now_s)
        elif command == NmtCommand.ENTER_PRE_OPERATIONAL:
            if nmt is not _PRE_OPERATIONAL:
                self._enter_nmt(_PRE_OPERATIONAL, now_s)
        elif command == NmtCommand.RESET_NODE:
            self._reset_node(now_s)
        elif command == NmtCommand.RESET_COMMUNICATION:
            self._react_to_connection_loss(EmcyCode.COMMUNICATION, now_s, signalled=False)
            self._reset_communication(now_s)
        else:
            self.counters.malformed += 1

    def _enter_nmt(self, new: NmtState, now_s: float) -> None:
        self.nmt_state = new
        self.pdo.enter_nmt(new, now_s)
        if new is _STOPPED:
            self.sync.stop()
            self._sdo.reset()
        self._refresh_due()

    def _reset_node(self, now_s: float) -> None:
        """Reset application and communication (power-on values everywhere), then boot up."""
        self.od.reset(0x0000, 0xFFFF)
        self.emcy.forget()
        self._reset_application(now_s)
        self._boot_communication(now_s)
        self._refresh_next_event()

    def _reset_communication(self, now_s: float) -> None:
        # 0x1001 and 0x1003 describe the device's errors, not communication settings: kept
        self.od.reset(0x1000, 0x1FFF, keep=frozenset({0x1001, 0x1003}))
        self._boot_communication(now_s)

    def _boot_communication(self, now_s: float) -> None:
        self._sdo.reset()
        self.nmt_state = NmtState.INITIALISING
        self.sync.reset(now_s)
        self.heartbeat.configure(int(self.od.get(0x1017, 0)) if (0x1017, 0) in self.od else 0, now_s)
        self.consumers.configure()
        self.emcy.configure()
        self.pdo.configure()
        self._tx(COB_HEARTBEAT_BASE + self.node_id, _BOOTUP)  # boot-up message
        self._enter_nmt(_PRE_OPERATIONAL, now_s)
        self._rebuild_handlers()

    def _rebuild_handlers(self) -> None:
        handlers: dict[int, Handler] = {
            COB_NMT: self._on_nmt,
            self.sync.cob_id: self.sync.on_sync,
            COB_SDO_RX_BASE + self.node_id: self._on_sdo,
        }
        self.pdo.rebuild(handlers)
        self.consumers.add_handlers(handlers)
        self._handlers = handlers
        self._refresh_due()
        if self.on_routes_changed is not None:
            self.on_routes_changed()

    # ======================================================================================================
    # SDO server
    # ======================================================================================================
    def _on_sdo(self, data: FrameData, now_s: float) -> None:
        if self.nmt_state is _STOPPED:
            self.counters.ignored += 1
            return
        self.counters.sdo_requests += 1
        sdo = self._sdo
        before = sdo.aborts_sent
        malformed = sdo.malformed
        response = sdo.handle(bytes(data), now_s)  # the server may keep segment data
        self._refresh_next_event()
        if sdo.malformed != malformed:
            self.counters.malformed += 1
        if sdo.aborts_sent != before:
            self.counters.sdo_aborts_sent += 1
        if response is not None:
            self._tx(self._sdo_tx_cob, response)

    # ======================================================================================================
    # connection monitoring (SYNC, the consumed heartbeats, the RPDOs' deadlines)
    # ======================================================================================================
    def _connection_lost(self, code: int, now_s: float) -> None:
        """A communication error: signalled (EMCY in every state), then the profile's reaction."""
        self.emcy.signal(code)
        self._react_to_connection_loss(code, now_s, signalled=True)

    def _connection_restored(self, code: int, now_s: float) -> None:
        if code in self.emcy.active_errors and not self._keeps_communication_errors():
            self.emcy.clear((code,))

    # ======================================================================================================
    # frames out
    # ======================================================================================================
    def _tx(self, cob_id: int, data: bytes) -> None:
        """A classic frame (boot-up, heartbeat, SDO, EMCY); nothing while silent."""
        if self._silent:
            return
        self._send_frame(cob_id, data, False)

    def _tx_pdo(self, cob_id: int, data: bytes) -> None:
        """A PDO (CAN FD on an FD node), counted in tpdo_tx; nothing while silent."""
        if self._silent:
            return
        self.counters.tpdo_tx += 1
        self._send_frame(cob_id, data, self.fd)

    def _send_frame(self, cob_id: int, data: bytes, fd: bool) -> None:
        """Send one standard-id data frame (`new_tx_message`) through `send` (looked up now: the emulator may
        point it at a batch); a failed send is counted in send_errors, never raised."""
        try:
            self.send(new_tx_message(cob_id, data, fd))
        except _SEND_ERRORS:
            self.counters.send_errors += 1

    # ======================================================================================================
    # object dictionary hooks of the communication profile
    # ======================================================================================================
    def hook(self, index: int, sub: int, *, reader: Reader | None = None, writer: Writer | None = None,
              attr: str | None = None) -> None:
        """Attach behaviour to an object the EDS has (an absent one is left alone)."""
        if (index, sub) not in self.od:
            return
        e = self.od.entry(index, sub)
        e.reader, e.writer, e.pdo_attr = reader, writer, attr

    def _install_communication_hooks(self) -> None:
        self.sync.install_hooks()
        self.heartbeat.install_hooks()
        self.emcy.install_hooks()
        self.consumers.install_hooks()
        self.pdo.install_hooks()


def _template(od: ObjectDictionary | str | Path | Any) -> ObjectDictionary:
    if isinstance(od, ObjectDictionary):
        return od
    if isinstance(od, (str, Path)):
        return load_template(od)
    return ObjectDictionary.from_canopen(od)

