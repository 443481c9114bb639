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

import select
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import can

from hilgate.canframe import BatchBus, Frame, batch_io, drain, frame_id, make_message, pop_all
from hilgate.errors import TransportError
from hilgate.unixcan import UnixBus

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


class LoopbackBus(BatchBus):
    """In-process CAN bus endpoint. Thread-safe for one sender and one receiver per endpoint.

    Inputs: `send(msg)` / `send_many(msgs)` from this endpoint's owner. Outputs: `recv(timeout)`
    returns frames other endpoints of the channel sent, oldest first (`receive_all()`: all of them at
    once). Timestamps are those of the hub clock (simulated time in lockstep runs) when one is set with
    `set_clock`, else whatever the sender put in the message.
    """

    atomic_send_many = True  # send_many checks once and raises before delivering any frame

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
        return pop_all(self._queue)


class LoopbackListener(LoopbackBus):
    """A listen-only in-process endpoint whose frames are kept in a list and taken all at once (`take_all`: two
    C calls, whatever the number of frames), for a consumer that reads every frame in bulk (the frame log).
    It sends nothing (`send` raises); `recv` never waits (the oldest frame or None); `receive_all` is
    `take_all`; there is no `rx_queue`. Senders deliver to it as to any endpoint (`list.append`/`extend`)."""

    def __init__(self, channel: str = "loopback0", *, fd: bool = True, **kwargs: Any) -> None:
        super().__init__(channel, fd=fd, **kwargs)
        with _HUBS_LOCK:  # before any sender caches this endpoint's queue methods: they are the list's
            self._queue = []  # type: ignore[assignment]
            self._hub.version += 1

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise can.CanOperationError(f"{self.channel_info}: a listener endpoint does not send")

    def send_many(self, msgs: Sequence[can.Message]) -> None:
        raise can.CanOperationError(f"{self.channel_info}: a listener endpoint does not send")

    def recv(self, timeout: float | None = None) -> can.Message | None:
        q: list[can.Message] = self._queue  # type: ignore[assignment]
        return q.pop(0) if q else None

    def take_all(self) -> list[can.Message]:
        """Every frame received and not taken yet, oldest first ([] when none); frames sent by another thread
        meanwhile stay for the next call."""
        q: list[can.Message] = self._queue  # type: ignore[assignment]
        msgs = q[:]
        del q[:len(msgs)]
        return msgs

    @property
    def received(self) -> list[can.Message]:
        """The list of frames received and not taken, oldest first, to look at (take them with `take_all`); never
        change it."""
        return self._queue  # type: ignore[return-value]

    def receive_all(self) -> list[can.Message]:
        return self.take_all()

    @property
    def rx_queue(self) -> Any:  # a list, not a deque: no consumer may pop it from the left
        return None

    def drain_messages(self) -> Iterator[can.Message]:
        yield from self.take_all()


class BufferedBus(BatchBus):
    """A python-can bus around another one: reads ahead into a deque and tracks which of a set of ids
    arrived since the last marker frame it sent (on a CANopen bus: which TPDOs since the last SYNC; the
    caller names both, this class knows ids, not payloads).

    Inputs: `send(msg)` / `send_many(msgs)` (passed through; a frame with `marker_id` restarts the set of
    `watched_ids` still expected and sets `marker_pending`; before it goes out, everything the inner bus
    holds is read into the buffer: a receive queue left full by a stretch without reads - a vcan socket's
    buffer, a unix socket's datagram queue - would lose the answers to the marker), `pull()` (read
    everything the inner bus has now, without blocking). Outputs: `recv()` / `receive_all()` (buffered
    frames first, oldest first), `complete` (every watched id arrived since the last marker sent),
    `marker_pending` (a marker went out that no wait has consumed yet), counters `frames_read`,
    `markers_read` (markers received: the far side counts the SYNCs it got) and `receive_errors`.
    """

    def __init__(self, inner: can.BusABC, *, marker_id: int, watched_ids: Iterable[int] = (),
                 name: str = "") -> None:
        self.inner = inner
        self._inner_io = batch_io(inner)
        self.name = name
        self.channel_info = f"buffered {inner.channel_info}"
        self._queue: deque[can.Message] = deque()
        self._watched = frozenset(watched_ids)
        self._missing: set[int] = set()
        self._marker_id = marker_id
        self.marker_pending = False
        self.frames_read = 0
        self.markers_read = 0
        self.receive_errors = 0
        self.last_error = ""
        super().__init__(channel=getattr(inner, "channel", name) or name)
        self._can_protocol = inner.protocol

    # -- python-can API -------------------------------------------------------------------------------
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._is_marker(msg):
            self.pull()
        self.inner.send(msg, timeout)
        self._sent(msg)

    def send_many(self, msgs: Sequence[can.Message]) -> None:
        if any(self._is_marker(msg) for msg in msgs):
            self.pull()
        self._inner_io.send_many(msgs)
        for msg in msgs:
            self._sent(msg)

    def _is_marker(self, msg: can.Message) -> bool:
        return msg.arbitration_id == self._marker_id and not msg.is_extended_id and not msg.is_remote_frame

    def _sent(self, msg: can.Message) -> None:
        if self._is_marker(msg):
            self._missing = set(self._watched)
            self.marker_pending = True

    def recv(self, timeout: float | None = None) -> can.Message | None:
        q = self._queue
        if q:
            return q.popleft()
        try:
            msg = self.inner.recv(timeout)
        except (can.CanError, OSError) as err:
            self.receive_errors += 1
            self.last_error = str(err)
            raise
        if msg is not None:
            self._count(msg)
        return msg

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.recv(timeout), True  # pragma: no cover - recv is overridden

    def fileno(self) -> int:
        return self.inner.fileno()

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        self.inner.shutdown()

    # -- read-ahead ------------------------------------------------------------------------------------
    def pull(self) -> int:
        """Move every frame the inner bus holds now into the buffer (non-blocking); returns how many."""
        try:
            msgs = self._inner_io.receive_all()
        except (can.CanError, OSError) as err:
            self.receive_errors += 1
            self.last_error = str(err)
            return 0
        for msg in msgs:
            self._count(msg)
        self._queue.extend(msgs)
        return len(msgs)

    def _count(self, msg: can.Message) -> None:
        self.frames_read += 1
        can_id = msg.arbitration_id
        if can_id == self._marker_id:
            self.markers_read += 1
        elif self._missing and can_id in self._missing:
            self._missing.discard(can_id)

    @property
    def complete(self) -> bool:
        """Every watched id arrived since the last marker sent (True when nothing is watched)."""
        return not self._missing

    @property
    def missing_ids(self) -> frozenset[int]:
        return frozenset(self._missing)

    @property
    def pending(self) -> int:
        return len(self._queue)

    def receive_all(self) -> list[can.Message]:
        """`pull()`, then every buffered frame, oldest first."""
        self.pull()
        return self.receive_buffered()

    @property
    def rx_queue(self) -> deque[can.Message]:
        """The frames pulled and not yet read, oldest first (only popleft; never append or clear): what the
        drive emulator of `hilgate drives` reads, so that it handles exactly the frames its service pulled."""
        return self._queue

    def receive_buffered(self) -> list[can.Message]:
        """Every frame already buffered (by an earlier `pull()`), oldest first; reads nothing new."""
        return pop_all(self._queue)



def wait_readable(buses: Iterable[BufferedBus], timeout_s: float) -> int:
    """Block until a frame is readable on any bus or `timeout_s` passed, then pull the readable buses (every
    bus without a file descriptor); returns the frames pulled.

    Uses select() on the buses' file descriptors; buses without one (in-process) are polled in short
    sleeps. Returns 0 on timeout.
    """
    buses = list(buses)
    fds: list[int] = []
    for b in buses:
        try:
            fds.append(b.fileno())
        except (NotImplementedError, OSError, AttributeError):
            fds = []
            break
    if fds:  # select first: frames already waiting make it return at once; only readable buses are read
        try:
            readable, _, _ = select.select(fds, [], [], max(timeout_s, 0.0))
        except (OSError, ValueError):
            readable = []
        if not readable:
            return 0
        return sum(b.pull() for b, fd in zip(buses, fds, strict=True) if fd in readable)
    n = sum(b.pull() for b in buses)
    if n or timeout_s <= 0.0:
        return n
    deadline = time.monotonic() + timeout_s
    while True:
        time.sleep(min(200e-6, timeout_s))
        n = sum(b.pull() for b in buses)
        if n or time.monotonic() >= deadline:
            return n



def open_bus(interface: str, channel: str, *, fd: bool, bitrate: int, data_bitrate: int) -> can.BusABC:
    """Open a python-can bus. `interface` is a python-can interface name, 'loopback' (in-process) or 'unix'
    (between processes of one host, hilgate.unixcan).

    Raises TransportError naming the interface and channel when it cannot be opened.
    """
    try:
        if interface == "loopback":
            return LoopbackBus(channel, fd=fd)
        if interface == "unix":
            return UnixBus(channel, fd=fd)
        if interface == "socketcan":
            return can.Bus(interface="socketcan", channel=channel, fd=fd)
        kwargs: dict[str, Any] = {"fd": fd}
        if interface != "virtual":
            kwargs.update(bitrate=bitrate, data_bitrate=data_bitrate)
        return can.Bus(interface=interface, channel=channel, **kwargs)
    except (can.CanError, OSError, ValueError, ImportError) as err:
        raise TransportError(f"cannot open CAN bus interface={interface!r} channel={channel!r}: {err}") from err


__all__ = ["BatchBus", "BufferedBus", "Frame", "LoopbackBus", "LoopbackListener", "batch_io", "drain", "frame_id",
           "loopback_hub", "make_message", "open_bus", "wait_readable"]
