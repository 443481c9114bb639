"""Master against fake CiA-402 drives (tests/unit/test_fieldbus_support.py) on LoopbackBus, in lockstep:
lifecycle, boot, configuration with read-back, cyclic exchange, torque conversion and limits, CiA-402
requests, heartbeat consumer and producer, EMCY, shutdown; golden NMT/SYNC/heartbeat/EMCY exchanges;
and 100 000 random frames into collect()."""

from __future__ import annotations

import math
import random
import struct
from collections.abc import Iterator

import can
import numpy as np
import pytest
from test_fieldbus_support import RX, TX, Rig, ScriptedPeer, axis_spec, make_rig, unique_channel

from hilgate.errors import ConfigError, ConfigurationCheckError, HilgateTimeoutError, LifecycleError
from hilgate.fieldbus.axis_spec import PdoEntry
from hilgate.fieldbus.cia402 import State402
from hilgate.fieldbus.emcy import EmcyEvent
from hilgate.fieldbus.events import (
    BootUpEvent,
    HeartbeatResumedEvent,
    HeartbeatTimeoutEvent,
    NmtStateEvent,
    StateChangeEvent,
)
from hilgate.fieldbus.master import Lifecycle, Master
from hilgate.fieldbus.waiter import LockstepWaiter
from hilgate.transport import LoopbackBus

PERIOD = 0.0005


def three_axes(**overrides) -> list:
    return [axis_spec(f"m{i}", i + 1, "b0" if i < 2 else "b1", **overrides) for i in range(3)]


def make_master(rig: Rig, axes, **kwargs) -> Master:
    kwargs.setdefault("master_heartbeat_ms", 20)
    kwargs.setdefault("master_heartbeat_consumer_ms", 60)
    return Master(buses=rig.master_buses, axes=axes, period_s=PERIOD, **kwargs)


@pytest.fixture
def active() -> Iterator[tuple[Rig, Master, LockstepWaiter]]:
    axes = three_axes()
    with make_rig(axes, period_s=PERIOD) as rig:
        master = make_master(rig, axes)
        waiter = rig.waiter()
        master.boot(waiter, 0.1)
        master.configure(waiter)
        master.start()
        master.enable(waiter, 0.05)
        for b in rig.sniffers:
            rig.sniffed(b)
        yield rig, master, waiter


def events_of(master: Master, cls: type) -> list:
    return [e for e in master.events if isinstance(e, cls)]


# ------------------------------------------------------------------------------------------- lifecycle


def test_lifecycle_gates() -> None:
    axes = three_axes()
    with make_rig(axes) as rig:
        master = make_master(rig, axes)
        waiter = rig.waiter()
        with pytest.raises(LifecycleError):
            master.configure(waiter)
        with pytest.raises(LifecycleError):
            master.start()
        assert master.send_sync(0.0) is False and master.send_rpdos(0.0) is False
        assert rig.sniffed("b0") == []  # nothing sent before start
        with pytest.raises(LifecycleError):
            master.enable(waiter, 0.01)
        master.boot(waiter, 0.1)
        assert master.lifecycle is Lifecycle.BOOTED
        with pytest.raises(LifecycleError):
            master.start()
        master.configure(waiter)
        master.start()
        with pytest.raises(LifecycleError):
            master.configure(waiter)
        with pytest.raises(LifecycleError):
            master.boot(waiter, 0.1)
        assert master.shutdown(waiter) is True
        assert master.shutdown(waiter) is True  # twice is fine
        assert master.lifecycle is Lifecycle.SHUT_DOWN


def test_boot_sends_reset_communication_and_waits_for_boot_ups() -> None:
    axes = three_axes()
    with make_rig(axes) as rig:
        master = make_master(rig, axes)
        master.boot(rig.waiter(), 0.1)
        assert rig.sniffed("b0") == [(0x000, b"\x82\x00"), (0x701, b"\x00"), (0x702, b"\x00")]
        assert rig.sniffed("b1") == [(0x000, b"\x82\x00"), (0x703, b"\x00")]
        boots = events_of(master, BootUpEvent)
        assert sorted(e.node_id for e in boots) == [1, 2, 3] and all(e.expected for e in boots)
        master.boot(rig.waiter(), 0.1, reset_node=True)
        assert rig.sniffed("b1")[0] == (0x000, b"\x81\x00")


def test_a_power_on_boot_up_left_on_the_bus_before_the_reset_is_expected() -> None:
    """Drives powered before the gateway: their power-on boot-ups wait on the bus when boot() starts. They are
    dropped as left-overs and recorded as expected boot-ups (not the unexpected reset of a configured node,
    which is a fault); the wait is for the reset's own boot-ups."""
    from hilgate.canframe import make_message
    from hilgate.guards import classify_event

    axes = three_axes()
    with make_rig(axes) as rig:
        for node, bus in ((1, "b0"), (2, "b0"), (3, "b1")):
            rig.drive_buses[bus].send(make_message(0x700 + node, b"\x00"))
        master = make_master(rig, axes)
        master.boot(rig.waiter(), 0.1)
        boots = events_of(master, BootUpEvent)
        assert sorted(e.node_id for e in boots) == [1, 1, 2, 2, 3, 3]
        assert all(e.expected for e in boots)
        assert not [e for e in master.events if classify_event(e)[2]]  # no event that is a fault
        assert master.counters["boot_ups"] == 6 and master.lifecycle is Lifecycle.BOOTED


def test_boot_timeout_names_missing_node() -> None:
    axes = three_axes()
    with make_rig(axes) as rig:
        rig.drives[3].silent = True
        master = make_master(rig, axes)
        waiter = rig.waiter()
        with pytest.raises(HilgateTimeoutError, match=r"m2 \(node 3, bus b1\)") as info:
            master.boot(waiter, 0.02)
        assert "m0" not in str(info.value)
        assert waiter.now() == pytest.approx(0.02, abs=PERIOD)


# ------------------------------------------------------------------------------------------- configure


def test_configure_writes_and_reads_back() -> None:
    axes = three_axes(extra_sdo=((0x6072, 0, 2, 2500),))
    with make_rig(axes) as rig:
        master = make_master(rig, axes, master_node_id=0x7E)
        waiter = rig.waiter()
        master.boot(waiter, 0.1)
        master.configure(waiter)
        for d in rig.drives.values():
            assert d.raw(0x1005) == 0x80
            assert d.raw(0x1006) == 500
            assert d.raw(0x1016, 1) == (0x7E << 16) | 60
            assert d.raw(0x1017) == 20
            assert d.raw(0x6060) == 10
            assert d.raw(0x6072) == 2500  # extra_sdo comes after 0x6072 = 3000
            assert (d.raw(0x605A), d.raw(0x605E), d.raw(0x6007)) == (2, 0, 3)
            assert d.mapping(0x1600) == [(0x6040, 0, 16), (0x6071, 0, 16)]
            assert d.mapping(0x1A00) == [(0x6041, 0, 16), (0x6064, 0, 32)]
            assert d.mapping(0x1A01) == [(0x606C, 0, 32), (0x6077, 0, 16)]
            assert d.pdo_cob(0x1800) == 0x180 + d.node_id and d.pdo_cob(0x1801) == 0x280 + d.node_id
            assert d.pdo_cob(0x1401) is None and d.pdo_cob(0x1802) is None
            assert d.raw(0x1800, 2) == 1 and d.raw(0x1400, 2) == 1
        assert master.counters["sdo_rx"] > 0 and master.counters["unexpected"] == 0


def test_rated_torque_mismatch() -> None:
    axes = three_axes()
    axes[1] = axis_spec("m1", 2, "b0", rated_torque_mnm=400)
    with make_rig(axes) as rig:
        master = make_master(rig, axes)
        waiter = rig.waiter()
        master.boot(waiter, 0.1)
        with pytest.raises(ConfigurationCheckError, match=r"node 2 object 0x6076:00.* 500 .*400") as info:
            master.configure(waiter)
        assert any("m1" in note for note in info.value.__notes__)


def test_read_back_mismatch_is_reported() -> None:
    axes = three_axes()
    with make_rig(axes) as rig:
        rig.drives[3].corrupt[(0x605E, 0)] = 7
        master = make_master(rig, axes)
        waiter = rig.waiter()
        master.boot(waiter, 0.1)
        with pytest.raises(
            ConfigurationCheckError, match=r"node 3 object 0x605E:00: wrote 0x0, read back 0x7"
        ):
            master.configure(waiter)
        assert master.lifecycle is Lifecycle.BOOTED


def test_mode_display_not_following() -> None:
    axes = three_axes()
    with make_rig(axes) as rig:
        rig.drives[1].mode_display_follows = False
        master = make_master(rig, axes)
        waiter = rig.waiter()
        master.boot(waiter, 0.1)
        with pytest.raises(ConfigurationCheckError, match="0x6061"):
            master.configure(waiter)


def test_config_validation() -> None:
    axes = three_axes()
    with make_rig(axes) as rig:
        with pytest.raises(ConfigError, match="node id 1 already used"):
            make_master(rig, [*axes, axis_spec("dup", 1, "b0")])
        with pytest.raises(ConfigError, match="10 bytes, more than 8"):
            big = (PdoEntry(0x6041, 0, 16), PdoEntry(0x6064, 0, 32), PdoEntry(0x606C, 0, 32))
            make_master(rig, [axis_spec("x", 1, "b0", tpdos=(big,))])
        with pytest.raises(ConfigError, match="controlword"):
            make_master(rig, [axis_spec("x", 1, "b0", rpdos=((PdoEntry(0x6071, 0, 16),),))])
        with pytest.raises(ConfigError, match="bus 'nope'"):
            make_master(rig, [axis_spec("x", 1, "nope")])
        with pytest.raises(ConfigError, match="master's own"):
            make_master(rig, [axis_spec("x", 0x7F, "b0")])
        with pytest.raises(ConfigError, match="heartbeat_timeout_ms"):
            make_master(rig, [axis_spec("x", 1, "b0", heartbeat_timeout_ms=20)])
        with pytest.raises(ConfigError, match="master_heartbeat_consumer_ms"):
            make_master(rig, axes, master_heartbeat_consumer_ms=10)


# ------------------------------------------------------------------------------------------ cyclic run


def test_cycles_torques_out_positions_in(active) -> None:
    rig, master, waiter = active
    assert master.all_in_state(State402.OPERATION_ENABLED)
    torques = np.array([0.1, -0.25, 0.4])
    history = []
    for _ in range(200):
        master.set_torque_nm(torques)
        master.run_cycle(waiter)
        history.append(master.position_rad.copy())
    drives = [rig.drives[n] for n in (1, 2, 3)]
    # the drives applied exactly the commanded per mille of 0x6076 = 500 mN.m
    assert [d.applied_permille for d in drives] == [200, -500, 800]
    np.testing.assert_allclose(master.torque_actual_nm, torques)
    # positions: the master's value is the drive's state one sample (TPDO before integration) earlier,
    # quantised to 16384 counts per turn
    for a, d in enumerate(drives):
        counts = round((d.angle_rad - d.velocity_rad_s * PERIOD) * 16384 / (2 * math.pi))
        assert master.position_rad[a] == pytest.approx(counts * 2 * math.pi / 16384, abs=1e-12)
    expected_velocity = np.array(
        [d.velocity_rad_s - (d.applied_permille * 500e-6 / d.inertia_kgm2) * PERIOD for d in drives]
    )
    np.testing.assert_allclose(master.velocity_rad_s, expected_velocity, atol=2 * math.pi / 16384 * 0.6)
    assert master.tpdo_age_cycles.tolist() == [0, 0, 0]
    assert master.counters["unexpected"] == 0 and master.counters["malformed"] == 0
    assert master.counters["send_errors"] == 0


def test_sync_and_rpdo_frames_golden(active) -> None:
    rig, master, waiter = active
    master.set_torque_nm(np.array([1.0, -0.5, 0.0]))
    now = waiter.now()
    master.send_sync(now)
    master.send_rpdos(now)
    frames = rig.sniffed("b0")
    assert frames[0] == (0x080, b"")
    assert (0x201, bytes.fromhex("0f 00 d0 07")) in frames  # 1 N.m = 2000 per mille of 500 mN.m
    assert (0x202, bytes.fromhex("0f 00 18 fc")) in frames  # -0.5 N.m = -1000 per mille


def test_torque_conversion_clip_and_nan(active) -> None:
    rig, master, waiter = active
    assert master.set_torque_nm(np.array([10.0, np.nan, -np.inf])) is False
    assert master.torque_permille.tolist() == [3000, 0, 0]
    assert master.torque_clipped.tolist() == [True, False, False]
    assert master.torque_invalid.tolist() == [False, True, True]
    assert master.counters["torque_invalid"] == 2 and master.counters["torque_clipped"] == 1
    assert master.set_torque_nm(np.array([1.0, 2.0])) is False  # wrong shape: nothing changes
    assert master.torque_permille.tolist() == [3000, 0, 0]
    assert master.set_torque_nm(np.array([0.0015, -0.00149, 1.5])) is True
    assert master.torque_permille.tolist() == [3, -3, 3000]
    assert not master.torque_clipped.any() and not master.torque_invalid.any()


def test_torque_forced_to_zero_unless_enabled(active) -> None:
    rig, master, waiter = active
    master.request_state(State402.SWITCHED_ON, axes=[1])
    master.set_torque_nm(np.array([0.5, 0.5, 0.5]))
    for _ in range(6):
        master.run_cycle(waiter)
    assert master.state[1] is State402.SWITCHED_ON
    now = waiter.now()
    master.send_rpdos(now)
    frames = dict(rig.sniffed("b0"))
    assert frames[0x201] == struct.pack("<Hh", 0x0F, 1000)
    assert frames[0x202] == struct.pack("<Hh", 0x07, 0)


def test_quick_stop_and_state_events(active) -> None:
    rig, master, waiter = active
    master.events.clear()
    assert master.request_state(State402.QUICK_STOP_ACTIVE)
    master.run_cycle(waiter)
    assert (0x201, struct.pack("<Hh", 0x0002, 0)) in rig.sniffed("b0")  # transition 11
    for _ in range(4):
        master.run_cycle(waiter)
    # quick stop option 2: the drive goes on to switch on disabled by itself
    assert master.all_in_state(State402.SWITCH_ON_DISABLED)
    changes = [(e.node_id, e.old, e.new) for e in events_of(master, StateChangeEvent)]
    assert (1, State402.OPERATION_ENABLED, State402.QUICK_STOP_ACTIVE) in changes
    assert (1, State402.QUICK_STOP_ACTIVE, State402.SWITCH_ON_DISABLED) in changes
    assert master.request_state(State402.FAULT) is False and master.counters["bad_requests"] == 1


def test_fault_emcy_and_fault_reset(active) -> None:
    rig, master, waiter = active
    master.events.clear()
    rig.drives[2].inject_fault(0x8611, 0x21)
    for _ in range(10):
        master.run_cycle(waiter)
    assert (
        master.state[1] is State402.FAULT
    )  # latched: the standing OPERATION_ENABLED request does not reset it
    emcy = events_of(master, EmcyEvent)
    assert len(emcy) == 1 and emcy[0].node_id == 2 and emcy[0].name == "Following error"
    assert master.last_emcy[1] is emcy[0] and master.last_emcy[0] is None
    rig.drives[2].controlwords_seen.clear()
    master.request_state(State402.OPERATION_ENABLED)  # fault reset, then enable
    for _ in range(12):
        master.run_cycle(waiter)
    seen = rig.drives[2].controlwords_seen
    first_reset = seen.index(0x80)
    assert seen[first_reset - 1] & 0x80 == 0  # rising edge
    assert master.all_in_state(State402.OPERATION_ENABLED)
    assert seen[-1] == 0x0F


def test_heartbeat_consumer_timeout_and_resume(active) -> None:
    rig, master, waiter = active
    master.events.clear()
    for _ in range(100):
        master.run_cycle(waiter)  # 50 ms, heartbeats every 20 ms
    assert not events_of(master, HeartbeatTimeoutEvent)
    rig.drives[2].silent = True
    t0 = waiter.now()
    cycles = 0
    while not events_of(master, HeartbeatTimeoutEvent):
        master.run_cycle(waiter)
        cycles += 1
        assert cycles < 400
    (event,) = events_of(master, HeartbeatTimeoutEvent)
    assert event.node_id == 2 and event.axis == "m1" and event.timeout_s == pytest.approx(0.06)
    assert event.now_s - event.last_seen_s > 0.06
    assert event.now_s - t0 <= 0.06 + 0.02 + 2 * PERIOD  # at most timeout + one heartbeat period late
    assert master.heartbeat_expired.tolist() == [False, True, False]
    assert master.tpdo_age_cycles[1] >= cycles - 1 and master.tpdo_age_cycles[0] == 0
    for _ in range(200):
        master.run_cycle(waiter)
    assert len(events_of(master, HeartbeatTimeoutEvent)) == 1  # once per loss
    rig.drives[2].silent = False
    for _ in range(60):
        master.run_cycle(waiter)
    assert [e.node_id for e in events_of(master, HeartbeatResumedEvent)] == [2]
    assert not master.heartbeat_expired.any()


def test_master_heartbeat_producer(active) -> None:
    rig, master, waiter = active
    start = waiter.now()
    for _ in range(200):  # 100 ms
        master.run_cycle(waiter)
    for bus in ("b0", "b1"):
        beats = [f for f in rig.sniffed(bus) if f[0] == 0x77F]
        assert set(beats) == {(0x77F, b"\x05")}
        assert len(beats) in (5, 6)  # every 20 ms
    # each run_cycle waits a period, and its wait(0) for the drives' answer passes 1 µs (a wait always
    # lets some time pass: a loop of wait(0) must reach its deadline)
    assert waiter.now() - start == pytest.approx(0.1 + 200 * 1e-6)


def test_unexpected_nmt_state_event(active) -> None:
    rig, master, waiter = active
    master.events.clear()
    rig.drives[1].nmt = 0x7F  # the drive fell back to pre-operational
    # (right after NMT start a PRE-OPERATIONAL heartbeat may be one sent before the start: within the grace
    # window, 60 ms, it is counted, not reported; the first heartbeat after the window is reported)
    for _ in range(200):
        master.run_cycle(waiter)
    assert [(e.node_id, e.state.name) for e in events_of(master, NmtStateEvent)] == [(1, "PRE_OPERATIONAL")]
    assert master.counters["stale_nmt_reports"] >= 1


def test_shutdown_sequence(active) -> None:
    rig, master, waiter = active
    master.set_torque_nm(np.array([0.3, 0.3, 0.3]))
    master.run_cycle(waiter)
    rig.sniffed("b0")
    assert master.shutdown(waiter) is True
    frames = rig.sniffed("b0")
    cws = [struct.unpack("<Hh", d) for cob, d in frames if cob == 0x201]
    assert cws[0] == (0x0002, 0)  # quick stop, torque 0
    assert cws[-1][0] == 0x0000  # disable voltage
    assert frames[-1] == (0x000, b"\x02\x00")  # NMT stop all
    assert master.all_in_state(State402.SWITCH_ON_DISABLED)
    assert master.shutdown(waiter) is True
    assert rig.sniffed("b0") == []


def test_send_errors_are_counted_not_raised(active) -> None:
    rig, master, waiter = active
    rig.master_buses["b1"].error = OSError("bus-off")  # type: ignore[assignment]
    assert master.send_sync(waiter.now()) is False
    assert master.send_rpdos(waiter.now()) is False
    assert master.counters["send_errors"] >= 2
    rig.master_buses["b1"].error = None


def test_fd_mapping_one_tpdo() -> None:
    axes = [axis_spec(f"m{i}", i + 1, "fd", fd=True) for i in range(3)]
    with make_rig(axes, fd_buses=["fd"]) as rig:
        master = Master(
            buses=rig.master_buses,
            axes=axes,
            period_s=PERIOD,
            master_heartbeat_ms=20,
            master_heartbeat_consumer_ms=60,
            fd_buses={"fd"},
        )
        waiter = rig.waiter()
        master.boot(waiter, 0.1)
        master.configure(waiter)
        assert rig.drives[1].mapping(0x1A00) == [
            (0x6041, 0, 16),
            (0x6064, 0, 32),
            (0x606C, 0, 32),
            (0x6077, 0, 16),
        ]
        assert rig.drives[1].pdo_cob(0x1801) is None
        master.start()
        master.enable(waiter, 0.05)
        for _ in range(50):
            master.set_torque_nm(np.array([0.2, 0.2, 0.2]))
            master.run_cycle(waiter)
        assert np.all(master.velocity_rad_s > 0) and master.tpdo_age_cycles.tolist() == [0, 0, 0]
        assert len(master.image.tpdo_slots) == 3


# ---------------------------------------------------------------------------------- golden exchanges


def test_golden_exchange_nmt_boot_sync_heartbeat_emcy() -> None:
    axes = [axis_spec("m0", 1, "b0")]
    ch = unique_channel("golden")
    mbus, peer_bus = LoopbackBus(ch), LoopbackBus(ch)
    try:
        master = Master(buses={"b0": mbus}, axes=axes, period_s=PERIOD, master_heartbeat_ms=10)
        peer = ScriptedPeer(
            peer_bus,
            [
                (TX, 0x000, bytes.fromhex("82 00")),  # NMT reset communication, all nodes
                (RX, 0x701, bytes.fromhex("00")),  # boot-up
            ],
        )
        waiter = LockstepWaiter(peer.poll, step_s=PERIOD)
        master.boot(waiter, 0.01)
        assert peer.done, peer.mismatches
        master.lifecycle = Lifecycle.CONFIGURED  # the SDO part is tested elsewhere
        peer = ScriptedPeer(
            peer_bus,
            [
                (TX, 0x000, bytes.fromhex("01 00")),  # NMT start remote node, all nodes
                (TX, 0x080, b""),  # SYNC
                (TX, 0x77F, bytes.fromhex("05")),  # master heartbeat: operational
                (RX, 0x181, bytes.fromhex("37 02 00 40 00 00")),  # TPDO1: operation enabled, 16384 counts
                (RX, 0x281, bytes.fromhex("00 00 00 00 64 00")),  # TPDO2: 0 counts/s, 100 per mille
                (RX, 0x081, bytes.fromhex("10 23 02 00 00 00 00 00")),  # EMCY 0x2310, register 0x02
                (RX, 0x701, bytes.fromhex("05")),  # heartbeat: operational
                (TX, 0x201, bytes.fromhex("0f 00 00 00")),  # RPDO1: enable operation, torque 0
            ],
        )
        master.start()
        master.request_state(State402.OPERATION_ENABLED)
        master.send_sync(0.0)
        peer.poll(0.0)
        master.collect(0.0)
        master.send_rpdos(0.0)
        assert peer.done, peer.mismatches
        assert master.state == [State402.OPERATION_ENABLED]
        assert master.position_rad[0] == pytest.approx(2 * math.pi)
        assert master.torque_actual_nm[0] == pytest.approx(0.05)
        (emcy,) = events_of(master, EmcyEvent)
        assert (emcy.error_code, emcy.error_register, emcy.name) == (0x2310, 0x02, "Continuous over-current")
    finally:
        mbus.shutdown()
        peer_bus.shutdown()


# ------------------------------------------------------------------------------------------------- fuzz


def test_fuzz_collect_100k_random_frames(active) -> None:
    rig, master, waiter = active
    rng = random.Random(42)
    injectors = {name: LoopbackBus(rig.channels[name]) for name in rig.master_buses}
    # independent expectations: what each COB-ID is on each bus
    tpdo = {"b0": {0x181: 6, 0x182: 6, 0x281: 6, 0x282: 6}, "b1": {0x183: 6, 0x283: 6}}
    emcy = {"b0": {0x081, 0x082}, "b1": {0x083}}
    heartbeat = {"b0": {0x701, 0x702}, "b1": {0x703}}
    sdo = {"b0": {0x581, 0x582}, "b1": {0x583}}
    want = {"tpdo": 0, "emcy": 0, "heartbeat": 0, "unexpected": 0, "malformed": 0}
    before = dict(master.counters)
    try:
        for n in range(100_000):
            name = "b0" if n % 3 else "b1"
            kind = rng.random()
            if kind < 0.5:
                cob = rng.randrange(0x800)
            else:
                cob = rng.choice(
                    sorted(tpdo[name]) + sorted(emcy[name]) + sorted(heartbeat[name]) + sorted(sdo[name])
                )
            length = rng.choice([0, 1, 2, 6, 7, 8, rng.randrange(9)])
            data = rng.randbytes(length)
            if rng.random() < 0.3:
                data = rng.choice([b"\x05", b"\x7f", b"\x00", b"\x04", b"\x80"])  # heartbeat-like
            flags = {}
            r = rng.random()
            if r < 0.02:
                flags = {"is_error_frame": True}
            elif r < 0.04:
                flags = {"is_remote_frame": True}
            elif r < 0.06:
                flags = {"is_extended_id": True}
            msg = can.Message(
                arbitration_id=cob, data=data, check=False, **({"is_extended_id": False} | flags)
            )
            injectors[name].send(msg)
            if flags:
                want["unexpected"] += 1
            elif cob in tpdo[name]:
                want["tpdo" if len(data) == tpdo[name][cob] else "malformed"] += 1
            elif cob in emcy[name]:
                want["emcy" if len(data) == 8 else "malformed"] += 1
            elif cob in heartbeat[name]:
                ok = len(data) == 1 and data[0] in (0x00, 0x04, 0x05, 0x7F)
                want["heartbeat" if ok else "malformed"] += 1
            else:
                want["unexpected"] += 1  # includes SDO responses while active
            if n % 500 == 499:
                master.collect(waiter.now())
        master.collect(waiter.now())
    finally:
        for b in injectors.values():
            b.shutdown()
    got = {
        k: master.counters[k] - before[k]
        for k in ("frames_rx", "tpdo_rx", "emcy_rx", "heartbeat_rx", "unexpected", "malformed")
    }
    assert got["frames_rx"] == 100_000
    assert got["tpdo_rx"] == want["tpdo"]
    assert got["emcy_rx"] == want["emcy"]
    assert got["heartbeat_rx"] == want["heartbeat"]
    assert got["unexpected"] == want["unexpected"]
    assert got["malformed"] == want["malformed"]
    assert sum(v for k, v in got.items() if k != "frames_rx") == got["frames_rx"]  # every frame counted once
    assert len(master.events) <= master.max_events


# -- the interpolation time period 0x60C2 of a cycle --------------------------------------------------------


@pytest.mark.parametrize(("period_us", "pair"), [
    (1000, (1, -3)), (500, (5, -4)), (2000, (2, -3)), (250, (25, -5)), (125, (125, -6)), (1500, (15, -4)),
    (1, (1, -6)), (255_000_000, (255, 0)),
    (333, (33, -5)),  # no exact pair: the nearest at the finest index that holds it
    (300_000_000, (255, 0)),  # longer than the object holds
])
def test_interpolation_time_of_a_period(period_us: int, pair: tuple[int, int]) -> None:
    from hilgate.fieldbus.servo import interpolation_time

    assert interpolation_time(period_us) == pair
    value, index = pair
    if period_us not in (333, 300_000_000):
        assert value * 10 ** (6 + index) == period_us  # exact (and the pair names the coarsest exact index)


def test_interpolation_time_refuses_a_period_that_is_not_positive() -> None:
    from hilgate.fieldbus.servo import interpolation_time

    with pytest.raises(ValueError, match="period"):
        interpolation_time(0)
