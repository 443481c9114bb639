"""The SYNC bank of the emulated drives (drives.bank) and the compiled numerics of the bench axis
(drives.axis_kernels): the kernels against their Python oracle (tests/oracles/drive_axis.py), and a bus stepped by
the bank against the same bus on the per-node path, frame for frame, through faults, quick stops, state changes,
SDO writes, NMT commands, lost and malformed SYNCs and failing loads."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drives import axis_kernels as K
from drives.axis_effects import EffectsServoAxis, bank_rows, new_bank
from drives.bank import SyncBank
from drives.drive import IDEAL_DRIVE, DriveCounters, DriveParameters
from drives.load import InertiaLoad
from drives.testing import DriveRig, rpdo1
from tests.oracles import drive_axis as oracle

PERIOD_S = 0.0005
SW_FOLLOWING, SW_LIMITED = 0x1637, 0x1A37


# -- the kernels against the oracle, one axis ---------------------------------------------------------------
class ScriptLoad:
    """A load that returns what the test sets, records the torques, and fails on request."""

    def __init__(self) -> None:
        self.angle: float = 0.0
        self.velocity: float = 0.0
        self.fail = False
        self.torques: list[float] = []

    def read(self) -> tuple[float, float]:
        if self.fail:
            raise RuntimeError("load failed")
        return self.angle, self.velocity

    def apply_torque(self, torque_nm: float) -> None:
        self.torques.append(torque_nm)


class Clock:
    now_s = 0.0


def _axis(cls: type, params: DriveParameters, node_id: int) -> tuple[Any, ScriptLoad, Clock]:
    load, clock = ScriptLoad(), Clock()
    axis = cls(load, DriveCounters(), counts_per_turn=16384, peak_torque_nm=1.5, braking_damping_nms=0.5,
               standstill_velocity_rad_s=0.02, braking_integral_per_s=20.0, clock=clock, node_id=node_id,
               params=params)
    axis.sw_following, axis.sw_limited = SW_FOLLOWING, SW_LIMITED
    axis.set_torque_scale(1000, 1500)
    return axis, load, clock


_values = st.one_of(st.floats(-50.0, 50.0), st.sampled_from([0.0, math.nan, math.inf, -math.inf, 1e300, -3e9]))
_ops = st.one_of(
    st.tuples(st.just("sync"), _values, _values, st.integers(-3000, 3000), st.sampled_from([1.0, 1.0, 1.0, 0.3, 2.5])),
    st.tuples(st.just("fail")),
    st.tuples(st.just("period"), st.sampled_from([0.0, PERIOD_S, 0.001, 0.00025])),
    st.tuples(st.just("scale"), st.integers(0, 3000), st.integers(0, 3000)),
    st.tuples(st.just("follow_target"), st.integers(-3000, 3000)),
    st.tuples(st.just("set_torque"), st.floats(-3.0, 3.0)),
    st.tuples(st.just("off")),
    st.tuples(st.just("brake")),
    st.tuples(st.just("refresh")),
    st.tuples(st.just("reset")),
)
_params = st.builds(
    DriveParameters,
    effects_seed=st.integers(0, 5),
    velocity_from_positions=st.booleans(),
    encoder_noise_counts=st.sampled_from([0.0, 0.05, 0.5]),
    encoder_cyclic_error_counts=st.sampled_from([0.0, 0.1]),
    current_loop_bandwidth_hz=st.sampled_from([0.0, 2000.0, 300.0]),
    current_loop_delay_s=st.sampled_from([0.0, 75e-6, 0.45e-3]),
    peak_current_a=st.sampled_from([0.0, 15.0, 5.0]),
    torque_constant_tolerance_rel=st.sampled_from([0.0, 0.05]),
    torque_ripple_rel=st.sampled_from([0.0, 0.01]),
    cogging_torque_nm=st.sampled_from([0.0, 0.01]),
    sync_jitter_s=st.sampled_from([0.0, 20e-6, 0.2e-3]),
)


def _same(kernel_axis: Any, oracle_axis: Any, kernel_load: ScriptLoad, oracle_load: ScriptLoad) -> None:
    assert np.allclose(kernel_axis.rows[0], oracle_axis.rows[0], rtol=1e-12, atol=1e-12, equal_nan=True)
    for a, b in zip(kernel_axis.rows[1:], oracle_axis.rows[1:], strict=True):
        assert np.array_equal(a, b)
    for name in ("position_actual", "velocity_actual", "torque_actual", "statusword"):
        assert getattr(kernel_axis, name) == getattr(oracle_axis, name), name
    assert np.allclose(kernel_load.torques, oracle_load.torques, rtol=1e-12, atol=1e-12, equal_nan=True)


@settings(max_examples=60, deadline=None)
@given(params=_params, node_id=st.integers(1, 9), ops=st.lists(_ops, min_size=1, max_size=120))
def test_the_kernels_give_the_oracles_numbers_through_any_sequence_of_calls(params: DriveParameters, node_id: int,
                                                                            ops: list[tuple[Any, ...]]) -> None:
    if params.current_loop_delay_s + params.sync_jitter_s >= PERIOD_S:
        params = dataclasses.replace(params, sync_jitter_s=0.0)
    kernel_axis, kernel_load, kernel_clock = _axis(EffectsServoAxis, params, node_id)
    oracle_axis, oracle_load, oracle_clock = _axis(oracle.EffectsServoAxis, params, node_id)
    pairs = ((kernel_axis, kernel_load, kernel_clock), (oracle_axis, oracle_load, oracle_clock))
    for axis, _, _ in pairs:
        axis.set_cycle_period(PERIOD_S)
    oks: tuple[list[Any], list[Any]] = ([], [])
    for op in ops:
        for (axis, load, clock), results in zip(pairs, oks, strict=True):
            load.fail = False
            if op[0] == "sync":
                _, angle, velocity, target, periods = op
                clock.now_s += periods * PERIOD_S
                load.angle, load.velocity = angle, velocity
                results.append(axis.sample())
                axis.target_torque = target
                axis.follow_target_sync()
            elif op[0] == "fail":
                load.fail = True
                results.append(axis.sample())
            elif op[0] == "period":
                axis.set_cycle_period(op[1])
            elif op[0] == "scale":
                axis.set_torque_scale(op[1], op[2])
            elif op[0] == "follow_target":
                axis.target_torque = op[1]
                axis.follow_target()
            elif op[0] == "set_torque":
                axis.set_torque(op[1])
            elif op[0] == "off":
                axis.set_torque_off()
            elif op[0] == "brake":
                axis.start_braking()
                results.append(axis.braking_torque(1.0))
            elif op[0] == "refresh":
                results.append(axis.refresh())
            else:
                axis.reset_effects()
        assert repr(oks[0]) == repr(oks[1])  # (NaN as text: the same outcome)
        _same(kernel_axis, oracle_axis, kernel_load, oracle_load)


def test_the_shipped_axis_over_a_long_run_matches_the_oracle_to_the_bit() -> None:
    """Every effect on (the shipped default) and the velocity estimate: 5000 SYNCs, so that the random blocks
    are refilled twice, with a smooth motion and a torque that sometimes clips."""
    params = DriveParameters(velocity_from_positions=True)
    kernel_axis, kernel_load, kernel_clock = _axis(EffectsServoAxis, params, 3)
    oracle_axis, oracle_load, oracle_clock = _axis(oracle.EffectsServoAxis, params, 3)
    for axis, load, clock in ((kernel_axis, kernel_load, kernel_clock), (oracle_axis, oracle_load, oracle_clock)):
        axis.set_cycle_period(PERIOD_S)
        for k in range(5000):
            clock.now_s = k * PERIOD_S
            load.angle, load.velocity = 0.3 * math.sin(0.002 * k), 0.6 * math.cos(0.002 * k)
            assert axis.sample()
            axis.target_torque = int(1800 * math.sin(0.01 * k))
            axis.follow_target_sync()
    assert kernel_load.torques == oracle_load.torques
    assert np.array_equal(kernel_axis.rows[0], oracle_axis.rows[0], equal_nan=True)
    assert (kernel_axis.position_actual, kernel_axis.velocity_actual, kernel_axis.torque_actual) == (
        oracle_axis.position_actual, oracle_axis.velocity_actual, oracle_axis.torque_actual)


def test_the_loop_profile_kernel_is_the_oracles() -> None:
    for delay, period, tau in ((75e-6, PERIOD_S, 8e-5), (0.0, PERIOD_S, 0.0), (0.6e-3, PERIOD_S, 8e-5),
                               (0.6e-3, PERIOD_S, 0.0), (1e-4, 1e-3, 1e-6)):
        assert K.loop_profile(delay, period, tau) == oracle.current_loop_profile(delay, period, tau)


def test_the_sample_kernel_wraps_position_and_clamps_velocity_as_store_actuals() -> None:
    """Position actual and velocity actual out of int32 range: the kernel's int32 values are those of
    ServoAxis.store_actuals on the exact counts."""
    from drives.axis import ServoAxis

    params = DriveParameters(encoder_noise_counts=0.0, encoder_cyclic_error_counts=0.0, sync_jitter_s=0.0)
    axis, load, clock = _axis(EffectsServoAxis, params, 1)
    want, _, _ = _axis(EffectsServoAxis, params, 1)
    axis.set_cycle_period(PERIOD_S)
    cpr = axis.counts_per_rad
    for k, angle in enumerate((2**31 / cpr, -(2**31 + 1) / cpr, 7e5, -3e9, 1e300, -1e300, 2**40 / cpr, -2**33 / cpr)):
        clock.now_s = k * PERIOD_S
        load.angle, load.velocity = angle, angle
        assert axis.sample()
        counts = int(np.rint(angle * cpr))
        ServoAxis.store_actuals(want, counts, counts)
        assert (axis.position_actual, axis.velocity_actual) == (want.position_actual, want.velocity_actual), angle


class OracleMotor(ScriptLoad):
    """The oracle's side of a linked load: read from the state arrays and a torque stored into the torque array, in
    Python (tests/oracles/drive_axis.py); an invalid torque recorded as the plant's own path would get it."""

    def __init__(self, qpos: np.ndarray, qvel: np.ndarray, torques: np.ndarray, link: tuple[Any, ...]) -> None:
        super().__init__()
        self.arrays, self.torque_array, self.link = (qpos, qvel), torques, link

    def read(self) -> tuple[float, float]:
        qadr, vadr, scale, home, _, _ = self.link
        return oracle.gather(*self.arrays, qadr, vadr, scale, home)

    def apply_torque(self, torque_nm: float) -> None:
        *_, motor, limit = self.link
        if not oracle.store_torque(self.torque_array, motor, torque_nm, limit):
            self.torques.append(torque_nm)


_bank_syncs = st.lists(st.tuples(
    st.lists(_values, min_size=8, max_size=8),  # qpos
    st.lists(_values, min_size=8, max_size=8),  # qvel
    st.lists(st.tuples(st.booleans(), st.booleans(), st.integers(-3000, 3000)), min_size=4, max_size=4),
    st.sampled_from([1.0, 1.0, 1.0, 0.3, 2.5])), min_size=1, max_size=60)


@settings(max_examples=40, deadline=None)
@given(params=_params, syncs=_bank_syncs)
def test_the_bank_kernels_give_the_oracles_numbers(params: DriveParameters, syncs: list[Any]) -> None:
    """sample_bank / follow_bank over four rows (two linked to state and torque arrays with and without a scale and
    home, two reading their own inputs), each row sampled or not and followed or not at each SYNC, against four
    oracle axes stepped on their own."""
    if params.current_loop_delay_s + params.sync_jitter_s >= PERIOD_S:
        params = dataclasses.replace(params, sync_jitter_s=0.0)
    links = ((3, 5, 1.0, 0.0, 2, 1.55), (6, 1, 7.5, -0.25, 0, 1.4), None, None)  # qadr, vadr, scale, home, motor, lim
    qpos, qvel = np.zeros(8), np.zeros(8)
    torques, oracle_torques = np.zeros(3), np.zeros(3)
    bank, flat = new_bank(4)
    kernel, oracles = [], []
    for i, link in enumerate(links):
        axis, load, clock = _axis(EffectsServoAxis, params, i + 1)
        o_axis, o_load, o_clock = _axis(oracle.EffectsServoAxis, params, i + 1)
        if link is not None:
            o_axis.load_read, o_axis.load_apply = (
                (o_load := OracleMotor(qpos, qvel, oracle_torques, link)).read, o_load.apply_torque)
            bank[i, K.B_LINK:K.B_NOISE] = (1.0, link[0], link[1], link[2], link[3], 1.0, link[4], link[5])
        axis.move_rows(bank_rows(bank, i))
        for a in (axis, o_axis):
            a.set_cycle_period(PERIOD_S)
        kernel.append((axis, load, clock))
        oracles.append((o_axis, o_load, o_clock))
    w = K.BANK_SIZE
    now = 0.0
    for q, v, rows, periods in syncs:
        now += periods * PERIOD_S
        qpos[:], qvel[:] = q, v
        for i, (sampled, _, _) in enumerate(rows):
            axis, load, clock = kernel[i]
            clock.now_s = oracles[i][2].now_s = now
            load.angle, load.velocity = oracles[i][1].angle, oracles[i][1].velocity = q[i], v[i]
            flat[i * w + K.B_IN + K.IN_READ_OK] = 1.0 if sampled else 0.0
            flat[i * w + K.B_IN + K.IN_ANGLE], flat[i * w + K.B_IN + K.IN_VELOCITY] = q[i], v[i]
        if K.sample_bank(bank, now, qpos, qvel):
            for axis, _, _ in kernel:
                axis.refill_blocks()
        for i, (sampled, followed, target) in enumerate(rows):
            axis, o_axis = kernel[i][0], oracles[i][0]
            if sampled:
                out = i * w + K.B_OUT
                ok = axis.finish_sample(flat[out + K.OUT_STATUS], flat[out + K.OUT_POSITION], flat[out + K.OUT_SPEED])
                assert ok == o_axis.sample()
            if followed:
                axis.target_torque = o_axis.target_torque = target
                flat[i * w + K.B_IN + K.IN_TARGET] = target
                flat[i * w + K.B_IN + K.IN_FOLLOW] = 1.0
                o_axis.follow_target_sync()
        K.follow_bank(bank, torques)
        for i, (_, followed, _) in enumerate(rows):
            assert flat[i * w + K.B_IN + K.IN_FOLLOW] == 0.0
            if followed:
                out = i * w + K.B_OUT
                kernel[i][0].finish_follow(flat[out + K.OUT_TORQUE], flat[out + K.OUT_TORQUE_ACTUAL],
                                           flat[out + K.OUT_LIMITED], flat[out + K.OUT_STORED])
        for (axis, load, _), (o_axis, o_load, _) in zip(kernel, oracles, strict=True):
            _same(axis, o_axis, load, o_load)
            assert repr(axis.torque_nm) == repr(o_axis.torque_nm)
        assert np.array_equal(torques, oracle_torques)


# -- a bus stepped by the bank against the per-node path ---------------------------------------------------
class FailingInertia(InertiaLoad):
    """An inertia whose read fails while `fail` is set."""

    fail = False

    def read(self) -> tuple[float, float]:
        if self.fail:
            raise RuntimeError("encoder cable")
        return super().read()


NODES = (1, 2, 3)


def _rig(bank: bool, params: DriveParameters) -> DriveRig:
    loads = {n: FailingInertia(0.002 * n, 0.001) for n in NODES}
    rig = DriveRig(NODES, params=dataclasses.replace(params, sync_bank=bank), loads=loads)
    rig.__enter__()
    rig.nmt(0x01)
    for n in NODES:
        rig.sdo_write(n, 0x1006, 0, int(PERIOD_S * 1e6), 4)
        rig.sdo_write(n, 0x6060, 0, 10, 1)
    return rig


_events = st.lists(st.tuples(st.integers(0, 299), st.sampled_from(NODES), st.sampled_from([
    "quick_stop", "disable", "shutdown", "enable", "fault_reset", "fault", "max_torque", "period_unset", "nmt_stop",
    "nmt_start", "nmt_preop", "no_sync", "bad_sync", "load_fails", "load_back", "silent", "loud", "send_replaced",
    "send_back", "halt", "tpdo_every_2"])), max_size=25)


def _apply(rig: DriveRig, controlwords: dict[int, int], node: int, event: str,
           sends: dict[int, Any]) -> dict[str, bool]:
    """An event on the rig (before a cycle); returns what the cycle should do differently."""
    d = rig.drives[node]
    cw = {"quick_stop": 0x02, "disable": 0x00, "shutdown": 0x06, "enable": 0x0F, "fault_reset": 0x80, "halt": 0x10F}
    if event in cw:
        controlwords[node] = cw[event]
    elif event == "fault":
        d.inject_fault(0x5530)
    elif event == "max_torque":
        rig.sdo_write(node, 0x6072, 0, 400, 2)
    elif event == "period_unset":
        rig.sdo_write(node, 0x1006, 0, 0, 4)
    elif event == "nmt_stop":
        rig.nmt(0x02, node)
    elif event == "nmt_start":
        rig.nmt(0x01, node)
    elif event == "nmt_preop":
        rig.nmt(0x80, node)
    elif event == "load_fails":
        rig.loads[node].fail = True
    elif event == "load_back":
        rig.loads[node].fail = False
    elif event == "silent":
        d.set_silent(True)
    elif event == "loud":
        d.set_silent(False)
    elif event == "send_replaced":
        own = sends.setdefault(node, d.send)
        d.send = _relay(own)
    elif event == "send_back" and node in sends:
        d.send = sends.pop(node)
    elif event == "tpdo_every_2":
        rig.sdo_write(node, 0x1800, 2, 2, 1)
    return {"sync": event != "no_sync", "bad_sync": event == "bad_sync"}


def _relay(send: Any) -> Any:
    """A `send` that is not the drive's own (a test's), passing every frame on."""
    return lambda msg: send(msg)


def _run(bank: bool, params: DriveParameters, events: list[tuple[int, int, str]]) -> list[Any]:
    rig = _rig(bank, params)
    controlwords = {n: 0x06 for n in NODES}
    sends: dict[int, Any] = {}
    seen: list[Any] = []
    try:
        for k in range(300):
            if k == 3:
                controlwords = {n: 0x07 for n in NODES}
            if k == 6:
                controlwords = {n: 0x0F for n in NODES}
            how = {"sync": True, "bad_sync": False}
            for at, node, event in events:
                if at == k:
                    how = _apply(rig, controlwords, node, event, sends)
                    seen.append(rig.received())
            if how["bad_sync"]:
                rig.send(0x080, b"\x01")
            torque = int(900 * math.sin(0.05 * k))
            frames = rig.cycle({0x200 + n: rpdo1(controlwords[n], torque + 100 * n) for n in NODES},
                               sync=how["sync"])
            seen.append(frames)
            seen.append([(load.angle_rad, load.velocity_rad_s, load.torque_nm) for load in rig.loads.values()])
        seen.append(rig.emulator.drive_counters())
        seen.append(rig.emulator.counters.as_dict())
        seen.append([(d.state, d.statusword, d.position_actual, d.velocity_actual, d.torque_actual, d.torque_nm,
                      tuple(d.transition_history)) for d in rig.drives.values()])
    finally:
        rig.close()
    return seen


def test_the_bank_takes_the_sync_of_a_plain_bus() -> None:
    rig = _rig(True, DriveParameters())
    try:
        route = rig.emulator._lanes[0].routes[0x080][0]
        assert route.__name__ == "fan_out_bank"
        assert all(isinstance(d.axis, EffectsServoAxis) for d in rig.drives.values())
        axes: list[Any] = [d.axis for d in rig.drives.values()]
        assert axes[0].rows[0].base is not None and all(ax.rows[0].base is axes[0].rows[0].base for ax in axes)
    finally:
        rig.close()
    off = _rig(False, DriveParameters())
    try:
        assert off.emulator._lanes[0].routes[0x080][0].__name__ == "fan_out_batched"
    finally:
        off.close()


@pytest.mark.parametrize("params", [DriveParameters(), DriveParameters(velocity_from_positions=True),
                                    DriveParameters(**IDEAL_DRIVE)], ids=["shipped", "estimate", "ideal"])
def test_a_bus_steps_the_same_with_the_bank_and_without_it_in_a_plain_run(params: DriveParameters) -> None:
    assert _run(True, params, []) == _run(False, params, [])


@settings(max_examples=25, deadline=None)
@given(events=_events, estimate=st.booleans())
def test_a_bus_steps_the_same_with_the_bank_and_without_it_through_any_events(events: list[tuple[int, int, str]],
                                                                               estimate: bool) -> None:
    params = DriveParameters(velocity_from_positions=estimate)
    assert _run(True, params, events) == _run(False, params, events)


def test_a_second_bank_of_the_same_drives_takes_their_state_over() -> None:
    """The emulator builds a bank per route table: whichever steps the drives holds their state."""
    rig = _rig(True, DriveParameters())
    try:
        for _ in range(5):
            rig.cycle({0x200 + n: rpdo1(0x0F, 200) for n in NODES})
        targets = [(d.sync.on_sync, d) for d in rig.drives.values()]
        axis: Any = rig.drives[2].axis
        before = axis.rows[0].copy()
        other = SyncBank(targets)
        assert axis.rows[0].base is not None and np.array_equal(axis.rows[0], before)
        route = rig.emulator._lanes[0].routes[0x080][0]
        route(b"", rig.now_s)  # the emulator's own bank takes them back, with what the other one holds
        assert axis.rows[0].base is not other._bank
    finally:
        rig.close()


def test_a_bench_drive_has_its_kernels_compiled_when_it_is_built() -> None:
    """Before any frame: every kernel of drives.axis_kernels compiled for its signatures, and a call that matches
    none raises instead of compiling in a cycle."""
    from hilgate import compiled

    _axis(EffectsServoAxis, DriveParameters(), 1)
    kernels = [k for k in compiled.REGISTRY if k.name.rpartition(".")[0] == "drives.axis_kernels"]
    assert {k.name.rpartition(".")[2] for k in kernels} >= {"sample_rows", "follow_rows", "sample_bank", "follow_bank",
                                                               "set_period", "encoder"}
    for k in kernels:
        assert len(k.dispatcher.signatures) >= len(k.signatures), k.name
        assert compiled.is_frozen(k.dispatcher), k.name
