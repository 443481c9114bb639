"""Drive side, PDO layouts: mapping entries checked against the object dictionary and precompiled to structs.

Pure, below the PDO engine (`drives.pdo_engine`): no frames sent, no clock, no logging, no NMT. The engine
binds readers/writers once per (re)configuration so that sampling a TPDO or applying an RPDO on SYNC is one
struct call and a few attribute accesses.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from operator import attrgetter
from typing import Any

from drives.od import STRUCT_CHAR, ObjectDictionary, OdEntry, type_size
from drives.protocol import FrameData, SdoAbortCode

MAX_MAPPED_OBJECTS = 8  # sub-indices 1..8 of 0x1600/0x1A00 in the EDS
CLASSIC_PDO_BITS = 64
FD_PDO_BITS = 512
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


def split_mapping(value: int) -> tuple[int, int, int]:
    """A mapping entry (index << 16 | subindex << 8 | bits) -> (index, subindex, bits)."""
    return (value >> 16) & 0xFFFF, (value >> 8) & 0xFF, value & 0xFF


def check_mapping_entry(od: ObjectDictionary, value: int, *, receive: bool) -> int:
    """0 when `value` can be an entry of an RPDO (`receive`) or TPDO mapping, else the abort code.

    Rules (CiA-301 7.4.8.2): the object exists, is PDO-mappable, readable for a TPDO and writable for an
    RPDO, and its length in bits equals the mapped length (no bit-field mapping). Dummy entries (data type
    indices listed in the EDS [DummyUsage]) are allowed in RPDOs. 0 (an empty entry) is allowed.
    """
    if value == 0:
        return 0
    index, subindex, bits = split_mapping(value)
    if index in od.dummy_types and subindex == 0:
        if not receive or bits != 8 * type_size(index):
            return SdoAbortCode.OBJECT_CANNOT_BE_MAPPED
        return 0
    e = od.find(index, subindex)
    if isinstance(e, int):
        return SdoAbortCode.OBJECT_CANNOT_BE_MAPPED
    if not e.pdo_mappable or e.data_type not in STRUCT_CHAR or bits != e.bits:
        return SdoAbortCode.OBJECT_CANNOT_BE_MAPPED
    if receive and not e.writable:
        return SdoAbortCode.OBJECT_CANNOT_BE_MAPPED
    if not receive and not e.readable:
        return SdoAbortCode.OBJECT_CANNOT_BE_MAPPED
    return 0


def mapping_bits(entries: list[int]) -> int:
    """Total mapped length in bits."""
    return sum(v & 0xFF for v in entries)


@dataclass(slots=True)
class PdoChannel:
    """One RPDO or TPDO: its communication parameters and its compiled layout.

    `sample()` (TPDO) returns the payload from current values; `apply(data)` (RPDO) writes the values of a
    payload of at least `length` bytes. Both are built by `compile_tpdo` / `compile_rpdo`.
    """

    number: int  # 1-based
    receive: bool
    cob_id: int = 0  # 11-bit CAN-ID
    valid: bool = False
    transmission_type: int = 255
    inhibit_time_100us: int = 0
    event_timer_ms: int = 0
    sync_start_value: int = 0
    length: int = 0  # bytes on the bus (FD padding included)
    mapped_length: int = 0  # bytes actually mapped
    sample: Callable[[], bytes] = field(default=lambda: b"")
    apply: Callable[[FrameData], None] = field(default=lambda data: None)
    # TPDO mapping only attributes of the owner (two or more): sample() is pack(*values(owner)), which the
    # PDO engine calls directly on SYNC (one Python call less); None otherwise
    pack: Callable[..., bytes] | None = None
    values: Callable[[Any], tuple[Any, ...]] | None = None
    # run-time state
    sync_count: int = 0
    last_payload: bytes | None = None
    next_event_s: float = math.inf
    inhibit_until_s: float = -math.inf
    latched: FrameData | None = None  # RPDO: payload received, waiting for the next SYNC
    length_error: int = 0  # RPDO: the EMCY code of its length error while one is signalled (0x8210, 0x8220)
    # RPDO deadline monitoring (event timer): when the next reception is due (inf: not armed, until the first
    # reception after configuring or an NMT state change), and whether its timeout is being signalled (0x8250)
    deadline_s: float = math.inf
    timed_out: bool = False

    @property
    def synchronous(self) -> bool:
        return self.transmission_type <= 240


def _layout(od: ObjectDictionary, entries: list[int], fd: bool) -> tuple[str, list[OdEntry], int, int]:
    fmt = "<"
    objects: list[OdEntry] = []
    for value in entries:
        if value == 0:
            continue
        index, subindex, bits = split_mapping(value)
        if index in od.dummy_types and subindex == 0:
            fmt += "x" * (bits // 8)
            continue
        e = od.entry(index, subindex)
        fmt += STRUCT_CHAR[e.data_type]
        objects.append(e)
    mapped = struct.calcsize(fmt)
    length = mapped
    if fd and length > 8:
        length = next(n for n in FD_LENGTHS if n >= length)
    return fmt, objects, mapped, length


def compile_tpdo(
    od: ObjectDictionary, entries: list[int], owner: Any, reader_of: Callable[[OdEntry], Callable[[], Any]],
    *, fd: bool,
) -> tuple[Callable[[], bytes], int, int]:
    """(sample, mapped_length, bus_length) for a TPDO mapping (entries already checked).

    When every mapped object has a `pdo_attr`, sampling is one `attrgetter` on `owner` and one `pack`.
    """
    fmt, objects, mapped, length = _layout(od, entries, fd)
    fmt += "x" * (length - mapped)
    pack = struct.Struct(fmt).pack
    if not objects:
        payload = pack()
        return (lambda: payload), mapped, length
    names = [e.pdo_attr for e in objects]
    if all(names):
        get = attrgetter(*names)  # type: ignore[arg-type]
        if len(objects) == 1:
            return (lambda: pack(get(owner))), mapped, length
        return (lambda: pack(*get(owner))), mapped, length
    readers = [reader_of(e) for e in objects]
    return (lambda: pack(*[r() for r in readers])), mapped, length


def tpdo_attribute_packer(
    od: ObjectDictionary, entries: list[int], *, fd: bool,
) -> tuple[Callable[..., bytes], Callable[[Any], tuple[Any, ...]]] | None:
    """(pack, values) such that `pack(*values(owner))` is what compile_tpdo's sample() returns, when the
    mapping holds two or more objects that all have a `pdo_attr`; None otherwise (entries already checked)."""
    fmt, objects, mapped, length = _layout(od, entries, fd)
    names = [e.pdo_attr for e in objects]
    if len(objects) < 2 or not all(names):
        return None
    fmt += "x" * (length - mapped)
    return struct.Struct(fmt).pack, attrgetter(*names)  # type: ignore[arg-type]


def compile_rpdo(
    od: ObjectDictionary, entries: list[int], writer_of: Callable[[OdEntry], Callable[[Any], None]],
    *, fd: bool,
) -> tuple[Callable[[FrameData], None], int, int]:
    """(apply, mapped_length, bus_length) for an RPDO mapping (entries already checked)."""
    fmt, objects, mapped, length = _layout(od, entries, fd)
    unpack = struct.Struct(fmt).unpack_from
    writers = [writer_of(e) for e in objects]
    if len(writers) == 2:
        w0, w1 = writers

        def apply2(data: FrameData) -> None:
            v0, v1 = unpack(data)
            w0(v0)
            w1(v1)

        return apply2, mapped, length

    def apply(data: FrameData) -> None:
        for w, v in zip(writers, unpack(data), strict=True):
            w(v)

    return apply, mapped, length
