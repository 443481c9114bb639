"""Drive side, the emulator: drains buses, dispatches frames by COB-ID to the nodes, ticks them in lockstep.

It owns the routes from COB-IDs to the nodes' handlers, the cycle count (a cycle completes when every bus
with nodes has had its SYNC; the plant advances there) and the batching of the frames a SYNC makes; it reads
no clock (`poll(now_s)` gets the time), never raises out of `poll` (bad frames and failing handlers are
counted) and knows nothing of the gateway. It is the hot path of a lockstep simulation (nine drives polled
twice per 0.5 ms cycle), so the per-frame and per-node work is kept to a few attribute accesses: frames are
popped from the in-process bus's own queue and handed over without a copy, routes are built once per COB-ID
change, a node is ticked only when its `tick_due_s` or SYNC deadline has come (and no node is looked at
before the earliest of them), and the frames the nodes of a bus send while they handle a SYNC go out in one
`send_many` call; on such a bus of `EmulatedDrive`s with bench axes the SYNC is one step of a
`drives.bank.SyncBank` (one built with each route table), which takes the per-node path for any drive not in the
plain cyclic configuration. Call the nodes only from the polling thread: while a node handles a SYNC its `send` points
at the batch, and a frame another thread sent through it then would join the batch or, sent just as the batch
goes out, be lost.
"""

from __future__ import annotations

import functools
import math
from collections import deque
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any, Protocol

import can

from drives import bank
from drives.protocol import COB_HEARTBEAT_BASE, COB_TIME, FrameData, Handler
from drives.schedule import TickSchedule
from drives.slave import SlaveNode
from hilgate.canframe import BatchBus
from hilgate.errors import ConfigError


@dataclass(slots=True)
class EmulatorCounters:
    """Frames seen by the emulator itself (drives keep their own `DriveCounters`)."""

    frames_rx: int = 0
    syncs: int = 0  # SYNC frames dispatched (all buses)
    cycles: int = 0  # on_cycle calls
    free_run_cycles: int = 0  # cycles completed without SYNC (free_run_period_s)
    free_run_covered: int = 0  # SYNC sets that came late, within the period a free-run step had covered
    unexpected: int = 0  # frames on a COB-ID no drive of that bus consumes
    ignored: int = 0  # heartbeats / TIME stamps that no drive consumes
    malformed: int = 0  # SYNC of a length no node of its bus takes (0x1019: no data, or the counter)
    receive_errors: int = 0  # the bus raised while receiving
    handler_errors: int = 0  # a drive raised while handling a frame or tick (a bug: counted, never raised)

    def as_dict(self) -> dict[str, int]:
        return asdict(self)




class Node(Protocol):
    """What the emulator uses of a node on its buses: a `SlaveNode` (a drive, an encoder), or another emulated
    slave with the same attributes. `handlers()` maps COB-IDs to handler(data, now_s) and is replaced (never
    mutated) when they change, with `on_routes_changed()` called then; `tick(now_s)` has nothing to do before
    `tick_due_s` (a `SlaveNode`: nor before its `sync.deadline_s`) but note the time in `now_s` (which the
    emulator then does itself); frames go out through `send` (looked up at each send); `counters` has
    `send_errors` and `as_dict()`."""

    node_id: int
    tick_due_s: float
    now_s: float
    send: Callable[[can.Message], None]
    on_routes_changed: Callable[[], None] | None

    @property
    def powered(self) -> bool: ...

    @property
    def sync_cob_id(self) -> int: ...

    @property
    def counters(self) -> Any: ...

    def handlers(self) -> Mapping[int, Handler]: ...

    def power_on(self, now_s: float) -> None: ...

    def tick(self, now_s: float) -> None: ...


# COB-ID -> (handler, its node) for a frame one node consumes, or (fan-out, None) for a SYNC or a frame
# several nodes consume (the fan-out counts SYNCs, calls every node's handler and counts their failures)
Route = tuple[Handler, Node | None]


class _PolledQueue:
    """The received frames of a python-can bus seen as a queue: true while `recv(0.0)` has a frame, which
    `popleft()` then returns (frames are taken one at a time, as the caller dispatches them)."""

    __slots__ = ("_recv", "_next")

    def __init__(self, bus: can.BusABC) -> None:
        self._recv = bus.recv
        self._next: can.Message | None = None

    def __bool__(self) -> bool:
        if self._next is None:
            self._next = self._recv(0.0)
        return self._next is not None

    def popleft(self) -> can.Message:
        msg = self._next
        self._next = None
        assert msg is not None  # only called after a true __bool__
        return msg


class _Lane:
    """One bus and the nodes on it."""

    __slots__ = ("name", "bus", "drives", "routes", "fd_routes", "classic", "sync_ids", "sync_seen", "queue",
                 "send_many")

    def __init__(self, name: str, bus: can.BusABC, drives: list[Node]) -> None:
        self.name = name
        self.bus = bus
        self.drives = drives
        self.routes: dict[int, Route] = {}
        # CAN FD frames: a classic CAN controller cannot receive them (nor ack them): the classic nodes of the
        # bus (`fd` False) each count and ignore one, the others get it through `fd_routes` (`routes` when
        # every node takes FD frames: `classic` is then empty and no frame's FD flag is looked at)
        self.classic: tuple[Node, ...] = tuple(d for d in drives if not getattr(d, "fd", True))
        self.fd_routes: dict[int, Route] = {}
        self.sync_ids: frozenset[int] = frozenset()
        self.sync_seen = 0
        # the received frames: a bus's own deque where it has one (popped here: the in-process LoopbackBus; a
        # read-ahead bus such as hilgate.service.BufferedBus, whose owner pulls the sockets into it, so that the
        # emulator handles exactly the frames its owner has seen and counted, never one that arrived since),
        # else recv(0.0) one at a time
        rx_queue = bus.rx_queue if isinstance(bus, BatchBus) else None
        self.queue: deque[can.Message] | _PolledQueue = rx_queue if rx_queue is not None else _PolledQueue(bus)
        # one call for the frames of all the drives of this bus that answer a SYNC, where a failed batch
        # delivered nothing (so its frames can go again one by one); None: one send each
        self.send_many: Callable[[list[can.Message]], None] | None = (
            bus.send_many if isinstance(bus, BatchBus) and bus.atomic_send_many else None)


def send_batch(send_many: Callable[[list[can.Message]], None], send: Callable[[can.Message], None],
               batch: list[can.Message], marks: Iterable[tuple[Node, int]],
               failed: Callable[[Node, Exception, str], None]) -> None:
    """One call for the batch; if it fails, each frame on its own, counted as the drive that sent it counts a
    failed send (CAN, OS and value errors; anything else is a handler error, reported through `failed`)."""
    try:
        send_many(batch)
        return
    except Exception:
        pass
    start = 0
    for d, end in marks:
        for msg in batch[start:end]:
            try:
                send(msg)
            except (can.CanError, OSError, ValueError):
                d.counters.send_errors += 1
            except Exception as err:
                failed(d, err, "send")
        start = end


class DriveEmulator:
    """Emulated drives on one or more buses, stepped by `poll(now_s)`.

    Inputs: `buses` by name, `drives` by bus name (each drive's `send` must send on that bus; any `Node`,
    e.g. an emulated encoder, may be among them), `on_cycle` called once per cycle after every bus with
    drives has had its SYNC of that cycle (the plant advances there). `free_run_period_s`: when set, a cycle
    also completes when no SYNC came for that long (so that the plant keeps moving while the gateway is
    silent, e.g. in a SYNC-loss test), and a SYNC set that comes late, within the period such a step
    covered, completes no second one: the plant steps once per period of drive time; None = SYNC only.
    Outputs: frames sent by the drives, `counters`, `drive_counters()`.
    `poll` runs inside the cycle and never raises.
    """

    def __init__(
        self,
        buses: Mapping[str, can.BusABC],
        drives: Mapping[str, Sequence[Node]],
        on_cycle: Callable[[], None] | None = None,
        *,
        free_run_period_s: float | None = None,
    ) -> None:
        unknown = sorted(set(drives) - set(buses))
        if unknown:
            names = ", ".join(buses)
            raise ConfigError(f"drives given for bus '{unknown[0]}' which is not in buses ({names})")
        seen: dict[tuple[str, int], Node] = {}
        for name, lst in drives.items():
            for d in lst:
                if (name, d.node_id) in seen:
                    raise ConfigError(f"bus '{name}': two drives with node id {d.node_id}")
                seen[(name, d.node_id)] = d
        if free_run_period_s is not None and not free_run_period_s > 0.0:
            raise ConfigError(f"free_run_period_s (={free_run_period_s}) must be > 0")
        self._lanes = [_Lane(name, buses[name], list(drives.get(name, []))) for name in buses]
        self._sync_lanes = [lane for lane in self._lanes if lane.drives]
        self._drives: list[Node] = [d for lane in self._lanes for d in lane.drives]
        self._unpowered = list(self._drives)  # drives not powered on yet (power-on happens once)
        self._syncs_seen = 0  # SYNC frames dispatched so far (all buses; counted by the fan-outs)
        self.on_cycle = on_cycle
        self.free_run_period_s = free_run_period_s
        self.counters = EmulatorCounters()
        self.last_error: str = ""
        self._dirty = True
        # with free run: periods of drive time counted from the first SYNC set, and how many the plant stepped
        self._grid_start_s = -math.inf
        self._periods_stepped = 0
        # SlaveNodes share one TickSchedule (they lower its due_s when theirs comes earlier: the emulator
        # looks at none of them before); when other nodes are among them, every node is looked at each poll
        self._schedule = TickSchedule()
        self._scheduled: list[SlaveNode] = [d for d in self._drives if isinstance(d, SlaveNode)]
        self._polled: list[Node] = [d for d in self._drives if not isinstance(d, SlaveNode)]
        # (node, it has a SYNC deadline besides tick_due_s) for every node, when some are polled
        self._every_node: list[tuple[Any, bool]] = [(d, isinstance(d, SlaveNode)) for d in self._drives]
        for d in self._drives:
            d.on_routes_changed = self._mark_dirty
        for drive in self._scheduled:
            drive.schedule = self._schedule

    @property
    def drives(self) -> list[Any]:
        """Every node (SlaveNodes, and any other `Node` given), in bus order."""
        return list(self._drives)

    def drives_on(self, bus_name: str) -> list[Any]:
        for lane in self._lanes:
            if lane.name == bus_name:
                return list(lane.drives)
        raise KeyError(bus_name)

    def _mark_dirty(self) -> None:
        self._dirty = True

    def _rebuild(self) -> None:
        self._dirty = False
        for lane in self._lanes:
            syncs = frozenset(d.sync_cob_id for d in lane.drives)
            lane.routes = self._routes(lane, lane.drives, syncs)
            lane.fd_routes = (
                self._routes(lane, [d for d in lane.drives if d not in lane.classic], syncs) if lane.classic
                else lane.routes)
            lane.sync_ids = syncs

    def _routes(self, lane: _Lane, nodes: Sequence[Node], syncs: frozenset[int]) -> dict[int, Route]:
        """COB-ID -> route for frames these nodes of the lane receive."""
        by_cob: dict[int, list[tuple[Handler, Node]]] = {}
        for d in nodes:
            for cob_id, handler in d.handlers().items():
                by_cob.setdefault(cob_id, []).append((handler, d))
        routes: dict[int, Route] = {}
        for cob_id, targets in by_cob.items():
            if cob_id in syncs:
                routes[cob_id] = (self._sync_fan_out(lane, cob_id, tuple(targets)), None)
            elif len(targets) == 1:
                routes[cob_id] = targets[0]
            else:
                routes[cob_id] = (self._fan_out(cob_id, tuple(targets)), None)
        return routes

    def _fan_out(self, cob_id: int, targets: tuple[tuple[Handler, Node], ...]) -> Handler:
        """The handler of a frame several drives consume: every drive's handler in turn."""
        what = f"frame 0x{cob_id:03X}"

        def fan_out(data: FrameData, now_s: float) -> None:
            for handler, d in targets:
                try:
                    handler(data, now_s)
                except Exception as err:  # a bug in a drive must not stop the others
                    self._handler_failed(d, err, what)

        return fan_out

    def _sync_fan_out(self, lane: _Lane, cob_id: int, targets: tuple[tuple[Handler, Node], ...]) -> Handler:
        """The handler of a SYNC: counted (one of a length no node takes completes no cycle), then every drive's
        handler in turn.

        When the bus takes a batch (`send_many`) and every target is a `SlaveNode` sending on it, the
        frames the drives send while they handle the SYNC are collected (each drive's `send` points at the
        batch meanwhile) and go out in one call after the last drive, in the order they were sent; a drive
        whose `send` was replaced since is called as it is, after the frames collected before it went out.
        If a batch fails, its frames are sent one by one, so that each drive counts its own send errors."""
        what = f"frame 0x{cob_id:03X}"
        send_many = lane.send_many
        bus_send = lane.bus.send
        # the SYNC lengths the nodes process (0 or 1: CiA-301 0x1019; any other node: both); a SYNC of
        # another length still reaches every node (each signals it), but completes no cycle
        lengths = frozenset(length for _, d in targets
                            for length in ((d.sync.length,) if isinstance(d, SlaveNode) else (0, 1)))

        def wrong_length(data: FrameData, now_s: float) -> bool:
            if len(data) in lengths:
                return False
            self.counters.malformed += 1
            for handler, d in targets:
                try:
                    handler(data, now_s)
                except Exception as err:  # a bug in a drive must not stop the others
                    self._handler_failed(d, err, what)
            return True
        # (handler, drive, the drive's own `send` on this bus) - kept to check it by identity on each SYNC
        plan = tuple((handler, d, d.send) for handler, d in targets)
        batched = send_many is not None and all(
            isinstance(d, SlaveNode) and own == bus_send for _, d, own in plan)
        if batched and bank.bankable(targets):
            assert send_many is not None
            sync_bank = bank.SyncBank(targets)  # type: ignore[arg-type]
            per_node = self._batched(lane, send_many, bus_send, what, wrong_length,
                                     tuple((m[0], m[1], m[2]) for m in sync_bank.plan))
            return sync_bank.handler(per_node, functools.partial(self._starts_cycle, lane, wrong_length),
                                     functools.partial(send_batch, send_many, bus_send, failed=self._handler_failed),
                                     self._handler_failed, what)

        if not batched:
            def fan_out(data: FrameData, now_s: float) -> None:
                if not self._starts_cycle(lane, wrong_length, data, now_s):
                    return
                for handler, d in targets:
                    try:
                        handler(data, now_s)
                    except Exception as err:  # a bug in a drive must not stop the others
                        self._handler_failed(d, err, what)

            return fan_out

        return self._batched(lane, send_many, bus_send, what, wrong_length, plan)

    def _starts_cycle(self, lane: _Lane, wrong_length: Callable[[FrameData, float], bool], data: FrameData,
                      now_s: float) -> bool:
        """A SYNC on the lane: False for one of a length no node takes (its nodes had it, it counts for no
        cycle); else counted, after stepping the set of the lane's last SYNC if it is complete but not yet
        stepped (across processes: a fast gateway's SYNC arrives during the poll that completed the set: the
        plant steps first, so that these drives sample the state after it, as in one process)."""
        if wrong_length(data, now_s):
            return False
        if lane.sync_seen > self.counters.cycles:
            self._complete_cycles(now_s)
        lane.sync_seen += 1
        self._syncs_seen += 1
        return True

    def _batched(self, lane: _Lane, send_many: Callable[[list[can.Message]], None] | None,
                 bus_send: Callable[[can.Message], None], what: str,
                 wrong_length: Callable[[FrameData, float], bool],
                 plan: tuple[tuple[Handler, Node, Callable[[can.Message], None]], ...]) -> Handler:
        """`_sync_fan_out`'s handler for a bus that takes a batch: each drive's handler with its `send`
        pointed at the batch."""
        assert send_many is not None
        starts_cycle = self._starts_cycle

        def fan_out_batched(data: FrameData, now_s: float) -> None:
            if not starts_cycle(lane, wrong_length, data, now_s):
                return
            batch: list[can.Message] = []
            collect = batch.append
            marks: list[tuple[Node, int]] = []  # (drive, len(batch) after it): who sent which frames
            for handler, d, own_send in plan:
                if d.send is own_send:
                    d.send = collect
                    try:
                        handler(data, now_s)
                    except Exception as err:  # a bug in a drive must not stop the others
                        self._handler_failed(d, err, what)
                    finally:
                        d.send = own_send
                    marks.append((d, len(batch)))
                    continue
                if batch:  # a `send` replaced (by a test): what came before goes out first
                    self._send_batch(send_many, bus_send, batch, marks)
                    batch = []
                    collect = batch.append
                    marks = []
                try:
                    handler(data, now_s)
                except Exception as err:
                    self._handler_failed(d, err, what)
            if batch:
                self._send_batch(send_many, bus_send, batch, marks)

        return fan_out_batched

    def _send_batch(self, send_many: Callable[[list[can.Message]], None], send: Callable[[can.Message], None],
                    batch: list[can.Message], marks: list[tuple[Node, int]]) -> None:
        send_batch(send_many, send, batch, marks, self._handler_failed)

    def _handler_failed(self, d: Node, err: Exception, what: str) -> None:
        d.tick_due_s = -math.inf  # its deadlines may be half updated: tick it at the next poll
        self._schedule.poke = True
        self.counters.handler_errors += 1
        self.last_error = f"node {d.node_id} {what}: {err!r}"

    # -- the cycle --------------------------------------------------------------------------------------
    def poll(self, now_s: float) -> int:
        """Drain every bus, dispatch each frame, tick the drives that are due, complete cycles; returns the
        number of SYNCs handled. A drive is ticked only when its `tick_due_s` has come: it would do nothing
        else before but note the time (the shared `TickSchedule` holds it for the SlaveNodes, `now_s` is
        set for any other node)."""
        counters = self.counters
        if self._unpowered:
            for d in self._unpowered:
                if not d.powered:
                    self._safe(d.power_on, now_s)
            self._unpowered = [d for d in self._unpowered if not d.powered]
        syncs_before = self._syncs_seen
        frames = 0
        for lane in self._lanes:
            if self._dirty:
                self._rebuild()
            routes = lane.routes
            classic = lane.classic
            queue = lane.queue
            pop = queue.popleft
            try:
                while queue:
                    msg = pop()
                    # the can_id of `hilgate.transport.drain`: flags for error/remote/extended frames
                    can_id = msg.arbitration_id
                    if msg.is_error_frame:
                        can_id |= 0x4000_0000
                    elif msg.is_remote_frame:
                        can_id |= 0x8000_0000
                    elif msg.is_extended_id:
                        can_id |= 0x2000_0000
                    frames += 1
                    if self._dirty:
                        self._rebuild()
                        routes = lane.routes
                    if classic and msg.is_fd:
                        for d in classic:
                            d.counters.fd_frames_ignored += 1
                        route = lane.fd_routes.get(can_id)
                        if route is None:
                            continue  # none of the others takes it either (the classic nodes counted it)
                    else:
                        route = routes.get(can_id)
                    if route is None:
                        if COB_HEARTBEAT_BASE < can_id <= COB_HEARTBEAT_BASE + 127 or can_id == COB_TIME:
                            counters.ignored += 1
                        else:
                            counters.unexpected += 1
                        continue
                    handler, owner = route
                    try:
                        handler(msg.data, now_s)  # read-only: not copied
                    except Exception as err:  # a bug in a drive must not stop the others
                        if owner is not None:
                            self._handler_failed(owner, err, f"frame 0x{can_id:03X}")
                        else:  # a fan-out catches its drives' errors: a bug of the emulator itself
                            counters.handler_errors += 1
                            self.last_error = f"frame 0x{can_id:03X}: {err!r}"
            except (can.CanError, OSError, ValueError) as err:
                counters.receive_errors += 1
                self.last_error = f"{lane.name}: receive failed: {err!r}"
        counters.frames_rx += frames
        schedule = self._schedule
        schedule.now_s = now_s
        if self._polled:  # other nodes among the drives: every node in turn, in bus order
            schedule.poke = False
            due_s = math.inf
            for d, watches_sync in self._every_node:
                if now_s >= d.tick_due_s or (watches_sync and now_s >= d.sync.deadline_s):
                    try:
                        d.tick(now_s)
                    except Exception as err:
                        self._handler_failed(d, err, "tick")
                else:
                    d.now_s = now_s
                if d.tick_due_s < due_s:
                    due_s = d.tick_due_s
            schedule.due_s = due_s
        elif schedule.poke or now_s >= schedule.due_s:
            schedule.poke = False  # before looking: a drive that comes earlier meanwhile pokes again
            due_s = math.inf
            for drive in self._scheduled:
                sync = drive.sync
                if now_s >= drive.tick_due_s or now_s >= sync.deadline_s:
                    try:
                        drive.tick(now_s)
                    except Exception as err:
                        self._handler_failed(drive, err, "tick")
                if drive.tick_due_s < due_s:
                    due_s = drive.tick_due_s
                if sync.deadline_s < due_s:
                    due_s = sync.deadline_s
            schedule.due_s = due_s
        syncs = self._syncs_seen - syncs_before
        if syncs:
            counters.syncs += syncs
            self._complete_cycles(now_s)
        elif self.free_run_period_s is not None:
            self._complete_cycles(now_s)
        return syncs

    def _complete_cycles(self, now_s: float) -> None:
        lanes = self._sync_lanes
        if not lanes:
            return
        done = lanes[0].sync_seen
        for lane in lanes:
            if lane.sync_seen < done:
                done = lane.sync_seen
        counters = self.counters
        period = self.free_run_period_s
        while done > counters.cycles:
            counters.cycles += 1
            if period is None:
                self._call_on_cycle()
                continue
            if self._grid_start_s == -math.inf:
                self._grid_start_s = now_s  # the first SYNC set: periods of drive time count from it
            number = math.floor((now_s - self._grid_start_s) / period + 1e-6)  # the period this set falls in
            if self._periods_stepped > number:
                # a late SYNC set: free run stepped the plant over its period already (at a poll before it)
                counters.free_run_covered += 1
                continue
            self._free_run(number)  # the periods before it that nothing stepped (no poll in a silence)
            self._periods_stepped = number + 1
            self._call_on_cycle()
        if period is not None and self._grid_start_s != -math.inf:  # (free run starts after a first SYNC set)
            self._free_run(math.floor((now_s - self._grid_start_s) / period + 1e-6) + 1)

    def _free_run(self, periods: int) -> None:
        """The plant steps for every period of drive time up to `periods` (counted from the first SYNC set) that
        no SYNC set stepped: the gateway is silent, or its SYNC is late (that SYNC set then steps no more)."""
        counters = self.counters
        while self._periods_stepped < periods:
            self._periods_stepped += 1
            counters.free_run_cycles += 1
            self._call_on_cycle()

    def _call_on_cycle(self) -> None:
        if self.on_cycle is None:
            return
        try:
            self.on_cycle()
        except Exception as err:
            self.counters.handler_errors += 1
            self.last_error = f"on_cycle: {err!r}"

    def _safe(self, fn: Callable[[float], None], now_s: float) -> None:
        try:
            fn(now_s)
        except Exception as err:
            self.counters.handler_errors += 1
            self.last_error = f"{fn!r}: {err!r}"

    # -- reporting --------------------------------------------------------------------------------------
    def drive_counters(self) -> dict[int, dict[str, int]]:
        """Counters of every drive, by node id (bus names are not part of the key: ids are unique per bus)."""
        return {d.node_id: d.counters.as_dict() for d in self._drives}

    def total_counters(self) -> dict[str, Any]:
        """Emulator counters plus the sum of every drive's counters (prefixed 'drives_')."""
        out: dict[str, Any] = self.counters.as_dict()
        for d in self._drives:
            for k, v in d.counters.as_dict().items():
                out[f"drives_{k}"] = out.get(f"drives_{k}", 0) + v
        return out
