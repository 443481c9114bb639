"""Application layer for the hybrid robot: the executive's MotionTask (estimate + control law per cycle).

Per cycle: forward kinematics of the measured motor angles (started from the last solution), joint-limit
check, the control law on row k of a reference sampled and checked before motion. It never raises inside
the cycle: a failure is a TaskStatus the executive turns into a quick stop. It knows nothing of the bus.
With a computed-torque law (C1-C3) the compiled part of the cycle before the RNEA is one kernel call
(control_kernels.ct_cycle: forward kinematics, limits, the law's first half, on the task's state array, whose
views are the pose), then the RNEA and ct_finish straight into the torque output; the timings split "fk" is
that one call, "control" the rest. Other laws, and inputs that are not float64 arrays of their sizes, take
the general path (forward kinematics, limits, the law's `compute`), which gives the same results.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from hilgate import compiled
from hilgate.errors import KinematicsError
from hilgate.executive import TaskStatus
from hilgate.machines.base import ReferenceTask, sections_of
from hilgate.machines.hybrid import control_kernels as CK
from hilgate.machines.hybrid import kernels as K
from hilgate.machines.hybrid.computed_torque import ComputedTorqueController
from hilgate.machines.hybrid.controllers import (
    PAPER_NAMES,
    ControllerConfig,
    ControllerState,
    MeasuredState,
    build_controller,
)
from hilgate.machines.hybrid.description import HybridDescription, Pose
from hilgate.machines.hybrid.record_pack import TASK_FIELDS, TASK_KINDS, pack_task
from hilgate.machines.hybrid.trajectory import (
    JointTrajectory,
    TrajectoryConfig,
    build_test_trajectory,
    concatenate,
    move_to_start,
)
from hilgate.machines.start_plan import StartPlan
from hilgate.record_kernels import row_plan
from hilgate.records import FieldSpec

KERNEL_MODULES = ("hilgate.machines.hybrid.kernels", "hilgate.machines.hybrid.control_kernels",
                  "hilgate.machines.hybrid.record_pack")
_first_outside = K.first_outside
_ct_cycle = CK.ct_cycle
_clock = time.perf_counter_ns
_F64 = np.dtype(np.float64)
_OK = TaskStatus()  # the status of every good cycle (the executive only reads it)


@dataclass(frozen=True)
class TaskConfig:
    controller: ControllerConfig
    trajectory: TrajectoryConfig
    fk_failures_max: int


def task_config_from_rig(rig: Any) -> TaskConfig:
    """The task configuration of a loaded hybrid rig: its typed [controller] and [trajectory] sections (read
    strictly when the rig was loaded) and the executive's fk_failures_max; ConfigError for another kind."""
    sec = sections_of(rig, "hybrid")
    return TaskConfig(controller=sec.controller, trajectory=sec.trajectory,
                      fk_failures_max=rig.executive.fk_failures_max)


class HybridMotionTask(ReferenceTask):
    """MotionTask of the (6+3) robot.

    Inputs per cycle (`step`, inside the cycle): measured motor angles and velocities (9,). Output: nine
    torque commands written into `torque_out`, and a status. Outside the cycle: `start` (re-anchors the
    reference at the measured pose with a ramp), `record_fields` / `fill_record` for the run record.
    """

    def __init__(self, *, desc: HybridDescription, kin: Any, config: TaskConfig, period_s: float,
                 duration_s: float = 0.0, trajectory: JointTrajectory | None = None) -> None:
        self.desc = desc
        self.kin = kin
        self.config = config
        self.period_s = period_s
        self.compile_report = compiled.compile_all(KERNEL_MODULES)  # every kernel ready before any cycle
        # The test trajectory, sampled and checked against the joint limits and workspace before motion:
        # `trajectory` when given (that of kin and config.trajectory: `sampled_test_trajectory`), else built here.
        test = trajectory if trajectory is not None else build_test_trajectory(kin, config.trajectory, period_s)
        if duration_s > 0.0:
            n = max(2, min(test.n_samples, round(duration_s / period_s) + 1))
            test = _truncate(test, n)
        self.test = test
        _ = test.packed  # the laws' packed rows, made before any cycle
        self.reference: JointTrajectory = test
        self.ramp_cycles = 0
        self.controller = build_controller(config.controller, kinematics=kin, period_s=period_s)
        self.controller_kind = config.controller.kind
        self.torque_limit_nm = (desc.motors.peak_torque_nm if config.controller.torque_limit_nm is None
                                else config.controller.torque_limit_nm)
        self.ctrl_state = self.controller.initial_state()
        self.timings_ns: dict[str, int] = {"fk": 0, "control": 0}
        # the cycle's state (control_kernels STATE layout); the FK's pose, written in place by every cycle's
        # solve, is its views
        self._state = np.zeros(CK.STATE_SIZE)
        st = self._state
        self._guess: Pose = Pose(st[CK.S_P:CK.S_P + 3], st[CK.S_Q:CK.S_Q + 9].reshape(3, 3), st[CK.S_R:CK.S_R + 3])
        self._set_guess(test.start_pose())
        self._fk_fail_run = 0
        self._limits = np.stack([desc.legs.limits_rad()] * 3).reshape(9, 2)
        ctl = self.controller
        self._ct: ComputedTorqueController | None = ctl if isinstance(ctl, ComputedTorqueController) else None
        self._work = st[CK.S_WORK:CK.S_WORK + CK.WORK_SIZE]
        self._q15 = self._work[CK.W_Q:CK.W_Q + 15]
        self._a15 = self._work[CK.W_A:CK.W_A + 15]
        self._tau = np.zeros(9)
        # last values, for the record
        self.k_ref = -1
        self.pose_est: Pose | None = None
        self.fk_iterations = 0
        self.saturated = 0
        self.start_plan: StartPlan[tuple[Pose, JointTrajectory, int]] = StartPlan(
            self._plan_from, tolerance_rad=self.PREPARED_TOLERANCE_RAD)

    # -- outside the cycle ---------------------------------------------------------------------------------
    def start_pose(self) -> Pose:
        return self.test.start_pose()

    #: start() reuses the ramp planned by prepare() when no motor moved more than this since (else it plans
    #: anew, inside the cycle): 0.05 deg, a tenth of the joint tracking error, so the reference starts at the
    #: measured pose to within what the robot sags in the few cycles of enabling
    PREPARED_TOLERANCE_RAD = float(np.radians(0.05))

    def prepare(self, position_rad: np.ndarray) -> TaskStatus:
        """Outside the cycle, before enabling: plan the ramp from the measured pose to the test trajectory's
        start (StartPlan). `start` then only checks that the robot has not moved since."""
        return self.start_plan.prepare(position_rad)

    @property
    def used_prepared(self) -> bool:
        return self.start_plan.used_prepared

    def _plan_from(self, theta: np.ndarray) -> TaskStatus | tuple[Pose, JointTrajectory, int]:
        fk = self.kin.forward(theta, self.test.start_pose())
        if not fk.ok:
            return TaskStatus(False, "fk", f"forward kinematics of the measured pose failed at enable: {fk.reason}")
        try:
            ramp = move_to_start(self.kin, fk.pose, self.test.start_pose(), self.config.trajectory.ramp,
                                 self.period_s)
        except KinematicsError as err:
            return TaskStatus(False, "trajectory", f"move to start refused: {err}")
        reference = concatenate(ramp, self.test, name=self.test.name)
        _ = reference.packed  # the laws' packed rows, made here, outside the cycle
        return fk.pose, reference, ramp.n_samples

    def start(self, k: int, now_s: float, position_rad: np.ndarray, velocity_rad_s: np.ndarray) -> TaskStatus:
        """All axes just reached OPERATION ENABLED: restart the reference from the measured pose (a ramp to
        the test trajectory's start), so that enabling never makes a jump. Uses the ramp `prepare` planned
        outside the cycle when the robot has not moved since; plans it here otherwise."""
        planned = self.start_plan.take(position_rad)
        if isinstance(planned, TaskStatus):
            return planned
        pose, reference, ramp_cycles = planned
        self.ramp_cycles = ramp_cycles
        self.reference = reference
        self.ctrl_state = self.controller.initial_state()
        self._set_guess(pose)
        return TaskStatus()

    def _set_guess(self, pose: Pose) -> None:
        """The FK's next guess (copied into the state's pose views)."""
        g = self._guess
        g.p[:] = pose.p
        g.Q[:] = pose.Q
        g.r[:] = pose.r

    def record_fields(self) -> list[FieldSpec]:
        return [("k_ref", "i8", ()), ("theta_d", "f8", (9,)), ("p_est", "f8", (3,)), ("Q_est", "f8", (3, 3)),
                ("r_est", "f8", (3,)), ("p_d", "f8", (3,)), ("Q_d", "f8", (3, 3)), ("r_d", "f8", (3,)),
                ("fk_ok", "u1", ()), ("fk_iterations", "i2", ()), ("saturated", "u1", ()),
                ("fk_ns", "i8", ()), ("control_ns", "i8", ())]

    def fill_record(self, cols: dict[str, np.ndarray], i: int) -> None:
        k = self.k_ref
        if k < 0:
            cols["k_ref"][i] = -1
            cols["fk_ok"][i] = 0
            return
        ref = self.reference
        cols["k_ref"][i] = k - self.ramp_cycles  # index into the test trajectory (negative during the ramp)
        cols["theta_d"][i] = ref.theta[k]
        cols["p_d"][i] = ref.p[k]
        cols["Q_d"][i] = ref.Q[k]
        cols["r_d"][i] = ref.r[k]
        pe = self.pose_est
        if pe is not None:
            cols["p_est"][i] = pe.p
            cols["Q_est"][i] = pe.Q
            cols["r_est"][i] = pe.r
            cols["fk_ok"][i] = 1
        else:
            cols["fk_ok"][i] = 0
        cols["fk_iterations"][i] = self.fk_iterations
        cols["saturated"][i] = self.saturated
        cols["fk_ns"][i] = self.timings_ns["fk"]
        cols["control_ns"][i] = self.timings_ns["control"]

    def record_packer(self, dtype: np.dtype) -> Callable[[np.ndarray, int], None]:
        """The compiled `fill_record`: `pack(row_bytes, i)` writes this task's columns into row i of a batch of
        record `dtype` (its bytes, one row a line), the same bytes as `fill_record`. Raises ValueError when the
        dtype lacks a column of `record_fields` or has it of another type."""
        off = row_plan(dtype, TASK_FIELDS, TASK_KINDS)
        fallback = self._guess  # passed (and not read) when there is no estimate
        timings = self.timings_ns

        def pack(rows: np.ndarray, i: int) -> None:
            ref = self.reference
            pe = self.pose_est
            have = pe is not None
            q = pe if pe is not None else fallback
            pack_task(rows, i, off, self.k_ref, self.ramp_cycles, ref.packed, have,
                      q.p, q.Q, q.r, self.fk_iterations, self.saturated, timings["fk"], timings["control"])

        return pack

    def trajectory_summary(self) -> dict[str, Any]:
        s = self.test.summary()
        s["cycles"] = self.test.n_samples
        s["ramp_cycles"] = self.ramp_cycles
        s["controller_name"] = PAPER_NAMES.get(self.controller_kind, self.controller_kind)
        return s

    # -- inside the cycle ----------------------------------------------------------------------------------
    def step(self, k: int, now_s: float, position_rad: np.ndarray, velocity_rad_s: np.ndarray,
             torque_out: np.ndarray) -> TaskStatus:
        ct = self._ct
        if ct is None or not compiled.is_frozen(_ct_cycle):
            return self._step_general(k, now_s, position_rad, velocity_rad_s, torque_out)
        t0 = _clock()
        try:  # numba checks the types, ct_cycle the sizes
            it = _ct_cycle(self.kin.leg_params, self.kin.platform_params, ct.params, self._limits, ct.mode,
                           position_rad, velocity_rad_s, self.reference.packed, k, self._state)
        except TypeError:
            it = CK.CY_BAD_SHAPE
        if it == CK.CY_BAD_SHAPE:
            return self._step_general(k, now_s, position_rad, velocity_rad_s, torque_out, refused=True)
        t1 = _clock()
        self.k_ref = k
        if it >= 0:
            self.fk_iterations = it
            self.pose_est = self._guess
            self._fk_fail_run = 0
        else:
            refused = self._refused(position_rad, torque_out, t0, t1)
            if refused is not None:
                return refused
        try:  # (ct_finish is frozen with ct_cycle: the same compile_all of KERNEL_MODULES)
            n_sat = ct.finish_into(self._work, self._q15, self._a15, torque_out)
        except TypeError:
            n_sat = -2
        if n_sat == -2:  # torque_out is not a float64 (9,) array: through our own
            n_sat = ct.finish_into(self._work, self._q15, self._a15, self._tau)
            torque_out[:] = self._tau
        t2 = _clock()
        timings = self.timings_ns
        timings["fk"] = t1 - t0
        timings["control"] = t2 - t1
        if n_sat < 0:
            self.saturated = 0
            torque_out[:] = 0.0
            return self._control_stop(ct.output_stop(self.ctrl_state))
        state = self.ctrl_state
        self.ctrl_state = ControllerState(state.integral_rad_s, now_s, state.cycles + 1)
        self.saturated = n_sat
        return _OK

    def _refused(self, position_rad: np.ndarray, torque_out: np.ndarray, t0: int, t1: int) -> TaskStatus | None:
        """ct_cycle refused a stage (its codes in the state): the forward kinematics (the law then runs without
        the pose, until fk_failures_max cycles in a row), the limits or the law's first half; None to go on."""
        st = self._state
        self.fk_iterations = int(st[CK.S_INFO])
        fk = int(st[CK.S_FK])
        if fk == K.FK_OK:
            self.pose_est = self._guess
            self._fk_fail_run = 0
        else:
            failed = self._fk_failed(self.kin.fk_failure(fk, st[CK.S_INFO:CK.S_INFO + K.FK_INFO]))
            if failed is not None:
                return failed
        n = int(st[CK.S_LIMIT])
        if n >= 0:
            return self._limit_status(n, position_rad)
        code = int(st[CK.S_CT])
        if code == CK.CT_OK:
            return None
        assert self._ct is not None
        res = self._ct.prepare_stop(code, self.ctrl_state)
        self.timings_ns["fk"] = t1 - t0
        self.timings_ns["control"] = time.perf_counter_ns() - t1
        self.saturated = res.saturated
        torque_out[:] = 0.0
        return self._control_stop(res)

    def _fk_failed(self, reason: str) -> TaskStatus | None:
        """A cycle without a forward-kinematics pose: a fault after fk_failures_max in a row."""
        self.pose_est = None
        self._fk_fail_run += 1
        if self._fk_fail_run > self.config.fk_failures_max:
            return TaskStatus(False, "fk", f"forward kinematics failed {self._fk_fail_run} cycles in a row: {reason}")
        return None

    def _limit_status(self, n: int, position_rad: np.ndarray) -> TaskStatus:
        lim = self._limits
        return TaskStatus(False, "limits", f"motor {n % 3 + 1}-{n // 3 + 1} at {np.degrees(position_rad[n]):.2f} deg "
                          f"is outside its limits [{np.degrees(lim[n, 0]):.1f}, {np.degrees(lim[n, 1]):.1f}] deg")

    @staticmethod
    def _control_stop(res: Any) -> TaskStatus:
        return TaskStatus(False, "control", f"{res.status.value}: {res.reason}")

    def _step_general(self, k: int, now_s: float, position_rad: np.ndarray, velocity_rad_s: np.ndarray,
                      torque_out: np.ndarray, *, refused: bool = False) -> TaskStatus:
        """The cycle of any law and input: forward kinematics, limits, the law's `compute`. refused: the compiled
        cycle refused these arrays (their types or sizes); the forward kinematics and the law then take them
        converted once here (compiled.f64, when they convert to nine values), instead of each refusing them
        again before converting them the same way (the limits still see them as given)."""
        t0 = time.perf_counter_ns()
        theta, theta_dot = position_rad, velocity_rad_s
        if refused:
            theta, theta_dot = _nine(position_rad), _nine(velocity_rad_s)
        guess = self._guess
        code, iterations, _res, reason = self.kin.forward_into(theta, guess, guess)
        t1 = time.perf_counter_ns()
        self.k_ref = k
        self.fk_iterations = iterations
        if code == 0:
            self.pose_est = guess
            self._fk_fail_run = 0
        else:
            failed = self._fk_failed(reason)
            if failed is not None:
                return failed
        lim = self._limits
        n = _first_outside(position_rad, lim) if (type(position_rad) is np.ndarray and position_rad.dtype is _F64
                                                  and position_rad.flags.c_contiguous
                                                  and position_rad.flags.writeable) else -2
        if n == -2:  # as first_outside: a motor is inside only when lo <= x <= hi (NaN is outside)
            bad = ~((position_rad >= lim[:, 0]) & (position_rad <= lim[:, 1]))
            n = int(np.argmax(bad)) if bad.any() else -1
        if n >= 0:
            return self._limit_status(n, position_rad)
        measured = MeasuredState(theta, theta_dot, self.pose_est)
        res = self.controller.compute(now_s, measured, self.reference, k, self.ctrl_state)
        t2 = time.perf_counter_ns()
        self.timings_ns["fk"] = t1 - t0
        self.timings_ns["control"] = t2 - t1
        self.ctrl_state = res.state
        self.saturated = res.saturated
        if res.status.stop:
            torque_out[:] = 0.0
            return self._control_stop(res)
        torque_out[:] = res.torque_nm
        return _OK


def _nine(x: object) -> Any:
    """x as nine float64 values the kernels take (compiled.f64), or x itself when it is not that: the checks
    downstream then word it as before."""
    try:
        a = compiled.f64(x)
    except Exception:  # noqa: BLE001 - anything that does not convert goes on as given
        return x
    return a if a.shape == (9,) else x


def _truncate(traj: JointTrajectory, n: int) -> JointTrajectory:
    """The first n samples of a trajectory (for --duration)."""
    import dataclasses

    fields: dict[str, Any] = {}
    for f in dataclasses.fields(traj):
        v = getattr(traj, f.name)
        fields[f.name] = v[:n] if isinstance(v, np.ndarray) else v
    return JointTrajectory(**fields)
