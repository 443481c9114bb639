"""The hybrid motion task's compiled cycle: control_kernels.ct_cycle is kernels.fk_solve, kernels.first_outside
and control_kernels.ct_prepare in one call (bit for bit, failures included, on every platform and law C1-C3);
the task's cycle through it gives, cycle for cycle and bit for bit, what its general path (forward_into, the
limits, the law's compute) gives, and the torques of the oracle law (tests/oracles, 1e-12), arrays the compiled
cycle refused converted once for the general path, which is the whole cycle while the kernels are not frozen
(compiled.is_frozen); the forward and inverse kinematics with the kernels compiled (arrays handed to the kernel
unchecked) give what their checked path gives, and word bad input as before."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hilgate import compiled
from hilgate.errors import KinematicsError
from hilgate.machines.hybrid import computed_torque, forward_kinematics
from hilgate.machines.hybrid import control_kernels as CK
from hilgate.machines.hybrid import kernels as K
from hilgate.machines.hybrid import task as task_module
from hilgate.machines.hybrid.controllers import ControllerConfig, ControllerState, MeasuredState, build_controller
from hilgate.machines.hybrid.description import PLATFORM_TYPES, Pose, load_description
from hilgate.machines.hybrid.dynamics import LegDynamics, PlatformDynamics
from hilgate.machines.hybrid.kinematics import HybridKinematics
from hilgate.machines.hybrid.machine import HybridMachine
from hilgate.machines.hybrid.task import HybridMotionTask
from hilgate.machines.hybrid.trajectory import TrajectoryConfig, build_test_trajectory
from hilgate.rig.load import load_rig
from tests.oracles.hybrid_computed_torque import ComputedTorqueController as OracleCT
from tests.oracles.hybrid_kinematics import HybridKinematics as OracleKinematics

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "config" / "robots" / "hybrid.toml"
T = 0.0005


@pytest.fixture(scope="module")
def desc():  # type: ignore[no-untyped-def]
    return load_description(CONFIG)


@pytest.fixture(scope="module", autouse=True)
def _compiled() -> None:
    compiled.compile_all(("hilgate.machines.hybrid.kernels", "hilgate.machines.hybrid.control_kernels"))


def _thaw(monkeypatch: pytest.MonkeyPatch, *kernels: Any) -> None:
    """These kernels seen as not frozen by compile_all (compiled.is_frozen), as before it ran: their callers
    check and convert every input."""
    frozen = compiled.is_frozen
    monkeypatch.setattr(compiled, "is_frozen", lambda k: k not in kernels and frozen(k))


def _separately(kin: HybridKinematics, law: Any, lim: np.ndarray, th: np.ndarray, thd: np.ndarray,
                ref: np.ndarray, k: int, state: np.ndarray) -> int:
    """ct_cycle's result and state from the three kernels called one by one (the same STATE layout)."""
    p, Q, r = state[CK.S_P:CK.S_P + 3], state[CK.S_Q:CK.S_Q + 9].reshape(3, 3), state[CK.S_R:CK.S_R + 3]
    info = state[CK.S_INFO:CK.S_INFO + K.FK_INFO]
    fk = K.fk_solve(kin.leg_params, kin.platform_params, th, p, Q, r, p, Q, r, info)
    state[CK.S_FK] = fk
    n = K.first_outside(th, lim)
    state[CK.S_LIMIT] = n
    state[CK.S_CT] = 0
    if n >= 0:
        return CK.CY_REFUSED
    work = state[CK.S_WORK:CK.S_WORK + CK.WORK_SIZE]
    ct = CK.ct_prepare(kin.leg_params, kin.platform_params, law.params, law.mode, th, thd, fk == K.FK_OK, p, Q, r,
                       ref, k, work)
    state[CK.S_CT] = ct
    return CK.CY_REFUSED if (fk or ct) else int(info[0])


@pytest.mark.parametrize("platform", PLATFORM_TYPES)
def test_ct_cycle_is_the_forward_kinematics_the_limits_and_ct_prepare_in_one_call(desc, platform):  # type: ignore[no-untyped-def]
    kin = HybridKinematics(desc, platform)
    traj = build_test_trajectory(kin, TrajectoryConfig(), T)
    lim = np.stack([desc.legs.limits_rad()] * 3).reshape(9, 2)
    rng = np.random.default_rng(5)
    codes: set[tuple[int, int, int]] = set()
    for kind in ("ct", "ct-static", "ct-cartesian"):
        law: Any = build_controller(ControllerConfig(kind=kind), kinematics=kin, period_s=T)
        for j, k in enumerate(rng.integers(-3, traj.n_samples + 3, 60)):
            kk = traj.index(int(k))
            th = traj.theta[kk] + rng.normal(scale=0.005, size=9)
            thd = traj.theta_dot[kk] + rng.normal(scale=0.3, size=9)
            guess = traj.pose(kk)
            if j % 11 == 3:
                th[j % 9] = math.nan  # FK and limits refuse
            elif j % 11 == 5:
                th[j % 9] = lim[j % 9, 1] + 1e-3  # a motor beyond its limit
            elif j % 11 == 7:
                guess = Pose(guess.p, np.eye(3)[:, [2, 1, 0]] * [1.0, 0.0, 1.0], guess.r)  # a degenerate guess
            a = np.zeros(CK.STATE_SIZE)
            a[CK.S_P:CK.S_P + 3], a[CK.S_Q:CK.S_Q + 9], a[CK.S_R:CK.S_R + 3] = guess.p, guess.Q.reshape(9), guess.r
            b = a.copy()
            got = CK.ct_cycle(kin.leg_params, kin.platform_params, law.params, lim, law.mode, th, thd, traj.packed,
                              int(k), a)
            want = _separately(kin, law, lim, th, thd, traj.packed, int(k), b)
            assert got == want, (kind, j)
            assert np.array_equal(a, b, equal_nan=True), (kind, j)
            codes.add((int(a[CK.S_FK]), int(a[CK.S_LIMIT]) >= 0, int(a[CK.S_CT])))
    assert (K.FK_OK, False, CK.CT_OK) in codes and (K.FK_NOT_FINITE, True, CK.CT_OK) in codes
    assert any(beyond and fk != K.FK_NOT_FINITE for fk, beyond, _ in codes)
    assert (K.FK_BAD_GUESS, False, CK.CT_OK) in codes
    # arrays of other sizes: nothing computed
    state = np.zeros(CK.STATE_SIZE)
    for th, st in ((np.zeros(8), state), (np.zeros(9), np.zeros(CK.STATE_SIZE - 1))):
        assert CK.ct_cycle(kin.leg_params, kin.platform_params, law.params, lim, 1, th, np.zeros(9), traj.packed, 0,
                           st) == CK.CY_BAD_SHAPE
    assert not state.any()


def _task(kind: str) -> HybridMotionTask:
    rig = load_rig(ROOT / "config" / "hybrid-pa1.toml", overrides={"controller": {"kind": kind}})
    task = HybridMachine().build_task(rig, None)  # type: ignore[arg-type]
    assert task.controller_kind == kind
    return task


def _outcome(task: HybridMotionTask, st: Any, tau: np.ndarray) -> tuple[Any, ...]:
    pe = task.pose_est
    pose = None if pe is None else np.concatenate([pe.p, pe.Q.reshape(9), pe.r]).tobytes()
    return (st.ok, st.source, st.reason, tau.tobytes(), task.fk_iterations, pose, task.saturated, task.k_ref,
            task.ctrl_state, task._fk_fail_run)


@pytest.mark.parametrize("kind", ["ct", "ct-static", "ct-cartesian"])
def test_the_task_cycle_gives_what_its_general_path_and_the_oracle_law_give(desc, kind):  # type: ignore[no-untyped-def]
    fast, general = _task(kind), _task(kind)
    assert fast._ct is not None
    okin = OracleKinematics(desc, "pa1")
    law = fast._ct
    oracle = OracleCT(kind, kinematics=okin, legs=LegDynamics(desc),
                      platform_model=PlatformDynamics(desc, "pa1", kinematics=fast.kin), joint=law.joint,
                      cartesian=law.cartesian, equal_share_inertia=law.equal_share_inertia,
                      torque_limit_nm=law.torque_limit_nm)
    ref = fast.reference
    rng = np.random.default_rng(3)
    pos, vel = np.zeros(9), np.zeros(9)
    tau_a, tau_b = np.full(9, 7.0), np.full(9, 7.0)
    lim = fast._limits
    sources: set[str] = set()
    for k in range(0, min(ref.n_samples, 3000), 7):
        pos[:] = ref.theta[k] + rng.normal(scale=1e-3, size=9)
        vel[:] = ref.theta_dot[k] + rng.normal(scale=2e-2, size=9)
        if k % 301 == 70:
            pos[4] = math.nan
        elif k % 301 == 140:
            pos[2] = lim[2, 0] - 0.02
        elif k % 301 == 210:
            vel[1] = math.inf  # FK fine, the law refuses
        a = fast.step(k, k * T, pos, vel, tau_a)
        b = general._step_general(k, k * T, pos, vel, tau_b)
        assert _outcome(fast, a, tau_a) == _outcome(general, b, tau_b), k
        sources.add(a.source if not a.ok else "ok")
        if a.ok:
            res = oracle.compute(k * T, MeasuredState(pos.copy(), vel.copy(), fast.pose_est), ref, k,
                                 ControllerState())
            np.testing.assert_allclose(tau_a, res.torque_nm, rtol=1e-12, atol=1e-12)
    assert {"ok", "limits", "control"} <= sources
    # the FK fails (a redundancy range accepting nothing) and the law goes on without the pose, then the fault
    for task in (fast, general):
        task.kin._r_accept = (10.0, 11.0)
    for j in range(fast.config.fk_failures_max + 2):
        k = 1000 + j
        pos[:] = ref.theta[k]
        vel[:] = ref.theta_dot[k]
        a = fast.step(k, k * T, pos, vel, tau_a)
        b = general._step_general(k, k * T, pos, vel, tau_b)
        assert _outcome(fast, a, tau_a) == _outcome(general, b, tau_b), j
        assert fast.pose_est is None
    assert not a.ok and a.source == "fk" and "cycles in a row" in a.reason


def test_the_task_cycle_takes_the_general_path_for_other_arrays() -> None:
    fast, general = _task("ct-cartesian"), _task("ct-cartesian")
    ref = fast.reference
    wide = np.zeros((9, 2))
    tau_a, tau_b = np.zeros(9), np.zeros(9)
    for k in (10, 11, 12):
        wide[:, 0] = ref.theta[k]
        pos = wide[:, 0]  # float64 but not contiguous: numba refuses it, the general path converts it
        vel = list(ref.theta_dot[k])
        a = fast.step(k, k * T, pos, vel, tau_a)  # type: ignore[arg-type]
        b = general._step_general(k, k * T, pos.copy(), np.array(vel), tau_b)
        assert _outcome(fast, a, tau_a) == _outcome(general, b, tau_b)
        assert a.ok
    out = np.zeros(18)[::2]  # not contiguous: ct_finish writes through the task's own array
    pos = ref.theta[13].copy()
    a = fast.step(13, 13 * T, pos, ref.theta_dot[13].copy(), out)
    b = general._step_general(13, 13 * T, pos, ref.theta_dot[13].copy(), tau_b)
    assert a.ok and np.array_equal(out, tau_b)


def test_a_nan_angle_stops_alike_whatever_array_holds_it() -> None:
    """A NaN motor angle is outside its limits for the compiled cycle (first_outside) and for the general path's
    check of an array the kernels do not take (a list, float32, strided): the same stop, the same words."""
    ref = _task("ct-cartesian").reference
    k = 30
    pos = ref.theta[k].copy()
    pos[4] = math.nan
    outcomes = []
    for make in (lambda x: x.copy(), list, lambda x: x.astype(np.float32), lambda x: np.repeat(x, 2)[::2]):
        task = _task("ct-cartesian")
        tau = np.zeros(9)
        st = task.step(k, k * T, make(pos), ref.theta_dot[k].copy(), tau)  # type: ignore[arg-type]
        outcomes.append((st.ok, st.source, st.reason))
    assert outcomes[0][:2] == (False, "limits") and "motor 2-2" in outcomes[0][2]
    assert outcomes == [outcomes[0]] * 4


def _not_again(x: object) -> Any:
    raise AssertionError(f"converted again: {type(x).__name__}")


def test_arrays_the_compiled_cycle_refused_are_converted_once(monkeypatch: pytest.MonkeyPatch) -> None:
    fast, general = _task("ct"), _task("ct")
    ref = fast.reference
    wide = np.zeros((9, 2))
    tau_a, tau_b = np.zeros(9), np.zeros(9)
    k = 20
    wide[:, 0] = ref.theta[k]
    # the forward kinematics and the law take what the task converted: their own conversions are not reached
    monkeypatch.setattr(forward_kinematics, "f64", _not_again)
    monkeypatch.setattr(computed_torque, "_f64", _not_again)
    a = fast.step(k, k * T, wide[:, 0], list(ref.theta_dot[k]), tau_a)  # type: ignore[arg-type]
    b = general._step_general(k, k * T, ref.theta[k].copy(), ref.theta_dot[k].copy(), tau_b)
    assert a.ok and _outcome(fast, a, tau_a) == _outcome(general, b, tau_b)


def test_the_task_cycle_before_the_kernels_are_frozen_is_the_general_path(monkeypatch: pytest.MonkeyPatch) -> None:
    fast, general = _task("ct-static"), _task("ct-static")
    monkeypatch.setattr(compiled, "is_frozen", lambda k: False)  # every kernel as before compile_all

    def not_called(*args: object) -> int:
        raise AssertionError("ct_cycle called before it is frozen")

    monkeypatch.setattr(task_module, "_ct_cycle", not_called)
    ref = fast.reference
    tau_a, tau_b = np.zeros(9), np.zeros(9)
    for k in (30, 31):
        a = fast.step(k, k * T, ref.theta[k].copy(), ref.theta_dot[k].copy(), tau_a)
        b = general._step_general(k, k * T, ref.theta[k].copy(), ref.theta_dot[k].copy(), tau_b)
        assert a.ok and _outcome(fast, a, tau_a) == _outcome(general, b, tau_b)


@pytest.mark.parametrize("platform", PLATFORM_TYPES)
def test_forward_and_inverse_unchecked_give_what_the_checked_path_gives(desc, platform, monkeypatch):  # type: ignore[no-untyped-def]
    kin = HybridKinematics(desc, platform)
    rng = np.random.default_rng(9)
    samples = [kin.sample_pose(rng) for _ in range(30)]
    assert compiled.is_frozen(K.fk_solve) and compiled.is_frozen(K.ik_solve)  # compiled: the unchecked path

    def run() -> list[Any]:
        out: list[Any] = []
        for pose, theta in samples:
            guess = pose.copy()
            guess.p = guess.p + 1e-3
            res = kin.forward(theta, guess)
            out.append((res.ok, res.iterations, res.residual, res.reason, res.pose.p.tobytes(), res.pose.Q.tobytes(),
                        res.pose.r.tobytes()))
            out.append(kin.inverse(pose).tobytes())
            try:
                out.append(kin.inverse(Pose(pose.p, pose.Q, pose.r + 5.0)).tobytes())
            except KinematicsError as err:
                out.append(str(err))
        # bad input: the words of the checked path
        pose, theta = samples[0]
        bad_input: list[tuple[Any, Any]] = [
            (list(theta), pose), (theta[:8], pose), (theta, Pose(pose.p, pose.Q.reshape(9), pose.r)),
            (theta, Pose(pose.p[:2], pose.Q, pose.r)), (theta, object()), (theta.astype(np.float32), pose)]
        for th, guess in bad_input:
            res = kin.forward(th, guess)
            out.append((res.ok, res.reason, res.pose.p.tobytes()))
        bad_poses: list[Any] = [Pose(pose.p[:2], pose.Q, pose.r), Pose(pose.p.astype(np.float32), pose.Q, pose.r),
                                object(), Pose(pose.p, np.full((3, 3), math.nan), pose.r)]
        for bad in bad_poses:
            try:
                out.append(kin.inverse(bad).tobytes())
            except KinematicsError as err:
                out.append(str(err))
        return out

    unchecked = run()
    _thaw(monkeypatch, K.fk_solve, K.ik_solve)  # as before compile_all: every input checked
    assert run() == unchecked


@pytest.mark.parametrize("kind", ["ct", "ct-static", "ct-cartesian"])
def test_compute_unchecked_gives_what_the_checked_path_gives(desc, kind, monkeypatch):  # type: ignore[no-untyped-def]
    kin = HybridKinematics(desc, "pa2")
    traj = build_test_trajectory(kin, TrajectoryConfig(), T)
    law = build_controller(ControllerConfig(kind=kind), kinematics=kin, period_s=T)
    rng = np.random.default_rng(4)
    assert compiled.is_frozen(CK.ct_prepare)
    inputs: list[MeasuredState] = []
    for j, k in enumerate(rng.integers(0, traj.n_samples, 30)):
        th = traj.theta[k] + rng.normal(scale=0.01, size=9)
        fk = kin.forward(th, traj.pose(int(k)))
        inputs.append(MeasuredState(th, traj.theta_dot[k] + rng.normal(scale=0.3, size=9), fk.pose if j % 5 else None))
    th, pose = inputs[1].theta, inputs[1].pose
    assert pose is not None
    inputs += [MeasuredState(list(th), th.copy(), pose), MeasuredState(th[:8], th, pose),  # type: ignore[arg-type]
               MeasuredState(th, th, Pose(pose.p, pose.Q.reshape(9), pose.r)),
               MeasuredState(th, th, Pose(pose.p[:2], pose.Q, pose.r)), MeasuredState(th, th, object()),  # type: ignore[arg-type]
               MeasuredState(th.astype(np.float32), th, pose), MeasuredState(np.full(9, math.nan), th, pose)]

    def run() -> list[Any]:
        out: list[Any] = []
        for j, m in enumerate(inputs):
            res = law.compute(j * T, m, traj, 7 * j, ControllerState())
            out.append((res.torque_nm.tobytes(), res.status, res.reason, res.saturated, res.state))
        return out

    unchecked = run()
    _thaw(monkeypatch, CK.ct_prepare)  # as before compile_all: every input checked
    assert run() == unchecked
    assert len({r[1] for r in unchecked}) >= 2
