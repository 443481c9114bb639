"""PDO configuration over SDO (order of the CiA-301 steps, read-back of every value, absent PDOs) against
canopen's SDO server, and the ProcessImage against the codec's struct layouts (hypothesis)."""

from __future__ import annotations

import struct
from collections.abc import Iterator
from dataclasses import dataclass

import canopen
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_fieldbus_support import axis_spec, make_od, unique_channel

from hilgate.errors import ConfigurationCheckError
from hilgate.fieldbus.axis_spec import DEFAULT_RPDOS, DEFAULT_TPDOS_CLASSIC, DEFAULT_TPDOS_FD, PdoEntry
from hilgate.fieldbus.codec import compile_layout
from hilgate.fieldbus.pdo import ProcessImage, configure_pdos
from hilgate.fieldbus.sdo import SdoClient
from hilgate.fieldbus.waiter import LockstepWaiter
from hilgate.transport import LoopbackBus, drain

NODE = 5


@dataclass
class Server:
    client: SdoClient
    waiter: LockstepWaiter
    node: canopen.LocalNode
    log: list[tuple[str, int, int, int | None]]  # ("W"|"R", index, subindex, value)


def _decode_request(data: bytes) -> tuple[str, int, int, int | None] | None:
    """Independent decoding of the two requests configure_pdos sends: expedited download, upload."""
    cmd, index, sub = struct.unpack_from("<BHB", data)
    if cmd & 0xE3 == 0x23:  # initiate download, expedited, size indicated
        n = 4 - ((cmd >> 2) & 3)
        return "W", index, sub, int.from_bytes(data[4 : 4 + n], "little")
    if cmd == 0x40:
        return "R", index, sub, None
    return None


@pytest.fixture
def server(request) -> Iterator[Server]:
    n_pdos = getattr(request, "param", 4)
    ch = unique_channel("pdo")
    client_bus, server_bus = LoopbackBus(ch), LoopbackBus(ch)
    network = canopen.Network(server_bus)
    node = canopen.LocalNode(NODE, make_od(NODE, n_pdos=n_pdos))
    node._write_callbacks.clear()
    network.add_node(node)
    log: list[tuple[str, int, int, int | None]] = []

    def poll(now_s: float) -> None:
        for can_id, data, ts in drain(server_bus):
            entry = _decode_request(data)
            if entry is not None:
                log.append(entry)
            network.notify(can_id, bytearray(data), ts)

    yield Server(SdoClient(client_bus, NODE, timeout_s=0.05), LockstepWaiter(poll, step_s=0.001), node, log)
    client_bus.shutdown()
    server_bus.shutdown()


def stored(node: canopen.LocalNode, index: int, sub: int) -> int:
    return int.from_bytes(node.get_data(index, sub), "little")


def test_configure_order_and_read_back(server: Server) -> None:
    configure_pdos(server.client, server.waiter, rpdos=DEFAULT_RPDOS, tpdos=DEFAULT_TPDOS_CLASSIC)
    writes = [(i, s, v) for kind, i, s, v in server.log if kind == "W"]
    rpdo1 = [
        (0x1400, 1, 0xC000_0205),  # COB-ID invalid (bit 30: no RTR)
        (0x1400, 2, 1),  # synchronous, every SYNC
        (0x1600, 0, 0),  # mapping count 0
        (0x1600, 1, 0x6040_0010),
        (0x1600, 2, 0x6071_0010),
        (0x1600, 0, 2),
        (0x1400, 1, 0x4000_0205),  # valid
    ]
    assert writes[: len(rpdo1)] == rpdo1
    # every write is read back right after
    for n, (kind, i, s, _) in enumerate(server.log):
        if kind == "W":
            assert server.log[n + 1][:3] == ("R", i, s)
    tpdo2 = [
        (0x1801, 1, 0xC000_0285),
        (0x1801, 2, 1),
        (0x1A01, 0, 0),
        (0x1A01, 1, 0x606C_0020),
        (0x1A01, 2, 0x6077_0010),
        (0x1A01, 0, 2),
        (0x1801, 1, 0x4000_0285),
    ]
    i = writes.index(tpdo2[0])
    assert writes[i : i + len(tpdo2)] == tpdo2
    node = server.node
    assert stored(node, 0x1800, 1) == 0x4000_0185 and stored(node, 0x1A00, 0) == 2
    assert stored(node, 0x1A00, 1) == 0x6041_0010 and stored(node, 0x1A00, 2) == 0x6064_0020
    # unused PDOs (RPDO2..4, TPDO3..4) stay or are made invalid
    for index in (0x1401, 0x1402, 0x1403, 0x1802, 0x1803):
        assert stored(node, index, 1) & 0x8000_0000


def test_an_rpdo_event_timer_is_written_while_the_rpdo_is_invalid_and_only_on_rpdos(server: Server) -> None:
    configure_pdos(server.client, server.waiter, rpdos=DEFAULT_RPDOS, tpdos=DEFAULT_TPDOS_CLASSIC,
                   rpdo_event_timer_ms=10)
    writes = [(i, s, v) for kind, i, s, v in server.log if kind == "W"]
    assert writes[:3] == [(0x1400, 1, 0xC000_0205), (0x1400, 2, 1), (0x1400, 5, 10)]
    assert [w for w in writes if w[1] == 5] == [(0x1400, 5, 10)]
    assert stored(server.node, 0x1400, 5) == 10


def test_configure_disables_default_pdos_not_in_the_map(server: Server) -> None:
    node = server.node
    node.set_data(0x1801, 1, struct.pack("<I", 0x285))  # TPDO2 valid by default on this drive
    configure_pdos(server.client, server.waiter, rpdos=DEFAULT_RPDOS, tpdos=DEFAULT_TPDOS_FD)
    assert stored(node, 0x1801, 1) == 0x8000_0285
    assert stored(node, 0x1A00, 0) == 4


def test_changing_a_valid_cob_id_invalidates_first(server: Server) -> None:
    node = server.node
    node.set_data(0x1400, 1, struct.pack("<I", 0x333))  # valid, but not the id we want
    configure_pdos(server.client, server.waiter, rpdos=DEFAULT_RPDOS, tpdos=DEFAULT_TPDOS_CLASSIC)
    writes = [(i, s, v) for kind, i, s, v in server.log if kind == "W"]
    assert writes[:2] == [(0x1400, 1, 0x8000_0333), (0x1400, 1, 0xC000_0205)]
    assert stored(node, 0x1400, 1) == 0x4000_0205


@pytest.mark.parametrize("server", [1], indirect=True)
def test_absent_pdos_are_skipped(server: Server) -> None:
    configure_pdos(server.client, server.waiter, rpdos=DEFAULT_RPDOS, tpdos=DEFAULT_TPDOS_FD)
    assert stored(server.node, 0x1A00, 0) == 4


def test_read_back_mismatch_names_node_and_object(server: Server) -> None:
    server.node.add_read_callback(
        lambda index, subindex, od: 0x60400008 if (index, subindex) == (0x1600, 1) else None
    )
    with pytest.raises(
        ConfigurationCheckError, match=r"node 5 object 0x1600:01: wrote 0x60400010, read back 0x60400008"
    ):
        configure_pdos(server.client, server.waiter, rpdos=DEFAULT_RPDOS, tpdos=DEFAULT_TPDOS_CLASSIC)


def test_rtr_bit_is_not_a_mismatch(server: Server) -> None:
    def force_no_rtr(index: int, subindex: int, od: object) -> int | None:
        if 0x1800 <= index <= 0x1803 and subindex == 1:
            return (
                int.from_bytes(server.node.data_store.get(index, {}).get(1, b"\x00\x00\x00\x80"), "little")
                | 0x4000_0000
            )
        return None

    server.node.add_read_callback(force_no_rtr)
    configure_pdos(server.client, server.waiter, rpdos=DEFAULT_RPDOS, tpdos=DEFAULT_TPDOS_CLASSIC)


# ------------------------------------------------------------------------------------------ process image

RX_POOL = [
    PdoEntry(0x6040, 0, 16),
    PdoEntry(0x6071, 0, 16),
    PdoEntry(0x60B2, 0, 16),
    PdoEntry(0x60FF, 0, 32),
    PdoEntry(0x2000, 1, 8),
    PdoEntry(0x2000, 2, 32),
]
TX_POOL = [
    PdoEntry(0x6041, 0, 16),
    PdoEntry(0x6064, 0, 32),
    PdoEntry(0x606C, 0, 32),
    PdoEntry(0x6077, 0, 16),
    PdoEntry(0x6078, 0, 16),
    PdoEntry(0x60F4, 0, 32),
    PdoEntry(0x2001, 0, 8),
]


@st.composite
def maps(draw: st.DrawFn, pool: list[PdoEntry]) -> tuple[tuple[PdoEntry, ...], ...]:
    chosen = draw(st.permutations(pool))[: draw(st.integers(1, len(pool)))]
    cuts = sorted(draw(st.sets(st.integers(1, max(1, len(chosen) - 1)), max_size=3)))
    parts, start = [], 0
    for cut in [*cuts, len(chosen)]:
        if cut > start:
            parts.append(tuple(chosen[start:cut]))
            start = cut
    parts = [p for p in parts if sum(e.bits for e in p) <= 64] or [tuple(chosen[:1])]
    return tuple(parts[:4])


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(maps(RX_POOL), maps(TX_POOL)), min_size=1, max_size=9), st.data())
def test_process_image_matches_struct_layouts(axes_maps, data: st.DataObject) -> None:
    axes = [axis_spec(f"a{i}", i + 1, "b", rpdos=rx, tpdos=tx) for i, (rx, tx) in enumerate(axes_maps)]
    image = ProcessImage(axes)
    n = len(axes)
    # transmit: set every RPDO object for every axis, compare with layout.pack per slot
    values: dict[tuple[int, int], list[int]] = {}
    for e in RX_POOL:
        layout = compile_layout([e])
        values[(e.index, e.subindex)] = [data.draw(st.integers(layout.lo[0], layout.hi[0])) for _ in range(n)]
        image.set_rx((e.index, e.subindex), np.array(values[(e.index, e.subindex)]))
    encoded = image.encode_all()
    assert len(encoded) == sum(len(a.rpdos) for a in axes)
    for slot, frame in zip(image.rpdo_slots, encoded, strict=True):
        want = slot.layout.pack([values[(e.index, e.subindex)][slot.axis] for e in slot.layout.entries])
        assert bytes(frame) == want
        assert slot.cob_id == 0x100 + 0x100 * slot.number + axes[slot.axis].node_id
    # receive: random frames per TPDO slot, compare gathered columns with layout.unpack
    expect: dict[tuple[int, int], np.ndarray] = {}
    for i, slot in enumerate(image.tpdo_slots):
        fields = [
            data.draw(st.integers(lo, hi)) for lo, hi in zip(slot.layout.lo, slot.layout.hi, strict=True)
        ]
        tpdo = slot.layout.pack(fields)
        assert image.store_tpdo(i, tpdo)
        assert image.tpdo_routes["b"][slot.cob_id] == i
        for e, v in zip(slot.layout.entries, slot.layout.unpack(tpdo), strict=True):
            expect.setdefault((e.index, e.subindex), np.zeros(n, dtype=np.int64))[slot.axis] = v
    for key, column in expect.items():
        np.testing.assert_array_equal(image.tx_values(key), column)


def test_gather_scales_and_rejects_wrong_lengths() -> None:
    axes = [axis_spec(f"a{i}", i + 1, "b", fd=True) for i in range(3)]
    image = ProcessImage(axes, fd_buses={"b"})
    assert [s.size for s in image.tpdo_slots] == [12, 12, 12]
    for i in range(3):
        assert image.store_tpdo(i, struct.pack("<HiiH", 0x37, 16384 * (i + 1), -8192, 100))
    assert not image.store_tpdo(0, bytes(11))
    assert not image.store_tpdo(0, bytes(16))
    out = np.full(3, np.nan)
    image.make_gather((0x6064, 0), out, np.full(3, 2 * np.pi / 16384))()
    np.testing.assert_allclose(out, [2 * np.pi, 4 * np.pi, 6 * np.pi])
    assert image.tx_values((0x6041, 0)).tolist() == [0x37] * 3
    assert image.tx_values((0x6077, 0)).tolist() == [100] * 3


def test_fd_padding_accepted() -> None:
    ten = (PdoEntry(0x6041, 0, 16), PdoEntry(0x6064, 0, 32), PdoEntry(0x606C, 0, 32))
    image = ProcessImage([axis_spec("a", 1, "b", tpdos=(ten,))], fd_buses={"b"})
    assert image.store_tpdo(0, struct.pack("<Hii", 0x27, -5, 7) + b"\xaa\xbb")  # padded to 12
    assert image.tx_values((0x606C, 0)).tolist() == [7]
    assert not image.store_tpdo(0, bytes(11))


def test_scatter_clips_numpy_values_to_the_field() -> None:
    image = ProcessImage([axis_spec(f"a{i}", i + 1, "b") for i in range(2)])
    image.set_rx((0x6071, 0), np.array([100000, -100000]))
    assert image.rx_values((0x6071, 0)).tolist() == [32767, -32768]
    image.set_rx((0x6040, 0), [0x0F, 0x06])
    assert [bytes(f) for f in image.encode_all()] == [
        struct.pack("<Hh", 0x0F, 32767),
        struct.pack("<Hh", 0x06, -32768),
    ]


WIDE_POOL = [  # every width, signed and unsigned, 64-bit values beyond 2**63 among them
    PdoEntry(0x2100, 1, 8, signed=True), PdoEntry(0x2100, 2, 8, signed=False), PdoEntry(0x2100, 3, 16, signed=True),
    PdoEntry(0x2100, 4, 16, signed=False), PdoEntry(0x2100, 5, 32, signed=True),
    PdoEntry(0x2100, 6, 32, signed=False), PdoEntry(0x2100, 7, 64, signed=True),
    PdoEntry(0x2100, 8, 64, signed=False)]


@settings(max_examples=40, deadline=None)
@given(st.lists(maps(WIDE_POOL), min_size=1, max_size=6), st.integers(0, 3), st.data())
def test_compiled_gathers_match_the_struct_codec(tx_maps, first: int, data: st.DataObject) -> None:
    """make_gather / make_gathers (the compiled decoder) against the codec's struct unpacking of the same bytes:
    unscaled integers exactly; scaled floats as float(value) * scale, bit for bit (one rounding of a 64-bit
    value); nodes before `first` and objects a node does not map left untouched."""
    axes = [axis_spec(f"a{i}", i + 1, "b", tpdos=tx) for i, tx in enumerate(tx_maps)]
    image = ProcessImage(axes)
    n = len(axes)
    first = min(first, n - 1)
    raw: dict[tuple[int, int], dict[int, int]] = {}
    for i, slot in enumerate(image.tpdo_slots):
        tpdo = slot.layout.pack([data.draw(st.one_of(st.sampled_from([lo, hi, 0, hi // 2 + 1]), st.integers(lo, hi)))
                                 for lo, hi in zip(slot.layout.lo, slot.layout.hi, strict=True)])
        assert image.store_tpdo(i, tpdo)
        for e, v in zip(slot.layout.entries, slot.layout.unpack(tpdo), strict=True):
            raw.setdefault((e.index, e.subindex), {})[slot.axis] = v
    keys = [(e.index, e.subindex) for e in WIDE_POOL]
    scale = np.array([[data.draw(st.sampled_from([1.0, -2.5e-3, 2 * np.pi / 16384, 1e-9])) for _ in range(n - first)]
                      for _ in keys])
    out = np.full((len(keys), n - first), -7.0)
    ints = np.full((len(keys), n - first), -7, dtype=np.int64)
    image.make_gathers(keys, out, scale, int_keys=keys, out_int=ints, first=first)()  # both kinds in one call
    for k, key in enumerate(keys):
        single = np.full(n - first, -7.0)
        image.make_gather(key, single, scale[k], first=first)()
        single_int = np.full(n - first, -7, dtype=np.int64)
        image.make_gather(key, single_int, first=first)()
        assert single_int.tolist() == ints[k].tolist()
        for a in range(first, n):
            value = raw.get(key, {}).get(a)
            want = -7.0 if value is None else float(value) * scale[k, a - first]
            assert out[k, a - first] == want and single[a - first] == want
            assert ints[k, a - first] == (-7 if value is None else (value + (1 << 63)) % (1 << 64) - (1 << 63))


def test_gathers_refuse_outputs_they_cannot_fill() -> None:
    image = ProcessImage([axis_spec("a", 1, "b", fd=True)], fd_buses={"b"})
    with pytest.raises(ValueError, match="float64 arrays"):
        image.make_gather((0x6064, 0), np.zeros(1, dtype=np.float32))
    with pytest.raises(ValueError, match="a scale needs a float64"):
        image.make_gather((0x6064, 0), np.zeros(1, dtype=np.int64), np.ones(1))
    with pytest.raises(ValueError, match="C-contiguous"):
        image.make_gather((0x6064, 0), np.zeros(4)[::2])
    with pytest.raises(ValueError, match="one row per key"):
        image.make_gathers([(0x6064, 0), (0x606C, 0)], np.zeros((1, 1)))
