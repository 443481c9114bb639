"""The executive's fault rules, lifecycle gating and lockstep overrun injection, against a fake master: no bus,
no drives, no plant; every cycle's inputs are set by the test (Drake-style: the block with fixed inputs)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest

from hilgate.cycle import RealtimeClock, cycle_clock, run_cycles
from hilgate.errors import LifecycleError
from hilgate.executive import Executive, Phase, TaskStatus
from hilgate.fieldbus.cia402 import State402
from hilgate.fieldbus.waiter import LockstepWaiter

N = 3
T = 5e-4


@dataclass
class _Axis:
    node_id: int
    name: str


class FakeMaster:
    """What the executive uses of hilgate.fieldbus.master.Master. States follow requests at the next collect;
    `age_plan(k)` (k = collect count) gives the TPDO ages, `states_plan` overrides states."""

    def __init__(self, n: int = N) -> None:
        self.axes = [_Axis(i + 1, f"axis {i + 1}") for i in range(n)]
        self.nodes = self.axes
        self.period_s = T
        self.position_rad = np.zeros(n)
        self.velocity_rad_s = np.zeros(n)
        self.torque_actual_nm = np.zeros(n)
        self.statusword = np.zeros(n, dtype=np.int64)
        self.state = [State402.SWITCH_ON_DISABLED] * n
        self.tpdo_age_cycles = np.zeros(n, dtype=np.int64)
        self.tpdo_all_fresh = False  # the executive reads the ages
        self.torque_permille = np.zeros(n, dtype=np.int64)
        self.last_emcy: list[Any] = [None] * n
        self.counters = {"send_errors": 0}
        self.wanted = [State402.SWITCH_ON_DISABLED] * n
        self.requests: list[tuple[State402, list[int] | None]] = []
        self.torques: list[np.ndarray] = []
        self.boots: list[bool] = []
        self.k = 0
        self.age_plan: Any = None
        self.motion: Any = None  # motion(k) -> (position, velocity) arrays
        self.faulted: set[int] = set()

    # configuration stage
    def boot(self, waiter: Any, timeout_s: float, *, reset_node: bool = False) -> None:
        self.boots.append(reset_node)
        if reset_node:
            self.faulted.clear()

    def configure(self, waiter: Any) -> None: ...

    def start(self) -> None: ...

    def read_drive_states(self, waiter: Any) -> None:
        """The SDO health check: states and statuswords as they are (not a collect: no TPDO ages)."""
        for i in range(len(self.state)):
            if i in self.faulted:
                self.state[i] = State402.FAULT
        self.statusword[:] = [0x0008 if s is State402.FAULT else 0x0027 for s in self.state]

    # hot path
    def send_sync(self, now_s: float) -> bool:
        return True

    def collect(self, now_s: float) -> None:
        self.k += 1
        for i in range(len(self.state)):
            if i in self.faulted:
                self.state[i] = State402.FAULT
            else:
                self.state[i] = self.wanted[i]
        self.statusword[:] = [0x0008 if s is State402.FAULT else 0x0027 for s in self.state]
        if self.age_plan is not None:
            self.tpdo_age_cycles[:] = self.age_plan(self.k)
        if self.motion is not None:
            p, v = self.motion(self.k)
            self.position_rad[:] = p
            self.velocity_rad_s[:] = v

    def drain_events(self) -> list[Any]:
        return []

    def set_torque_nm(self, torques: Any) -> bool:
        t = np.array(torques, dtype=float)
        self.torques.append(t)
        return bool(np.isfinite(t).all())

    def request_state(self, target: State402, axes: Sequence[int] | None = None) -> bool:
        self.requests.append((target, None if axes is None else list(axes)))
        for i in range(len(self.wanted)) if axes is None else axes:
            if target is not State402.QUICK_STOP_ACTIVE and i in self.faulted and target is not State402.FAULT:
                self.faulted.discard(i)  # the fault reset a new request makes
            self.wanted[i] = target
        return True

    def send_rpdos(self, now_s: float) -> bool:
        return True

    def shutdown(self, waiter: Any, **timeouts: Any) -> bool:
        return True


class Task:
    n_cycles = 100_000
    timings_ns: dict[str, int] = {}

    def __init__(self) -> None:
        self.starts = 0
        self.nan_at: int | None = None
        self.raise_at: int | None = None

    def start(self, k: int, now_s: float, position_rad: np.ndarray, velocity_rad_s: np.ndarray) -> TaskStatus:
        self.starts += 1
        return TaskStatus()

    def step(self, k: int, now_s: float, position_rad: np.ndarray, velocity_rad_s: np.ndarray,
             torque_out: np.ndarray) -> TaskStatus:
        if self.raise_at is not None and k >= self.raise_at:
            raise ZeroDivisionError("a bug in the task")
        torque_out[:] = 0.1
        if self.nan_at is not None and k >= self.nan_at:
            torque_out[1] = math.nan
        return TaskStatus()


def make(master: FakeMaster | None = None, **kw: Any) -> tuple[Executive, FakeMaster, Task]:
    m = master or FakeMaster()
    task = Task()
    args: dict[str, Any] = {"missing_tpdo_cycles": 3, "max_consecutive_overruns": 5, "enable_timeout_s": 0.05,
                            "stop_timeout_s": 0.005, "capacity": 20_000}
    args.update(kw)
    ex = Executive(master=m, task=task, period_s=T, n_axes=N, **args)
    ex.configure(LockstepWaiter(None), boot_timeout_s=0.1)
    return ex, m, task


def cycles(ex: Executive, n: int, *, lateness_s: Any = None, **kw: Any) -> Any:
    clock = cycle_clock("lockstep", period_s=T, start_s=ex.k * T, lateness_s=lateness_s)
    return run_cycles(ex, clock, peer=None, max_cycles=n, gc_off=False, **kw)


# -- TPDO rules ----------------------------------------------------------------------------------------------
def test_missing_tpdo_is_a_fault_at_exactly_the_configured_cycles_naming_the_node() -> None:
    ex, m, _ = make()
    m.age_plan = lambda k: [0, max(0, k - 20), 0]  # axis 2 silent from collect 21 on
    ex.arm()
    cycles(ex, 100)
    f = ex.faults[0]
    assert f.source == "tpdo" and f.node == 2 and "node 2" in f.cause
    # configure()'s health check reads over SDO (no collect), so executive cycle c is collect c + 1
    assert f.cycle == 23 - 1
    assert ex.counters["tpdo_missed"] == 3


def test_scattered_tpdo_losses_within_the_tolerance_pass_and_beyond_it_quick_stop() -> None:
    # one missing TPDO every 25 cycles: 4 in a 100-cycle window, tolerance 4 -> no fault
    ex, m, _ = make(tpdo_loss_window_cycles=100, tpdo_loss_max=4)
    m.age_plan = lambda k: [1 if k % 25 == 0 else 0, 0, 0]
    ex.arm()
    cycles(ex, 1000)
    assert not ex.faults
    assert ex.counters["tpdo_missed"] == 1000 // 25
    # one every 20 cycles: 5 in the window -> the 5th within 100 cycles is beyond the tolerance
    ex, m, _ = make(tpdo_loss_window_cycles=100, tpdo_loss_max=4)
    m.age_plan = lambda k: [0, 0, 1 if k % 20 == 0 else 0]
    ex.arm()
    cycles(ex, 1000)
    f = ex.faults[0]
    assert f.source == "tpdo-loss" and f.node == 3
    assert f.cycle == 100 - 1  # collects 20, 40, 60, 80, 100: the fifth (executive cycle = collect - 1)
    assert ex.phase is Phase.DONE


# -- overruns ------------------------------------------------------------------------------------------------
def test_n_consecutive_overruns_quick_stop_n_minus_1_do_not_and_statistics_are_kept() -> None:
    ex, _, _ = make(max_consecutive_overruns=5)
    # 1.2 periods late: an overrun; the next on-time cycle starts 0.45 T late (catching up), not an overrun
    late = {**{k: 1.2 * T for k in range(100, 104)}, **{k: 1.2 * T for k in range(200, 210)}}
    ex.arm()
    cycles(ex, 400, lateness_s=lambda k: late.get(k, 0.0))
    of = [f for f in ex.faults if f.source == "overrun"]
    assert len(of) == 1 and of[0].cycle == 204  # the 5th consecutive late cycle of the second burst
    assert "5 consecutive overruns" in of[0].cause
    assert ex.stats.overruns >= 4 + 5
    assert int((ex.stats.lateness_ns[: ex.stats.n] > ex.period_ns).sum()) == ex.stats.overruns


def test_lockstep_lateness_injection_keeps_time_moving_forward() -> None:
    ex, _, _ = make(max_consecutive_overruns=1000)
    seen: list[float] = []

    def post(k: int, now: float) -> bool:
        seen.append(now)
        return True

    ex.arm()
    cycles(ex, 50, lateness_s=lambda k: 3 * T if k == 10 else 0.0, post_cycle=post)
    assert all(b > a for a, b in zip(seen, seen[1:], strict=False))
    assert seen[10] == pytest.approx(10 * T + 3 * T)
    assert seen[11] == pytest.approx(seen[10] + 0.25 * T)  # catching up, never back in time
    assert ex.stats.lateness_ns[10] == round(3 * T * 1e9)


# -- the task's output ---------------------------------------------------------------------------------------
def test_a_nan_torque_sends_zero_to_every_axis_and_quick_stops() -> None:
    ex, m, task = make()
    task.nan_at = 30
    ex.arm()
    cycles(ex, 200)
    f = ex.faults[0]
    assert f.source == "torque" and "[2]" in f.cause
    i = next(i for i, t in enumerate(m.torques) if not np.isfinite(t).all())
    assert (m.torques[i + 1] == 0.0).all()  # the same cycle: zeros sent instead
    assert ex.counters["torque_invalid_cycles"] == 1
    assert (ex.torque_command == 0.0).all() or ex.phase is not Phase.RUNNING


def test_a_task_that_raises_is_a_fault_not_an_exception() -> None:
    ex, _, task = make()
    task.raise_at = 10
    ex.arm()
    cycles(ex, 200)
    assert ex.faults[0].source == "task" and "ZeroDivisionError" in ex.faults[0].cause
    assert ex.phase is Phase.DONE


# -- limits ------------------------------------------------------------------------------------------------
def test_the_joint_limit_guard_stops_before_the_limit_from_the_stopping_point() -> None:
    limits = np.array([[-1.0, 1.0]] * N)
    v = 2.0  # rad/s towards +1 rad: reaction 2 ms and 50 rad/s^2 braking need 0.004 + 0.04 = 0.044 rad
    ex, m, _ = make(position_limits_rad=limits, limit_reaction_s=0.002, limit_deceleration_rad_s2=50.0)
    m.motion = lambda k: (np.array([0.0, 0.9 + v * T * max(0, k - 20), 0.0]), np.array([0.0, v, 0.0]))
    ex.arm()
    cycles(ex, 300)
    f = ex.faults[0]
    assert f.source == "limits" and f.node == 2
    x_at_trip = 0.9 + v * T * (f.cycle + 1 - 20)  # executive cycle c is collect c + 1
    assert x_at_trip < 1.0 - 0.04  # still inside, by about the braking distance
    assert x_at_trip + v * (0.002 + v / 100.0) > 1.0 - v * T  # and not much earlier than needed


def test_the_look_ahead_form_of_the_limit_guard_extrapolates_without_braking() -> None:
    limits = np.array([[-1.0, 1.0]] * N)
    ex, m, _ = make(position_limits_rad=limits, limit_lookahead_s=0.02)
    m.motion = lambda k: (np.array([0.0, 0.9 + 2.0 * T * max(0, k - 20), 0.0]), np.array([0.0, 2.0, 0.0]))
    ex.arm()
    cycles(ex, 300)
    f = ex.faults[0]
    x_at_trip = 0.9 + 2.0 * T * (f.cycle + 1 - 20)
    # the first sample whose extrapolation (0.02 s x 2 rad/s = 0.04 rad) is beyond the limit
    assert f.source == "limits" and 1.0 - 0.04 < x_at_trip <= 1.0 - 0.04 + 2.0 * T + 1e-9


def test_the_joint_limit_guard_lets_an_axis_move_away_from_its_limit() -> None:
    limits = np.array([[-1.0, 1.0]] * N)
    ex, m, _ = make(position_limits_rad=limits)
    m.motion = lambda k: (np.array([0.0, 0.97, 0.0]), np.array([0.0, -2.0, 0.0]))
    ex.arm()
    cycles(ex, 200)
    assert not ex.faults


def test_a_failing_guard_quick_stops_and_its_cycle_sends_zero_torque() -> None:
    calls: list[float] = []

    def guard(now_s: float, position: np.ndarray, velocity: np.ndarray) -> TaskStatus | None:
        calls.append(now_s)
        return TaskStatus(False, "limits", "workspace") if len(calls) == 40 else None

    ex, m, _ = make(guards=[guard])
    ex.arm()
    cycles(ex, 200)
    f = ex.faults[0]
    assert f.source == "limits" and f.cause == "workspace"
    k = f.cycle
    # configure() sets no torque (it reads over SDO); cycle k's torque is m.torques[k]
    assert (m.torques[k] == 0.0).all() and (m.torques[k - 1] != 0.0).any()


# -- lifecycle gating: explicit reset ------------------------------------------------------------------------
def test_arm_refuses_after_a_fault_until_an_explicit_reset_and_records_both() -> None:
    ex, m, task = make()
    task.nan_at = 20
    ex.arm()
    cycles(ex, 500)
    assert ex.phase is Phase.DONE and ex.faults
    with pytest.raises(LifecycleError, match="explicit reset"):
        ex.arm()
    assert ex.counters["arm_refused"] == 1 and ex.phase is Phase.DONE
    task.nan_at = None
    ex.arm(reset_faults=True)
    cycles(ex, 20)
    assert ex.phase is Phase.RUNNING and task.starts == 2  # the task restarts (from the measured pose)
    events = [e["event"] for e in ex.events]
    assert "arm-refused" in events and "reset" in events and "reaction" in events


def test_a_normal_end_needs_no_reset_to_re_arm() -> None:
    ex, _, _ = make(hold_after_cycles=0)
    ex.task.n_cycles = 50  # type: ignore[misc]
    ex.arm()
    cycles(ex, 300)
    assert ex.phase is Phase.DONE and not ex.faults
    ex.arm()
    assert ex.phase is Phase.ENABLING


def test_configure_finds_a_faulted_drive_and_arm_refuses_until_reset_at_boot() -> None:
    m = FakeMaster()
    m.faulted = {2}
    ex, _, _ = make(m)
    assert [p["node"] for p in ex.pending_faults] == [3] and ex.pending_faults[0]["state"] == "FAULT"
    assert m.requests == []  # looked at over SDO: nothing requested, nothing reset
    with pytest.raises(LifecycleError, match="node 3"):
        ex.arm()
    assert m.state[2] is State402.FAULT  # refusing did not reset it
    # the explicit reset at boot: NMT reset node
    m2 = FakeMaster()
    m2.faulted = {2}
    ex2 = Executive(master=m2, task=Task(), period_s=T, n_axes=N, missing_tpdo_cycles=3, max_consecutive_overruns=5,
                    enable_timeout_s=0.05, stop_timeout_s=0.005, capacity=100)
    ex2.configure(LockstepWaiter(None), boot_timeout_s=0.1, reset_faults=True)
    assert m2.boots == [True] and ex2.pending_faults == []
    ex2.arm()
    assert ex2.phase is Phase.ENABLING


def test_arming_from_quick_stop_disables_those_axes_first() -> None:
    ex, m, _ = make()
    m.state = [State402.QUICK_STOP_ACTIVE, State402.SWITCH_ON_DISABLED, State402.SWITCH_ON_DISABLED]
    m.wanted = list(m.state)
    ex.arm()
    assert m.requests[-2:] == [(State402.OPERATION_ENABLED, None), (State402.SWITCH_ON_DISABLED, [0])]
    cycles(ex, 5)
    assert (State402.OPERATION_ENABLED, [0]) in m.requests
    assert ex.phase is Phase.RUNNING


def test_a_fault_records_the_reaction_and_the_quick_stop_with_their_cycles() -> None:
    ex, _, task = make()
    task.nan_at = 25
    ex.arm()
    cycles(ex, 500)
    reaction = next(e for e in ex.events if e["event"] == "reaction")
    stopped = next(e for e in ex.events if e["event"] == "quick-stopped")
    assert reaction["cycle"] == ex.faults[0].cycle and "torque" in reaction["cause"]
    assert stopped["cycle"] == ex.quick_stopped_k >= reaction["cycle"]


def test_realtime_skips_the_periods_of_a_stall_instead_of_making_them_up_back_to_back() -> None:
    """A 60 ms stall at 0.5 ms periods: one overrun, the missed periods skipped and counted, then cycles on
    the grid again (no burst of late cycles). The clock is simulated (each read advances it by 2 µs, a sleep
    by its length, the stall by 60 ms), so the figures are the clock's logic, not this machine's scheduling."""
    ex, m, _ = make(max_consecutive_overruns=3)
    period_ns = ex.period_ns
    now = [10**12]

    def read_ns() -> int:
        now[0] += 2_000  # a cycle's own work and each read of the clock take some time
        return now[0]

    def sleep(seconds: float) -> None:
        now[0] += round(seconds * 1e9)

    stalled: list[int] = []

    def post_cycle(k: int, now_s: float) -> bool:
        if k == 20 and not stalled:
            stalled.append(k)
            now[0] += 60_000_000  # the process is stopped for 120 periods
        return True

    ex.arm()
    clock = RealtimeClock(period_s=T, start_s=0.0, monotonic_ns=read_ns, sleep=sleep)
    res = run_cycles(ex, clock, peer=None, max_cycles=200, gc_off=False, post_cycle=post_cycle)
    st = ex.stats
    assert res.cycles == 200
    # cycle 20 ends in period 20 + 120: periods 21..139 have no cycle (skipped, not made up), cycle 21 runs in 140
    assert st.skipped_periods == 119
    late = st.lateness_ns[:st.n] > period_ns
    assert late[21] and late.sum() == 1  # the first cycle after the stall is the one overrun
    assert st.lateness_ns[21] >= 119 * period_ns  # late by the stall, counted from its own (first missed) deadline
    assert (st.lateness_ns[22:st.n] < period_ns // 4).all()  # then on the grid again
    assert st.overruns == 1
    # no burst: had the periods been made up, ~120 cycles in a row would be late and the limit (3) would trip
    assert not [f for f in ex.faults if f.source == "overrun"]


def test_every_event_has_its_time_on_the_executives_clock_and_an_emcy_its_code_as_fields() -> None:
    """phase, configuration, stop-timeout and EMCY events carry `time_s` (the executive's clock, the record's
    `time_s`; before the first cycle the end of the configuration), the EMCY its code and error register."""
    from hilgate.fieldbus.emcy import EmcyEvent

    m = FakeMaster()
    m.faulted = {1}
    ex = Executive(master=m, task=Task(), period_s=T, n_axes=N, missing_tpdo_cycles=3, max_consecutive_overruns=5,
                   enable_timeout_s=0.05, stop_timeout_s=0.005, capacity=20_000)
    ex.configure(LockstepWaiter(None, start_s=0.25), boot_timeout_s=0.1)
    ex.arm(reset_faults=True)  # a drive found faulted at configuration: the explicit reset
    pending: list[Any] = [EmcyEvent(now_s=0.0, node_id=2, error_code=0x8611, error_register=0x21,
                                    manufacturer=b"\x01\x02\x03\x04\x05", name="following error")]
    m.drain_events = lambda: [pending.pop()] if pending and m.k == 30 else []  # type: ignore[method-assign]
    clock = cycle_clock("lockstep", period_s=T, start_s=1.0)
    run_cycles(ex, clock, peer=None, max_cycles=500, gc_off=False)
    kinds = [e["event"] for e in ex.events]
    # (the fake drives stay in QUICK STOP ACTIVE: the stop times out)
    assert {"drive-fault-at-configure", "reset", "phase", "emcy", "reaction", "quick-stopped",
            "stop-timeout"} <= set(kinds), kinds
    for e in ex.events:
        assert isinstance(e.get("time_s"), float), e
        if e["event"] == "drive-fault-at-configure":  # when the configuration found it (it takes no time here)
            assert e["time_s"] == 0.25
        else:  # in a cycle; those of arm() (the reset, phase enabling) at the first cycle, when they go out
            assert e["time_s"] == pytest.approx(1.0 + e["cycle"] * T, abs=1e-12), e
    emcy = next(e for e in ex.events if e["event"] == "emcy")
    assert emcy["code"] == 0x8611 and emcy["error_register"] == 0x21 and emcy["manufacturer"] == "0102030405"
    assert emcy["node"] == 2 and emcy["cycle"] == 29
    phases = [e["phase"] for e in ex.events if e["event"] == "phase"]
    assert phases == ["enabling", "running", "stopping", "done"]
