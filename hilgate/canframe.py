"""Transport layer, frames: the frame type, the id flags, and the one batch interface every bus offers.

Knows frames, not CANopen, and imports nothing of the project. Upper layers see a bus through
`batch_io(bus)`: `send(msg)`, `send_many(msgs)` (a batch, all or nothing) and `receive_all()` (every frame
waiting now, oldest first, without blocking). A bus of this project (`LoopbackBus`, `UnixBus`,
`BufferedBus`) is a `BatchBus` and does both natively; any other python-can bus (socketcan, virtual, a
real interface) is wrapped once in `_BatchAdapter`, which loops over its `send` / `recv(0)`. Nothing else
may look inside a bus for its queue.

`Frame` is a `can.Message` whose constructor only sets its slots (no keyword parsing, no checks, no copy),
for hot paths. `frame_id(msg)` is the arbitration id with the kind of frame folded in (error, remote,
extended: bits 30, 31, 29), so that a dispatcher keyed by standard ids counts such frames as unexpected
instead of taking them for data frames.
"""

from __future__ import annotations

import itertools
import operator
from collections import deque
from collections.abc import Iterator, Sequence
from typing import Any

import can

ERROR_FLAG = 0x4000_0000
REMOTE_FLAG = 0x8000_0000
EXTENDED_FLAG = 0x2000_0000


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


def pop_all(queue: deque[can.Message]) -> list[can.Message]:
    """The frames in `queue` now, oldest first, popped from its left (frames appended by another thread
    meanwhile stay queued): one C-level pass, no per-frame bytecode."""
    n = len(queue)
    if not n:
        return []
    return list(map(operator.call, itertools.repeat(queue.popleft, n)))


def make_message(
    can_id: int, data: bytes | bytearray, *, fd: bool = False, bitrate_switch: bool = False
) -> can.Message:
    """A standard-id data frame; CAN FD when `fd` (a frame longer than 8 bytes must be FD)."""
    is_fd = fd or len(data) > 8
    return Frame(
        can_id, data if isinstance(data, bytearray) else bytearray(data), is_fd, bitrate_switch and is_fd
    )


def frame_id(msg: can.Message) -> int:
    """The arbitration id, with ERROR_FLAG, REMOTE_FLAG or EXTENDED_FLAG set for those kinds of frame."""
    can_id: int = msg.arbitration_id
    if msg.is_error_frame:
        return can_id | ERROR_FLAG
    if msg.is_remote_frame:
        return can_id | REMOTE_FLAG
    if msg.is_extended_id:
        return can_id | EXTENDED_FLAG
    return can_id


class BatchBus(can.BusABC):
    """A python-can bus with batch access. Subclasses implement `receive_all`; `send_many` defaults to
    `send` in a loop (override it when one call can do better).

    Two capabilities a hot-path consumer (the drive emulator) may use, declared here rather than probed:
    `atomic_send_many` (class attribute) is True when `send_many` raises before delivering any frame of the
    batch (all or nothing: a failed batch may be sent again frame by frame without duplicates);
    `rx_queue` is the deque of received frames that the consumer pops from the left itself, or None when the
    bus has none (then use `receive_all`)."""

    atomic_send_many: bool = False

    @property
    def rx_queue(self) -> deque[can.Message] | None:
        """The received frames, oldest first, for a consumer that pops them (only popleft); None here."""
        return None

    def receive_all(self) -> list[can.Message]:
        """Every frame received and not yet read, oldest first (non-blocking; [] when none)."""
        raise NotImplementedError

    def send_many(self, msgs: Sequence[can.Message]) -> None:
        """Send `msgs` in order (raises like `send`; frames before the failing one are sent)."""
        for msg in msgs:
            self.send(msg)


class BatchIO:
    """The batch interface of one bus (what `batch_io` returns for a bus that is not a BatchBus)."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.send = bus.send

    def send_many(self, msgs: Sequence[can.Message]) -> None:
        send = self.send
        for msg in msgs:
            send(msg)

    def receive_all(self) -> list[can.Message]:
        out: list[can.Message] = []
        recv = self.bus.recv
        while True:
            msg = recv(0.0)
            if msg is None:
                return out
            out.append(msg)


def batch_io(bus: can.BusABC) -> Any:
    """`send`, `send_many` and `receive_all` of `bus`: the bus itself when it is a BatchBus, else an adapter."""
    return bus if isinstance(bus, BatchBus) else BatchIO(bus)


def drain(bus: can.BusABC) -> Iterator[tuple[int, bytes, float]]:
    """Every frame already received by `bus`, as (frame_id, data, timestamp), without blocking."""
    for msg in batch_io(bus).receive_all():
        yield frame_id(msg), bytes(msg.data), msg.timestamp
