"""Master hot path against independent references: set_torque_nm against the numpy formula (per mille of
0x6076, clip to 0x6072, NaN/inf -> 0, round half to even), RPDO bytes for the default mapping and for
mappings that take the general path, TPDO ages with missing and repeated TPDOs, heartbeat timeouts
against a per-node model, and the same cycle on a bus that is not a LoopbackBus."""

from __future__ import annotations

import random
import struct
from collections.abc import Iterator
from contextlib import contextmanager

import can
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_fieldbus_support import axis_spec, unique_channel

from hilgate.fieldbus.axis_spec import PdoEntry
from hilgate.fieldbus.cia402 import State402
from hilgate.fieldbus.events import HeartbeatTimeoutEvent
from hilgate.fieldbus.master import Lifecycle, Master
from hilgate.transport import LoopbackBus, drain, make_message

PERIOD = 0.0005
CW, TQ = PdoEntry(0x6040, 0, 16), PdoEntry(0x6071, 0, 16)
MODES = PdoEntry(0x6060, 0, 8)  # modes of operation, never written by the master: stays 0


@contextmanager
def started(axes: list, *, plain: bool = False) -> Iterator[tuple[Master, dict[str, can.BusABC]]]:
    """An ACTIVE master (no drives: boot/configure skipped) and one peer endpoint per bus. `plain`: the
    master's buses are python-can `virtual` buses, not LoopbackBus (the generic receive/send path)."""
    names = sorted({a.bus for a in axes})
    channels = {n: unique_channel(f"hot-{n}") for n in names}
    if plain:
        mine = {n: can.Bus(interface="virtual", channel=channels[n]) for n in names}
        peers = {n: can.Bus(interface="virtual", channel=channels[n]) for n in names}
    else:
        mine = {n: LoopbackBus(channels[n]) for n in names}
        peers = {n: LoopbackBus(channels[n]) for n in names}
    try:
        master = Master(buses=mine, axes=axes, period_s=PERIOD, master_heartbeat_ms=0)
        master.lifecycle = Lifecycle.CONFIGURED
        master.start()
        for bus in peers.values():
            list(drain(bus))  # the NMT start
        yield master, peers
    finally:
        for bus in (*mine.values(), *peers.values()):
            bus.shutdown()


def report_states(master: Master, peers: dict[str, can.BusABC], statuswords: list[int]) -> None:
    """One TPDO with the statusword from every axis (statusword first in its mapping), then collect."""
    for a, word in zip(master.axes, statuswords, strict=True):
        k, layout = next((k, m) for k, m in enumerate(a.tpdos, start=1) if m[0].index == 0x6041)
        size = sum(e.bits for e in layout) // 8
        data = struct.pack("<H", word) + bytes(size - 2)
        peers[a.bus].send(make_message(0x080 + 0x100 * k + a.node_id, data))
    master.collect(0.0)


def reference_permille(torques: np.ndarray, rated_mnm: list[int], max_permille: list[int]) -> tuple:
    """The conversion as numpy states it (what the master did before its Python-list hot path)."""
    with np.errstate(over="ignore", invalid="ignore"):
        tmp = torques * np.array([1e6 / r for r in rated_mnm])
    invalid = ~np.isfinite(tmp)
    tmp[invalid] = 0.0
    hi = np.array(max_permille, dtype=float)
    clipped = np.maximum(np.minimum(tmp, hi), -hi)
    return np.rint(clipped).astype(np.int64), clipped != tmp, invalid


_TORQUE = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-3.0, 3.0),
    st.sampled_from([0.0, -0.0, 0.00025, -0.00075, 1.5, -1.5, 1.50025, 1e308, -1e308, 5e-324]),
)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.lists(_TORQUE, min_size=3, max_size=3), min_size=1, max_size=4))
def test_set_torque_nm_is_the_numpy_formula(series: list[list[float]]) -> None:
    rated, limit = [500, 250, 1000], [3000, 1500, 32767]
    axes = [
        axis_spec(f"m{i}", i + 1, "b0", rated_torque_mnm=r, max_torque_permille=m)
        for i, (r, m) in enumerate(zip(rated, limit, strict=True))
    ]
    with started(axes) as (master, _):
        invalid_count = clipped_count = 0
        for torques in series:
            t = np.array(torques)
            want, want_clipped, want_invalid = reference_permille(t.copy(), rated, limit)
            assert master.set_torque_nm(t) is (not want_invalid.any())
            assert master.torque_permille.tolist() == want.tolist()
            assert master.torque_clipped.tolist() == want_clipped.tolist()
            assert master.torque_invalid.tolist() == want_invalid.tolist()
            invalid_count += int(want_invalid.sum())
            clipped_count += int(want_clipped.sum())
        assert master.counters["torque_invalid"] == invalid_count
        assert master.counters["torque_clipped"] == clipped_count


def test_set_torque_nm_takes_lists_and_refuses_bad_input() -> None:
    axes = [axis_spec(f"m{i}", i + 1, "b0") for i in range(3)]
    with started(axes) as (master, _):
        assert master.set_torque_nm([0.5, -0.5, 0.0015]) is True
        assert master.torque_permille.tolist() == [1000, -1000, 3]
        for bad in ([1.0, 2.0], "abc", [[1.0, 2.0, 3.0]], None):
            assert master.set_torque_nm(bad) is False
        assert master.torque_permille.tolist() == [1000, -1000, 3]
        assert master.counters["torque_invalid"] == 4 * 3


@pytest.mark.parametrize(
    "rpdos",
    [
        ((CW, TQ),),  # default: the fast path
        ((TQ, CW),),  # torque first
        ((CW, TQ, MODES),),  # a field the master does not write
        ((CW,), (TQ,)),  # two RPDOs
        ((CW,),),  # no torque mapped
    ],
    ids=["default", "reversed", "extra-field", "two-rpdos", "no-torque"],
)
@pytest.mark.parametrize("plain", [False, True], ids=["loopback", "virtual"])
def test_rpdo_bytes_for_any_mapping(rpdos: tuple, plain: bool) -> None:
    axes = [axis_spec(f"m{i}", i + 1, "b0" if i < 2 else "b1", rpdos=rpdos) for i in range(3)]
    with started(axes, plain=plain) as (master, peers):
        assert (master.servo._rpdo_fast is not None) == (rpdos == ((CW, TQ),))  # which path runs
        master.request_state(State402.OPERATION_ENABLED)
        report_states(master, peers, [0x0037, 0x0037, 0x0033])  # the third is only switched on: torque 0
        assert master.state[0] is State402.OPERATION_ENABLED and master.state[2] is State402.SWITCHED_ON
        master.set_torque_nm(np.array([0.25, -1.0, 2.0]))
        assert master.send_rpdos(0.0) is True
        got = {cob: data for bus in peers.values() for cob, data, _ in drain(bus)}
        values = {0x6040: [0x0F, 0x0F, 0x0F], 0x6071: [500, -2000, 0], 0x6060: [0, 0, 0]}  # 4: enable
        want = {}
        for a in range(3):
            for k, entries in enumerate(rpdos, start=1):
                fmt = "<" + "".join({0x6040: "H", 0x6071: "h", 0x6060: "b"}[e.index] for e in entries)
                want[0x100 + 0x100 * k + a + 1] = struct.pack(fmt, *(values[e.index][a] for e in entries))
        assert got == want
        assert master.counters["rpdo_tx"] == len(want) and master.counters["send_errors"] == 0


@pytest.mark.parametrize("n", [3, 9, 10])
def test_the_one_call_rpdo_packing_of_9_and_10_axes(n: int) -> None:
    """The default mapping's one-call packing for any axis count (9 axes: pack of 18 values; 10: pack_into, so that
    no call has 20 positional arguments): the bytes of the per-axis formula."""
    axes = [axis_spec(f"m{i}", i + 1, "b0" if i % 2 else "b1") for i in range(n)]
    with started(axes) as (master, peers):
        assert master.servo._rpdo_fast is not None
        master.request_state(State402.OPERATION_ENABLED)
        report_states(master, peers, [0x0037] * n)
        torques = [((-1) ** a) * 0.01 * (a + 1) for a in range(n)]
        master.set_torque_nm(np.array(torques))
        assert master.send_rpdos(0.0) is True
        got = {cob: data for bus in peers.values() for cob, data, _ in drain(bus)}
        want = {0x200 + a + 1: struct.pack("<Hh", 0x0F, int(master.torque_permille[a])) for a in range(n)}
        assert got == want and all(int(master.torque_permille[a]) != 0 for a in range(n))


def test_sending_the_rpdos_of_9_axes_keeps_no_memory() -> None:
    """With the garbage collector off, as in the cycle loop: the RPDOs of 300 cycles leave nothing allocated behind
    (CPython 3.11 keeps every freed 20-item tuple; a 20-argument call each cycle kept one per cycle)."""
    import gc
    import tracemalloc

    axes = [axis_spec(f"m{i}", i + 1, "b0") for i in range(9)]
    with started(axes) as (master, peers):
        master.request_state(State402.OPERATION_ENABLED)
        report_states(master, peers, [0x0037] * 9)
        master.set_torque_nm(np.full(9, 0.1))
        bus = peers["b0"]
        was = gc.isenabled()
        gc.disable()
        tracemalloc.start()
        try:
            for _ in range(20):  # warm (first-call caches)
                master.send_rpdos(0.0)
                list(drain(bus))
            before = tracemalloc.take_snapshot()
            for _ in range(300):
                master.send_rpdos(0.0)
                list(drain(bus))
            after = tracemalloc.take_snapshot()
        finally:
            tracemalloc.stop()
            if was:
                gc.enable()
        grown = [d for d in after.compare_to(before, "filename") if "servo.py" in d.traceback[0].filename]
        assert sum(d.count_diff for d in grown) < 30, grown


def test_rpdo_torque_outside_its_field_is_clipped_not_raised() -> None:
    """A per-mille torque written into `torque_permille` around set_torque_nm, beyond the 16-bit field: the
    one-call packing of the default mapping cannot take it; the RPDOs still go out, clipped to the field."""
    axes = [axis_spec(f"m{i}", i + 1, "b0") for i in range(3)]
    with started(axes) as (master, peers):
        assert master.servo._rpdo_fast is not None
        master.request_state(State402.OPERATION_ENABLED)
        report_states(master, peers, [0x0037] * 3)
        master.torque_permille[:] = [40000, -40000, 7]
        assert master.send_rpdos(0.0) is True
        got = {cob: data for cob, data, _ in drain(peers["b0"])}
        assert got == {0x201: struct.pack("<Hh", 0x0F, 32767), 0x202: struct.pack("<Hh", 0x0F, -32768),
                       0x203: struct.pack("<Hh", 0x0F, 7)}
        master.torque_permille[:] = [1, 2, 3]  # and back to the one-call packing
        assert master.send_rpdos(0.0) is True
        assert [data for _, data, _ in drain(peers["b0"])] == [struct.pack("<Hh", 0x0F, t) for t in (1, 2, 3)]


def test_set_torque_nm_takes_the_same_array_again_after_it_changed() -> None:
    """The array of the last call is not checked again, unless it no longer is what the kernel takes."""
    axes = [axis_spec(f"m{i}", i + 1, "b0") for i in range(3)]
    with started(axes) as (master, _):
        torques = np.array([0.5, -0.5, 0.25])
        assert master.set_torque_nm(torques) is True
        torques[0] = 0.1
        assert master.set_torque_nm(torques) is True and master.torque_permille.tolist() == [200, -1000, 500]
        torques.flags.writeable = False  # the kernel takes writeable arrays only: a copy is converted
        assert master.set_torque_nm(torques) is True and master.torque_permille.tolist() == [200, -1000, 500]
        torques.flags.writeable = True
        torques[1] = 0.0
        assert master.set_torque_nm(torques) is True and master.torque_permille.tolist() == [200, 0, 500]
        assert master.set_torque_nm(np.array([0.5, 0.5])) is False  # the wrong shape: refused


@pytest.mark.parametrize("plain", [False, True], ids=["loopback", "virtual"])
def test_send_errors_are_counted_per_frame(plain: bool) -> None:
    axes = [axis_spec(f"m{i}", i + 1, "b0" if i < 2 else "b1") for i in range(3)]
    with started(axes, plain=plain) as (master, peers):
        master.buses["b0"].shutdown()  # both its RPDOs fail, b1's goes out
        assert master.send_rpdos(0.0) is False
        assert master.counters["send_errors"] == 2 and master.counters["rpdo_tx"] == 1
        assert [cob for cob, _, _ in drain(peers["b1"])] == [0x203]


@pytest.mark.parametrize("plain", [False, True], ids=["loopback", "virtual"])
def test_tpdo_ages_missing_repeated_and_malformed(plain: bool) -> None:
    axes = [axis_spec(f"m{i}", i + 1, "b0") for i in range(3)]  # classic: TPDO1 + TPDO2 per axis
    with started(axes, plain=plain) as (master, peers):
        bus = peers["b0"]
        never = master.tpdo_age_cycles[0]
        master.collect(0.0)
        assert master.tpdo_age_cycles.tolist() == [never + 1] * 3 and master.tpdo_all_fresh is False
        all_tpdos = [(0x080 + 0x100 * k + n, bytes(6)) for n in (1, 2, 3) for k in (1, 2)]
        for cob, data in all_tpdos:
            bus.send(make_message(cob, data))
        master.collect(0.0)
        assert master.tpdo_age_cycles.tolist() == [0, 0, 0] and master.tpdo_all_fresh is True
        for cycle in range(1, 4):  # axis 2 loses TPDO2; axis 1 sends TPDO1 twice, TPDO2 malformed
            for cob, data in all_tpdos:
                if cob == 0x282:
                    bus.send(make_message(cob, bytes(5)))
                    continue
                if cob != 0x283:
                    bus.send(make_message(cob, data))
            bus.send(make_message(0x182, bytes(6)))
            master.collect(0.0)
            assert master.tpdo_age_cycles.tolist() == [0, cycle, cycle] and master.tpdo_all_fresh is False
        assert master.counters["malformed"] == 3
        for cob, data in all_tpdos:
            bus.send(make_message(cob, data))
        master.collect(0.0)
        assert master.tpdo_age_cycles.tolist() == [0, 0, 0]


@pytest.mark.parametrize("plain", [False, True], ids=["loopback", "virtual"])
def test_a_classic_bus_master_ignores_can_fd_frames_and_counts_them(plain: bool) -> None:
    """A classic controller cannot receive CAN FD frames: on a classic bus a TPDO or an EMCY sent as FD is not
    taken (an emulated bus carries it; a wrong `fd` in a rig must not go unnoticed)."""
    from hilgate.fieldbus.emcy import EmcyEvent

    axes = [axis_spec(f"m{i}", i + 1, "b0") for i in range(2)]  # classic: TPDO1 + TPDO2 per axis
    with started(axes, plain=plain) as (master, peers):
        bus = peers["b0"]
        never = int(master.tpdo_age_cycles[0])
        for cob in (0x181, 0x281, 0x182, 0x282):
            bus.send(make_message(cob, bytes(6), fd=True))
        bus.send(make_message(0x081, bytes.fromhex("1082010000000000"), fd=True))  # EMCY 0x8210 as FD
        master.collect(0.0)
        assert master.tpdo_age_cycles.tolist() == [never + 1, never + 1]  # no TPDO taken
        assert master.counters["fd_frames_ignored"] == 5 and master.counters["tpdo_rx"] == 0
        assert not [e for e in master.drain_events() if isinstance(e, EmcyEvent)] and master.counters["emcy_rx"] == 0
        for cob in (0x181, 0x281, 0x182, 0x282):  # the same frames as classical frames are taken
            bus.send(make_message(cob, bytes(6)))
        master.collect(0.0)
        assert master.tpdo_age_cycles.tolist() == [0, 0] and master.counters["tpdo_rx"] == 4


def test_heartbeat_timeouts_match_a_per_node_model() -> None:
    rng = random.Random(7)
    timeouts_ms = [60, 25, 40]
    axes = [axis_spec(f"m{i}", i + 1, "b0", heartbeat_timeout_ms=timeouts_ms[i]) for i in range(3)]
    with started(axes) as (master, peers):
        last = [0.0, 0.0, 0.0]
        expired = [False, False, False]
        want_events: list[tuple[int, float]] = []
        now = 0.0
        master.collect(now)  # arms the consumer at t = 0
        for _ in range(3000):
            now += PERIOD
            for a in range(3):
                if rng.random() < 0.03 * (a + 1):  # irregular beats, node 1 the most often
                    peers["b0"].send(make_message(0x701 + a, b"\x05"))
                    last[a] = now
                    expired[a] = False
            master.collect(now)
            for a in range(3):
                if not expired[a] and now - last[a] > timeouts_ms[a] * 1e-3:
                    expired[a] = True
                    want_events.append((a + 1, now))
            assert master.heartbeat_expired.tolist() == expired
        got = [(e.node_id, e.now_s) for e in master.events if isinstance(e, HeartbeatTimeoutEvent)]
        assert got == want_events and len(want_events) >= 5


@pytest.mark.parametrize("plain", [False, True], ids=["loopback", "virtual"])
def test_master_heartbeat_follows_the_sync_on_each_bus_at_its_period(plain: bool) -> None:
    """Every bus gets SYNC then the master's heartbeat (0x700 + its node id, state OPERATIONAL) when the
    heartbeat is due, SYNC alone otherwise; a refused bus counts both frames as send errors."""
    axes = [axis_spec(f"m{i}", i + 1, "b0" if i < 2 else "b1") for i in range(3)]
    with started(axes, plain=plain) as (master, peers):
        master.master_heartbeat_ms = 2  # every 4 cycles of 0.5 ms
        seen: dict[str, list[list[tuple[int, bytes]]]] = {"b0": [], "b1": []}
        before = master.counters["frames_tx"]  # (the NMT start)
        for k in range(9):
            assert master.send_sync(k * PERIOD) is True
            for name, bus in peers.items():
                seen[name].append([(cob, bytes(data)) for cob, data, _ in drain(bus)])
        beat = [(0x080, b""), (0x77F, b"\x05")]
        for name in seen:
            assert seen[name] == [beat if k % 4 == 0 else [(0x080, b"")] for k in range(9)], name
        assert master.counters["sync_tx"] == 18 and master.counters["heartbeat_tx"] == 6
        assert master.counters["frames_tx"] - before == 24
        master.buses["b0"].shutdown()
        assert master.send_sync(12 * PERIOD) is False
        assert master.counters["send_errors"] == 2 and master.counters["heartbeat_tx"] == 7
        assert [(cob, bytes(data)) for cob, data, _ in drain(peers["b1"])] == beat
