"""Fieldbus layer, the CiA-301 master with CiA-402 axes; must not read the clock, sleep, or know the robot.

Lifecycle: UNCONFIGURED -boot()-> BOOTED -configure()-> CONFIGURED -start()-> ACTIVE -shutdown()-> SHUT_DOWN.
`boot`, `configure`, `enable` and `shutdown` block through a `Waiter` and raise on failure; SDO runs
only in them. The hot path (`send_sync`, `collect`, `send_rpdos`, `set_torque_nm`, `request_state`)
takes the time as an argument, returns a status and never raises: a malformed or unknown frame is
counted in `counters` and dropped, a failed send is counted in `counters["send_errors"]`.

Hot path, as measured (tests/bench/bench_pdo.py, nine axes): per-axis work runs on plain Python lists
(a numpy call or a numpy scalar access costs more than the arithmetic for nine values); the numpy
outputs are written with one call each (`struct.pack_into` into `torque_permille`, the process image's
gathers). Frames are `hilgate.transport.Frame`s (a `can.Message` built without keyword parsing), sent
per bus in one `LoopbackBus.send_many` and received by popping the LoopbackBus queue directly; any
other python-can bus takes the plain `send` / `drain` path. The default RPDO mapping (controlword +
target torque) is packed and framed in one pass; any other mapping goes through the general writers.
Work is skipped when its input did not change: gathers and CiA-402 decoding only after a TPDO was
stored, ages in numpy only when a TPDO is missing, the heartbeat deadline only when it can move.
"""

from __future__ import annotations

import enum
import math
import struct
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import can
import numpy as np

from hilgate.errors import (
    ConfigError,
    ConfigurationCheckError,
    HilgateError,
    HilgateTimeoutError,
    LifecycleError,
    TransportError,
)
from hilgate.fieldbus.axis_spec import AxisSpec, validate_axes
from hilgate.fieldbus.cia402 import REQUESTABLE_STATES, Axis402, State402, next_controlwords
from hilgate.fieldbus.codec import (
    SYNC_COB_ID,
    DataType,
    MalformedFrameError,
    NmtCommand,
    NmtState,
    check_node_id,
    decode_heartbeat,
    emcy_cob_id,
    heartbeat_cob_id,
    heartbeat_frame,
    nmt_frame,
    sdo_response_cob_id,
    sync_frame,
)
from hilgate.fieldbus.emcy import EmcyEvent, decode_emcy_event
from hilgate.fieldbus.events import (
    BootUpEvent,
    HeartbeatResumedEvent,
    HeartbeatTimeoutEvent,
    MasterEvent,
    NmtStateEvent,
    StateChangeEvent,
)
from hilgate.fieldbus.pdo import ProcessImage, configure_pdos, write_checked
from hilgate.fieldbus.sdo import SdoClient
from hilgate.fieldbus.waiter import Waiter
from hilgate.transport import Frame, LoopbackBus, drain

__all__ = ["Lifecycle", "Master", "MODE_CYCLIC_SYNCHRONOUS_TORQUE"]

MODE_CYCLIC_SYNCHRONOUS_TORQUE = 10  # 0x6060 value (CiA 402-2 table 35)
_TWO_PI = 2.0 * math.pi
_NEVER = -1.0e300  # "last seen" before any heartbeat
_AGE_NEVER = 1 << 40  # tpdo_age_cycles before the first TPDO

# hot-path plans (precompiled in __init__)
_Send = Callable[[can.Message], None]
_SendMany = Callable[[Sequence[can.Message]], None]
# pack_into, buffer, offset, axis, lo, hi
_PairWriter = tuple[Callable[..., None], bytearray, int, int, int, int]
_CwWriter = tuple[Callable[..., None], bytearray, int, int]  # pack_into, buffer, offset, axis
# pack_into, buffer, start, end, axis, lo, hi, cob_id, fd
_FastRpdo = tuple[Callable[..., None], bytearray, int, int, int, int, int, int, bool]
_RpdoFrame = tuple[int, bool, bytearray, int, int]  # cob_id, fd, buffer, start, end

# route kinds of non-PDO frames, and what _dispatch makes of a frame
_EMCY, _HEARTBEAT, _SDO = 1, 2, 3
_UNEXPECTED, _MALFORMED = 1, 2


class Lifecycle(enum.Enum):
    UNCONFIGURED = "unconfigured"
    BOOTED = "booted"
    CONFIGURED = "configured"
    ACTIVE = "active"
    SHUT_DOWN = "shut down"


class Master:
    """CiA-301 master and CiA-402 axis handling for the axes of `axes`, on the buses of `buses`.

    Inputs (hot path): `set_torque_nm(torques)` (N.m per axis), `request_state(target)`.
    Axis order is that of `axes` (`node_ids`, `axis_names`).
    Outputs (updated by `collect`, one element per axis, SI units): `position_rad`, `velocity_rad_s`,
    `torque_actual_nm` (NaN until received / when not mapped), `statusword`, `state`,
    `tpdo_age_cycles` (collect() calls since the oldest of the axis's TPDOs was last received),
    `nmt_state`, `heartbeat_expired`, `last_emcy`; `events` (typed, with now_s and node id; drain with
    `drain_events()`); `counters`.
    Per cycle: `send_sync(now_s)`, [drives answer], `collect(now_s)`, [control law], `set_torque_nm`,
    `send_rpdos(now_s)`.

    `master_heartbeat_ms` is the period of the master's own heartbeat (COB-ID 0x700 + master_node_id,
    sent from `send_sync`); each drive consumes it through 0x1016 sub 1 = master_node_id << 16 |
    `master_heartbeat_consumer_ms` (default 3 x the period). 0 disables both.
    Target torques are forced to 0 for axes that are not in OPERATION_ENABLED, so enabling an axis
    never starts with a stale torque. A drive-initiated change (a fault while running, or the drive
    leaving OPERATION_ENABLED by itself: its heartbeat/SYNC-loss reaction...) latches the axis
    (`latched[a]`): it is sent quick stop (0x0002) until `request_state` is called again, which
    acknowledges it (from FAULT, the new request makes the fault reset).
    """

    def __init__(
        self,
        *,
        buses: Mapping[str, can.BusABC],
        axes: Sequence[AxisSpec],
        period_s: float,
        master_heartbeat_ms: int,
        master_node_id: int = 0x7F,
        fd_buses: set[str] | frozenset[str] = frozenset(),
        master_heartbeat_consumer_ms: int | None = None,
        sdo_timeout_s: float = 0.1,
        fault_reset_hold_cycles: int = 4,
        max_events: int = 100_000,
    ) -> None:
        if not axes:
            raise ConfigError("Master needs at least one axis")
        if not 0.0 < period_s <= 1.0:
            raise ConfigError(f"period_s (={period_s}) must be in (0...1] s")
        if not 0 <= master_heartbeat_ms <= 0xFFFF:
            raise ConfigError(f"master_heartbeat_ms (={master_heartbeat_ms}) must be in [0...65535]")
        try:
            check_node_id(master_node_id)
        except ValueError as err:
            raise ConfigError(f"master_node_id: {err}") from err
        unknown_fd = set(fd_buses) - set(buses)
        if unknown_fd:
            raise ConfigError(f"fd_buses {sorted(unknown_fd)} are not in buses {sorted(buses)}")
        validate_axes(axes, bus_names=list(buses), fd_buses=list(fd_buses))
        for axis in axes:
            if axis.node_id == master_node_id:
                raise ConfigError(f"axis {axis.name!r} uses node id {axis.node_id}, the master's own")
        consumer_ms = (
            3 * master_heartbeat_ms if master_heartbeat_consumer_ms is None else master_heartbeat_consumer_ms
        )
        if master_heartbeat_ms and not master_heartbeat_ms < consumer_ms <= 0xFFFF:
            raise ConfigError(
                f"master_heartbeat_consumer_ms (={consumer_ms}) must be in ({master_heartbeat_ms}...65535]"
            )
        self.buses: dict[str, can.BusABC] = dict(buses)
        self.axes: tuple[AxisSpec, ...] = tuple(axes)
        self.period_s = period_s
        self.master_heartbeat_ms = master_heartbeat_ms
        self.master_heartbeat_consumer_ms = consumer_ms if master_heartbeat_ms else 0
        self.master_node_id = master_node_id
        self.fd_buses = frozenset(fd_buses)
        self.sdo_timeout_s = sdo_timeout_s
        self.lifecycle = Lifecycle.UNCONFIGURED
        n = len(self.axes)
        self.n_axes = n
        self.node_ids: tuple[int, ...] = tuple(a.node_id for a in self.axes)
        self.axis_names: tuple[str, ...] = tuple(a.name for a in self.axes)

        # -- outputs ----------------------------------------------------------------------------------
        self.position_rad = np.full(n, np.nan)
        self.velocity_rad_s = np.full(n, np.nan)
        self.torque_actual_nm = np.full(n, np.nan)
        self.statusword = np.zeros(n, dtype=np.int64)
        self.state: list[State402] = [State402.UNKNOWN] * n
        self.tpdo_age_cycles = np.full(n, _AGE_NEVER, dtype=np.int64)
        self.nmt_state: list[NmtState | None] = [None] * n
        self.heartbeat_expired = np.zeros(n, dtype=bool)
        self.last_emcy: list[EmcyEvent | None] = [None] * n
        self.torque_permille = np.zeros(n, dtype=np.int64)  # last value set, before enable gating
        self.torque_invalid = np.zeros(n, dtype=bool)  # NaN/inf in the last set_torque_nm -> sent 0
        self.torque_clipped = np.zeros(n, dtype=bool)  # clipped to 0x6072 in the last set_torque_nm
        self.events: list[MasterEvent] = []
        self.max_events = max_events
        self.counters: dict[str, int] = dict.fromkeys(
            (
                "frames_rx",
                "frames_tx",
                "unexpected",
                "malformed",
                "send_errors",
                "receive_errors",
                "tpdo_rx",
                "emcy_rx",
                "heartbeat_rx",
                "sdo_rx",
                "sdo_strays",
                "sync_tx",
                "rpdo_tx",
                "heartbeat_tx",
                "nmt_tx",
                "heartbeat_timeouts",
                "boot_ups",
                "torque_invalid",
                "torque_clipped",
                "events_dropped",
                "state_changes",
                "bad_requests",
                "release_boot_missing",
            ),
            0,
        )
        self.axis402 = [Axis402(fault_reset_hold_cycles=fault_reset_hold_cycles) for _ in range(n)]

        # -- process image and its precompiled gathers/scatters ---------------------------------------
        self.image = ProcessImage(self.axes, fd_buses=set(self.fd_buses))
        scale_rad = np.array([_TWO_PI / a.counts_per_turn for a in self.axes])
        scale_nm = np.array([a.rated_torque_mnm * 1e-6 for a in self.axes])  # per mille of mN.m -> N.m
        self._gathers: list[Callable[[], None]] = [
            self.image.make_gather((0x6041, 0), self.statusword),
            self.image.make_gather((0x6064, 0), self.position_rad, scale_rad),
            self.image.make_gather((0x606C, 0), self.velocity_rad_s, scale_rad),
            self.image.make_gather((0x6077, 0), self.torque_actual_nm, scale_nm),
        ]
        # hot-path conversions on plain Python lists (nine numpy scalar accesses cost more than the maths)
        self._permille_per_nm = [1e6 / a.rated_torque_mnm for a in self.axes]
        self._max_permille = [float(a.max_torque_permille) for a in self.axes]
        self._enabled: list[bool] = [False] * n  # True where OPERATION_ENABLED
        self._any_invalid = False
        self._any_clipped = False
        self._prev_statusword: list[int] = [-1] * n
        self._pack_torque_permille = struct.Struct(f"={n}q").pack_into  # into torque_permille (int64)
        self._torque_permille_bytes = self.torque_permille.data.cast("B")
        self._rpdo_writers = self._compile_rpdo_writers()
        n_slots = len(self.image.tpdo_slots)
        self._slot_age = np.full(n_slots + 1, _AGE_NEVER, dtype=np.int64)
        self._slot_age[n_slots] = 0  # padding slot for axes with fewer TPDOs
        self._slot_age_real = self._slot_age[:n_slots]
        width = max(len(a.tpdos) for a in self.axes)
        matrix = np.full((n, width), n_slots, dtype=np.intp)
        fill = [0] * n
        for i, slot in enumerate(self.image.tpdo_slots):
            matrix[slot.axis, fill[slot.axis]] = i
            fill[slot.axis] += 1
        self._axis_slots = matrix
        counts = {len(a.tpdos) for a in self.axes}
        in_order = [s.axis for s in self.image.tpdo_slots] == sorted(s.axis for s in self.image.tpdo_slots)
        self._ages_by_axis: np.ndarray | None = None
        if len(counts) == 1 and in_order:
            m = counts.pop()
            view = self._slot_age[: n * m]
            self._ages_by_axis = view if m == 1 else view.reshape(n, m)
        # TPDO freshness: slot -> collect() stamp of its last reception; distinct slots fresh this cycle
        self._n_slots = n_slots
        self._slot_stamp: list[int] = [-1] * n_slots
        self._stamp = 0
        self._n_fresh = 0
        self._image_dirty = True  # a TPDO was stored since the last gather (or none was done yet)
        self._ages_zero = False  # every slot age (and tpdo_age_cycles) is 0
        # per slot: (image buffer, start, end, size, frame_size, slot)
        self._tpdo_spans = [(*self.image.tx_span(i), i) for i in range(n_slots)]

        # -- routing of received frames, per bus ----------------------------------------------------
        self._bus_order: list[tuple[str, can.BusABC, dict[int, tuple[int, int]], dict[int, int]]] = []
        # per bus: (rx deque or None, its popleft, the bus's pull or None, bus, non-PDO routes, TPDO routes
        # cob -> slot, TPDO spans cob -> (image buffer, start, end, size, frame_size, slot))
        self._rx_plan: list[
            tuple[
                deque[can.Message] | None,
                Callable[[], can.Message] | None,
                Callable[[], int] | None,
                can.BusABC,
                dict[int, tuple[int, int]],
                dict[int, int],
                dict[int, tuple[bytearray, int, int, int, int, int]],
            ]
        ] = []
        for name, bus in self.buses.items():
            routes: dict[int, tuple[int, int]] = {}
            for a, axis in enumerate(self.axes):
                if axis.bus != name:
                    continue
                routes[emcy_cob_id(axis.node_id)] = (_EMCY, a)
                routes[heartbeat_cob_id(axis.node_id)] = (_HEARTBEAT, a)
                routes[sdo_response_cob_id(axis.node_id)] = (_SDO, a)
            tpdo_routes = self.image.tpdo_routes.get(name, {})
            spans = {cob: self._tpdo_spans[slot] for cob, slot in tpdo_routes.items()}
            self._bus_order.append((name, bus, routes, tpdo_routes))
            # a bus whose received frames sit in a deque (LoopbackBus, BufferedBus): popped here, after its
            # `pull()` if it has one (BufferedBus: read everything its socket holds now into the deque)
            queue = getattr(bus, "rx_queue", None)
            if not isinstance(queue, deque):
                queue = None
            pop = None if queue is None else queue.popleft
            pull = getattr(bus, "pull", None) if queue is not None else None
            self._rx_plan.append((queue, pop, pull, bus, routes, tpdo_routes, spans))
        # -- transmission, per bus: (send, send_many or None, [(cob_id, fd, buffer, start, end)])
        by_bus: dict[str, list[_RpdoFrame]] = {}
        for i, slot in enumerate(self.image.rpdo_slots):
            by_bus.setdefault(slot.bus, []).append((slot.cob_id, slot.fd, *self.image.rx_span(i)))
        self._rpdo_plan: list[tuple[_Send, _SendMany | None, list[_RpdoFrame]]] = []
        for name, plan in by_bus.items():
            bus = self.buses[name]
            self._rpdo_plan.append((bus.send, bus.send_many if isinstance(bus, LoopbackBus) else None, plan))
        self._rpdo_fast = self._compile_rpdo_fast_plan()
        self._sync_sends = [bus.send for _, bus, _, _ in self._bus_order]
        self._sync_data = sync_frame(None)

        # -- heartbeat consumer (per node) and producer ---------------------------------------------
        self._hb_timeout_s = [a.heartbeat_timeout_ms * 1e-3 for a in self.axes]
        self._hb_monitored = [a.heartbeat_producer_ms > 0 for a in self.axes]
        self._hb_last_s = [_NEVER] * n
        self._hb_armed = False
        self._hb_arm_pending = False
        self._hb_next_deadline = math.inf
        self._master_hb_next_s = -math.inf
        self._master_hb_data = heartbeat_frame(NmtState.OPERATIONAL)

        # -- SDO (configuration stage only) ----------------------------------------------------------
        self._sdo_open = False
        self.shutdown_report: dict[str, Any] = {}  # how the last shutdown() went (steps, times, states)
        self._sdo_inbox: list[deque[bytes]] = [deque(maxlen=64) for _ in range(n)]
        self.sdo: list[SdoClient] = [
            SdoClient(
                self.buses[a.bus],
                a.node_id,
                timeout_s=sdo_timeout_s,
                inbox=self._sdo_inbox[i],
                pump=self._pump,
            )
            for i, a in enumerate(self.axes)
        ]
        self._booted: set[int] = set()
        self._expect_boot = False
        self._nmt_reported: list[NmtState | None] = [None] * n  # last state reported while active

    # =================================================================================================
    # configuration stage (blocking, raises)
    # =================================================================================================
    def boot(self, waiter: Waiter, timeout_s: float, *, reset_node: bool = False) -> None:
        """NMT reset communication (or reset node) to all nodes on every bus; wait for every boot-up.

        Raises HilgateTimeoutError naming the nodes that did not boot in `timeout_s`, LifecycleError
        when active, TransportError when the NMT command cannot be sent.
        """
        if self.lifecycle in (Lifecycle.ACTIVE, Lifecycle.SHUT_DOWN):
            raise LifecycleError(f"boot() in lifecycle state {self.lifecycle.value}")
        self._pump(waiter.now())  # count and drop anything left on the buses
        self._booted = set()
        self._expect_boot = True
        command = NmtCommand.RESET_NODE if reset_node else NmtCommand.RESET_COMMUNICATION
        self._send_nmt(command)
        deadline = waiter.now() + timeout_s
        try:
            self._wait_for(waiter, deadline, lambda: len(self._booted) == self.n_axes)
        except HilgateTimeoutError:
            missing = [
                f"{a.name} (node {a.node_id}, bus {a.bus})"
                for i, a in enumerate(self.axes)
                if i not in self._booted
            ]
            raise HilgateTimeoutError(f"no boot-up within {timeout_s} s from: {', '.join(missing)}") from None
        finally:
            self._expect_boot = False
        self.lifecycle = Lifecycle.BOOTED

    def configure(self, waiter: Waiter) -> None:
        """Configure every drive over SDO, reading back every value written.

        Per drive: 0x1005 (SYNC COB-ID 0x80), 0x1006 (period, us), 0x1016:1 (master heartbeat),
        0x1017 (producer heartbeat), 0x6060 = 10 and 0x6061 checked, 0x6072, 0x6076 read and checked
        against rated_torque_mnm, 0x605A / 0x605E / 0x6007, extra_sdo, then the PDO maps.
        Raises ConfigurationCheckError, SdoAbortedError, HilgateTimeoutError, TransportError (each
        with a note naming the axis), LifecycleError unless booted or configured.
        """
        if self.lifecycle not in (Lifecycle.BOOTED, Lifecycle.CONFIGURED):
            raise LifecycleError(f"configure() in lifecycle state {self.lifecycle.value}; boot() first")
        self._sdo_open = True
        try:
            for i, axis in enumerate(self.axes):
                try:
                    self._configure_axis(self.sdo[i], axis, waiter)
                except HilgateError as err:
                    err.add_note(
                        f"while configuring axis {axis.name!r} (node {axis.node_id}, bus {axis.bus})"
                    )
                    raise
        finally:
            self._sdo_open = False
        self.lifecycle = Lifecycle.CONFIGURED

    def _configure_axis(self, sdo: SdoClient, axis: AxisSpec, waiter: Waiter) -> None:
        write_checked(sdo, waiter, 0x1005, 0, SYNC_COB_ID)  # SYNC consumer, not producer (bit 30 = 0)
        write_checked(sdo, waiter, 0x1006, 0, round(self.period_s * 1e6))
        write_checked(sdo, waiter, 0x1016, 1, (self.master_node_id << 16) | self.master_heartbeat_consumer_ms)
        write_checked(sdo, waiter, 0x1017, 0, axis.heartbeat_producer_ms)
        write_checked(sdo, waiter, 0x6060, 0, MODE_CYCLIC_SYNCHRONOUS_TORQUE)
        deadline = waiter.now() + 10 * self.sdo_timeout_s
        while True:
            shown = sdo.read(0x6061, 0, waiter)
            if shown == MODE_CYCLIC_SYNCHRONOUS_TORQUE:
                break
            if waiter.now() >= deadline:
                raise ConfigurationCheckError(
                    f"node {axis.node_id} object 0x6061:00: modes of operation display is {shown!r}, "
                    f"expected {MODE_CYCLIC_SYNCHRONOUS_TORQUE} (cyclic synchronous torque)"
                )
            waiter.wait(self.period_s)
        write_checked(sdo, waiter, 0x6072, 0, axis.max_torque_permille)
        rated = sdo.read(0x6076, 0, waiter)
        if rated != axis.rated_torque_mnm:
            raise ConfigurationCheckError(
                f"node {axis.node_id} object 0x6076:00: motor rated torque is {rated!r} mN.m, "
                f"the configuration expects {axis.rated_torque_mnm} mN.m"
            )
        write_checked(sdo, waiter, 0x605A, 0, axis.quick_stop_option)
        write_checked(sdo, waiter, 0x605E, 0, axis.fault_reaction_option)
        write_checked(sdo, waiter, 0x6007, 0, axis.abort_connection_option)
        for index, subindex, size, value in axis.extra_sdo:
            dt = {1: DataType.UNSIGNED8, 2: DataType.UNSIGNED16, 4: DataType.UNSIGNED32}[size]
            if value < 0:
                dt = {1: DataType.INTEGER8, 2: DataType.INTEGER16, 4: DataType.INTEGER32}[size]
            write_checked(sdo, waiter, index, subindex, value, dt)
        configure_pdos(sdo, waiter, rpdos=axis.rpdos, tpdos=axis.tpdos)

    def read_drive_states(self, waiter: Waiter) -> None:
        """Read every drive's statusword (0x6041), position (0x6064) and velocity (0x606C) over SDO.

        For the checks before NMT start, while no SYNC flows yet (a drive watches SYNC and the master's
        heartbeat only once it has seen them, so this may take as long as it takes). Updates `statusword`,
        `state` (with StateChangeEvents), `position_rad` and `velocity_rad_s` as a TPDO would; the next
        TPDOs overwrite them. Raises like configure() (the note names the axis); LifecycleError unless
        configured and not yet started.
        """
        if self.lifecycle is not Lifecycle.CONFIGURED:
            raise LifecycleError(f"read_drive_states() in lifecycle state {self.lifecycle.value}; "
                                 "configure() first, before start()")
        self._sdo_open = True
        try:
            for i, axis in enumerate(self.axes):
                sdo = self.sdo[i]
                try:
                    word = int(sdo.read(0x6041, 0, waiter, DataType.UNSIGNED16))
                    counts = int(sdo.read(0x6064, 0, waiter, DataType.INTEGER32))
                    speed = int(sdo.read(0x606C, 0, waiter, DataType.INTEGER32))
                except HilgateError as err:
                    err.add_note(f"while reading the state of axis {axis.name!r} (node {axis.node_id}, "
                                 f"bus {axis.bus})")
                    raise
                scale = _TWO_PI / axis.counts_per_turn
                self.statusword[i] = word
                self.position_rad[i] = counts * scale
                self.velocity_rad_s[i] = speed * scale
                self._on_statusword(i, word, waiter.now())
        finally:
            self._sdo_open = False

    def start(self) -> None:
        """NMT start remote node (all nodes) on every bus: PDOs from now on.

        Raises LifecycleError, TransportError."""
        if self.lifecycle is not Lifecycle.CONFIGURED:
            raise LifecycleError(f"start() in lifecycle state {self.lifecycle.value}; configure() first")
        self._send_nmt(NmtCommand.START_REMOTE_NODE)
        self.lifecycle = Lifecycle.ACTIVE
        # TPDO ages count from here (a TPDO missing in the first cycle is 1 cycle old, not "never seen")
        self._slot_age_real.fill(0)
        self.tpdo_age_cycles.fill(0)
        self._ages_zero = True
        self._hb_arm_pending = True
        self._master_hb_next_s = -math.inf
        self._nmt_reported = [NmtState.OPERATIONAL] * self.n_axes  # what the NMT start asked for

    def enable(self, waiter: Waiter, timeout_s: float, target: State402 = State402.OPERATION_ENABLED) -> None:
        """Run cycles (with zero torque) until every axis is in `target`.

        Raises HilgateTimeoutError listing the axes and their states, LifecycleError unless active.
        """
        if self.lifecycle is not Lifecycle.ACTIVE:
            raise LifecycleError(f"enable() in lifecycle state {self.lifecycle.value}; start() first")
        self.set_torque_nm(np.zeros(self.n_axes))
        self.request_state(target)
        deadline = waiter.now() + timeout_s
        while not all(s is target for s in self.state):
            if waiter.now() >= deadline:
                states = ", ".join(
                    f"{a.name}: {s.name}"
                    for a, s in zip(self.axes, self.state, strict=True)
                    if s is not target
                )
                raise HilgateTimeoutError(f"axes not {target.name} after {timeout_s} s: {states}")
            self.run_cycle(waiter)

    def run_cycle(self, waiter: Waiter) -> None:
        """One cycle through a Waiter (for blocking steps): SYNC, let the drives answer, collect, RPDOs."""
        now = waiter.now()
        self.send_sync(now)
        waiter.wait(0.0)
        self.collect(waiter.now())
        self.send_rpdos(now)
        waiter.wait(self.period_s)

    def shutdown(
        self,
        waiter: Waiter,
        *,
        quick_stop_timeout_s: float = 1.0,
        disable_timeout_s: float = 0.2,
        standstill_rad_s: float = 0.05,
        release: bool = False,
        release_timeout_s: float = 0.2,
    ) -> bool:
        """Quick stop (wait until stopped), disable voltage, NMT stop. Safe to call twice, never raises.

        `release` (a clean end: no fault, nothing left to acknowledge): NMT reset communication before the
        NMT stop, waiting up to `release_timeout_s` for the boot-ups. The drives' communication objects go
        back to their defaults, among them the heartbeat consumer of the master (0x1016) and the SYNC watch
        (0x1006), so nothing is left watching a master that goes away and no error is left behind: the next
        gateway enables them without a reset. Without it (after a fault, or a crash that never gets here)
        their heartbeat consumers report the master's loss (EMCY 0x8130) and the next gateway needs the
        explicit reset. Returns True when every axis reached switch on disabled (or was in fault) in time.
        """
        if self.lifecycle is Lifecycle.SHUT_DOWN:
            return True
        clean = True
        report: dict[str, Any] = {}
        self.shutdown_report = report
        if self.lifecycle is Lifecycle.ACTIVE:
            self.set_torque_nm(np.zeros(self.n_axes))
            self.request_state(State402.QUICK_STOP_ACTIVE)
            t0 = waiter.now()
            report["stopped"] = self._cycle_until(waiter, quick_stop_timeout_s,
                                                  lambda: self._stopped(standstill_rad_s))
            report["quick_stop_s"] = waiter.now() - t0
            self.request_state(State402.SWITCH_ON_DISABLED)
            t0 = waiter.now()
            report["disabled"] = self._cycle_until(waiter, disable_timeout_s, self._disabled)
            report["disable_s"] = waiter.now() - t0
            report["states"] = [st.name for st in self.state]
            report["max_speed_rad_s"] = float(np.nanmax(np.abs(self.velocity_rad_s))) if self.n_axes else 0.0
            clean &= report["stopped"] and report["disabled"]
        try:
            if self.lifecycle is not Lifecycle.UNCONFIGURED:
                if release:
                    self._booted = set()
                    self._expect_boot = True
                    self._send_nmt(NmtCommand.RESET_COMMUNICATION)
                    try:
                        self._wait_for(waiter, waiter.now() + release_timeout_s,
                                       lambda: len(self._booted) == self.n_axes)
                    except HilgateTimeoutError:  # the NMT stop goes out anyway; the next boot() resets again
                        self.counters["release_boot_missing"] += self.n_axes - len(self._booted)
                    finally:
                        self._expect_boot = False
                self._send_nmt(NmtCommand.STOP_REMOTE_NODE)
                waiter.wait(0.0)  # let the drives take it
        except TransportError:
            clean = False
        self.lifecycle = Lifecycle.SHUT_DOWN
        return clean

    _DONE = frozenset({State402.SWITCH_ON_DISABLED, State402.FAULT, State402.NOT_READY_TO_SWITCH_ON})

    def _stopped(self, standstill_rad_s: float) -> bool:
        for a, s in enumerate(self.state):
            if s in self._DONE:
                continue
            if s is not State402.QUICK_STOP_ACTIVE:
                return False
            v = self.velocity_rad_s[a]
            if not (math.isnan(v) or abs(v) <= standstill_rad_s):
                return False
        return True

    def _disabled(self) -> bool:
        return all(s in self._DONE for s in self.state)

    def _cycle_until(self, waiter: Waiter, timeout_s: float, done: Callable[[], bool]) -> bool:
        deadline = waiter.now() + timeout_s
        while True:
            self.run_cycle(waiter)
            if done():
                return True
            if waiter.now() >= deadline:
                return False

    def _wait_for(self, waiter: Waiter, deadline: float, done: Callable[[], bool]) -> None:
        while True:
            self._pump(waiter.now())
            if done():
                return
            now = waiter.now()
            if now >= deadline:
                raise HilgateTimeoutError("wait timed out")
            waiter.wait(deadline - now)

    def _send_nmt(self, command: NmtCommand) -> None:
        data = nmt_frame(command, 0)
        for name, bus in self.buses.items():
            try:
                bus.send(can.Message(arbitration_id=0x000, data=data, is_extended_id=False))
            except (can.CanError, OSError) as err:
                self.counters["send_errors"] += 1
                raise TransportError(f"NMT {command.name} not sent on bus {name!r}: {err}") from err
            self.counters["nmt_tx"] += 1
            self.counters["frames_tx"] += 1

    def _pump(self, now_s: float) -> None:
        """Drain every bus and dispatch (SDO responses go to the inboxes while configuring)."""
        self._drain_all(now_s)

    # =================================================================================================
    # hot path (never raises)
    # =================================================================================================
    def send_sync(self, now_s: float) -> bool:
        """SYNC on every bus, then the master's heartbeat when due. False if not active or a send failed."""
        if self.lifecycle is not Lifecycle.ACTIVE:
            return False
        ok = True
        sent = 0
        data = self._sync_data
        for send in self._sync_sends:
            try:
                send(Frame(SYNC_COB_ID, bytearray(data)))
                sent += 1
            except (can.CanError, OSError):
                self.counters["send_errors"] += 1
                ok = False
        self.counters["sync_tx"] += sent
        if self.master_heartbeat_ms and now_s >= self._master_hb_next_s:
            cob = heartbeat_cob_id(self.master_node_id)
            for send in self._sync_sends:
                try:
                    send(Frame(cob, bytearray(self._master_hb_data)))
                    sent += 1
                    self.counters["heartbeat_tx"] += 1
                except (can.CanError, OSError):
                    self.counters["send_errors"] += 1
                    ok = False
            period = self.master_heartbeat_ms * 1e-3
            nxt = self._master_hb_next_s + period
            self._master_hb_next_s = nxt if nxt > now_s else now_s + period
        self.counters["frames_tx"] += sent
        return ok

    def collect(self, now_s: float) -> None:
        """Drain every bus: TPDOs into the per-axis arrays, EMCY / heartbeat / boot-up into events,
        unknown COB-IDs counted as `unexpected`, wrong lengths as `malformed`. Never raises."""
        self._stamp += 1
        self._n_fresh = 0
        self._drain_all(now_s)
        # ages: every TPDO one cycle older, received ones new; an axis is as old as its oldest TPDO
        if self._n_fresh == self._n_slots:  # the usual cycle: every TPDO came, every age is 0
            if not self._ages_zero:
                self._slot_age_real.fill(0)
                self.tpdo_age_cycles.fill(0)
                self._ages_zero = True
        else:
            self._ages_zero = False
            age = self._slot_age
            np.add(self._slot_age_real, 1, out=self._slot_age_real)
            if self._n_fresh:
                stamp = self._stamp
                age[[s for s, seen in enumerate(self._slot_stamp) if seen == stamp]] = 0
            if self._ages_by_axis is not None:  # every axis has m TPDOs, stored axis after axis
                if self._ages_by_axis.ndim == 1:
                    np.copyto(self.tpdo_age_cycles, self._ages_by_axis)
                else:
                    np.max(self._ages_by_axis, axis=1, out=self.tpdo_age_cycles)
            else:
                np.max(age[self._axis_slots], axis=1, out=self.tpdo_age_cycles)
        if self._image_dirty:  # the outputs change only when a TPDO was stored (or on the first call)
            self._image_dirty = False
            for gather in self._gathers:
                gather()
            # CiA-402 states, only where the statusword changed
            words = self.statusword.tolist()
            prev = self._prev_statusword
            if words != prev:
                for a in range(self.n_axes):
                    word = words[a]
                    if word != prev[a]:
                        prev[a] = word
                        self._on_statusword(a, word, now_s)
        # heartbeat consumer
        if self._hb_arm_pending:
            self._arm_heartbeats(now_s)
        if now_s > self._hb_next_deadline:
            self._check_heartbeats(now_s)

    def _drain_all(self, now_s: float) -> None:
        n_rx = n_tpdo = n_unexpected = n_malformed = n_fresh = 0
        stamps = self._slot_stamp
        stamp = self._stamp
        for queue, pop, pull, bus, routes, tpdo_routes, spans in self._rx_plan:
            if queue is not None and pop is not None:  # a deque of messages: pop the messages themselves
                if pull is not None:
                    pull()
                while queue:
                    msg = pop()
                    n_rx += 1
                    span = spans.get(msg.arbitration_id)
                    if span is not None and not (
                        msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id
                    ):  # a TPDO: one length check, one copy into the image
                        data = msg.data
                        buffer, start, end, size, frame_size, slot = span
                        n = len(data)
                        if n == size:
                            buffer[start:end] = data
                        elif n == frame_size:  # CAN FD padding to the next valid data length
                            buffer[start:end] = data[:size]
                        else:
                            n_malformed += 1
                            continue
                        n_tpdo += 1
                        if stamps[slot] != stamp:
                            stamps[slot] = stamp
                            n_fresh += 1
                        continue
                    can_id = msg.arbitration_id
                    if msg.is_error_frame:
                        can_id |= 0x4000_0000
                    elif msg.is_remote_frame:
                        can_id |= 0x8000_0000
                    elif msg.is_extended_id:
                        can_id |= 0x2000_0000
                    verdict = self._dispatch(routes, can_id, bytes(msg.data), now_s)
                    if verdict:
                        if verdict == _UNEXPECTED:
                            n_unexpected += 1
                        else:
                            n_malformed += 1
                continue
            try:
                for can_id, payload, _ts in drain(bus):
                    n_rx += 1
                    i = tpdo_routes.get(can_id)
                    if i is not None:
                        if self.image.store_tpdo(i, payload):
                            n_tpdo += 1
                            if stamps[i] != stamp:
                                stamps[i] = stamp
                                n_fresh += 1
                        else:
                            n_malformed += 1
                        continue
                    verdict = self._dispatch(routes, can_id, payload, now_s)
                    if verdict:
                        if verdict == _UNEXPECTED:
                            n_unexpected += 1
                        else:
                            n_malformed += 1
            except (can.CanError, OSError):
                self.counters["receive_errors"] += 1
        counters = self.counters
        if n_tpdo:
            self._n_fresh += n_fresh
            self._image_dirty = True
            counters["tpdo_rx"] += n_tpdo
        if n_rx:
            counters["frames_rx"] += n_rx
        if n_unexpected:
            counters["unexpected"] += n_unexpected
        if n_malformed:
            counters["malformed"] += n_malformed

    def _dispatch(self, routes: dict[int, tuple[int, int]], can_id: int, data: bytes, now_s: float) -> int:
        """A frame that is not a TPDO: SDO response, heartbeat / boot-up, EMCY. Returns 0 (taken),
        _UNEXPECTED or _MALFORMED."""
        route = routes.get(can_id)
        if route is None:
            return _UNEXPECTED
        kind, a = route
        if kind == _SDO:
            if self._sdo_open and len(data) == 8:
                self._sdo_inbox[a].append(data)
                self.counters["sdo_rx"] += 1
                return 0
            if self._sdo_open:
                return _MALFORMED
            self.counters["sdo_strays"] += 1
            return _UNEXPECTED
        if kind == _HEARTBEAT:
            return 0 if self._on_heartbeat(a, data, now_s) else _MALFORMED
        return 0 if self._on_emcy(a, data, now_s) else _MALFORMED

    def _event(self, event: MasterEvent) -> None:
        if len(self.events) >= self.max_events:
            self.counters["events_dropped"] += 1
            return
        self.events.append(event)

    def drain_events(self) -> list[MasterEvent]:
        """The events since the last call, oldest first."""
        events, self.events = self.events, []
        return events

    def _on_emcy(self, a: int, data: bytes, now_s: float) -> bool:
        try:
            event = decode_emcy_event(self.axes[a].node_id, data, now_s)
        except MalformedFrameError:
            return False
        self.counters["emcy_rx"] += 1
        self.last_emcy[a] = event
        self._event(event)
        return True

    def _on_heartbeat(self, a: int, data: bytes, now_s: float) -> bool:
        try:
            state = decode_heartbeat(data)
        except MalformedFrameError:
            return False
        axis = self.axes[a]
        self.counters["heartbeat_rx"] += 1
        if state is NmtState.BOOT_UP:
            self.counters["boot_ups"] += 1
            self._booted.add(a)
            self._event(BootUpEvent(now_s, axis.node_id, axis.name, self._expect_boot))
            self.nmt_state[a] = NmtState.PRE_OPERATIONAL  # a node enters pre-operational after boot-up
        else:
            self.nmt_state[a] = state
            if self.lifecycle is Lifecycle.ACTIVE and state is not self._nmt_reported[a]:
                self._nmt_reported[a] = state
                if state is not NmtState.OPERATIONAL:
                    self._event(NmtStateEvent(now_s, axis.node_id, axis.name, state))
        before = self._hb_last_s[a] + self._hb_timeout_s[a]  # this node's deadline so far
        self._hb_last_s[a] = now_s
        resumed = bool(self.heartbeat_expired[a])
        if resumed:
            self.heartbeat_expired[a] = False
            self._event(HeartbeatResumedEvent(now_s, axis.node_id, axis.name))
        # the earliest deadline moves only if it was this node's, or this one came back or went earlier
        after = now_s + self._hb_timeout_s[a]
        if self._hb_armed and (resumed or before <= self._hb_next_deadline or after < before):
            self._update_hb_deadline()
        return True

    def _arm_heartbeats(self, now_s: float) -> None:
        self._hb_arm_pending = False
        self._hb_armed = True
        for a in range(self.n_axes):
            self._hb_last_s[a] = max(self._hb_last_s[a], now_s)
        self._update_hb_deadline()

    def _update_hb_deadline(self) -> None:
        deadline = math.inf
        for a in range(self.n_axes):
            if self._hb_monitored[a] and not self.heartbeat_expired[a]:
                deadline = min(deadline, self._hb_last_s[a] + self._hb_timeout_s[a])
        self._hb_next_deadline = deadline

    def _check_heartbeats(self, now_s: float) -> None:
        for a, axis in enumerate(self.axes):
            if not self._hb_monitored[a] or self.heartbeat_expired[a]:
                continue
            if now_s - self._hb_last_s[a] > self._hb_timeout_s[a]:
                self.heartbeat_expired[a] = True
                self.counters["heartbeat_timeouts"] += 1
                self._event(
                    HeartbeatTimeoutEvent(
                        now_s, axis.node_id, axis.name, self._hb_last_s[a], self._hb_timeout_s[a]
                    )
                )
        self._update_hb_deadline()

    def _on_statusword(self, a: int, word: int, now_s: float) -> None:
        ax = self.axis402[a]
        old = ax.state
        new = ax.update(word)
        if new is not old:
            self.state[a] = new
            self._enabled[a] = new is State402.OPERATION_ENABLED
            self.counters["state_changes"] += 1
            axis = self.axes[a]
            self._event(StateChangeEvent(now_s, axis.node_id, axis.name, old, new, word))

    def set_torque_nm(self, torques: Any) -> bool:
        """Target torques (N.m, one per axis) for the next `send_rpdos`, as per mille of 0x6076, clipped
        to 0x6072. NaN/inf -> 0 and `torque_invalid` set. Returns False if any was invalid or the
        shape is wrong (then nothing changes)."""
        try:
            t = np.asarray(torques, dtype=float)
        except (TypeError, ValueError):
            self.counters["torque_invalid"] += self.n_axes
            return False
        if t.shape != (self.n_axes,):
            self.counters["torque_invalid"] += self.n_axes
            return False
        # nine axes: a Python loop is cheaper than the dozen numpy calls it replaces (same arithmetic:
        # one IEEE multiply, clip, round half to even as np.rint)
        out: list[int] = []
        append = out.append
        invalid: list[int] | None = None
        clipped: list[int] | None = None
        for x, k, hi in zip(t.tolist(), self._permille_per_nm, self._max_permille, strict=True):
            p = x * k
            if -hi <= p <= hi:
                append(round(p))
            elif p - p == 0.0:  # finite, beyond 0x6072
                if clipped is None:
                    clipped = []
                clipped.append(len(out))
                append(round(hi) if p > 0.0 else -round(hi))
            else:  # NaN or inf (also from an overflowing product)
                if invalid is None:
                    invalid = []
                invalid.append(len(out))
                append(0)
        if invalid is not None:
            self.torque_invalid.fill(False)
            self.torque_invalid[invalid] = True
            self.counters["torque_invalid"] += len(invalid)
        elif self._any_invalid:
            self.torque_invalid.fill(False)
        self._any_invalid = invalid is not None
        if clipped is not None:
            self.torque_clipped.fill(False)
            self.torque_clipped[clipped] = True
            self.counters["torque_clipped"] += len(clipped)
        elif self._any_clipped:
            self.torque_clipped.fill(False)
        self._any_clipped = clipped is not None
        self._pack_torque_permille(self._torque_permille_bytes, 0, *out)
        return invalid is None

    def request_state(self, target: State402, axes: Sequence[int] | None = None) -> bool:
        """Ask every axis (or the given axis indices) for a CiA-402 state: OPERATION_ENABLED (enable),
        QUICK_STOP_ACTIVE, SWITCHED_ON, READY_TO_SWITCH_ON, SWITCH_ON_DISABLED (disable). Acknowledges
        a latched axis; from FAULT any target but QUICK_STOP_ACTIVE makes a fault reset (rising edge of
        bit 7). Returns False (and counts `bad_requests`) for any other target."""
        if target not in REQUESTABLE_STATES:
            self.counters["bad_requests"] += 1
            return False
        for a in range(self.n_axes) if axes is None else axes:
            self.axis402[a].request(target)
        return True

    def all_in_state(self, target: State402) -> bool:
        return all(s is target for s in self.state)

    @property
    def latched(self) -> list[bool]:
        """Per axis: a drive-initiated state change is waiting for a `request_state` acknowledgement."""
        return [ax.latched for ax in self.axis402]

    def send_rpdos(self, now_s: float) -> bool:
        """Encode controlword (one per axis from its Axis402) and target torque; send every RPDO.
        False if not active or a send failed."""
        if self.lifecycle is not Lifecycle.ACTIVE:
            return False
        cws = next_controlwords(self.axis402)
        torques = self.torque_permille.tolist()
        enabled = self._enabled
        ok = True
        sent = 0
        fast = self._rpdo_fast
        if fast is not None:  # every RPDO is controlword + torque of one axis: write and frame it at once
            for send, send_many, entries in fast:
                frames: list[can.Message] = []
                append = frames.append
                for pack_into, buffer, start, end, a, lo, hi, cob, fd in entries:
                    t = torques[a] if enabled[a] else 0
                    pack_into(buffer, start, cws[a], hi if t > hi else lo if t < lo else t)
                    append(Frame(cob, buffer[start:end], fd, fd))
                if send_many is not None:  # LoopbackBus: one batch, all or nothing
                    try:
                        send_many(frames)
                        sent += len(frames)
                    except (can.CanError, OSError):
                        self.counters["send_errors"] += len(frames)
                        ok = False
                    continue
                n = self._send_frames(send, None, frames)
                sent += n
                ok = ok and n == len(frames)
        else:  # any mapping: write the fields into the image, then send every RPDO's bytes
            pairs, cw_only, torque_only = self._rpdo_writers
            for pack_into, buffer, offset, a, lo, hi in pairs:
                t = torques[a] if enabled[a] else 0
                pack_into(buffer, offset, cws[a], hi if t > hi else lo if t < lo else t)
            for pack_into, buffer, offset, a in cw_only:
                pack_into(buffer, offset, cws[a])
            for pack_into, buffer, offset, a, lo, hi in torque_only:
                t = torques[a] if enabled[a] else 0
                pack_into(buffer, offset, hi if t > hi else lo if t < lo else t)
            for send, send_many, plan in self._rpdo_plan:
                frames = []
                append = frames.append
                for cob, fd, buffer, start, end in plan:
                    append(Frame(cob, buffer[start:end], fd, fd))
                n = self._send_frames(send, send_many, frames)
                sent += n
                ok = ok and n == len(frames)
        counters = self.counters
        counters["rpdo_tx"] += sent
        counters["frames_tx"] += sent
        return ok

    def _send_frames(self, send: _Send, send_many: _SendMany | None, frames: list[can.Message]) -> int:
        """Send `frames` on one bus (in one batch when it has `send_many`); failures are counted in
        `send_errors`, never raised. Returns how many were sent."""
        if send_many is not None:
            try:
                send_many(frames)  # all or nothing
            except (can.CanError, OSError):
                self.counters["send_errors"] += len(frames)
                return 0
            return len(frames)
        sent = 0
        for frame in frames:
            try:
                send(frame)
                sent += 1
            except (can.CanError, OSError):
                self.counters["send_errors"] += 1
        return sent

    def _compile_rpdo_fast_plan(self) -> list[tuple[_Send, _SendMany | None, list[_FastRpdo]]] | None:
        """The per-bus plan of `send_rpdos` when every RPDO holds exactly one axis's controlword followed
        by its target torque (the default mapping): (send, send_many, [(pack_into, buffer, start, end,
        axis, lo, hi, cob_id, fd)]). None for any other mapping (then the general path runs)."""
        pairs, cw_only, torque_only = self._rpdo_writers
        if cw_only or torque_only:
            return None
        at = {(id(buffer), offset): (pack_into, a, lo, hi) for pack_into, buffer, offset, a, lo, hi in pairs}
        used = 0
        fast: list[tuple[_Send, _SendMany | None, list[_FastRpdo]]] = []
        for send, send_many, plan in self._rpdo_plan:
            entries: list[_FastRpdo] = []
            for cob, fd, buffer, start, end in plan:
                writer = at.get((id(buffer), start))
                # 0x6040 and 0x6071 are 16 bits each (compile_layout checks): 4 bytes, nothing else mapped
                if writer is None or end - start != 4:
                    return None
                pack_into, a, lo, hi = writer
                entries.append((pack_into, buffer, start, end, a, lo, hi, cob, fd))
                used += 1
            fast.append((send, send_many, entries))
        return fast if used == len(pairs) else None

    def _compile_rpdo_writers(self) -> tuple[list[_PairWriter], list[_CwWriter], list[_PairWriter]]:
        """How each axis's controlword (0x6040) and target torque (0x6071) get into the RPDO image:
        `struct.pack_into` at their offsets; one call for both when the torque follows the controlword
        (the default mapping). Torques are clipped to their field's [lo, hi]."""
        torque_at: dict[int, list[tuple[int, bytearray, int, str, int, int]]] = {}
        for loc in self.image.rx_field_locations((0x6071, 0)):
            torque_at.setdefault(loc[0], []).append(loc)
        pairs: list[_PairWriter] = []
        cw_only: list[_CwWriter] = []
        torque_only: list[_PairWriter] = []
        for a, buffer, offset, fmt, _, _ in self.image.rx_field_locations((0x6040, 0)):
            follows = [
                t for t in torque_at.get(a, []) if t[1] is buffer and t[2] == offset + struct.calcsize(fmt)
            ]
            if follows:
                t = follows[0]
                torque_at[a].remove(t)
                pairs.append((struct.Struct(fmt + t[3][1:]).pack_into, buffer, offset, a, t[4], t[5]))
            else:
                cw_only.append((struct.Struct(fmt).pack_into, buffer, offset, a))
        for locs in torque_at.values():
            for a, buffer, offset, fmt, lo, hi in locs:
                torque_only.append((struct.Struct(fmt).pack_into, buffer, offset, a, lo, hi))
        return pairs, cw_only, torque_only
