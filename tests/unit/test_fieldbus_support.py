"""Test support for the fieldbus tests (no tests here): a fake CiA-402 drive, a lockstep rig, a scripted peer.

The fake drive is written from the CiA-301/402 text with plain `struct` and the third-party `canopen`
package (its `LocalNode` is the object dictionary and SDO server), never with `hilgate.fieldbus.codec`,
so that a misreading in the codec cannot hide on both ends. It is deliberately small: NMT slave and
boot-up, heartbeat producer, SDO (canopen), RPDO latch and TPDO on SYNC from the mapping written over
SDO, a CiA-402 state machine, an inertia load, EMCY on injected faults.
"""

from __future__ import annotations

import itertools
import math
import struct
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from typing import Any

import can
import canopen
from canopen import objectdictionary as cod

from hilgate.fieldbus.axis_spec import DEFAULT_RPDOS, DEFAULT_TPDOS_CLASSIC, DEFAULT_TPDOS_FD, AxisSpec
from hilgate.fieldbus.waiter import LockstepWaiter
from hilgate.transport import LoopbackBus, drain

TX, RX = "TX", "RX"  # scripted exchanges: TX = sent by the unit under test, RX = sent to it
_channel_ids = itertools.count()


def unique_channel(prefix: str) -> str:
    return f"{prefix}-{next(_channel_ids)}"


# ---------------------------------------------------------------------------------------------------------
# object dictionary of the fake drive (canopen objects)
# ---------------------------------------------------------------------------------------------------------
U8, U16, U32, I8, I16, I32 = (
    cod.UNSIGNED8,
    cod.UNSIGNED16,
    cod.UNSIGNED32,
    cod.INTEGER8,
    cod.INTEGER16,
    cod.INTEGER32,
)


def _var(name: str, index: int, sub: int, data_type: int, default: Any, access: str = "rw") -> cod.ODVariable:
    v = cod.ODVariable(name, index, sub)
    v.data_type = data_type
    v.access_type = access
    v.default = default
    return v


def make_od(
    node_id: int,
    *,
    rated_torque_mnm: int = 500,
    device_name: str = "hilgate fake CiA-402 drive",
    n_pdos: int = 4,
) -> cod.ObjectDictionary:
    od = cod.ObjectDictionary()
    for index, name, dt, default, access in (
        (0x1000, "Device type", U32, 0x00020192, "ro"),
        (0x1001, "Error register", U8, 0, "ro"),
        (0x1005, "COB-ID SYNC", U32, 0x80, "rw"),
        (0x1006, "Communication cycle period", U32, 0, "rw"),
        (0x1017, "Producer heartbeat time", U16, 0, "rw"),
        (0x6040, "Controlword", U16, 0, "rw"),
        (0x6041, "Statusword", U16, 0, "ro"),
        (0x6060, "Modes of operation", I8, 0, "rw"),
        (0x6061, "Modes of operation display", I8, 0, "ro"),
        (0x6064, "Position actual value", I32, 0, "ro"),
        (0x606C, "Velocity actual value", I32, 0, "ro"),
        (0x6071, "Target torque", I16, 0, "rw"),
        (0x6072, "Max torque", U16, 3000, "rw"),
        (0x6076, "Motor rated torque", U32, rated_torque_mnm, "ro"),
        (0x6077, "Torque actual value", I16, 0, "ro"),
        (0x605A, "Quick stop option code", I16, 2, "rw"),
        (0x605E, "Fault reaction option code", I16, 0, "rw"),
        (0x6007, "Abort connection option code", I16, 1, "rw"),
        (0x603F, "Error code", U16, 0, "ro"),
    ):
        od.add_object(_var(name, index, 0, dt, default, access))
    od.add_object(_var("Manufacturer device name", 0x1008, 0, cod.VISIBLE_STRING, device_name, "const"))
    hb = cod.ODArray("Consumer heartbeat time", 0x1016)
    hb.add_member(_var("Number of entries", 0x1016, 0, U8, 1, "ro"))
    hb.add_member(_var("Consumer heartbeat time 1", 0x1016, 1, U32, 0, "rw"))
    od.add_object(hb)
    for k in range(n_pdos):
        for comm, mapping, cob_base in ((0x1400, 0x1600, 0x200), (0x1800, 0x1A00, 0x180)):
            rec = cod.ODRecord(f"PDO communication {comm + k:04X}", comm + k)
            rec.add_member(_var("Highest sub-index", comm + k, 0, U8, 5, "ro"))
            # defaults: PDO1 valid with its predefined COB-ID (like many drives), 2..4 invalid
            cob = cob_base + 0x100 * k + node_id
            rec.add_member(_var("COB-ID", comm + k, 1, U32, cob if k == 0 else cob | 0x8000_0000))
            rec.add_member(_var("Transmission type", comm + k, 2, U8, 0xFF))
            rec.add_member(_var("Event timer", comm + k, 5, U16, 0))
            od.add_object(rec)
            mrec = cod.ODRecord(f"PDO mapping {mapping + k:04X}", mapping + k)
            mrec.add_member(_var("Number of mapped objects", mapping + k, 0, U8, 0))
            for i in range(1, 9):
                mrec.add_member(_var(f"Mapped object {i}", mapping + k, i, U32, 0))
            od.add_object(mrec)
    return od


# ---------------------------------------------------------------------------------------------------------
# the fake drive
# ---------------------------------------------------------------------------------------------------------
SW = {  # CiA 402-2 table 30 (bit 4 "voltage enabled" set where the power stage is on)
    "NOT_READY": 0x0000,
    "SWITCH_ON_DISABLED": 0x0040,
    "READY_TO_SWITCH_ON": 0x0021,
    "SWITCHED_ON": 0x0033,
    "OPERATION_ENABLED": 0x0037,
    "QUICK_STOP_ACTIVE": 0x0017,
    "FAULT_REACTION_ACTIVE": 0x001F,
    "FAULT": 0x0008,
}
_FMT = {(8, False): "B", (8, True): "b", (16, False): "H", (16, True): "h", (32, False): "I", (32, True): "i"}
_SIGNED = {0x6040: False, 0x6041: False, 0x6064: True, 0x606C: True, 0x6071: True, 0x6077: True}


class FakeDrive:
    """A small CiA-402 drive: see the module docstring. `send` puts a frame on its bus."""

    def __init__(
        self,
        network: canopen.Network,
        node_id: int,
        *,
        rated_torque_mnm: int = 500,
        inertia_kgm2: float = 2e-3,
        counts_per_turn: int = 16384,
        fd: bool = False,
    ) -> None:
        self.node_id = node_id
        self.network = network
        self.node = canopen.LocalNode(node_id, make_od(node_id, rated_torque_mnm=rated_torque_mnm))
        # canopen's NMT slave starts a heartbeat *thread* on writes to 0x1017: this drive is lockstep.
        self.node._write_callbacks.clear()
        network.add_node(self.node)
        self.node.add_read_callback(self._on_read)
        self.node.add_write_callback(self._on_write)
        self.nmt = 0x7F
        self.state = "SWITCH_ON_DISABLED"
        self.controlword = 0
        self.prev_controlword = 0
        self.latched_rpdos: dict[int, bytes] = {}
        self.inertia_kgm2 = inertia_kgm2
        self.counts_per_turn = counts_per_turn
        self.angle_rad = 0.0
        self.velocity_rad_s = 0.0
        self.applied_permille = 0
        self.silent = False
        self.fd = fd
        self.next_heartbeat_s = 0.0
        self.period_s = 0.0005
        self.corrupt: dict[tuple[int, int], int] = {}  # (index, sub) -> value read back instead of written
        self.mode_display_follows = True
        self.sent: list[tuple[int, bytes]] = []
        self.controlwords_seen: list[int] = []

    # -- OD hooks -----------------------------------------------------------------------------------
    def _on_read(self, index: int, subindex: int, od: Any) -> Any:
        if (index, subindex) in self.corrupt:
            return self.corrupt[(index, subindex)]
        if index == 0x6041:
            return SW[self.state]
        if index == 0x6061:
            return self.raw(0x6060) if self.mode_display_follows else 0
        if index == 0x6064:
            return round(self.angle_rad * self.counts_per_turn / (2 * math.pi))
        if index == 0x606C:
            return round(self.velocity_rad_s * self.counts_per_turn / (2 * math.pi))
        if index == 0x6077:
            return self.applied_permille
        return None

    def sample(self, index: int, subindex: int) -> int:
        value = self._on_read(index, subindex, None)
        return self.raw(index, subindex) if value is None else int(value)

    def _on_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        if index == 0x1017:
            self.next_heartbeat_s = 0.0

    def raw(self, index: int, subindex: int = 0) -> int:
        obj = self.node._find_object(index, subindex)
        try:
            data = self.node.data_store[index][subindex]
        except KeyError:
            return int(obj.default)
        return int.from_bytes(data, "little", signed=obj.data_type in (I8, I16, I32))

    # -- frames -------------------------------------------------------------------------------------
    def send(self, can_id: int, data: bytes) -> None:
        if self.silent:
            return
        self.sent.append((can_id, bytes(data)))
        msg = can.Message(
            arbitration_id=can_id, data=data, is_extended_id=False, is_fd=self.fd or len(data) > 8
        )
        assert self.network.bus is not None
        self.network.bus.send(msg)

    def on_nmt(self, data: bytes) -> None:
        if len(data) != 2:
            return
        cs, node = data[0], data[1]
        if node not in (0, self.node_id):
            return
        if cs == 0x01:
            self.nmt = 0x05
        elif cs == 0x02:
            self.nmt = 0x04
        elif cs == 0x80:
            self.nmt = 0x7F
        elif cs in (0x81, 0x82):
            self.nmt = 0x7F
            self.send(0x700 + self.node_id, b"\x00")  # boot-up

    def on_sdo(self, can_id: int, data: bytes, now_s: float) -> None:
        if not self.silent and self.nmt in (0x7F, 0x05):
            self.network.notify(can_id, bytearray(data), now_s)

    def on_rpdo(self, k: int, data: bytes) -> None:
        if self.nmt == 0x05:
            self.latched_rpdos[k] = bytes(data)

    def pdo_cob(self, comm_index: int) -> int | None:
        cob = self.raw(comm_index, 1)
        return None if cob & 0x8000_0000 else cob & 0x7FF

    def mapping(self, map_index: int) -> list[tuple[int, int, int]]:
        out = []
        for i in range(1, self.raw(map_index, 0) + 1):
            v = self.raw(map_index, i)
            out.append((v >> 16, (v >> 8) & 0xFF, v & 0xFF))
        return out

    def on_sync(self, now_s: float) -> None:
        if self.nmt != 0x05:
            return
        # 1. RPDOs latched since the last SYNC take effect
        for k, data in sorted(self.latched_rpdos.items()):
            entries = self.mapping(0x1600 + k)
            fmt = "<" + "".join(_FMT[(bits, _SIGNED.get(i, False))] for i, _, bits in entries)
            values = struct.unpack_from(fmt, data)
            for (index, sub, _), value in zip(entries, values, strict=True):
                self.node.data_store.setdefault(index, {})[sub] = self.node._find_object(
                    index, sub
                ).encode_raw(value)
        self.latched_rpdos.clear()
        self.prev_controlword, self.controlword = self.controlword, self.raw(0x6040)
        self.controlwords_seen.append(self.controlword)
        self.step_state_machine()
        # 2. sample and send TPDOs
        for k in range(4):
            cob = self.pdo_cob(0x1800 + k)
            if cob is None:
                continue
            entries = self.mapping(0x1A00 + k)
            fmt = "<" + "".join(_FMT[(bits, _SIGNED.get(i, False))] for i, _, bits in entries)
            sampled = [self.sample(i, s) for i, s, _ in entries]
            self.send(cob, struct.pack(fmt, *sampled))
        # 3. apply the latched torque over the next period
        if self.state == "OPERATION_ENABLED":
            limit = self.raw(0x6072)
            self.applied_permille = max(-limit, min(limit, self.raw(0x6071)))
        else:
            self.applied_permille = 0
        torque_nm = self.applied_permille * self.raw(0x6076) * 1e-6
        self.velocity_rad_s += torque_nm / self.inertia_kgm2 * self.period_s
        self.angle_rad += self.velocity_rad_s * self.period_s

    def step_state_machine(self) -> None:
        cw, prev, s = self.controlword, self.prev_controlword, self.state
        if s == "FAULT_REACTION_ACTIVE":
            self.state = "FAULT"
            return
        if s == "FAULT":
            if cw & 0x80 and not prev & 0x80:
                self.state = "SWITCH_ON_DISABLED"  # 15
            return
        if s == "QUICK_STOP_ACTIVE" and 1 <= self.raw(0x605A) <= 4:
            self.state = "SWITCH_ON_DISABLED"  # 12, automatic after the (instant) ramp
            self.velocity_rad_s = 0.0
            return
        if not cw & 0x02:  # disable voltage: 7, 9, 10, 12
            if s in ("READY_TO_SWITCH_ON", "SWITCHED_ON", "OPERATION_ENABLED", "QUICK_STOP_ACTIVE"):
                self.state = "SWITCH_ON_DISABLED"
            return
        if not cw & 0x04:  # quick stop: 11 from operation enabled, 7 / 10 otherwise
            if s == "OPERATION_ENABLED":
                self.state = "QUICK_STOP_ACTIVE"
            elif s in ("READY_TO_SWITCH_ON", "SWITCHED_ON"):
                self.state = "SWITCH_ON_DISABLED"
            return
        low = cw & 0x0F
        shutdown = low in (0x06, 0x0E)  # 2, 6, 8
        switch_on = low == 0x07  # 3, and disable operation 5
        enable = low == 0x0F  # 4, 16
        if shutdown and s in ("SWITCH_ON_DISABLED", "SWITCHED_ON", "OPERATION_ENABLED"):
            self.state = "READY_TO_SWITCH_ON"
        elif switch_on and s in ("READY_TO_SWITCH_ON", "OPERATION_ENABLED"):
            self.state = "SWITCHED_ON"
        elif enable and (s == "SWITCHED_ON" or (s == "QUICK_STOP_ACTIVE" and 5 <= self.raw(0x605A) <= 8)):
            self.state = "OPERATION_ENABLED"

    def inject_fault(self, error_code: int = 0x8611, register: int = 0x21) -> None:
        self.state = "FAULT_REACTION_ACTIVE"
        self.send(0x080 + self.node_id, struct.pack("<HB5s", error_code, register, b"\x01\x02\x03\x04\x05"))

    def tick(self, now_s: float) -> None:
        period_ms = self.raw(0x1017)
        if period_ms and now_s >= self.next_heartbeat_s:
            self.send(0x700 + self.node_id, bytes([self.nmt]))
            self.next_heartbeat_s = now_s + period_ms * 1e-3


# ---------------------------------------------------------------------------------------------------------
# a rig: master-side buses, drive-side endpoints, fake drives, lockstep waiter
# ---------------------------------------------------------------------------------------------------------
def axis_spec(name: str, node_id: int, bus: str, *, fd: bool = False, **overrides: Any) -> AxisSpec:
    spec = AxisSpec(
        name=name,
        node_id=node_id,
        bus=bus,
        rpdos=DEFAULT_RPDOS,
        tpdos=DEFAULT_TPDOS_FD if fd else DEFAULT_TPDOS_CLASSIC,
        rated_torque_mnm=500,
        max_torque_permille=3000,
        counts_per_turn=16384,
        heartbeat_producer_ms=20,
        heartbeat_timeout_ms=60,
        quick_stop_option=2,
        fault_reaction_option=0,
        abort_connection_option=3,
    )
    return replace(spec, **overrides)


@dataclass
class Rig:
    """Buses (master ends), drive-side endpoints and fake drives; `poll(now_s)` runs the drives."""

    master_buses: dict[str, LoopbackBus]
    drive_buses: dict[str, LoopbackBus]
    networks: dict[str, canopen.Network]
    drives: dict[int, FakeDrive]  # by node id (unique across buses in these tests)
    by_bus: dict[str, list[FakeDrive]]
    sniffers: dict[str, LoopbackBus]
    period_s: float
    channels: dict[str, str]
    frames_seen: dict[str, list[tuple[int, bytes]]] = field(default_factory=dict)

    def poll(self, now_s: float) -> None:
        for name, bus in self.drive_buses.items():
            drives = self.by_bus[name]
            for can_id, data, _ in drain(bus):
                if can_id == 0x000:
                    for d in drives:
                        d.on_nmt(data)
                elif can_id == 0x080:
                    for d in drives:
                        d.on_sync(now_s)
                elif 0x601 <= can_id <= 0x67F:
                    for d in (d for d in drives if d.node_id == can_id - 0x600):
                        d.on_sdo(can_id, data, now_s)
                else:
                    for d in drives:
                        for k in range(4):
                            if d.pdo_cob(0x1400 + k) == can_id:
                                d.on_rpdo(k, data)
            for d in drives:
                d.tick(now_s)

    def waiter(self, start_s: float = 0.0) -> LockstepWaiter:
        return LockstepWaiter(self.poll, step_s=self.period_s, start_s=start_s)

    def sniffed(self, bus: str) -> list[tuple[int, bytes]]:
        """Every frame seen on `bus` by the passive sniffer endpoint since the last call."""
        got = [(can_id, data) for can_id, data, _ in drain(self.sniffers[bus])]
        self.frames_seen.setdefault(bus, []).extend(got)
        return got


@contextmanager
def make_rig(
    axes: Sequence[AxisSpec], *, period_s: float = 0.0005, fd_buses: Sequence[str] = ()
) -> Iterator[Rig]:
    names = sorted({a.bus for a in axes})
    channels = {n: unique_channel(f"fb-{n}") for n in names}
    master_buses = {n: LoopbackBus(channels[n]) for n in names}
    drive_buses = {n: LoopbackBus(channels[n]) for n in names}
    sniffers = {n: LoopbackBus(channels[n]) for n in names}
    networks = {n: canopen.Network(drive_buses[n]) for n in names}
    drives: dict[int, FakeDrive] = {}
    by_bus: dict[str, list[FakeDrive]] = {n: [] for n in names}
    for a in axes:
        d = FakeDrive(networks[a.bus], a.node_id, counts_per_turn=a.counts_per_turn, fd=a.bus in fd_buses)
        d.period_s = period_s
        drives[a.node_id] = d
        by_bus[a.bus].append(d)
    rig = Rig(master_buses, drive_buses, networks, drives, by_bus, sniffers, period_s, channels)
    try:
        yield rig
    finally:
        for group in (master_buses, drive_buses, sniffers):
            for b in group.values():
                b.shutdown()


# ---------------------------------------------------------------------------------------------------------
# scripted peer for golden exchanges
# ---------------------------------------------------------------------------------------------------------
class ScriptedPeer:
    """Plays the other end of a scripted exchange `[(TX|RX, cob_id, bytes), ...]` on `bus`.

    A TX step expects the unit under test to send exactly that frame next; the RX steps that follow it
    are sent back as soon as it has been seen. `poll` is the Waiter's poll function.
    """

    def __init__(self, bus: can.BusABC, script: Sequence[tuple[str, int, bytes]]) -> None:
        self.bus = bus
        self.script = list(script)
        self.position = 0
        self.mismatches: list[str] = []
        self._send_pending_rx()

    def _send_pending_rx(self) -> None:
        while self.position < len(self.script) and self.script[self.position][0] == RX:
            _, cob, data = self.script[self.position]
            self.bus.send(can.Message(arbitration_id=cob, data=data, is_extended_id=False))
            self.position += 1

    def poll(self, now_s: float) -> None:
        for can_id, data, _ in drain(self.bus):
            if self.position >= len(self.script):
                self.mismatches.append(f"extra frame 0x{can_id:03X} {data.hex(' ')}")
                continue
            kind, cob, want = self.script[self.position]
            assert kind == TX
            if (can_id, data) != (cob, want):
                got, wanted = f"0x{can_id:03X} {data.hex(' ')}", f"0x{cob:03X} {want.hex(' ')}"
                self.mismatches.append(f"step {self.position}: got {got}, want {wanted}")
            self.position += 1
            self._send_pending_rx()

    @property
    def done(self) -> bool:
        """Every step played and matched (frames sent after the last poll are looked at first)."""
        self.poll(0.0)
        return self.position == len(self.script) and not self.mismatches


def frames(hexes: str) -> bytes:
    return bytes.fromhex(hexes)


Poll = Callable[[float], None]
