"""Support of the tests against the third-party `canopen` package: an emulated drive it talks to, raw frames.

canopen blocks with real `time.sleep` and expects a background listener, so in these tests (and only these) the
emulator runs in a background thread polling with real monotonic time, over a python-can `virtual` bus. Every
wait is bounded; no assertion is on wall-clock durations. `Peer.locked()` runs a call of the test on the drive
between two polls (the drive is not thread-safe).
"""

from __future__ import annotations

import contextlib
import itertools
import struct
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import can
import canopen

from drives import (
    DEFAULT_EDS_PATH,
    IDEAL_DRIVE,
    DriveEmulator,
    DriveParameters,
    EmulatedDrive,
    InertiaLoad,
    build_drive,
)

NODE = 5
SYNC_PERIOD_S = 0.005
_channels = itertools.count()
_T = TypeVar("_T")


def wait_until(condition: Callable[[], bool], timeout_s: float = 2.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if condition():
            return True
        time.sleep(0.002)
    return condition()


def new_channel(prefix: str) -> str:
    return f"hilgate-{prefix}-{next(_channels)}-{time.monotonic_ns()}"


@dataclass
class Peer:
    """canopen's `network` and, on the same virtual bus, the emulated drive (node `NODE`) and a raw endpoint
    (`raw`: frames the test builds itself, e.g. SDO protocol errors canopen would never send)."""

    network: canopen.Network
    drive: EmulatedDrive
    load: InertiaLoad
    emulator: DriveEmulator
    raw: can.BusABC
    lock: threading.Lock = field(default_factory=threading.Lock)

    def locked(self, fn: Callable[[], _T]) -> _T:
        with self.lock:
            return fn()

    def send_raw(self, cob_id: int, data: bytes) -> None:
        self.raw.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))

    def flush_raw(self) -> None:
        while self.raw.recv(0.0) is not None:
            pass

    def recv_raw(self, cob_id: int, timeout_s: float = 2.0) -> bytes | None:
        """The data of the next frame on `cob_id` received by the raw endpoint, None after `timeout_s`."""
        end = time.monotonic() + timeout_s
        while (left := end - time.monotonic()) > 0:
            msg = self.raw.recv(left)
            if msg is not None and msg.arbitration_id == cob_id:
                return bytes(msg.data)
        return None

    def sdo_raw(self, request: bytes, timeout_s: float = 2.0) -> bytes:
        """One raw SDO request to the drive and its response (AssertionError when none comes)."""
        self.flush_raw()
        self.send_raw(0x600 + NODE, request)
        response = self.recv_raw(0x580 + NODE, timeout_s)
        assert response is not None, f"no SDO response to {request.hex(' ')}"
        return response


def abort_code(response: bytes | None) -> int | None:
    """The code of an SDO abort frame, None for anything else."""
    if response is None or response[0] != 0x80:
        return None
    return int(struct.unpack_from("<I", response, 4)[0])


@contextlib.contextmanager
def open_peer(*, eds_path: str | Path = DEFAULT_EDS_PATH, **params: Any) -> Iterator[Peer]:
    """The ideal drive (exact torques; `params` override `DriveParameters`) polled in a background thread,
    canopen's network and a raw endpoint on one virtual bus; everything closed on exit, and the emulator
    must have counted no handler error."""
    channel = new_channel("drive-canopen")
    drive_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    raw = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    network = canopen.Network()
    network.NOTIFIER_CYCLE = 0.05  # the listener thread notices disconnect() sooner (default 1 s)
    network.connect(interface="virtual", channel=channel, receive_own_messages=False)
    load = InertiaLoad(0.01, damping_nms=0.05)
    drive = build_drive(NODE, load, drive_bus.send, eds_path=eds_path,
                        params=DriveParameters(**{**IDEAL_DRIVE, **params}))
    emulator = DriveEmulator({"bus": drive_bus}, {"bus": [drive]}, on_cycle=lambda: load.step(SYNC_PERIOD_S))
    peer = Peer(network, drive, load, emulator, raw)
    stop = threading.Event()
    errors: list[BaseException] = []

    def run() -> None:
        start = time.monotonic()
        try:
            while not stop.is_set():
                with peer.lock:
                    emulator.poll(time.monotonic() - start)
                time.sleep(0.0002)
        except BaseException as err:  # pragma: no cover - reported below
            errors.append(err)

    thread = threading.Thread(target=run, name="drive-emulator", daemon=True)
    try:
        thread.start()
        assert wait_until(lambda: drive.powered)
        yield peer
    finally:
        stop.set()
        thread.join(5.0)
        network.sync.stop()
        network.disconnect()
        drive_bus.shutdown()
        raw.shutdown()
    assert not thread.is_alive()
    assert errors == []
    assert emulator.counters.handler_errors == 0, emulator.last_error


# canopen's waits for a device, for a loaded machine (its defaults: SDO 0.3 s; the 402 profile's state switches
# 0.2-0.8 s): what the tests check is that the state comes, not how soon
PATIENT = {"TIMEOUT_RESET_FAULT": 5.0, "TIMEOUT_SWITCH_OP_MODE": 5.0, "TIMEOUT_SWITCH_STATE_FINAL": 8.0,
           "TIMEOUT_SWITCH_STATE_SINGLE": 4.0, "TIMEOUT_CHECK_TPDO": 2.0}
SDO_RESPONSE_TIMEOUT_S = 2.0

_Node = TypeVar("_Node", bound=canopen.RemoteNode)


def patient(node: _Node) -> _Node:
    """`node` with canopen's response and state-switch timeouts raised (PATIENT, SDO_RESPONSE_TIMEOUT_S)."""
    node.sdo.RESPONSE_TIMEOUT = SDO_RESPONSE_TIMEOUT_S
    for name, value in PATIENT.items():
        if hasattr(node, name):
            setattr(node, name, value)
    return node


def reset_and_wait_for_bootup(node: canopen.RemoteNode, command: int = 0x82, attempts: int = 3) -> None:
    """NMT reset communication (or `command`) to the node, through canopen, and its boot-up seen by canopen. The
    waiter must be listening before the boot-up comes: on a loaded machine it may not be yet, so the reset is sent
    again, up to `attempts` times (a second reset of a node that booted is harmless)."""
    failure: list[BaseException] = []
    for _ in range(attempts):
        failure.clear()

        def wait() -> None:
            try:
                node.nmt.wait_for_bootup(3.0)
            except BaseException as err:
                failure.append(err)

        waiter = threading.Thread(target=wait)
        waiter.start()
        time.sleep(0.1)  # the waiter is listening before the drive answers
        node.nmt.send_command(command)
        waiter.join(5.0)
        if not failure and not waiter.is_alive():
            return
    assert failure == [], failure


def sdo_abort_of(fn: Callable[..., object], *args: Any, **kwargs: Any) -> int | None:
    """The abort code canopen raises for `fn(*args, **kwargs)`, None when it succeeds."""
    try:
        fn(*args, **kwargs)
    except canopen.SdoAbortedError as err:
        return int(err.code)
    return None


def local_slave(network: canopen.Network, node_id: int = NODE,
                eds_path: str | Path = DEFAULT_EDS_PATH) -> tuple[canopen.LocalNode, list[tuple[int, int, bytes]]]:
    """A slave implemented by canopen (`LocalNode` with the EDS) on `network`, and the log of every SDO write it
    took, (index, sub-index, data) in order.

    Two behaviours are added that the standards require and canopen's LocalNode lacks: on a received NMT reset
    (node or communication) it sends its boot-up message and enters PRE-OPERATIONAL (CiA-301; LocalNode only
    changes its state variable), and modes of operation display 0x6061 follows 0x6060 (CiA-402, the profile
    LocalNode does not implement)."""
    slave = canopen.LocalNode(node_id, str(eds_path))
    network.add_node(slave)
    writes: list[tuple[int, int, bytes]] = []

    def on_write(index: int, subindex: int, od: Any, data: bytes) -> None:
        writes.append((index, subindex, bytes(data)))
        if index == 0x6060:
            slave.set_data(0x6061, 0, data)

    def on_nmt(can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) == 2 and data[0] in (0x81, 0x82) and data[1] in (0, node_id):
            slave.nmt.send_command(data[0])  # (state INITIALISING, boot-up message)
            slave.nmt.send_command(0x80)  # PRE-OPERATIONAL

    slave.add_write_callback(on_write)
    network.subscribe(0x000, on_nmt)
    return slave, writes
