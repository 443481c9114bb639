"""Transport layer: opening python-can buses, and a fast in-process python-can bus. Knows frames, not CANopen.

Upper layers send `can.Message`s and read `(can_id, data, timestamp)` through `drain()`. Nothing here
parses payloads, reads the wall clock for control decisions, or logs inside the send/receive path.

`LoopbackBus` is a python-can `BusABC` for one process: every endpoint opened on the same channel name
receives what the others send (not its own frames, as on a real CAN bus without receive-own-messages).
It exists because python-can's `virtual` interface costs too much per frame for a 2 kHz, nine-axis
lockstep run (see tests/bench/bench_transport.py, which measures both in one run).

Hot-path helpers (measured with tests/bench/bench_pdo.py): `Frame`, a `can.Message` whose constructor
only sets the slots (no keyword parsing, no checks, no copy); `LoopbackBus.send_many` (a batch of
frames: one set of checks, one `deque.extend` per receiving endpoint); `LoopbackBus.receive_all` (every
waiting message as one list) and `LoopbackBus.rx_queue` (for a consumer that pops them itself). A
receiver gets the very object that was sent (every endpoint the same one), so a sender must not reuse or
modify a message after sending it: a frame-log endpoint may hold it until its next drain.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import can

from hilgate.errors import TransportError

Clock = Callable[[], float]


@dataclass
class _Hub:
    """All endpoints of one in-process channel, and the optional frame tap used by fault injection."""

    channel: str
    endpoints: list[LoopbackBus] = field(default_factory=list)
    clock: Clock | None = None
    # A tap sees every frame before delivery and returns the frames to deliver instead (possibly none,
    # possibly several): the fault injector's hook. None means deliver as sent.
    tap: Callable[[LoopbackBus, can.Message], list[can.Message]] | None = None
    frames_sent: int = 0
    version: int = 0  # bumped whenever `endpoints` changes (senders cache their receivers' queues)
    waiting: int = 0  # receivers blocked in recv(timeout > 0): only then does a send notify


_HUBS: dict[str, _Hub] = {}
_HUBS_LOCK = threading.Lock()


def loopback_hub(channel: str) -> _Hub:
    """The hub of an in-process channel (created on first use)."""
    with _HUBS_LOCK:
        hub = _HUBS.get(channel)
        if hub is None:
            hub = _HUBS[channel] = _Hub(channel)
        return hub


class LoopbackBus(can.BusABC):
    """In-process CAN bus endpoint. Thread-safe for one sender and one receiver per endpoint.

    Inputs: `send(msg)` / `send_many(msgs)` from this endpoint's owner. Outputs: `recv(timeout)`
    returns frames other endpoints of the channel sent, oldest first (`receive_all()`: all of them at
    once). Timestamps are those of the hub clock (simulated time in lockstep runs) when one is set with
    `set_clock`, else whatever the sender put in the message.
    """

    def __init__(self, channel: str = "loopback0", *, fd: bool = True, **kwargs: Any) -> None:
        self._queue: deque[can.Message] = deque()
        self._cond = threading.Condition()
        self._hub = loopback_hub(str(channel))
        self._fd = fd
        self._peers_version = -1  # hub.version the two tuples below were built for
        self._peer_appends: tuple[Callable[[can.Message], None], ...] = ()
        self._peer_extends: tuple[Callable[[Iterable[can.Message]], None], ...] = ()
        self.channel_info = f"hilgate loopback '{channel}'"
        self.error: TransportError | None = None  # set by fault injection: next send raises it
        super().__init__(channel=channel, **kwargs)
        with _HUBS_LOCK:
            self._hub.endpoints.append(self)
            self._hub.version += 1

    # -- python-can API -------------------------------------------------------------------------------
    @property
    def protocol(self) -> can.CanProtocol:
        return can.CanProtocol.CAN_FD if self._fd else can.CanProtocol.CAN_20

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._is_shutdown:
            raise can.CanOperationError("send on a bus that was shut down")
        if self.error is not None:
            raise can.CanOperationError(str(self.error))
        hub = self._hub
        clock = hub.clock
        if clock is not None:
            msg.timestamp = clock()
        hub.frames_sent += 1
        if hub.tap is not None:
            self._deliver(hub.tap(self, msg))
            return
        if self._peers_version != hub.version:
            self._refresh_peers()
        for append in self._peer_appends:
            append(msg)
        if hub.waiting:
            self._wake_peers()

    def send_many(self, msgs: Sequence[can.Message]) -> None:
        """Send `msgs` in order, as consecutive `send` calls would (same checks, same delivery, the tap
        sees each), but with one check and one hub-clock reading for the whole batch: every frame of
        the batch gets the same timestamp. Raises like `send`, before any frame is delivered."""
        if self._is_shutdown:
            raise can.CanOperationError("send on a bus that was shut down")
        if self.error is not None:
            raise can.CanOperationError(str(self.error))
        hub = self._hub
        clock = hub.clock
        if clock is not None:
            now = clock()
            for msg in msgs:
                msg.timestamp = now
        hub.frames_sent += len(msgs)
        tap = hub.tap
        if tap is not None:
            delivered: list[can.Message] = []
            for msg in msgs:
                delivered.extend(tap(self, msg))
            self._deliver(delivered)
            return
        if self._peers_version != hub.version:
            self._refresh_peers()
        for extend in self._peer_extends:
            extend(msgs)
        if hub.waiting:
            self._wake_peers()

    def _refresh_peers(self) -> None:
        with _HUBS_LOCK:
            others = [other for other in self._hub.endpoints if other is not self]
            self._peer_appends = tuple(other._queue.append for other in others)
            self._peer_extends = tuple(other._queue.extend for other in others)
            self._peers_version = self._hub.version

    def _deliver(self, frames: list[can.Message]) -> None:
        """Deliver `frames` (what the tap returned) to every other endpoint."""
        if self._peers_version != self._hub.version:
            self._refresh_peers()
        for extend in self._peer_extends:
            extend(frames)
        if self._hub.waiting:
            self._wake_peers()

    def _wake_peers(self) -> None:
        for other in tuple(self._hub.endpoints):
            if other is not self and other._blocking_waiters:
                with other._cond:
                    other._cond.notify()

    _blocking_waiters = 0

    def recv(self, timeout: float | None = None) -> can.Message | None:
        q = self._queue
        if q:
            return q.popleft()
        if timeout == 0.0:
            return None
        hub = self._hub
        with self._cond:
            with _HUBS_LOCK:
                self._blocking_waiters += 1
                hub.waiting += 1
            try:
                self._cond.wait_for(lambda: bool(q) or self._is_shutdown, timeout)
            finally:
                with _HUBS_LOCK:
                    self._blocking_waiters -= 1
                    hub.waiting -= 1
        return q.popleft() if q else None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.recv(timeout), True  # pragma: no cover - recv is overridden

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        with _HUBS_LOCK:
            if self in self._hub.endpoints:
                self._hub.endpoints.remove(self)
                self._hub.version += 1
            if not self._hub.endpoints:
                _HUBS.pop(self._hub.channel, None)
        with self._cond:
            self._cond.notify_all()

    # -- extras ---------------------------------------------------------------------------------------
    def set_clock(self, clock: Clock | None) -> None:
        """Stamp every frame sent on this channel with `clock()` (e.g. the simulated time)."""
        self._hub.clock = clock

    @property
    def pending(self) -> int:
        """Frames waiting to be received by this endpoint."""
        return len(self._queue)

    def drain_messages(self) -> Iterator[can.Message]:
        q = self._queue
        while q:
            yield q.popleft()

    @property
    def rx_queue(self) -> deque[can.Message]:
        """The queue of received messages, oldest first, for a hot-path consumer that pops them itself
        (`while q: msg = q.popleft()`). Only pop from the left; never append or clear."""
        return self._queue

    def receive_all(self) -> list[can.Message]:
        """Every message waiting now, oldest first, as one list (non-blocking; [] when none). Frames
        sent by another thread meanwhile stay queued for the next call."""
        q = self._queue
        n = len(q)
        if not n:
            return []
        pop = q.popleft
        return [pop() for _ in range(n)]


def drain(bus: can.BusABC) -> Iterator[tuple[int, bytes, float]]:
    """Every frame already received by `bus`, as (can_id, data, timestamp), without blocking.

    Error frames and remote frames are skipped by the caller's choice: they are yielded with
    can_id | 0x4000_0000 (error) or | 0x8000_0000 (remote) set so that a dispatcher counts them as
    unexpected instead of mistaking them for data frames.
    """
    if isinstance(bus, LoopbackBus):
        q = bus._queue  # popped one at a time, as the caller iterates (what _frame does, inlined)
        pop = q.popleft
        while q:
            msg = pop()
            can_id = msg.arbitration_id
            if msg.is_error_frame:
                can_id |= 0x4000_0000
            elif msg.is_remote_frame:
                can_id |= 0x8000_0000
            elif msg.is_extended_id:
                can_id |= 0x2000_0000
            yield can_id, bytes(msg.data), msg.timestamp
        return
    while True:
        got = bus.recv(0.0)
        if got is None:
            return
        yield _frame(got)


def _frame(msg: can.Message) -> tuple[int, bytes, float]:
    can_id = msg.arbitration_id
    if msg.is_error_frame:
        can_id |= 0x4000_0000
    elif msg.is_remote_frame:
        can_id |= 0x8000_0000
    elif msg.is_extended_id:
        can_id |= 0x2000_0000
    return can_id, bytes(msg.data), msg.timestamp


class Frame(can.Message):
    """A standard-id data frame: a `can.Message` whose constructor only sets its slots (no keyword
    parsing, no checks, no copy). `data` must be a bytearray that the frame may keep. The attributes are
    those `can.Message(arbitration_id=can_id, data=data, is_extended_id=False, is_fd=is_fd,
    bitrate_switch=bitrate_switch)` would have."""

    __slots__ = ()

    def __init__(
        self, can_id: int, data: bytearray, is_fd: bool = False, bitrate_switch: bool = False
    ) -> None:
        self.timestamp = 0.0
        self.arbitration_id = can_id
        self.is_extended_id = False
        self.is_remote_frame = False
        self.is_error_frame = False
        self.channel = None
        self.is_fd = is_fd
        self.is_rx = True
        self.bitrate_switch = bitrate_switch
        self.error_state_indicator = False
        self.data = data
        self.dlc = len(data)


def make_message(
    can_id: int, data: bytes | bytearray, *, fd: bool = False, bitrate_switch: bool = False
) -> can.Message:
    """A standard-id data frame; CAN FD when `fd` (a frame longer than 8 bytes must be FD)."""
    is_fd = fd or len(data) > 8
    return Frame(
        can_id, data if isinstance(data, bytearray) else bytearray(data), is_fd, bitrate_switch and is_fd
    )


def open_bus(interface: str, channel: str, *, fd: bool, bitrate: int, data_bitrate: int) -> can.BusABC:
    """Open a python-can bus. `interface` is a python-can interface name, 'loopback' (in-process) or 'unix'
    (between processes of one host, hilgate.unixcan).

    Raises TransportError naming the interface and channel when it cannot be opened.
    """
    try:
        if interface == "loopback":
            return LoopbackBus(channel, fd=fd)
        if interface == "unix":
            from hilgate.unixcan import UnixBus

            return UnixBus(channel, fd=fd)
        if interface == "socketcan":
            return can.Bus(interface="socketcan", channel=channel, fd=fd)
        kwargs: dict[str, Any] = {"fd": fd}
        if interface != "virtual":
            kwargs.update(bitrate=bitrate, data_bitrate=data_bitrate)
        return can.Bus(interface=interface, channel=channel, **kwargs)
    except (can.CanError, OSError, ValueError, ImportError) as err:
        raise TransportError(f"cannot open CAN bus interface={interface!r} channel={channel!r}: {err}") from err
