"""Fieldbus layer, the CiA-301 master core; must not read the clock, sleep, or know the machine.

One master for every node of a rig, on every bus: the servo drives (CiA-402 axes, `hilgate.fieldbus.servo`)
and any other device with its own profile (CiA-406-like encoders, `hilgate.fieldbus.encoders`). The core
does what CiA-301 gives every node: NMT (boot, start, stop, reset), the SDO clients, the process image of
all PDOs, SYNC and the master's own heartbeat, the heartbeat consumer, EMCY, and the TPDO ages; the
profiles configure their nodes and turn the process image into values.

Lifecycle: UNCONFIGURED -boot()-> BOOTED -configure()-> CONFIGURED -start()-> ACTIVE -shutdown()-> SHUT_DOWN.
`boot`, `configure`, `read_drive_states`, `enable` and `shutdown` block through a `Waiter` and raise on
failure; SDO runs only in them. The hot path (`send_sync`, `collect`, `send_rpdos`, `set_torque_nm`,
`request_state`) takes the time as an argument, returns a status and never raises: a malformed or unknown
frame is counted in `counters` and dropped, a failed send is counted in `counters["send_errors"]`.

Hot path, as measured (tests/bench/bench_pdo.py, nine axes): frames are `hilgate.canframe.Frame`s, sent per
bus in one `send_many` and received with one `receive_all` per bus (`hilgate.canframe.batch_io`, the
transport's batch interface, whatever the bus); a TPDO is one length check and one slice copy into the
image; work is skipped when its input did not change (the profiles' gathers only after a TPDO was stored,
ages in numpy only when a TPDO is missing, the heartbeat deadline only when it can move).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import can
import numpy as np

from hilgate.canframe import Frame, batch_io
from hilgate.errors import ConfigError, HilgateError, HilgateTimeoutError, LifecycleError, TransportError
from hilgate.fieldbus.axis_spec import AxisSpec, PdoNode, validate_axes
from hilgate.fieldbus.cia402 import State402
from hilgate.fieldbus.codec import (
    SYNC_COB_ID,
    NmtCommand,
    NmtState,
    check_node_id,
    heartbeat_cob_id,
    heartbeat_frame,
    nmt_frame,
    sync_frame,
)
from hilgate.fieldbus.encoders import EncoderNodes, EncoderSpec, validate_encoders
from hilgate.fieldbus.events import (
    HeartbeatTimeoutEvent,
    MasterEvent,
)
from hilgate.fieldbus.heartbeat import HeartbeatWatch
from hilgate.fieldbus.pdo import ProcessImage, TpdoAges
from hilgate.fieldbus.receive import Receiver
from hilgate.fieldbus.sdo import SdoClient
from hilgate.fieldbus.servo import MODE_CYCLIC_SYNCHRONOUS_TORQUE, ServoAxes
from hilgate.fieldbus.waiter import Waiter

__all__ = ["Lifecycle", "Master", "MODE_CYCLIC_SYNCHRONOUS_TORQUE"]

_COUNTERS = ("frames_rx", "frames_tx", "unexpected", "malformed", "send_errors", "receive_errors", "tpdo_rx",
             "emcy_rx", "heartbeat_rx", "sdo_rx", "sdo_strays", "sync_tx", "rpdo_tx", "heartbeat_tx", "nmt_tx",
             "heartbeat_timeouts", "boot_ups", "torque_invalid", "torque_clipped", "events_dropped",
             "state_changes", "bad_requests", "release_boot_missing", "stale_nmt_reports", "fd_frames_ignored")


class Lifecycle(enum.Enum):
    UNCONFIGURED = "unconfigured"
    BOOTED = "booted"
    CONFIGURED = "configured"
    ACTIVE = "active"
    SHUT_DOWN = "shut down"


def _check(*, buses: Mapping[str, can.BusABC], axes: Sequence[AxisSpec], encoders: Sequence[EncoderSpec],
           period_s: float, master_heartbeat_ms: int, master_node_id: int, fd_buses: set[str] | frozenset[str],
           master_heartbeat_consumer_ms: int | None) -> tuple[tuple[PdoNode, ...], int]:
    """The master's parameters checked (ConfigError naming the node and the value): the nodes in order (axes,
    then encoders) and the drives' consumer time of the master's heartbeat (ms)."""
    if not axes and not encoders:
        raise ConfigError("Master needs at least one node (an axis or an encoder)")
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
    validate_encoders(encoders, bus_names=list(buses))
    nodes: tuple[PdoNode, ...] = (*axes, *encoders)
    taken: dict[tuple[str, int], str] = {}
    for node in nodes:
        if node.node_id == master_node_id:
            raise ConfigError(f"node {node.name!r} uses node id {node.node_id}, the master's own")
        other = taken.setdefault((node.bus, node.node_id), node.name)
        if other != node.name:
            raise ConfigError(f"node {node.name!r}: node id {node.node_id} already used by {other!r} on bus "
                              f"{node.bus!r}")
    consumer_ms = 3 * master_heartbeat_ms if master_heartbeat_consumer_ms is None else master_heartbeat_consumer_ms
    if master_heartbeat_ms and not master_heartbeat_ms < consumer_ms <= 0xFFFF:
        raise ConfigError(f"master_heartbeat_consumer_ms (={consumer_ms}) must be in ({master_heartbeat_ms}"
                          "...65535]")
    return nodes, consumer_ms


class Master:
    """CiA-301 master of the nodes `axes` (CiA-402 drives) and `encoders` (CiA-406-like), on `buses`.

    Node order: the axes, then the encoders (`nodes`). Per axis (`servo`, aliased here): `position_rad`,
    `velocity_rad_s`, `torque_actual_nm`, `statusword`, `state`, `torque_permille`, ...; `set_torque_nm`,
    `request_state`, `latched`. Per encoder (`encoders`): `lengths_m`, `steps`. Per node (updated by
    `collect`): `tpdo_age_cycles` (collect() calls since the oldest of its TPDOs was last received, counted
    from NMT start; `tpdo_all_fresh`: every one is 0), `nmt_state`, `heartbeat_expired`, `last_emcy`;
    `events` (typed, with now_s and node id; `drain_events()`); `counters`.
    Per cycle: `send_sync(now_s)`, [nodes answer], `collect(now_s)`, [control law], `set_torque_nm`,
    `send_rpdos(now_s)`.

    `master_heartbeat_ms` is the period of the master's own heartbeat (COB-ID 0x700 + master_node_id,
    sent from `send_sync`); each drive consumes it through 0x1016 sub 1 = master_node_id << 16 |
    `master_heartbeat_consumer_ms` (default 3 x the period). 0 disables both. Target torques are forced to
    0 for axes that are not in OPERATION_ENABLED (see `ServoAxes`).
    """

    def __init__(self, *, buses: Mapping[str, can.BusABC], axes: Sequence[AxisSpec], period_s: float,
                 master_heartbeat_ms: int, encoders: Sequence[EncoderSpec] = (), master_node_id: int = 0x7F,
                 fd_buses: set[str] | frozenset[str] = frozenset(), master_heartbeat_consumer_ms: int | None = None,
                 sdo_timeout_s: float = 0.1, fault_reset_hold_cycles: int = 4, max_events: int = 100_000) -> None:
        nodes, consumer_ms = _check(buses=buses, axes=axes, encoders=encoders, period_s=period_s,
                                    master_heartbeat_ms=master_heartbeat_ms, master_node_id=master_node_id,
                                    fd_buses=fd_buses, master_heartbeat_consumer_ms=master_heartbeat_consumer_ms)
        self.buses: dict[str, can.BusABC] = dict(buses)
        self.axes: tuple[AxisSpec, ...] = tuple(axes)
        self.nodes = nodes
        self.period_s = period_s
        self.master_heartbeat_ms = master_heartbeat_ms
        self.master_heartbeat_consumer_ms = consumer_ms if master_heartbeat_ms else 0
        self.master_node_id = master_node_id
        self.fd_buses = frozenset(fd_buses)
        self.sdo_timeout_s = sdo_timeout_s
        self.lifecycle = Lifecycle.UNCONFIGURED
        self.n_axes = len(self.axes)
        n = self.n_nodes = len(nodes)
        self.node_ids: tuple[int, ...] = tuple(a.node_id for a in self.axes)
        self.axis_names: tuple[str, ...] = tuple(a.name for a in self.axes)
        self.events: list[MasterEvent] = []
        self.max_events = max_events
        self.counters: dict[str, int] = dict.fromkeys(_COUNTERS, 0)
        self.shutdown_report: dict[str, Any] = {}  # how the last shutdown() went (steps, times, states)

        # -- process image, TPDO ages and the profiles -------------------------------------------------
        self.image = ProcessImage(nodes, fd_buses=set(self.fd_buses))
        self.ages = TpdoAges(self.image, n)
        self.tpdo_age_cycles = self.ages.per_node
        self._io = {name: batch_io(bus) for name, bus in self.buses.items()}
        self.servo = ServoAxes(self.axes, self.image, {name: io.send_many for name, io in self._io.items()},
                               counters=self.counters, event=self._event,
                               fault_reset_hold_cycles=fault_reset_hold_cycles)
        self.encoders = EncoderNodes(encoders, self.image, first=self.n_axes, tpdo_age_cycles=self.tpdo_age_cycles)
        s = self.servo
        self.position_rad, self.velocity_rad_s, self.torque_actual_nm = s.position_rad, s.velocity_rad_s, \
            s.torque_actual_nm
        self.statusword, self.state, self.axis402 = s.statusword, s.state, s.axis402
        self.torque_permille, self.torque_invalid, self.torque_clipped = s.torque_permille, s.torque_invalid, \
            s.torque_clipped
        self._image_dirty = True  # a TPDO was stored since the last update (or none was done yet)
        self.tpdo_all_fresh = False  # every node's TPDOs came in the last collect (every tpdo_age_cycles 0)
        self._grace_pending = False  # NMT start sent, no collect since (see Receiver.start_grace)

        self._sync_batches = [io.send_many for io in self._io.values()]  # SYNC and the master's heartbeat
        self._sync_data = sync_frame(None)

        # -- heartbeat consumer (per node) and producer ---------------------------------------------
        self.heartbeats = HeartbeatWatch([x.heartbeat_timeout_ms * 1e-3 for x in nodes],
                                         [x.heartbeat_producer_ms > 0 for x in nodes])
        self.heartbeat_expired = self.heartbeats.expired
        self._master_hb_next_s = -math.inf
        self._master_hb_data = heartbeat_frame(NmtState.OPERATIONAL)
        self._master_hb_cob = heartbeat_cob_id(master_node_id)
        # -- receiving (frames to the image, the SDO inboxes, events) and SDO (configuration stage) ---
        self.rx = Receiver(nodes, self._io, self.image, self.ages, self.heartbeats, counters=self.counters,
                           event=self._event, classic_buses=[b for b in self.buses if b not in self.fd_buses])
        self.nmt_state, self.last_emcy = self.rx.nmt_state, self.rx.last_emcy
        self.sdo: list[SdoClient] = [SdoClient(self.buses[x.bus], x.node_id, timeout_s=sdo_timeout_s,
                                               inbox=self.rx.inbox[i], pump=self._pump)
                                     for i, x in enumerate(nodes)]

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
        # count and drop anything left on the buses; a boot-up among it is a node's power-on (before the
        # reset that follows): expected, not the unexpected reset of a configured node
        self.rx.expect_boot = True
        self._pump(waiter.now())
        self.rx.booted = set()
        self._send_nmt(NmtCommand.RESET_NODE if reset_node else NmtCommand.RESET_COMMUNICATION)
        try:
            self._wait_for(waiter, waiter.now() + timeout_s, lambda: len(self.rx.booted) == self.n_nodes)
        except HilgateTimeoutError:
            missing = [f"{x.name} (node {x.node_id}, bus {x.bus})" for i, x in enumerate(self.nodes)
                       if i not in self.rx.booted]
            raise HilgateTimeoutError(f"no boot-up within {timeout_s} s from: {', '.join(missing)}") from None
        finally:
            self.rx.expect_boot = False
        self.lifecycle = Lifecycle.BOOTED

    def configure(self, waiter: Waiter) -> None:
        """Configure every node over SDO, reading back every value written: the drives (ServoAxes), then
        the encoders (EncoderNodes). Raises ConfigurationCheckError, SdoAbortedError, HilgateTimeoutError,
        TransportError (each with a note naming the node), LifecycleError unless booted or configured."""
        if self.lifecycle not in (Lifecycle.BOOTED, Lifecycle.CONFIGURED):
            raise LifecycleError(f"configure() in lifecycle state {self.lifecycle.value}; boot() first")
        self.rx.sdo_open = True
        try:
            for i, node in enumerate(self.nodes):
                try:
                    if i < self.n_axes:
                        self.servo.configure_axis(self.sdo[i], self.axes[i], waiter, period_s=self.period_s,
                                                  master_node_id=self.master_node_id,
                                                  master_consumer_ms=self.master_heartbeat_consumer_ms,
                                                  sdo_timeout_s=self.sdo_timeout_s)
                    else:
                        self.encoders.configure_node(self.sdo[i], i - self.n_axes, waiter, period_s=self.period_s)
                except HilgateError as err:
                    kind = "axis" if i < self.n_axes else "encoder"
                    err.add_note(f"while configuring {kind} {node.name!r} (node {node.node_id}, bus {node.bus})")
                    raise
        finally:
            self.rx.sdo_open = False
        self.lifecycle = Lifecycle.CONFIGURED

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
        self.rx.sdo_open = True
        try:
            for i, axis in enumerate(self.axes):
                try:
                    self.servo.read_state(i, self.sdo[i], waiter)
                except HilgateError as err:
                    err.add_note(f"while reading the state of axis {axis.name!r} (node {axis.node_id}, "
                                 f"bus {axis.bus})")
                    raise
        finally:
            self.rx.sdo_open = False

    def start(self) -> None:
        """NMT start remote node (all nodes) on every bus: PDOs from now on. Raises LifecycleError, TransportError."""
        if self.lifecycle is not Lifecycle.CONFIGURED:
            raise LifecycleError(f"start() in lifecycle state {self.lifecycle.value}; configure() first")
        self._send_nmt(NmtCommand.START_REMOTE_NODE)
        self.lifecycle = Lifecycle.ACTIVE
        self.ages.reset()  # TPDO ages count from here (a TPDO missing in the first cycle is 1 cycle old)
        self.heartbeats.request_arm()
        self._master_hb_next_s = -math.inf
        self.rx.active = True
        self.rx.nmt_reported = [NmtState.OPERATIONAL] * self.n_nodes  # what the NMT start asked for
        self._grace_pending = True

    def enable(self, waiter: Waiter, timeout_s: float, target: State402 = State402.OPERATION_ENABLED) -> None:
        """Run cycles (with zero torque) until every axis is in `target`.

        Raises HilgateTimeoutError listing the axes and their states, LifecycleError unless active."""
        if self.lifecycle is not Lifecycle.ACTIVE:
            raise LifecycleError(f"enable() in lifecycle state {self.lifecycle.value}; start() first")
        self.set_torque_nm(np.zeros(self.n_axes))
        self.request_state(target)
        deadline = waiter.now() + timeout_s
        while not all(s is target for s in self.state):
            if waiter.now() >= deadline:
                states = ", ".join(f"{a.name}: {s.name}" for a, s in zip(self.axes, self.state, strict=True)
                                   if s is not target)
                raise HilgateTimeoutError(f"axes not {target.name} after {timeout_s} s: {states}")
            self.run_cycle(waiter)

    def run_cycle(self, waiter: Waiter) -> None:
        """One cycle through a Waiter (for blocking steps): SYNC, let the nodes answer, collect, RPDOs."""
        now = waiter.now()
        self.send_sync(now)
        waiter.wait(0.0)
        self.collect(waiter.now())
        self.send_rpdos(now)
        waiter.wait(self.period_s)

    def shutdown(self, waiter: Waiter, *, quick_stop_timeout_s: float = 1.0, disable_timeout_s: float = 0.2,
                 standstill_rad_s: float = 0.05, release: bool = False, release_timeout_s: float = 0.2) -> bool:
        """Quick stop (wait until stopped), disable voltage, NMT stop. Safe to call twice, never raises.

        `release` (a clean end: no fault, nothing left to acknowledge): NMT reset communication before the
        NMT stop, waiting up to `release_timeout_s` for the boot-ups. The nodes' communication objects go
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
                                                  lambda: self.servo.stopped(standstill_rad_s))
            report["quick_stop_s"] = waiter.now() - t0
            self.request_state(State402.SWITCH_ON_DISABLED)
            t0 = waiter.now()
            report["disabled"] = self._cycle_until(waiter, disable_timeout_s, self.servo.disabled)
            report["disable_s"] = waiter.now() - t0
            report["states"] = [st.name for st in self.state]
            report["max_speed_rad_s"] = float(np.nanmax(np.abs(self.velocity_rad_s))) if self.n_axes else 0.0
            clean &= report["stopped"] and report["disabled"]
        try:
            if self.lifecycle is not Lifecycle.UNCONFIGURED:
                if release:
                    self.rx.booted = set()
                    self.rx.expect_boot = True
                    self._send_nmt(NmtCommand.RESET_COMMUNICATION)
                    try:
                        self._wait_for(waiter, waiter.now() + release_timeout_s,
                                       lambda: len(self.rx.booted) == self.n_nodes)
                    except HilgateTimeoutError:  # the NMT stop goes out anyway; the next boot() resets again
                        self.counters["release_boot_missing"] += self.n_nodes - len(self.rx.booted)
                    finally:
                        self.rx.expect_boot = False
                self._send_nmt(NmtCommand.STOP_REMOTE_NODE)
                waiter.wait(0.0)  # let the nodes take it
        except TransportError:
            clean = False
        self.lifecycle = Lifecycle.SHUT_DOWN
        self.rx.active = False
        return clean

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
        if self.rx.drain(now_s):
            self._image_dirty = True

    # =================================================================================================
    # hot path (never raises)
    # =================================================================================================
    def send_sync(self, now_s: float) -> bool:
        """SYNC on every bus, then the master's heartbeat when due, one batch per bus (a failed batch counts its
        frames in `send_errors`). False if not active or a send failed."""
        if self.lifecycle is not Lifecycle.ACTIVE:
            return False
        beat = bool(self.master_heartbeat_ms) and now_s >= self._master_hb_next_s
        per_bus = 2 if beat else 1
        counters = self.counters
        ok = True
        sent = 0
        sync, hb_data, hb_cob = self._sync_data, self._master_hb_data, self._master_hb_cob
        for send_many in self._sync_batches:
            frames = [Frame(SYNC_COB_ID, bytearray(sync))]
            if beat:
                frames.append(Frame(hb_cob, bytearray(hb_data)))
            try:
                send_many(frames)
                sent += 1
            except (can.CanError, OSError):
                counters["send_errors"] += per_bus
                ok = False
        counters["sync_tx"] += sent
        counters["frames_tx"] += per_bus * sent
        if beat:
            counters["heartbeat_tx"] += sent
            period = self.master_heartbeat_ms * 1e-3
            nxt = self._master_hb_next_s + period
            self._master_hb_next_s = nxt if nxt > now_s else now_s + period
        return ok

    def collect(self, now_s: float) -> None:
        """Drain every bus: TPDOs into the image and the profiles' outputs, EMCY / heartbeat / boot-up into
        events, unknown COB-IDs counted as `unexpected`, wrong lengths as `malformed`. Never raises."""
        if self._grace_pending:
            self._grace_pending = False
            self.rx.start_grace(now_s)
        self.ages.begin()
        if self.rx.drain(now_s):
            self._image_dirty = True
        self.tpdo_all_fresh = self.ages.end()
        if self._image_dirty:  # the outputs change only when a TPDO was stored (or on the first call)
            self._image_dirty = False
            self.servo.update(now_s)
            if self.encoders.n:
                self.encoders.update()
        hb = self.heartbeats
        if hb.due(now_s):  # (the usual cycle: no deadline passed, nothing to arm)
            for i in hb.check(now_s):
                node = self.nodes[i]
                self.counters["heartbeat_timeouts"] += 1
                self._event(HeartbeatTimeoutEvent(now_s, node.node_id, node.name, hb.last_s[i], hb.timeout_s[i]))

    def _event(self, event: MasterEvent) -> None:
        if len(self.events) >= self.max_events:
            self.counters["events_dropped"] += 1
            return
        self.events.append(event)

    def drain_events(self) -> list[MasterEvent]:
        """The events since the last call, oldest first."""
        events, self.events = self.events, []
        return events

    # -- the servo profile's hot-path entry points ------------------------------------------------------
    def set_torque_nm(self, torques: Any) -> bool:
        """Target torques (N.m per axis) for the next `send_rpdos` (ServoAxes.set_torque_nm)."""
        return self.servo.set_torque_nm(torques)

    def request_state(self, target: State402, axes: Sequence[int] | None = None) -> bool:
        """Ask the axes for a CiA-402 state (ServoAxes.request_state)."""
        return self.servo.request_state(target, axes)

    def all_in_state(self, target: State402) -> bool:
        return all(s is target for s in self.state)

    @property
    def latched(self) -> list[bool]:
        return self.servo.latched

    def send_rpdos(self, now_s: float) -> bool:
        """Every RPDO (controlword + target torque of each axis). False if not active or a send failed."""
        if self.lifecycle is not Lifecycle.ACTIVE:
            return False
        ok, sent = self.servo.send_rpdos()
        counters = self.counters
        counters["rpdo_tx"] += sent
        counters["frames_tx"] += sent
        return ok
