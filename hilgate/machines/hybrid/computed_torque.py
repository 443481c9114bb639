"""Control layer, the computed-torque laws C1-C3 of seed 001 (eqs. 14, 19, 26); no hidden state, no I/O,
no clock. Owns `ComputedTorqueController` (kinds ct, ct-static, ct-cartesian), whose `compute` runs inside the
cycle: two compiled kernels (control_kernels.ct_prepare, ct_finish) around the one Pinocchio call of the cycle
(M a + tau_g: one RNEA of the three legs at zero velocity); the laws, the Cartesian compensation and the
measured velocities are described in the docstring of hilgate.machines.hybrid.controllers.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pinocchio as pin

from hilgate import compiled
from hilgate.compiled import f64
from hilgate.errors import ConfigError
from hilgate.machines.hybrid import control_kernels as CK
from hilgate.machines.hybrid.control_interface import (
    ControllerState,
    ControlResult,
    ControlStatus,
    MeasuredState,
    stop_result,
)
from hilgate.machines.hybrid.controller_config import CartesianGains, JointGains, cartesian_gains_for
from hilgate.machines.hybrid.description import Pose
from hilgate.machines.hybrid.dynamics import LegDynamics, PlatformDynamics
from hilgate.machines.hybrid.kinematics import HybridKinematics
from hilgate.machines.hybrid.trajectory import JointTrajectory

# ------------------------------------------------------------------------------------------- C1-C3
#: q_tree = A theta of one leg (dynamics.PROJECTION, rows in TREE_JOINTS order base, proximal, distal, crank,
#: coupler), which the kernels apply: q = (t1, t2, t3 - t2, t3, t2 - t3) and tau = A^T tau_tree =
#: (T0, T1 - T2 + T4, T2 + T3 - T4). Checked against LegDynamics.projection_all when the controller is built
#: (ConfigError if the dynamics model changes it).
_LEG_PROJECTION = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, -1.0, 1.0), (0.0, 0.0, 1.0), (0.0, 1.0, -1.0))


_ct_prepare = CK.ct_prepare
_ct_finish = CK.ct_finish
_rnea = pin.rnea
_OK = ControlStatus.OK
#: ct_prepare's failure codes -> the status and reason of the stop
_STOP: dict[int, tuple[ControlStatus, str]] = {
    CK.CT_SINGULAR: (ControlStatus.MODEL_SINGULAR, "Singular matrix"),
    CK.CT_JOINTS_NOT_FINITE: (ControlStatus.INPUT_NOT_FINITE, "measured joints not finite"),
    CK.CT_POSE_NOT_FINITE: (ControlStatus.INPUT_NOT_FINITE, "measured pose not finite"),
    CK.CT_BAD_SHAPE: (ControlStatus.INPUT_NOT_FINITE, "reference rows or work buffer of the wrong size")}


_f64 = f64


class ComputedTorqueController:
    """C1 (ct), C2 (ct-static), C3 (ct-cartesian); see the docstring of hilgate.machines.hybrid.controllers.

    Inputs each cycle: measured theta, theta' (9,) and pose (C2, C3; without it the cycle falls back to C1's
    equal share with status NO_POSE), trajectory row k. Output: nine torques. No state (the state passes
    through, with its cycle count advanced). Built once, outside the cycle, with the robot model objects;
    besides them it keeps constants (gains, geometry) and its own Pinocchio work data (overwritten by every
    RNEA), never anything of one cycle that the next one reads.
    """

    def __init__(self, kind: str, *, kinematics: HybridKinematics, legs: LegDynamics,
                 platform_model: PlatformDynamics, joint: JointGains, cartesian: CartesianGains | None,
                 equal_share_inertia: bool, torque_limit_nm: float) -> None:
        if kind not in ("ct", "ct-static", "ct-cartesian"):
            raise ConfigError(f"computed-torque kind {kind!r} is not one of ct, ct-static, ct-cartesian")
        self.kind = kind
        self.kinematics = kinematics
        self.legs = legs
        self.platform_model = platform_model
        self.joint = joint
        self.cartesian = cartesian if cartesian is not None else cartesian_gains_for(kinematics.platform)
        self.equal_share_inertia = bool(equal_share_inertia)
        self.torque_limit_nm = float(torque_limit_nm)
        self._mode = {"ct": 1, "ct-static": 2, "ct-cartesian": 3}[kind]
        desc = kinematics.desc
        pm = platform_model
        c = self.cartesian
        ct = np.zeros(CK.CT_SIZE)
        ct[CK.C_KP:CK.C_KP + 3] = joint.kp_per_s2
        ct[CK.C_KV:CK.C_KV + 3] = joint.kv_per_s
        ct[CK.C_G:CK.C_G + 3] = desc.gravity  # (0, 0, -g0)
        ct[CK.C_M] = float(pm.mass_kg)
        ct[CK.C_RG:CK.C_RG + 3] = pm.com_local_m
        ct[CK.C_IG:CK.C_IG + 9] = np.asarray(pm.inertia_com_local, dtype=float).reshape(9)
        ct[CK.C_KPP:CK.C_KPP + 3] = c.position_kp_n_per_m
        ct[CK.C_KDP:CK.C_KDP + 3] = c.position_kd_n_s_per_m
        ct[CK.C_KPO:CK.C_KPO + 3] = c.orientation_kp_nm_per_rad
        ct[CK.C_KDO:CK.C_KDO + 3] = c.orientation_kd_nm_s_per_rad
        ct[CK.C_KPR:CK.C_KPR + 3] = c.redundancy_kp
        ct[CK.C_KDR:CK.C_KDR + 3] = c.redundancy_kd
        ct[CK.C_INERTIAL] = float(self.equal_share_inertia)
        self.params = ct  # the kernels' CT layout
        # one RNEA of the three legs (LegDynamics.inverse_dynamics_all) with this controller's own data
        expected = np.zeros((15, 9))
        for i in range(3):
            expected[5 * i:5 * i + 5, 3 * i:3 * i + 3] = _LEG_PROJECTION
        if not np.array_equal(np.asarray(legs.projection_all), expected):
            raise ConfigError("LegDynamics.projection_all is not the tree projection the cycle assumes")
        self._pin_model = legs.model_all
        self._pin_data = legs.model_all.createData()
        self._v0 = np.zeros(15)
        self._work = np.zeros(CK.WORK_SIZE)  # overwritten by every cycle (kernels' work layout)
        self._q15 = self._work[CK.W_Q:CK.W_Q + 15]
        self._a15 = self._work[CK.W_A:CK.W_A + 15]
        self._no_pose = (np.zeros(3), np.eye(3), np.zeros(3))
        self._leg_params = kinematics.leg_params
        self._platform_params = kinematics.platform_params

    def initial_state(self) -> ControllerState:
        return ControllerState()

    # -- cycle --------------------------------------------------------------------------------------
    def compute(self, time_s: float, measured: MeasuredState, trajectory: JointTrajectory, k: int,
                state: ControllerState) -> ControlResult:
        """Cycle. See the class docstring; never raises."""
        try:
            return self._compute(time_s, measured, trajectory, k, state)
        except Exception as err:  # noqa: BLE001 - the hot path returns a status, never raises
            return stop_result(state, ControlStatus.INPUT_NOT_FINITE, f"{self.kind}: {type(err).__name__}: {err}")

    def _compute(self, time_s: float, measured: MeasuredState, trajectory: JointTrajectory, k: int,
                 state: ControllerState) -> ControlResult:
        pose = measured.pose
        p, Q, r = self._no_pose if pose is None else (pose.p, pose.Q, pose.r)
        work = self._work
        code = CK.CT_BAD_SHAPE
        if compiled.is_frozen(_ct_prepare):  # numba checks the types, the kernel the sizes
            try:
                code = _ct_prepare(self._leg_params, self._platform_params, self.params, self._mode, measured.theta,
                                   measured.theta_dot, pose is not None, p, Q, r, trajectory.packed, k, work)
            except TypeError:
                code = CK.CT_BAD_SHAPE
        if code == CK.CT_BAD_SHAPE:  # not compiled yet, or arrays to convert and check
            th = _f64(measured.theta)
            thd = _f64(measured.theta_dot)
            if th.shape != (9,) or thd.shape != (9,):
                return stop_result(state, ControlStatus.INPUT_NOT_FINITE, "measured joints not finite")
            if pose is not None:
                p, Q, r = _f64(pose.p), _f64(pose.Q), _f64(pose.r)
                if p.shape != (3,) or r.shape != (3,) or Q.shape != (3, 3):
                    return stop_result(state, ControlStatus.INPUT_NOT_FINITE, "measured pose not finite")
            code = _ct_prepare(self._leg_params, self._platform_params, self.params, self._mode, th, thd,
                               pose is not None, p, Q, r, trajectory.packed, k, work)
        if code:
            return self.prepare_stop(code, state)
        tau = np.empty(9)
        n_sat = self.finish_into(work, self._q15, self._a15, tau)
        if n_sat < 0:
            return self.output_stop(state)
        if pose is None and self._mode > 1:
            return ControlResult(tau, ControllerState(state.integral_rad_s, time_s, state.cycles + 1),
                                 ControlStatus.NO_POSE,
                                 "no forward-kinematics pose: equal share of the platform this cycle", n_sat)
        return ControlResult(tau, ControllerState(state.integral_rad_s, time_s, state.cycles + 1), _OK, "", n_sat)

    @property
    def mode(self) -> int:
        """The law as the kernels take it: 1 (C1), 2 (C2), 3 (C3)."""
        return self._mode

    def prepare_stop(self, code: int, state: ControllerState) -> ControlResult:
        """The stop result of a failure code of control_kernels.ct_prepare."""
        status, reason = _STOP[code]
        return stop_result(state, status, f"{self.kind}: {reason}" if code == CK.CT_SINGULAR else reason)

    def output_stop(self, state: ControllerState) -> ControlResult:
        """The stop result of a non-finite torque (ct_finish)."""
        return stop_result(state, ControlStatus.OUTPUT_NOT_FINITE, f"{self.kind}: output not finite")

    def finish_into(self, work: np.ndarray, q15: np.ndarray, a15: np.ndarray, tau: np.ndarray) -> int:
        """The second half of the law on ct_prepare's work buffer (WORK layout; q15, a15: its views
        work[W_Q:W_Q + 15], work[W_A:W_A + 15], the RNEA's input): the one RNEA of the cycle, then
        control_kernels.ct_finish into tau (9,); returns the number of torques clipped, -1 (tau zeroed) when one
        is not finite, -2 (nothing written) when tau or work has not its size. Inside the cycle."""
        return _ct_finish(work, _rnea(self._pin_model, self._pin_data, q15, self._v0, a15), self.torque_limit_nm,
                          tau)

    # -- off-line helpers (tests, reports) ----------------------------------------------------------
    def platform_forces(self, measured: MeasuredState, trajectory: JointTrajectory, k: int) -> np.ndarray:
        """The tip forces f_i (3, 3) this law adds through J_i^T at sample k (not for the cycle; raises)."""
        res = self.compute(0.0, measured, trajectory, k, ControllerState())
        if res.status.stop:
            raise np.linalg.LinAlgError(f"{self.kind}: {res.reason}")
        return self._work[CK.W_F:CK.W_F + 9].reshape(3, 3).copy()

    def platform_frames(self, pose: Pose, theta: np.ndarray) -> _Frames:
        """The frames and K at a pose with the tips of theta (not for the cycle; the cycle's kernel computes the
        same from kernels.leg_frame)."""
        jp = self.kinematics.platform_jacobian(pose, self.kinematics.tips(np.asarray(theta, dtype=float)))
        w = jp.w[0]

        def rows(a: np.ndarray) -> list[tuple[float, float, float]]:
            return [(float(x), float(y), float(z)) for x, y, z in a]

        return _Frames(rows(jp.u), rows(jp.v), (float(w[0]), float(w[1]), float(w[2])),
                       rows(jp.redundancy_direction), rows(jp.lever))


class _Frames(NamedTuple):
    """The platform frames at a pose (off-line form): u_i, v_i, w (= q_z), c_i = ds_i/dr_i, lever s_i - p."""

    u: list[tuple[float, float, float]]
    v: list[tuple[float, float, float]]
    w: tuple[float, float, float]
    c: list[tuple[float, float, float]]
    lever: list[tuple[float, float, float]]

    @property
    def K(self) -> list[list[float]]:
        """K of eq. 7 (6, 6), rows u_i, w_i: [u_i, (s_i - p) x u_i], [w_i, (s_i - p) x w_i]."""
        wx, wy, wz = self.w
        K: list[list[float]] = []
        for (ux, uy, uz), (lx, ly, lz) in zip(self.u, self.lever, strict=True):
            K.append([ux, uy, uz, ly * uz - lz * uy, lz * ux - lx * uz, lx * uy - ly * ux])
            K.append([wx, wy, wz, ly * wz - lz * wy, lz * wx - lx * wz, lx * wy - ly * wx])
        return K
