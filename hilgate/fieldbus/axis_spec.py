"""Fieldbus layer, axis parameters: plain frozen dataclasses the rig maps its configuration onto; no behaviour.

`AxisSpec` describes one drive: node id, bus, PDO maps and the CiA-402 parameters the master writes
at configuration. `validate_axes` checks a set of them together (raises ConfigError naming the axis).
The default mappings of the contract are `DEFAULT_RPDOS`, `DEFAULT_TPDOS_CLASSIC`, `DEFAULT_TPDOS_FD`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

from hilgate.errors import ConfigError
from hilgate.fieldbus.codec import PdoEntry, ValueOutOfRangeError, compile_layout

__all__ = [
    "AxisSpec",
    "PdoNode",
    "CONTROLWORD",
    "DEFAULT_RPDOS",
    "DEFAULT_TPDOS_CLASSIC",
    "DEFAULT_TPDOS_FD",
    "PdoEntry",
    "POSITION_ACTUAL",
    "STATUSWORD",
    "TARGET_TORQUE",
    "TORQUE_ACTUAL",
    "VELOCITY_ACTUAL",
    "validate_axes",
]

CONTROLWORD = PdoEntry(0x6040, 0, 16)
TARGET_TORQUE = PdoEntry(0x6071, 0, 16)
STATUSWORD = PdoEntry(0x6041, 0, 16)
POSITION_ACTUAL = PdoEntry(0x6064, 0, 32)
VELOCITY_ACTUAL = PdoEntry(0x606C, 0, 32)
TORQUE_ACTUAL = PdoEntry(0x6077, 0, 16)

# Contract defaults. Classic CAN: RPDO1 = controlword + target torque; TPDO1 = statusword + position
# actual; TPDO2 = velocity actual + torque actual. CAN FD: one 12-byte TPDO1 with all four.
DEFAULT_RPDOS: tuple[tuple[PdoEntry, ...], ...] = ((CONTROLWORD, TARGET_TORQUE),)
DEFAULT_TPDOS_CLASSIC: tuple[tuple[PdoEntry, ...], ...] = (
    (STATUSWORD, POSITION_ACTUAL),
    (VELOCITY_ACTUAL, TORQUE_ACTUAL),
)
DEFAULT_TPDOS_FD: tuple[tuple[PdoEntry, ...], ...] = (
    (STATUSWORD, POSITION_ACTUAL, VELOCITY_ACTUAL, TORQUE_ACTUAL),
)

MAX_PDOS = 4  # PDOs 1..4 have COB-IDs in the predefined connection set; the master uses only those


class PdoNode(Protocol):
    """What the master's core needs of any node on its buses (a servo drive's AxisSpec, an encoder's
    EncoderSpec): who it is, where, its heartbeat, and its PDO maps (a node may have no RPDO)."""

    @property
    def name(self) -> str: ...

    @property
    def node_id(self) -> int: ...

    @property
    def bus(self) -> str: ...

    @property
    def heartbeat_producer_ms(self) -> int: ...

    @property
    def heartbeat_timeout_ms(self) -> int: ...

    @property
    def rpdos(self) -> tuple[tuple[PdoEntry, ...], ...]: ...

    @property
    def tpdos(self) -> tuple[tuple[PdoEntry, ...], ...]: ...


@dataclass(frozen=True)
class AxisSpec:
    """One drive as the master sees it.

    rpdos / tpdos: mapping of RPDO1..n (master -> drive) and TPDO1..n (drive -> master).
    rated_torque_mnm: expected motor rated torque 0x6076 (mN.m), read back and checked.
    max_torque_permille: written to 0x6072 (per mille of 0x6076); the master also clips to it.
    counts_per_turn: position units per motor revolution (0x6064, 0x606C in counts, counts/s).
    heartbeat_producer_ms: written to the drive's 0x1017.
    heartbeat_timeout_ms: the master's consumer timeout for this node's heartbeat.
    quick_stop_option / fault_reaction_option / abort_connection_option: 0x605A / 0x605E / 0x6007.
    extra_sdo: (index, subindex, size in bytes 1/2/4, value) written (and read back) at configuration.
    rpdo_timeout_ms: the event timer of each RPDO (0x1400+n sub-index 5: the drive's deadline monitoring of its
    RPDOs, EMCY 0x8250 on a timeout); 0 = off.
    """

    name: str
    node_id: int
    bus: str
    rpdos: tuple[tuple[PdoEntry, ...], ...]
    tpdos: tuple[tuple[PdoEntry, ...], ...]
    rated_torque_mnm: int
    max_torque_permille: int
    counts_per_turn: int
    heartbeat_producer_ms: int
    heartbeat_timeout_ms: int
    quick_stop_option: int
    fault_reaction_option: int
    abort_connection_option: int
    extra_sdo: tuple[tuple[int, int, int, int], ...] = ()
    rpdo_timeout_ms: int = 0


def _fail(axis: AxisSpec, what: str) -> ConfigError:
    return ConfigError(f"axis {axis.name!r} (node {axis.node_id} on bus {axis.bus!r}): {what}")


def validate_axes(axes: Sequence[AxisSpec], *, bus_names: Sequence[str], fd_buses: Sequence[str]) -> None:
    """Check every axis and the set: raises ConfigError naming the axis and the value.

    Checks: node id 1..127 and unique per bus, a known bus, 1..4 RPDOs and TPDOs each with a valid
    layout (8 bytes on a classic bus, 64 on CAN FD), the controlword in an RPDO and the statusword
    in a TPDO, each object mapped once, torques and times in range, extra SDO sizes 1/2/4.
    """
    seen: dict[tuple[str, int], str] = {}
    names: set[str] = set()
    for axis in axes:
        if axis.name in names:
            raise _fail(axis, "name used twice")
        names.add(axis.name)
        if not 1 <= axis.node_id <= 127:
            raise _fail(axis, f"node_id (={axis.node_id}) must be in [1...127]")
        if axis.bus not in bus_names:
            raise _fail(axis, f"bus {axis.bus!r} is not one of {sorted(bus_names)}")
        key = (axis.bus, axis.node_id)
        if key in seen:
            raise _fail(axis, f"node id {axis.node_id} already used by axis {seen[key]!r} on this bus")
        seen[key] = axis.name
        limit = 64 if axis.bus in fd_buses else 8
        for kind, maps in (("RPDO", axis.rpdos), ("TPDO", axis.tpdos)):
            if not 1 <= len(maps) <= MAX_PDOS:
                raise _fail(axis, f"{len(maps)} {kind}s; 1..{MAX_PDOS} are supported")
            for k, entries in enumerate(maps, start=1):
                try:
                    layout = compile_layout(entries)
                except ValueOutOfRangeError as err:
                    raise _fail(axis, f"{kind}{k}: {err}") from err
                if layout.size > limit:
                    raise _fail(axis, f"{kind}{k} is {layout.size} bytes, more than {limit} on this bus")
        mapped_rx = [(e.index, e.subindex) for m in axis.rpdos for e in m]
        mapped_tx = [(e.index, e.subindex) for m in axis.tpdos for e in m]
        for kind, mapped in (("RPDO", mapped_rx), ("TPDO", mapped_tx)):
            if len(set(mapped)) != len(mapped):
                raise _fail(axis, f"an object is mapped twice in the {kind}s")
        if (0x6040, 0) not in mapped_rx:
            raise _fail(axis, "the controlword 0x6040 is not mapped in any RPDO")
        if (0x6041, 0) not in mapped_tx:
            raise _fail(axis, "the statusword 0x6041 is not mapped in any TPDO")
        if not 1 <= axis.rated_torque_mnm <= 0xFFFF_FFFF:
            raise _fail(axis, f"rated_torque_mnm (={axis.rated_torque_mnm}) must be in [1...4294967295]")
        if not 0 <= axis.max_torque_permille <= 0x7FFF:
            raise _fail(axis, f"max_torque_permille (={axis.max_torque_permille}) must be in [0...32767]")
        if not 1 <= axis.counts_per_turn <= 1 << 31:
            raise _fail(axis, f"counts_per_turn (={axis.counts_per_turn}) must be in [1...2147483648]")
        if not 0 <= axis.heartbeat_producer_ms <= 0xFFFF:
            raise _fail(axis, f"heartbeat_producer_ms (={axis.heartbeat_producer_ms}) must be in [0...65535]")
        if not 1 <= axis.heartbeat_timeout_ms <= 0xFFFF:
            raise _fail(axis, f"heartbeat_timeout_ms (={axis.heartbeat_timeout_ms}) must be in [1...65535]")
        if axis.heartbeat_producer_ms and axis.heartbeat_timeout_ms <= axis.heartbeat_producer_ms:
            raise _fail(
                axis,
                f"heartbeat_timeout_ms (={axis.heartbeat_timeout_ms}) must exceed heartbeat_producer_ms "
                f"(={axis.heartbeat_producer_ms})",
            )
        if not 0 <= axis.rpdo_timeout_ms <= 0xFFFF:
            raise _fail(axis, f"rpdo_timeout_ms (={axis.rpdo_timeout_ms}) must be in [0...65535]")
        for name in ("quick_stop_option", "fault_reaction_option", "abort_connection_option"):
            value = getattr(axis, name)
            if not -0x8000 <= value <= 0x7FFF:
                raise _fail(axis, f"{name} (={value}) must be an INTEGER16")
        for index, subindex, size, value in axis.extra_sdo:
            if not (0 <= index <= 0xFFFF and 0 <= subindex <= 0xFF):
                raise _fail(axis, f"extra_sdo object 0x{index:X}:{subindex:X} out of range")
            if size not in (1, 2, 4):
                raise _fail(axis, f"extra_sdo 0x{index:04X}:{subindex:02X} size (={size}) must be 1, 2 or 4")
            bits = 8 * size
            if not -(1 << (bits - 1)) <= value < (1 << bits):
                raise _fail(
                    axis, f"extra_sdo 0x{index:04X}:{subindex:02X} value {value} does not fit {size} bytes"
                )
