"""Drives: the bench effects of the emulated drive (drives.axis_effects), each alone and all together.

Every test drives an emulated drive through its PDOs in simulated time (`drives.testing.DriveRig`, 0x1006 =
500 us) and reads what a gateway would read (TPDO1: statusword, position actual; TPDO2: velocity actual,
torque actual) and what the load receives. "Only X" means IDEAL_DRIVE with effect X back at its default.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drives import IDEAL_DRIVE, DriveParameters, DriveState, InertiaLoad
from drives.axis import ServoAxis
from drives.axis_effects import EffectsServoAxis
from drives.drive import DRIVE_EFFECTS_OFF_BY_DEFAULT, DriveCounters
from drives.testing import DriveRig, rpdo1, tpdo1, tpdo2
from hilgate.errors import ConfigError
from hilgate.rig.load import load_rig
from tests.oracles.drive_axis import current_loop_profile

PERIOD_S = 0.0005
CPR = 16384 / (2.0 * math.pi)  # counts per rad
SHIPPED = DriveParameters()  # as shipped: the effects kept off by default are off
OFF_BY_DEFAULT = {k: v for table in DRIVE_EFFECTS_OFF_BY_DEFAULT.values() for k, v in table.items()}
DEFAULTS = DriveParameters(**OFF_BY_DEFAULT)  # the bench drive: every effect on, at its realistic value
CONFIG = Path(__file__).resolve().parents[2] / "config"


def only(*names: str, **values: Any) -> DriveParameters:
    """IDEAL_DRIVE with the named effects at their defaults, or at their realistic values for those off by
    default (DRIVE_EFFECTS_OFF_BY_DEFAULT), and `values` set."""
    realistic = {k: v for table in DRIVE_EFFECTS_OFF_BY_DEFAULT.values() for k, v in table.items()}
    table = {k: v for k, v in IDEAL_DRIVE.items() if k not in names}
    return DriveParameters(**{**table, **{k: realistic[k] for k in names if k in realistic}, **values})


class ScriptedLoad:
    """An AxisLoad whose angle follows a script, one entry per period, and whose reported velocity is
    whatever the test says (true or deliberately wrong). Records every torque applied."""

    def __init__(self, angles: list[float], velocities: list[float]) -> None:
        self.angles = angles
        self.velocities = velocities
        self.k = 0
        self.torques: list[float] = []

    def read(self) -> tuple[float, float]:
        k = min(self.k, len(self.angles) - 1)
        return self.angles[k], self.velocities[k]

    def apply_torque(self, torque_nm: float) -> None:
        self.torques.append(torque_nm)

    def step(self, dt_s: float) -> None:
        self.k += 1


class Axis:
    """One drive, configured as the gateway does (0x1006, mode 10), seen through its default PDOs."""

    def __init__(self, rig: DriveRig, node: int = 1) -> None:
        self.rig, self.node, self.drive = rig, node, rig.drives[node]
        self.position: list[int] = []
        self.velocity: list[int] = []
        self.torque_actual: list[int] = []
        self.statusword: list[int] = []
        for index, value, size in ((0x1006, 500, 4), (0x6060, 10, 1)):
            assert rig.sdo_write(node, index, 0, value, size)[0] == 0x60  # type: ignore[index]
        rig.nmt(0x01, node)

    def cycle(self, cw: int = 0x0F, torque: int = 0, n: int = 1) -> None:
        for _ in range(n):
            for cob, data in self.rig.cycle({0x200 + self.node: rpdo1(cw, torque)}):
                if cob == 0x180 + self.node:
                    sw, pos = tpdo1(data)
                    self.statusword.append(sw)
                    self.position.append(pos)
                elif cob == 0x280 + self.node:
                    vel, tq = tpdo2(data)
                    self.velocity.append(vel)
                    self.torque_actual.append(tq)

    def enable(self) -> None:
        for cw in (0x06, 0x07, 0x0F):
            self.cycle(cw, 0, n=2)
        assert self.drive.state is DriveState.OPERATION_ENABLED


# ==========================================================================================================
# the switches
# ==========================================================================================================
def test_every_effect_is_on_by_default_and_ideal_drive_switches_each_off():
    """... except those published off by default (DRIVE_EFFECTS_OFF_BY_DEFAULT), off as shipped."""
    for name, off in IDEAL_DRIVE.items():
        assert getattr(DEFAULTS, name) != off, name
        assert (getattr(SHIPPED, name) == off) == (name in OFF_BY_DEFAULT), name
    assert DEFAULTS.has_effects()
    assert not DriveParameters(**IDEAL_DRIVE).has_effects()
    for name in IDEAL_DRIVE:
        assert only(name).has_effects(), name
    with DriveRig(params=DriveParameters(**IDEAL_DRIVE)) as ideal, DriveRig() as bench:
        assert type(ideal.drives[1].axis) is ServoAxis
        assert type(bench.drives[1].axis) is EffectsServoAxis


def _axes(params: DriveParameters, load: InertiaLoad) -> tuple[ServoAxis, EffectsServoAxis]:
    kw = dict(counts_per_turn=16384, peak_torque_nm=1.5, braking_damping_nms=0.5,
              standstill_velocity_rad_s=0.02, braking_integral_per_s=20.0)
    clock = type("Clock", (), {"now_s": 0.0})()
    ideal = ServoAxis(load, DriveCounters(), **kw)  # type: ignore[arg-type]
    bench = EffectsServoAxis(load, DriveCounters(), clock=clock, node_id=1, params=params, **kw)  # type: ignore[arg-type]
    for axis in (ideal, bench):
        axis.set_torque_scale(500, 3000)
        axis.set_cycle_period(PERIOD_S)
        axis.sw_following, axis.sw_limited = 0x1437, 0x1C37
    return ideal, bench


@settings(max_examples=60, deadline=None)
@given(steps=st.lists(st.tuples(st.floats(-50.0, 50.0), st.floats(-40.0, 40.0), st.integers(-4000, 4000)),
                      min_size=1, max_size=40))
def test_with_every_effect_off_the_bench_axis_gives_the_ideal_numbers_exactly(steps):
    """Each effect off is exactly off: the effects axis at IDEAL_DRIVE equals the ideal axis bit for bit."""
    load = InertiaLoad(0.01)
    ideal, bench = _axes(DriveParameters(**IDEAL_DRIVE), load)
    for angle, velocity, target in steps:
        load.angle_rad, load.velocity_rad_s = angle, velocity
        out: list[tuple[Any, ...]] = []
        for axis in (ideal, bench):
            axis.target_torque = target
            assert axis.sample()
            axis.follow_target_sync()
            out.append((axis.position_actual, axis.velocity_actual, axis.torque_nm, axis.torque_actual,
                        axis.statusword, load.torque_nm))
            axis.set_torque(target * 1e-4)
            out.append((axis.torque_nm, axis.torque_actual, axis.braking_torque(0.7), axis.velocity()))
        assert out[0] == out[2] and out[1] == out[3]


# ==========================================================================================================
# encoder and velocity inside the drive
# ==========================================================================================================
def _run_scripted(params: DriveParameters, angles: list[float], velocities: list[float]) -> Axis:
    load = ScriptedLoad(angles, velocities)
    with DriveRig(params=params, loads={1: load}) as rig:
        axis = Axis(rig)
        axis.cycle(n=len(angles) - 1)
    return axis


def test_velocity_actual_follows_the_quantised_positions_not_the_loads_velocity():
    """A load that stands still but says it turns at 100 rad/s: velocity actual stays 0 (all effects on);
    position actual moves only by what the rotor does during the SYNC offset (its jitter)."""
    angle = 1000.0 / CPR  # the middle of a count: the encoder noise (0.05 count) never flips it
    axis = _run_scripted(DEFAULTS, [angle] * 200, [100.0] * 200)
    assert axis.velocity == [0] * len(axis.velocity)
    jitter_counts = 100.0 * DEFAULTS.sync_jitter_s * CPR
    assert all(1000 <= p <= 1000 + math.ceil(jitter_counts) for p in axis.position)
    assert len(set(axis.position)) > 1  # (the jitter moved it)


@settings(max_examples=25, deadline=None)
@given(steps=st.lists(st.floats(-0.02, 0.02), min_size=5, max_size=60),
       lie=st.floats(-200.0, 200.0), filter_hz=st.floats(20.0, 2000.0))
def test_velocity_actual_is_the_filtered_difference_of_the_counts(steps, lie, filter_hz):
    """With a noise-free encoder, velocity actual is exactly round(v_k), v_k = v_(k-1) + alpha ((c_k -
    c_(k-1)) / T - v_(k-1)) over the counts c_k of the angle at each SYNC, whatever velocity the load says."""
    angles = list(np.cumsum([0.3] + steps))
    params = only("velocity_from_positions", velocity_filter_hz=filter_hz)
    axis = _run_scripted(params, angles, [lie] * len(angles))
    # the load's angle at each SYNC that sent a TPDO: operational from the first cycle on
    counts = [round(a * CPR) for a in angles]
    alpha = 1.0 - math.exp(-2.0 * math.pi * filter_hz * PERIOD_S)
    v, expected = 0.0, [0]
    for k in range(1, len(axis.velocity)):
        v += alpha * ((counts[k] - counts[k - 1]) / PERIOD_S - v)
        expected.append(round(v))
    assert axis.velocity == expected
    assert axis.position == counts[: len(axis.position)]


def test_the_estimate_converges_to_a_constant_velocity_within_a_count_per_period():
    omega = 3.0
    angles = [0.1 + omega * PERIOD_S * k for k in range(400)]
    axis = _run_scripted(DEFAULTS, angles, [-7.0] * len(angles))
    tail = np.array(axis.velocity[100:]) / CPR
    assert abs(float(tail.mean()) - omega) < 0.01 * omega
    assert float(np.abs(tail - omega).max()) <= 1.0 / (CPR * PERIOD_S)


def test_the_velocity_quantisation_step_is_one_count_per_period():
    """Without the filter's smoothing (cut-off far above the SYNC rate: alpha = 1), velocity actual is the
    difference of two counts over the period: multiples of one count per period (2000 counts/s at 2 kHz),
    whatever the rotor does in between; its mean is the true velocity."""
    omega = 0.3 / (CPR * PERIOD_S)  # 0.3 count per period
    angles = [0.1 + omega * PERIOD_S * k for k in range(400)]
    axis = _run_scripted(only("velocity_from_positions", velocity_filter_hz=1.0e5), angles, [50.0] * 400)
    step = round(1.0 / PERIOD_S)  # counts/s of one count per period
    tail = axis.velocity[5:]
    assert set(tail) == {0, step}
    assert np.mean(tail) / CPR == pytest.approx(omega, rel=0.02)


def test_encoder_noise_and_cyclic_error_are_seeded_and_bounded():
    angles = [0.2 + 1e-4 * k for k in range(300)]
    ideal = _run_scripted(only("velocity_from_positions"), angles, [0.0] * 300)
    a = _run_scripted(only("encoder_noise_counts", "encoder_cyclic_error_counts"), angles, [0.0] * 300)
    b = _run_scripted(only("encoder_noise_counts", "encoder_cyclic_error_counts"), angles, [0.0] * 300)
    c = _run_scripted(only("encoder_noise_counts", "encoder_cyclic_error_counts", effects_seed=7), angles,
                      [0.0] * 300)
    assert a.position == b.position != c.position
    err = np.array(a.position) - np.array(ideal.position)
    bound = DEFAULTS.encoder_cyclic_error_counts + 6 * DEFAULTS.encoder_noise_counts + 0.5
    assert np.any(err != 0) and np.all(np.abs(err) <= math.ceil(bound))


# ==========================================================================================================
# current loop
# ==========================================================================================================
def _fine(refs: list[float], tau_s: float, delay_s: float, j_kgm2: float | None = None, n: int = 4000
          ) -> tuple[list[float], list[tuple[float, float]]]:
    """Direct time stepping of the current (n steps a period, each exact for the reference it holds: di/dt =
    (r - i) / tau), the reference of period k acting from delay_s after its start: the mean current of each
    period (trapezoid rule) and, with an inertia j_kgm2, its angle and velocity at each period end."""
    h = PERIOD_S / n
    decay = math.exp(-h / tau_s)
    switch = round(delay_s / h)
    i = prev = theta = omega = 0.0
    means, states = [], []
    for r in refs:
        total = 0.0
        for step in range(n):
            ref = prev if step < switch else r
            i_next = ref + (i - ref) * decay
            avg = 0.5 * (i + i_next)
            total += avg
            if j_kgm2 is not None:
                acc = avg / j_kgm2
                theta += omega * h + 0.5 * acc * h * h
                omega += acc * h
            i = i_next
        means.append(total / n)
        states.append((theta, omega))
        prev = r
    return means, states


def _cst_torques(params: DriveParameters, targets: list[int], load: Any) -> tuple[Axis, list[float]]:
    """Enable with 0 torque, then one cycle per target: the torque each SYNC applied (one per period)."""
    with DriveRig(params=params, loads={1: load}) as rig:
        axis = Axis(rig)
        axis.enable()
        applied = []
        for target in targets:
            axis.cycle(0x0F, target)
            applied.append(rig.drives[1].torque_nm)
    return axis, applied


def test_the_torque_of_each_period_is_the_mean_of_the_delayed_first_order_current():
    params = only("current_loop_bandwidth_hz", "current_loop_delay_s")
    targets = [0, 0, 2000, 2000, 2000, -1000, 3000, 0, 0]
    load = ScriptedLoad([0.0] * 40, [0.0] * 40)
    axis, applied = _cst_torques(params, targets, load)
    tau = 1.0 / (2.0 * math.pi * params.current_loop_bandwidth_hz)
    refs = [0.0] + [t * 0.0005 for t in targets[:-1]]  # an RPDO applies at the SYNC after it
    means, _ = _fine(refs, tau, params.current_loop_delay_s)
    assert applied == pytest.approx(means, abs=1e-6)  # (the trapezoid rule of the fine steps: ~1e-7)
    assert applied[3] < refs[3] and applied[4] > 0.99 * refs[4]  # the lag shows, and settles
    # torque actual (the next TPDO) is the mean current the drive measured, in per mille
    assert axis.torque_actual[-len(targets) + 1:] == [round(m / 0.0005) for m in means[:-1]]


def test_the_per_period_mean_keeps_every_period_end_velocity_and_a_bounded_position_offset():
    """The discretisation: the plant takes one torque per period. Against the current stepped finely into an
    inertia, the period-mean torque gives the same velocity at every period end, and an angle offset that
    settles (no drift) below T^2/4 x the torque swing / J (the first moment of the profile within a period);
    here the bare EC 90 flat rotor (5.06e-4 kg m^2) under a full -1.5 .. +1.5 N m swing."""
    j_kgm2 = 5.06e-4
    params = only("current_loop_bandwidth_hz", "current_loop_delay_s", holding_brake=False)
    targets = [-3000] * 5 + [3000] * 40
    load = InertiaLoad(j_kgm2)
    states = []
    with DriveRig(params=params, loads={1: load}) as rig:
        axis = Axis(rig)
        axis.enable()
        for target in targets:
            axis.cycle(0x0F, target)
            states.append((load.angle_rad, load.velocity_rad_s))
    tau = 1.0 / (2.0 * math.pi * params.current_loop_bandwidth_hz)
    refs = [0.0] + [t * 0.0005 for t in targets[:-1]]
    _, fine = _fine(refs, tau, params.current_loop_delay_s, j_kgm2)
    offsets = []
    for (theta, omega), (theta_f, omega_f) in zip(states, fine, strict=True):
        assert omega == pytest.approx(omega_f, rel=1e-6, abs=1e-9)  # (the fine steps: ~1e-7)
        offsets.append((theta - theta_f) * CPR)
    bound = PERIOD_S**2 / 4.0 * 3.0 / j_kgm2 * CPR
    assert 0.0 < max(abs(o) for o in offsets) < bound
    assert abs(offsets[-1] - offsets[-10]) < 1e-6  # settled: no drift


@pytest.mark.parametrize("bandwidth_hz", [300.0, 2000.0])
def test_the_current_loops_step_response_has_the_time_constant_of_its_bandwidth(bandwidth_hz):
    """A torque step (no delay): the mean current over the first period after it is 1 - tau/T (1 - exp(-T /
    tau)) of the step for a first-order loop; the tau solved from it is 1 / (2 pi f) within 2 %, and the
    current has settled (99.9 %) once 7 tau passed."""
    params = only("current_loop_bandwidth_hz", current_loop_bandwidth_hz=bandwidth_hz)
    targets = [0, 0] + [2000] * 12
    _, applied = _cst_torques(params, targets, ScriptedLoad([0.0] * 40, [0.0] * 40))
    first = next(i for i, t in enumerate(applied) if t > 0.0)
    share = applied[first] / 1.0  # of the 1.0 N m step

    def mean_share(tau: float) -> float:
        return 1.0 - tau / PERIOD_S * (1.0 - math.exp(-PERIOD_S / tau))

    lo, hi = 1e-7, 1e-2  # mean_share falls as tau grows: bisection
    for _ in range(100):
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if mean_share(mid) > share else (lo, mid)
    tau_expected = 1.0 / (2.0 * math.pi * bandwidth_hz)
    assert lo == pytest.approx(tau_expected, rel=0.02)
    settled = first + math.ceil(7.0 * tau_expected / PERIOD_S)
    assert all(t == pytest.approx(1.0, rel=1e-3) for t in applied[settled:])


def test_with_jitter_each_periods_torque_is_the_current_loop_profile_of_its_own_delay():
    """Bandwidth, delay and jitter together: each period's torque is the mean of `current_loop_profile(delay +
    this SYNC's offset)` from the current the last period ended with (the drive draws the exponential of the
    offset ahead: the same numbers)."""
    params = only("current_loop_bandwidth_hz", "current_loop_delay_s", "sync_jitter_s")
    load = ScriptedLoad([0.0] * 40, [0.0] * 40)
    targets = [0, 2000, 2000, -1000, 3000, 3000, 0, 1000, 1000, -3000]
    offsets, applied = [], []
    with DriveRig(params=params, loads={1: load}) as rig:
        axis = Axis(rig)
        axis.enable()
        for target in targets:
            axis.cycle(0x0F, target)
            offsets.append(rig.drives[1].axis.sync_offset_s)  # type: ignore[attr-defined]
            applied.append(rig.drives[1].torque_nm)
    tau = 1.0 / (2.0 * math.pi * params.current_loop_bandwidth_hz)
    refs = [0.0, 0.0] + [t * 0.0005 for t in targets[:-1]]  # refs[k + 1]: the reference of period k
    i0 = 0.0
    for k, (torque, delta) in enumerate(zip(applied, offsets, strict=True)):
        a, b, ca, cb, share = current_loop_profile(params.current_loop_delay_s + delta, PERIOD_S, tau)
        r0, r = refs[k], refs[k + 1]
        i_d = r0 + (i0 - r0) * a
        assert torque == pytest.approx(r + (r0 - r) * share + (i0 - r0) * ca + (i_d - r) * cb, abs=1e-12)
        i0 = r + (i_d - r) * b
    assert len(set(offsets)) == len(offsets)


def test_the_sync_jitter_is_uniform_over_its_range():
    """2000 SYNCs: every sampling offset in [0, J), their mean J/2 and each tenth of the range holding a tenth
    of them (within 25 %), so neither a constant offset nor a narrower spread passes."""
    params = only("sync_jitter_s")
    offsets = []
    with DriveRig(params=params, loads={1: ScriptedLoad([0.0], [0.0])}) as rig:
        axis = Axis(rig)
        axis.enable()
        for _ in range(2000):
            axis.cycle(0x0F, 0)
            offsets.append(rig.drives[1].axis.sync_offset_s)  # type: ignore[attr-defined]
    j = params.sync_jitter_s
    x = np.array(offsets)
    assert x.min() >= 0.0 and x.max() < j
    assert x.mean() == pytest.approx(j / 2.0, rel=0.05)
    counts, _ = np.histogram(x, bins=10, range=(0.0, j))
    assert np.all(np.abs(counts - 200) < 50), counts


def test_sync_jitter_delays_the_new_torque_by_the_sampling_offset():
    params = only("sync_jitter_s")
    load = ScriptedLoad([0.0] * 40, [0.0] * 40)
    targets = [1000 * (k % 3) for k in range(12)]
    offsets = []
    with DriveRig(params=params, loads={1: load}) as rig:
        axis = Axis(rig)
        axis.enable()
        applied = []
        for target in targets:
            axis.cycle(0x0F, target)
            offsets.append(rig.drives[1].axis.sync_offset_s)  # type: ignore[attr-defined]
            applied.append(rig.drives[1].torque_nm)
    assert all(0.0 <= d < params.sync_jitter_s for d in offsets) and len(set(offsets)) == len(offsets)
    refs = [0.0, 0.0] + [t * 0.0005 for t in targets[:-1]]  # refs[k + 1]: the reference of period k
    for k, (torque, delta) in enumerate(zip(applied, offsets, strict=True)):
        # the previous period's reference until the offset, the new one after it
        before, now = refs[k], refs[k + 1]
        assert torque == pytest.approx(before + (now - before) * (1.0 - delta / PERIOD_S), abs=1e-12)


# ==========================================================================================================
# the motor: torque constant, ripple, cogging, the limits
# ==========================================================================================================
def _torque_at(params: DriveParameters, target: int, angles: list[float], node: int = 1) -> list[float]:
    load = ScriptedLoad([0.0] * 6 + angles, [0.0] * (6 + len(angles)))
    with DriveRig(node_ids=(node,), params=params, loads={node: load}) as rig:
        axis = Axis(rig, node)
        axis.enable()
        out = []
        for _ in angles:
            axis.cycle(0x0F, target)
            out.append(load.torques[-1])
    return out[1:]


def test_each_motors_torque_constant_is_within_its_tolerance_seeded_per_drive():
    factors = {}
    for node in (1, 2, 3, 4):
        torque = _torque_at(only("torque_constant_tolerance_rel"), 1000, [0.1] * 4, node=node)
        factors[node] = torque[-1] / 0.5
    tol = DEFAULTS.torque_constant_tolerance_rel
    assert all(abs(f - 1.0) <= tol for f in factors.values())
    assert len(set(factors.values())) == 4
    again = _torque_at(only("torque_constant_tolerance_rel"), 1000, [0.1] * 4, node=3)[-1] / 0.5
    other_seed = _torque_at(only("torque_constant_tolerance_rel", effects_seed=5), 1000, [0.1] * 4, node=3)
    assert again == factors[3] != other_seed[-1] / 0.5


def test_cogging_is_a_function_of_the_rotor_angle_with_its_slot_period():
    p = DEFAULTS
    order = math.lcm(2 * p.motor_pole_pairs, p.motor_slots)
    angles = [0.01 * k for k in range(30)]
    shifted = [a + 2.0 * math.pi / order for a in angles]
    cog = _torque_at(only("cogging_torque_nm"), 0, angles)
    cog_shifted = _torque_at(only("cogging_torque_nm"), 0, shifted)
    assert cog == pytest.approx(cog_shifted, abs=1e-12)
    assert max(abs(c) for c in cog) <= p.cogging_torque_nm
    assert max(cog) - min(cog) > p.cogging_torque_nm  # (it varies with the angle)


def test_torque_ripple_is_relative_to_the_torque_at_six_per_electrical_period():
    p = DEFAULTS
    angles = [0.003 * k for k in range(40)]
    order = 6 * p.motor_pole_pairs
    small = np.array(_torque_at(only("torque_ripple_rel"), 400, angles)) / 0.2
    large = np.array(_torque_at(only("torque_ripple_rel"), 2000, angles)) / 1.0
    shifted = np.array(_torque_at(only("torque_ripple_rel"), 2000, [a + 2 * math.pi / order for a in angles]))
    assert small == pytest.approx(large, abs=1e-12)
    assert large == pytest.approx(shifted, abs=1e-12)
    assert np.abs(large - 1.0).max() <= p.torque_ripple_rel and np.ptp(large) > p.torque_ripple_rel


def test_the_drives_current_limit_clips_below_0x6072_and_sets_the_internal_limit_bit():
    params = only("peak_current_a", peak_current_a=10.0)  # 10 A x 0.1 N m/A = 1.0 N m < 1.5 N m (0x6072)
    load = ScriptedLoad([0.0] * 20, [0.0] * 20)
    with DriveRig(params=params, loads={1: load}) as rig:
        axis = Axis(rig)
        axis.enable()
        axis.cycle(0x0F, 2600, n=3)  # 1.3 N m asked
        assert load.torques[-1] == pytest.approx(1.0)
        assert axis.statusword[-1] & 0x0800
        assert axis.torque_actual[-1] == 2000
        axis.cycle(0x0F, 1800, n=3)  # 0.9 N m: within it
        assert load.torques[-1] == pytest.approx(0.9) and not axis.statusword[-1] & 0x0800


def test_the_true_torque_never_exceeds_the_motor_peak():
    torques = []
    for node in range(1, 9):
        torques += _torque_at(DEFAULTS, 3000, [0.01 * k for k in range(10)], node=node)
        torques += _torque_at(DEFAULTS, -3000, [0.01 * k for k in range(10)], node=node)
    assert max(abs(t) for t in torques) <= 1.5
    assert max(abs(t) for t in torques) > 1.4


def test_with_the_power_stage_off_the_motor_gives_no_torque_not_even_cogging():
    load = ScriptedLoad([0.123] * 30, [0.0] * 30)
    with DriveRig(params=DEFAULTS, loads={1: load}) as rig:
        axis = Axis(rig)
        axis.enable()
        axis.cycle(0x0F, 0, n=3)
        assert load.torques[-1] != 0.0  # cogging, with the power stage on
        axis.cycle(0x06, 0, n=3)  # shutdown: READY TO SWITCH ON
        assert rig.drives[1].state is DriveState.READY_TO_SWITCH_ON
        assert load.torques[-1] == 0.0 and axis.torque_actual[-1] == 0


# ==========================================================================================================
# the braking loops on the drive's own estimate
# ==========================================================================================================
@pytest.mark.parametrize("free_run", [False, True])
def test_a_quick_stop_reaches_standstill_on_the_estimated_velocity(free_run):
    """Quick stop (0x605A = 2) from 6 rad/s with every effect on: with SYNC, and with SYNC lost (the drive
    stops by 0x6007 = 3 and samples on its ticks), the drive ends in SWITCH ON DISABLED at rest."""
    with DriveRig(params=DEFAULTS, inertia_kgm2=0.002, free_run=free_run) as rig:
        for index, value, size in ((0x605A, 2, 2), (0x6007, 3, 2)):
            assert rig.sdo_write(1, index, 0, value, size)[0] == 0x60  # type: ignore[index]
        axis = Axis(rig)
        axis.enable()
        rig.loads[1].velocity_rad_s = 6.0
        axis.cycle(0x0F, 0, n=4)
        if free_run:
            for _ in range(400):
                rig.cycle(sync=False)
                if rig.drives[1].state is DriveState.SWITCH_ON_DISABLED:
                    break
        else:
            for _ in range(400):
                axis.cycle(0x0B, 0)  # quick stop
                if rig.drives[1].state is DriveState.SWITCH_ON_DISABLED:
                    break
        assert rig.drives[1].state is DriveState.SWITCH_ON_DISABLED
        assert abs(rig.loads[1].velocity_rad_s) < 0.1
        history = [t for t, _ in rig.drives[1].transition_history]
        assert 11 in history and 12 in history


# ==========================================================================================================
# configuration
# ==========================================================================================================
def test_a_rig_refuses_a_current_loop_delay_and_jitter_longer_than_the_period():
    with pytest.raises(ConfigError, match=r"current_loop_delay_s .* must be < the control period"):
        load_rig(CONFIG / "hybrid-pa1.toml", overrides={"emulated_drive": {"current_loop_delay_s": 0.00049}},
                 emulated_drive=DriveParameters)
    rig = load_rig(CONFIG / "hybrid-pa1.toml", overrides={"emulated_drive": {"sync_jitter_s": 0.0001}},
                   emulated_drive=DriveParameters)
    assert rig.emulated_drive.sync_jitter_s == 0.0001


@pytest.mark.parametrize("key, value", [("velocity_filter_hz", 0.0), ("torque_ripple_rel", -0.1),
                                        ("motor_pole_pairs", 0), ("encoder_noise_counts", 11.0)])
def test_bad_effect_values_are_refused_naming_the_key(key, value):
    with pytest.raises(ConfigError, match=key):
        load_rig(CONFIG / "hybrid-pa1.toml", overrides={"emulated_drive": {key: value}},
                 emulated_drive=DriveParameters)


def test_the_delta_rig_gets_the_same_drive_effects():
    rig = load_rig(CONFIG / "delta-gough.toml", emulated_drive=DriveParameters)
    expected = dataclasses.replace(SHIPPED, braking_damping_nms=0.08, braking_integral_per_s=50.0)
    assert rig.emulated_drive == expected


def test_the_tpdo_layout_is_unchanged_by_the_effects():
    """(The effects change values, never frames: the same COB-IDs and lengths as the ideal drive.)"""
    def frames(params: DriveParameters) -> list[tuple[int, int]]:
        with DriveRig(params=params) as rig:
            axis = Axis(rig)
            axis.enable()
            return [(c, len(d)) for c, d in rig.cycle({0x201: rpdo1(0x0F, 100)})]
    assert frames(DEFAULTS) == frames(DriveParameters(**IDEAL_DRIVE))
