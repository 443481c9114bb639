"""Fieldbus layer, PDOs: configuration over SDO (configuration stage) and the process image (hot path).

`configure_pdos` maps a drive's RPDOs and TPDOs over SDO in the CiA-301 order (COB-ID invalid,
transmission type, mapping count 0, entries, count, COB-ID valid) and reads back every value it
writes (`ConfigurationCheckError` naming node and object on a mismatch). Blocking; never in a cycle.

`ProcessImage` holds every axis's PDO data in a few flat byte buffers, one per distinct layout, each
seen by numpy as a structured array compiled from the codec's `PdoLayout` (same fields, same
little-endian format). Receiving a TPDO is one length check and one memory copy; encoding an RPDO
is one slice. The RPDO fields are written through numpy column views of their buffers (`make_scatter`);
the TPDO fields are decoded into per-node values (counts to SI units included) by one compiled call per
layout for every field wanted (`make_gathers`, `hilgate.fieldbus.kernels.gather_fields`: measured cheaper
than one numpy operation per signal on the buffers' unaligned fields; tests check it against the codec's
`struct` unpacking). Hot-path methods never raise. `tx_span` and `rx_field_locations` expose where the bytes
live, for a caller that inlines the copy (`Master.collect`) or packs fields itself (`Master.send_rpdos`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from hilgate.compiled import compile_all
from hilgate.errors import ConfigurationCheckError, SdoAbortedError
from hilgate.fieldbus.axis_spec import MAX_PDOS, PdoNode
from hilgate.fieldbus.codec import (
    COB_ID_INVALID_BIT,
    COB_ID_NO_RTR_BIT,
    DataType,
    PdoEntry,
    PdoLayout,
    compile_layout,
    rpdo_cob_id,
    tpdo_cob_id,
)
from hilgate.fieldbus.kernels import gather_fields
from hilgate.fieldbus.sdo import SdoClient
from hilgate.fieldbus.waiter import Waiter

__all__ = ["ProcessImage", "PdoSlot", "configure_pdos", "write_checked"]

TRANSMISSION_TYPE_SYNC_EVERY = 1  # synchronous, every SYNC (CiA 301 7.5.2.35 table 72)
_ABSENT = (0x0602_0000, 0x0609_0011)  # object / sub-index does not exist: the drive has fewer PDOs


def write_checked(
    sdo: SdoClient,
    waiter: Waiter,
    index: int,
    subindex: int,
    value: int,
    data_type: DataType | None = None,
    *,
    ignore_mask: int = 0,
) -> None:
    """Write an object over SDO, read it back, and compare (bits in `ignore_mask` excepted).

    Raises ConfigurationCheckError naming node, object, written and read value; SdoAbortedError,
    HilgateTimeoutError, TransportError from the transfers.
    """
    sdo.write(index, subindex, value, waiter, data_type)
    back = sdo.read(index, subindex, waiter, data_type)
    if not isinstance(back, int) or (back & ~ignore_mask) != (value & ~ignore_mask):
        shown = f"0x{back:X}" if isinstance(back, int) else repr(back)
        raise ConfigurationCheckError(
            f"node {sdo.node_id} object 0x{index:04X}:{subindex:02X}: wrote 0x{value:X}, read back {shown}"
        )


def _configure_one(
    sdo: SdoClient,
    waiter: Waiter,
    *,
    comm_index: int,
    map_index: int,
    cob_id: int,
    entries: Sequence[PdoEntry],
    transmission_type: int,
    event_timer_ms: int = 0,
) -> None:
    def write_cob(value: int) -> None:
        write_checked(sdo, waiter, comm_index, 1, value, DataType.UNSIGNED32, ignore_mask=COB_ID_NO_RTR_BIT)

    # Bits 0..28 of a COB-ID may only change while the PDO is invalid (CiA 301 7.5.2.35): a valid PDO
    # with another id is first made invalid with its present id.
    current = sdo.read(comm_index, 1, waiter, DataType.UNSIGNED32)
    assert isinstance(current, int)
    if not current & COB_ID_INVALID_BIT and current & 0x1FFF_FFFF != cob_id:
        write_cob(current | COB_ID_INVALID_BIT)
    write_cob(cob_id | COB_ID_INVALID_BIT | COB_ID_NO_RTR_BIT)
    write_checked(sdo, waiter, comm_index, 2, transmission_type, DataType.UNSIGNED8)
    if event_timer_ms:
        write_checked(sdo, waiter, comm_index, 5, event_timer_ms, DataType.UNSIGNED16)
    write_checked(sdo, waiter, map_index, 0, 0, DataType.UNSIGNED8)
    for i, entry in enumerate(entries, start=1):
        write_checked(sdo, waiter, map_index, i, entry.mapping_value, DataType.UNSIGNED32)
    write_checked(sdo, waiter, map_index, 0, len(entries), DataType.UNSIGNED8)
    write_cob(cob_id | COB_ID_NO_RTR_BIT)


def _disable_one(sdo: SdoClient, waiter: Waiter, comm_index: int) -> None:
    try:
        current = sdo.read(comm_index, 1, waiter, DataType.UNSIGNED32)
    except SdoAbortedError as err:
        if err.code in _ABSENT:
            return  # the drive does not have this PDO at all
        raise
    assert isinstance(current, int)
    if not current & COB_ID_INVALID_BIT:
        invalid = current | COB_ID_INVALID_BIT
        write_checked(sdo, waiter, comm_index, 1, invalid, DataType.UNSIGNED32, ignore_mask=COB_ID_NO_RTR_BIT)


def configure_pdos(
    sdo: SdoClient,
    waiter: Waiter,
    *,
    rpdos: Sequence[Sequence[PdoEntry]],
    tpdos: Sequence[Sequence[PdoEntry]],
    transmission_type: int = TRANSMISSION_TYPE_SYNC_EVERY,
    disable_unused: bool = True,
    rpdo_event_timer_ms: int = 0,
) -> None:
    """Map RPDO1..n (0x1400/0x1600) and TPDO1..n (0x1800/0x1A00) of one node, with read-back.

    PDO k gets its predefined-connection-set COB-ID (RPDOk 0x100 + 0x100 k + node, TPDOk 0x080 + 0x100 k
    + node), written with bit 30 set: no RTR allowed on the PDO (the gateway never requests a PDO with a remote
    frame; some devices take no other value, and CiA 301 leaves the bit to the device for an RPDO); the read-back
    ignores that bit, which a device may report either way. With `disable_unused`, PDOs n+1..4 that exist on
    the drive are made invalid so that none of the drive's default PDOs reaches the bus. A nonzero
    `rpdo_event_timer_ms` is written to each mapped RPDO's event timer (sub-index 5: the device's deadline
    monitoring of that RPDO) while the PDO is invalid. Raises ConfigurationCheckError, SdoAbortedError,
    HilgateTimeoutError, TransportError.
    """
    node = sdo.node_id
    for kind, maps, comm_base, map_base, cob_of, event_timer_ms in (
        ("RPDO", rpdos, 0x1400, 0x1600, rpdo_cob_id, rpdo_event_timer_ms),
        ("TPDO", tpdos, 0x1800, 0x1A00, tpdo_cob_id, 0),
    ):
        if len(maps) > MAX_PDOS:
            raise ValueError(f"node {node}: {len(maps)} {kind}s, at most {MAX_PDOS}")
        for k, entries in enumerate(maps, start=1):
            _configure_one(
                sdo,
                waiter,
                comm_index=comm_base + k - 1,
                map_index=map_base + k - 1,
                cob_id=cob_of(k, node),
                entries=entries,
                transmission_type=transmission_type,
                event_timer_ms=event_timer_ms,
            )
        if disable_unused:
            for k in range(len(maps) + 1, MAX_PDOS + 1):
                _disable_one(sdo, waiter, comm_base + k - 1)


# ---------------------------------------------------------------------------------------------------------
# Process image
# ---------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PdoSlot:
    """One PDO of one axis: where its bytes live in the image and where it goes on the bus."""

    axis: int  # index into the axes sequence
    number: int  # PDO number, 1-based
    bus: str
    cob_id: int
    fd: bool
    layout: PdoLayout
    group: int  # index of its layout group
    offset: int  # byte offset in the group's buffer
    size: int  # mapped bytes


class _Group:
    """All PDOs (of any axes) that share one layout: one buffer, one structured numpy view."""

    def __init__(self, layout: PdoLayout) -> None:
        self.layout = layout
        self.axes: list[int] = []
        self.buffer = bytearray()
        self.records: np.ndarray = np.zeros(0)
        self.view = memoryview(self.buffer)

    def freeze(self) -> None:
        size = self.layout.size
        self.buffer = bytearray(size * len(self.axes))
        self.view = memoryview(self.buffer)
        names, formats, offsets, offset = [], [], [], 0
        for i, (entry, signed) in enumerate(zip(self.layout.entries, self.layout.signed, strict=True)):
            names.append(f"f{i}")
            formats.append(f"<{'i' if signed else 'u'}{entry.bits // 8}")
            offsets.append(offset)
            offset += entry.bits // 8
        dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": size})
        self.records = np.frombuffer(self.buffer, dtype=dtype)  # a live view of the buffer

    def field(self, position: int) -> np.ndarray:
        return self.records[f"f{position}"]  # type: ignore[no-any-return]


def _key(entry: PdoEntry) -> tuple[int, int]:
    return entry.index, entry.subindex


class ProcessImage:
    """Every node's RPDO and TPDO data, with precompiled layouts (the "axes" of its names are its nodes).

    Inputs: `axes` (the nodes: their PDO maps, node ids, buses), `fd_buses`. Hot path (inside the cycle, never
    raises): `store_tpdo(slot, data)` (receive), `encode(slot)` / `encode_all()` (transmit), the
    callables made by `make_gather(s)` / `make_scatter` (per-node arrays in and out). Lookup of a received
    COB-ID: `tpdo_routes[bus][cob_id] -> slot index`.
    """

    def __init__(self, axes: Sequence[PdoNode], *, fd_buses: Sequence[str] | set[str] = ()) -> None:
        self.n_axes = len(axes)
        self.rpdo_slots: list[PdoSlot] = []
        self.tpdo_slots: list[PdoSlot] = []
        self.tpdo_routes: dict[str, dict[int, int]] = {}
        self._rx_groups: list[_Group] = []
        self._tx_groups: list[_Group] = []
        # (index, subindex) -> list of (group index, field position, axis) for every axis mapping it
        self._rx_fields: dict[tuple[int, int], list[tuple[int, int, int]]] = {}
        self._tx_fields: dict[tuple[int, int], list[tuple[int, int, int]]] = {}
        for direction in ("rx", "tx"):
            groups = self._rx_groups if direction == "rx" else self._tx_groups
            fields = self._rx_fields if direction == "rx" else self._tx_fields
            by_format: dict[tuple[tuple[int, int, int, bool], ...], int] = {}
            pending: list[tuple[int, int, str, int, bool, PdoLayout, int, int]] = []
            for a, axis in enumerate(axes):
                maps = axis.rpdos if direction == "rx" else axis.tpdos
                for k, entries in enumerate(maps, start=1):
                    layout = compile_layout(entries)
                    sig = tuple(
                        (e.index, e.subindex, e.bits, s)
                        for e, s in zip(layout.entries, layout.signed, strict=True)
                    )
                    g = by_format.get(sig)
                    if g is None:
                        g = by_format[sig] = len(groups)
                        groups.append(_Group(layout))
                    group = groups[g]
                    row = len(group.axes)
                    group.axes.append(a)
                    cob = rpdo_cob_id(k, axis.node_id) if direction == "rx" else tpdo_cob_id(k, axis.node_id)
                    pending.append((a, k, axis.bus, cob, axis.bus in fd_buses, group.layout, g, row))
                    for p, entry in enumerate(layout.entries):
                        fields.setdefault(_key(entry), []).append((g, p, a))
            for group in groups:
                group.freeze()
            slots = self.rpdo_slots if direction == "rx" else self.tpdo_slots
            for a, k, bus, cob, fd, layout, g, row in pending:
                slots.append(PdoSlot(a, k, bus, cob, fd, layout, g, row * layout.size, layout.size))
        for i, slot in enumerate(self.tpdo_slots):
            routes = self.tpdo_routes.setdefault(slot.bus, {})
            if slot.cob_id in routes:
                raise ValueError(f"TPDO COB-ID 0x{slot.cob_id:03X} used twice on bus {slot.bus!r}")
            routes[slot.cob_id] = i
        # hot-path tables: per slot (memoryview of its group buffer, start, end, accepted lengths)
        self._tx_spans = [
            (self._tx_groups[s.group].view, s.offset, s.offset + s.size, s.size, s.layout.frame_size)
            for s in self.tpdo_slots
        ]
        self._rx_spans = [
            (self._rx_groups[s.group].buffer, s.offset, s.offset + s.size) for s in self.rpdo_slots
        ]
        self.tpdo_axis = [s.axis for s in self.tpdo_slots]

    # -- description ----------------------------------------------------------------------------------
    @property
    def rx_keys(self) -> frozenset[tuple[int, int]]:
        return frozenset(self._rx_fields)

    @property
    def tx_keys(self) -> frozenset[tuple[int, int]]:
        return frozenset(self._tx_fields)

    def axes_mapping(self, key: tuple[int, int], *, tx: bool) -> list[int]:
        """The axes that map object `key` in their TPDOs (tx) or RPDOs."""
        return sorted({a for _, _, a in (self._tx_fields if tx else self._rx_fields).get(key, [])})

    # -- receive (hot path) ---------------------------------------------------------------------------
    def store_tpdo(self, slot: int, data: bytes | bytearray) -> bool:
        """Copy a received TPDO into the image; False (image unchanged) if its length is wrong."""
        view, start, end, size, frame_size = self._tx_spans[slot]
        n = len(data)
        if n == size:
            view[start:end] = data
            return True
        if n == frame_size:  # CAN FD padding to the next valid data length
            view[start:end] = data[:size]
            return True
        return False

    def tx_span(self, slot: int) -> tuple[bytearray, int, int, int, int]:
        """(buffer, start, end, size, frame_size) of TPDO slot `slot`, for hot-path receivers that inline
        `store_tpdo`: `buffer[start:end] = data` when len(data) is size (`data[:size]` when frame_size).
        Only same-length slice assignments: the buffer is exported to numpy and cannot be resized."""
        s = self.tpdo_slots[slot]
        group = self._tx_groups[s.group]
        return group.buffer, s.offset, s.offset + s.size, s.size, s.layout.frame_size

    def make_gather(
        self, key: tuple[int, int], out: np.ndarray, scale: np.ndarray | None = None, *, first: int = 0
    ) -> Callable[[], None]:
        """A callable that writes object `key` of every node mapping it into `out` (times `scale`, per
        node), leaving other elements untouched. `out` (C-contiguous float64, or int64 without `scale`) and
        `scale` have one element per node from node `first` on (nodes outside that range are not gathered)."""
        if out.ndim != 1 or not out.flags.c_contiguous:  # else reshape would copy: the gather would write there
            raise ValueError(f"make_gather: out must be a one-dimensional C-contiguous array (shape {out.shape})")
        if out.dtype == np.int64:
            if scale is not None:
                raise ValueError("make_gather: a scale needs a float64 out")
            return self.make_gathers([], np.zeros((0, len(out))), int_keys=[key], out_int=out.reshape(1, -1),
                                     first=first)
        return self.make_gathers([key], out.reshape(1, -1), None if scale is None else np.reshape(scale, (1, -1)),
                                 first=first)

    def make_gathers(
        self, keys: Sequence[tuple[int, int]], out: np.ndarray, scale: np.ndarray | None = None, *,
        int_keys: Sequence[tuple[int, int]] = (), out_int: np.ndarray | None = None, first: int = 0,
    ) -> Callable[[], None]:
        """One callable for several objects: object keys[k] of every node mapping it into row k of `out` (a
        C-contiguous 2-D float64 array) times row k of `scale` (default 1), and object int_keys[k] unscaled into
        row k of `out_int` (int64), one column per node from node `first` on; other elements are left
        untouched. Each TPDO layout holding any of them is decoded in one compiled call
        (`hilgate.fieldbus.kernels.gather_fields`). Raises ValueError for an array it cannot fill."""
        compile_all(("hilgate.fieldbus.kernels",))  # before any cycle
        n_out = out.shape[1] if out.ndim == 2 else -1
        if out_int is None:
            out_int = np.zeros((0, max(n_out, 0)), dtype=np.int64)
        for arr, dtype, rows in ((out, np.float64, len(keys)), (out_int, np.int64, len(int_keys))):
            if not (arr.ndim == 2 and arr.flags.c_contiguous and arr.flags.writeable and arr.dtype == dtype
                    and arr.shape == (rows, n_out)):
                raise ValueError(f"make_gathers: need writeable C-contiguous 2-D {np.dtype(dtype)} arrays of one "
                                 f"row per key ({rows}) and {n_out} columns, not {arr.dtype} {arr.shape}")
        if scale is None:
            factors = np.ones(out.shape)
        else:
            factors = np.array(np.broadcast_to(np.asarray(scale, dtype=np.float64), out.shape), order="C")
        wanted = [*((row, key) for row, key in enumerate(keys)), *((-1 - row, key) for row, key in enumerate(int_keys))]
        calls: list[tuple[np.ndarray, int, np.ndarray, np.ndarray]] = []
        for g, group in enumerate(self._tx_groups):
            layout = group.layout
            starts = np.cumsum([0] + [e.bits // 8 for e in layout.entries])
            # (offset, size, signed, row) per field of this layout that is wanted (an object appears at most
            # once in a layout)
            fields = sorted({(int(starts[p]), layout.entries[p].bits // 8, int(layout.signed[p]), row)
                             for row, key in wanted for gg, p, _ in self._tx_fields.get(key, []) if gg == g})
            nodes = np.asarray(group.axes, dtype=np.int64) - first
            nodes[(nodes < 0) | (nodes >= n_out)] = -1
            if fields and (nodes >= 0).any():
                calls.append((np.frombuffer(group.buffer, dtype=np.uint8), layout.size, nodes,
                              np.array(fields, dtype=np.int64).reshape(-1, 4)))

        def gather() -> None:
            for buffer, size, nodes, table in calls:
                gather_fields(buffer, size, nodes, table, factors, out, out_int)

        return gather

    def tx_values(self, key: tuple[int, int]) -> np.ndarray:
        """Raw integer values of a TPDO object per axis (0 for axes not mapping it). Not for the hot path."""
        out = np.zeros(self.n_axes, dtype=np.int64)
        self.make_gather(key, out)()
        return out

    # -- transmit (hot path) --------------------------------------------------------------------------
    def make_scatter(self, key: tuple[int, int]) -> Callable[[np.ndarray | list[int]], None]:
        """A callable taking one value per axis for RPDO object `key` (clipped to its field's range
        first when given as a numpy array of finite numbers; Python ints must already fit)."""
        parts: list[Callable[[np.ndarray | list[int]], None]] = []
        for g in sorted({g for g, _, _ in self._rx_fields.get(key, [])}):
            group = self._rx_groups[g]
            (p,) = {p for gg, p, _ in self._rx_fields[key] if gg == g}
            column = group.field(p)
            lo, hi = group.layout.lo[p], group.layout.hi[p]
            axes = np.asarray(group.axes, dtype=np.intp)
            full = len(axes) == self.n_axes and np.array_equal(axes, np.arange(self.n_axes))
            ax_list = axes.tolist()
            tmp = np.zeros(self.n_axes, dtype=np.int64)

            def part(
                values: np.ndarray | list[int],
                c: np.ndarray = column,
                lo: int = lo,
                hi: int = hi,
                ax: np.ndarray = axes,
                ax_list: list[int] = ax_list,
                full: bool = full,
                tmp: np.ndarray = tmp,
            ) -> None:
                if isinstance(values, np.ndarray):
                    # np.clip costs ~10 us on 9 values (numpy 2 Python-level dispatch); two ufuncs ~1 us
                    np.maximum(values, lo, out=tmp, casting="unsafe")
                    np.minimum(tmp, hi, out=tmp)
                    c[:] = tmp if full else tmp[ax]
                else:
                    c[:] = values if full else [values[i] for i in ax_list]

            parts.append(part)
        if len(parts) == 1:
            return parts[0]

        def scatter_all(values: np.ndarray | list[int]) -> None:
            for part_ in parts:
                part_(values)

        return scatter_all

    def rx_field_locations(self, key: tuple[int, int]) -> list[tuple[int, bytearray, int, str, int, int]]:
        """Where RPDO object `key` lives, for each axis mapping it: (axis, buffer, byte offset, struct
        format of the field with its '<', lo, hi), for hot-path writers using `struct.pack_into`."""
        out = []
        for g, p, a in self._rx_fields.get(key, []):
            group = self._rx_groups[g]
            layout = group.layout
            row = group.axes.index(a)
            offset = row * layout.size + sum(e.bits // 8 for e in layout.entries[:p])
            fmt = "<" + layout.struct.format.lstrip("<")[p]
            out.append((a, group.buffer, offset, fmt, layout.lo[p], layout.hi[p]))
        return out

    def set_rx(self, key: tuple[int, int], values: np.ndarray | list[int]) -> None:
        """Set RPDO object `key` for every axis mapping it (numpy values are clipped to the field)."""
        self.make_scatter(key)(values)

    def rx_values(self, key: tuple[int, int]) -> np.ndarray:
        """What will be sent for RPDO object `key`, per axis (0 for axes not mapping it)."""
        out = np.zeros(self.n_axes, dtype=np.int64)
        for g, p, a in self._rx_fields.get(key, []):
            group = self._rx_groups[g]
            out[a] = group.field(p)[group.axes.index(a)]
        return out

    def rx_span(self, slot: int) -> tuple[bytearray, int, int]:
        """(buffer, start, end) of RPDO slot `slot`: `buffer[start:end]` is its data (hot-path senders)."""
        return self._rx_spans[slot]

    def encode(self, slot: int) -> bytearray:
        """The data of RPDO slot `slot` (a fresh copy)."""
        buf, start, end = self._rx_spans[slot]
        return buf[start:end]

    def encode_all(self) -> list[bytearray]:
        """The data of every RPDO, in `rpdo_slots` order."""
        return [buf[start:end] for buf, start, end in self._rx_spans]


AGE_NEVER = 1 << 40  # a TPDO age before the first TPDO


class TpdoAges:
    """Per node of a process image: collect() calls since the oldest of its TPDOs was last received.

    The receiver marks every stored TPDO: `stamps[slot] = stamp` between `begin()` and `end()`; `end()`
    counts the slots marked (`n_fresh`, the distinct slots fresh this collect), ages every slot not marked
    and gives each node the age of its oldest TPDO in `per_node`. The usual cycle (every TPDO came) costs
    one count and one comparison.
    `reset()` (NMT start) makes every age 0: ages count from there."""

    def __init__(self, image: ProcessImage, n_nodes: int) -> None:
        slots = image.tpdo_slots
        n_slots = self.n_slots = len(slots)
        self._slot_age = np.full(n_slots + 1, AGE_NEVER, dtype=np.int64)
        self._slot_age[n_slots] = 0  # padding slot for nodes with fewer TPDOs
        self._slot_age_real = self._slot_age[:n_slots]
        self.per_node = np.full(n_nodes, AGE_NEVER, dtype=np.int64)
        counts = [0] * n_nodes
        for s in slots:
            counts[s.axis] += 1
        width = max(max(counts, default=1), 1)
        matrix = np.full((n_nodes, width), n_slots, dtype=np.intp)
        fill = [0] * n_nodes
        for i, s in enumerate(slots):
            matrix[s.axis, fill[s.axis]] = i
            fill[s.axis] += 1
        self._node_slots = matrix
        in_order = [s.axis for s in slots] == sorted(s.axis for s in slots)
        self._by_node: np.ndarray | None = None
        if len(set(counts)) == 1 and in_order and counts and counts[0] > 0:
            m = counts[0]
            view = self._slot_age[: n_nodes * m]
            self._by_node = view if m == 1 else view.reshape(n_nodes, m)
        self.stamps: list[int] = [-1] * n_slots
        self.stamp = 0
        self.n_fresh = 0
        self._zero = False  # every slot age (and per_node) is 0

    def reset(self) -> None:
        self._slot_age_real.fill(0)
        self.per_node.fill(0)
        self._zero = True

    def begin(self) -> None:
        self.stamp += 1
        self.n_fresh = 0

    def end(self) -> bool:
        """Ages the slots not marked since `begin()`; returns True when every TPDO came (every age is 0)."""
        self.n_fresh = self.stamps.count(self.stamp)
        if self.n_fresh == self.n_slots:  # the usual cycle: every TPDO came, every age is 0
            if not self._zero:
                self._slot_age_real.fill(0)
                self.per_node.fill(0)
                self._zero = True
            return True
        self._zero = False
        age = self._slot_age
        np.add(self._slot_age_real, 1, out=self._slot_age_real)
        if self.n_fresh:
            stamp = self.stamp
            age[[s for s, seen in enumerate(self.stamps) if seen == stamp]] = 0
        if self._by_node is not None:  # every node has m TPDOs, stored node after node
            if self._by_node.ndim == 1:
                np.copyto(self.per_node, self._by_node)
            else:
                np.max(self._by_node, axis=1, out=self.per_node)
        else:
            np.max(age[self._node_slots], axis=1, out=self.per_node)
        return False
