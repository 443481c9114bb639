"""The limit guards' compiled kernels (hilgate.guard_kernels) against the former plain-float guards
(tests/oracles/guards.py): the same axis, value and rate for any positions, velocities and limits (NaN, inf and
signed zeros included), the executive's joint-limit guard and the hybrid robot's workspace guard through their
own classes."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hilgate.guards import StoppingPointGuard
from hilgate.machines.hybrid.guards import WorkspaceGuard
from tests.oracles import guards as oracle

_X = st.one_of(st.floats(-3.0, 3.0), st.sampled_from([0.0, -0.0, math.nan, math.inf, -math.inf, 1e308, 5e-324]))


@settings(max_examples=400, deadline=None)
@given(n=st.integers(1, 9), data=st.data(), t_r=st.sampled_from([0.0, 0.002, 0.02]),
       decel=st.sampled_from([50.0, 1e4, math.inf]))
def test_joint_limit_guard_is_the_plain_float_check(n: int, data: st.DataObject, t_r: float, decel: float) -> None:
    x = data.draw(st.lists(_X, min_size=n, max_size=n))
    v = data.draw(st.lists(_X, min_size=n, max_size=n))
    lo = data.draw(st.lists(st.floats(-2.0, 0.0), min_size=n, max_size=n))
    limits = np.array([[a, a + w] for a, w in zip(lo, data.draw(st.lists(st.floats(0.01, 3.0), min_size=n,
                                                                           max_size=n)), strict=True)])
    guard = StoppingPointGuard(limits, reaction_s=t_r, deceleration=decel)
    want = oracle.first_past_stop(x, v, limits[:, 0].tolist(), limits[:, 1].tolist(), t_r, 0.5 / decel)
    assert guard.check(np.array(x), np.array(v)) == want
    assert guard.check(x, v) == want  # lists are converted


def test_joint_limit_guard_refuses_arrays_of_another_size() -> None:
    guard = StoppingPointGuard(np.array([[-1.0, 1.0]] * 3), reaction_s=0.002, deceleration=50.0)
    with pytest.raises(ValueError, match="3 axes given 2 positions"):
        guard.check(np.zeros(2), np.zeros(2))


def _task(window_r: np.ndarray) -> SimpleNamespace:
    traj = SimpleNamespace(angular_peak_acceleration_rad_s2=2.0, horizontal_peak_acceleration_m_s2=1.0)
    return SimpleNamespace(test=SimpleNamespace(r=window_r), config=SimpleNamespace(trajectory=traj), pose_est=None)


@settings(max_examples=200, deadline=None)
@given(steps=st.lists(st.one_of(st.none(), st.lists(st.floats(-1.2, 1.2), min_size=3, max_size=3),
                                st.lists(_X, min_size=3, max_size=3)), max_size=40),
       window=st.integers(1, 8), wide=st.booleans())
def test_workspace_guard_is_the_plain_float_window(steps: list[list[float] | None], window: int, wide: bool) -> None:
    period = 0.0005
    plan = np.zeros((5, 3))  # a still plan: the deceleration is the plan's peak floor
    task = _task(plan)
    limits = (-1.0, 1.0) if wide else (-0.1, 0.1)
    guard = WorkspaceGuard(task, limits, period_s=period, reaction_s=0.002, window=window)
    ref = oracle.WindowGuard(limits[0], limits[1], 0.002, 0.5 / guard.deceleration, 1.0 / (window * period), window)
    for r in steps:
        if r is None:
            task.pose_est = None
            ref.reset()
            assert guard(0.0, np.zeros(9), np.zeros(9)) is None
            continue
        task.pose_est = SimpleNamespace(r=np.array(r))
        got = guard(0.0, np.zeros(9), np.zeros(9))
        want = ref(list(r))
        if want is None:
            assert got is None
        else:
            i, x, v = want
            assert got is not None and not got.ok and got.source == "limits"
            assert got.reason.startswith(f"platform redundant parameter {i + 1} at {x:.4g}, rate {v:.3g}/s ")


def test_workspace_guard_trips_before_the_limit_on_a_steady_ramp() -> None:
    period, window = 0.0005, 8
    task = _task(np.zeros((5, 3)))
    guard = WorkspaceGuard(task, (-0.5, 0.5), period_s=period, reaction_s=0.002, window=window)
    rate = 1.0  # units/s towards +0.5
    for k in range(2000):
        x = 0.3 + rate * period * k
        task.pose_est = SimpleNamespace(r=np.array([0.0, x, 0.0]))
        st_ = guard(0.0, np.zeros(9), np.zeros(9))
        if st_ is not None:
            break
    assert st_ is not None and "parameter 2" in st_.reason and guard.trips == 1
    braking = rate * (0.002 + rate / (2.0 * guard.deceleration))
    assert 0.5 - braking - rate * period <= x <= 0.5 - braking + 1e-12
