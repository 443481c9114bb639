"""Plant layer, the hybrid robot in MuJoCo: torques in, motor angles and velocities out, one period a call.

It must not talk to a bus, read a clock, log or let MuJoCo hide a divergence: time advances only through
`advance()` (n whole physics steps per control period), a NaN, a MuJoCo warning, an open loop-closing
constraint or a bad torque input is reported as a plant fault (`PlantStatus(ok=False, reason)`) and latched
until `reset()`; MuJoCo's automatic reset is disabled in the model. The true pose it can report is for
evaluation only and must never reach the gateway.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from hilgate.compiled import compile_all
from hilgate.errors import ConfigError, PlantFault
from hilgate.machines.hybrid.description import HybridDescription, Pose
from hilgate.machines.hybrid.kinematics import HybridKinematics
from hilgate.machines.hybrid.plant_config import PlantConfig, PlantEffects, PlantOptions, PlantPerturbation
from plant.core import PLANT_OK, MotorAxis, MujocoPlant, PlantStatus, compute_substeps
from plant.friction import StribeckFriction
from plant.kernels import STEP_CONSTRAINT, STEP_NONFINITE, STEP_WARNING, step_checks
from plant.mjcf import (
    FLEX_JOINTS,
    LEG_JOINTS,
    MOTOR_JOINTS,
    PLATFORM_JOINT,
    PROJECTION,
    TrueParameters,
    hybrid_mjcf,
    joint_name,
    link_compliance,
    motor_name,
    redundant_joint_name,
    true_parameters,
)

_ASSEMBLY_TOLERANCE_M = 1e-9  # an exact assembly closes every constraint to rounding error
_STATE_SPEC = int(mujoco.mjtState.mjSTATE_QPOS) | int(mujoco.mjtState.mjSTATE_QVEL)  # mj_getState: qpos, qvel


class HybridPlant(MujocoPlant):
    """MuJoCo model of the hybrid robot with one platform type, generated from the description.

    Inputs: motor torques (N m, motor order n = 3 (leg - 1) + (joint - 1)) through `apply()` or the
    per-drive adapters `axis_load(n)`. Outputs: `motor_angles()`, `motor_velocities()` (rad, rad/s, same
    order; the crank joint's angle is theta3 exactly). Evaluation only: `true_pose()`, `holding_torques()`,
    `constraint_violations_m()`, `holding_brakes_engaged()`, `model` / `data`.
    Cycle methods (never raise): `apply`, `advance`, `motor_angles`, `motor_velocities`, the adapters.
    Outside the cycle: the constructor (raises ConfigError), `reset` (KinematicsError, PlantFault),
    `set_holding_brake(n, engaged)` (IndexError).

    Holding brakes (one per motor, set by the drives through the adapters): an engaged brake adds
    options.holding_brake_torque_nm to the motor joint's dry friction (MuJoCo frictionloss, read by every
    step: the brake acts from the next advance()); released, the joint has its configured friction again.

    Effects (`effects`, PlantEffects; None = the defaults, PlantEffects.none() = the ideal mechanics): with a
    Stribeck breakaway every dry friction (and a brake on top) is set before each physics step from its
    velocity (plant.friction); with a leg compliance each distal link bends about the elbow on two spring
    hinges (plant.mjcf.link_compliance), which the motors' encoders do not see.
    """

    def __init__(
        self,
        desc: HybridDescription,
        platform: str,
        *,
        period_s: float,
        timestep_s: float = 5.0e-4,
        perturbation: PlantPerturbation | None = None,
        seed: int = 0,
        options: PlantOptions | None = None,
        effects: PlantEffects | None = None,
    ) -> None:
        self.desc = desc
        self.platform = platform
        self.period_s = float(period_s)
        self.timestep_s = float(timestep_s)
        self.substeps = compute_substeps(period_s, timestep_s)
        self.perturbation = perturbation if perturbation is not None else PlantPerturbation()
        self.options = options if options is not None else PlantOptions()
        self.effects = effects if effects is not None else PlantEffects()
        self.seed = int(seed)
        self.kinematics = HybridKinematics(desc, platform)
        self.parameters: TrueParameters = true_parameters(desc, platform, self.perturbation, self.seed)
        self.link_compliance = tuple(
            link_compliance(desc, self.parameters.legs[leg]["distal"], self.effects, timestep_s=self.timestep_s)
            for leg in range(3))
        self.mjcf = hybrid_mjcf(
            desc, platform, self.parameters, timestep_s=self.timestep_s, options=self.options,
            flex=self.link_compliance,
        )
        try:
            self.model = mujoco.MjModel.from_xml_string(self.mjcf)
        except ValueError as err:
            raise ConfigError(f"plant {platform}: the generated MJCF does not compile: {err}") from err
        self.data = mujoco.MjData(self.model)
        self._scratch = mujoco.MjData(self.model)  # evaluation computations; never touches self.data
        m = self.model
        self.fault_prefix = f"plant {platform}"
        self._init_core(n_motors=9, peak_torque_nm=float(desc.motors.peak_torque_nm),
                        torque_tolerance_rel=self.options.torque_tolerance_rel)
        self._bound2 = self.options.constraint_violation_max_m**2
        # advance() runs every control period: bind what it calls once
        self._mj_step = mujoco.mj_step
        compile_all(("plant.kernels",))  # the compiled checks of advance(), before any cycle

        def jid(name: str) -> int:
            return int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name))

        self._leg_qadr = np.array(
            [[m.jnt_qposadr[jid(joint_name(i, j))] for j in LEG_JOINTS] for i in range(3)]
        )
        self._motor_qadr = np.array(
            [m.jnt_qposadr[jid(joint_name(n // 3, MOTOR_JOINTS[n % 3]))] for n in range(9)]
        )
        self._motor_vadr = np.array(
            [m.jnt_dofadr[jid(joint_name(n // 3, MOTOR_JOINTS[n % 3]))] for n in range(9)]
        )
        self._motor_qadr_list = [int(a) for a in self._motor_qadr]
        self._motor_vadr_list = [int(a) for a in self._motor_vadr]
        self._free_qadr = int(m.jnt_qposadr[jid(PLATFORM_JOINT)])
        self._flex_dofs = [int(m.jnt_dofadr[jid(joint_name(i, f))]) for i in range(3) if self.link_compliance[i]
                           for f in FLEX_JOINTS]
        self._red_qadr = np.array([m.jnt_qposadr[jid(redundant_joint_name(i))] for i in range(3)])
        for n in range(9):
            if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, motor_name(n)) != n:
                raise ConfigError(f"plant {platform}: actuator {motor_name(n)!r} is not actuator {n}")
        # rows of the equality constraints, in model order, each scaled to metres of opening
        scale: list[float] = []
        self._eq_rows: list[tuple[str, int, int]] = []  # (name, first row, row count)
        legs = desc.legs
        for k in range(m.neq):
            name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_EQUALITY, k) or f"equality {k}"
            if m.eq_type[k] == mujoco.mjtEq.mjEQ_CONNECT:
                rows, lever = 3, 1.0
            elif m.eq_type[k] == mujoco.mjtEq.mjEQ_TENDON:
                # the pin of the parallelogram opens by (lever arm) x (angle error)
                rows, lever = 1, (legs.crank_length_m if name.endswith("distal") else legs.proximal_length_m)
            else:  # pragma: no cover - the generator makes only these two kinds
                raise ConfigError(f"plant {platform}: unexpected equality type {m.eq_type[k]} ({name})")
            self._eq_rows.append((name, len(scale), rows))
            scale += [lever] * rows
        self._eq_scale = np.array(scale)
        self._ne = len(scale)
        # advance() tests sum(efc_pos^2) * max(scale)^2 against the bound^2 (one dot product, no temporaries):
        # it is >= the opening^2 of every constraint, so no opening above the bound can pass unexamined
        self._prefilter2 = self._bound2 / max(1.0, float(np.max(self._eq_scale))) ** 2
        self._qpos = self.data.qpos
        self._qvel = self.data.qvel
        # Two snapshots (qpos, qvel) of the state, used in turn: advance() writes the candidate with one
        # mj_getState call, checks it (one dot product: finite or not) and only then makes it the last good
        # state, which the drives read after a fault; the other snapshot is never written meanwhile.
        if mujoco.mj_stateSize(m, _STATE_SPEC) != m.nq + m.nv:  # pragma: no cover - MuJoCo's documented layout
            raise ConfigError(f"plant {platform}: unexpected MuJoCo state layout")
        self._snapshots = (np.zeros(m.nq + m.nv), np.zeros(m.nq + m.nv))
        self._snapshot_views = tuple((b[: m.nq], b[m.nq :]) for b in self._snapshots)
        self._candidate = 1
        self._good_qpos, self._good_qvel = self._snapshot_views[0]
        self._axes = tuple(MotorAxis(self, n, self._motor_qadr_list[n], self._motor_vadr_list[n]) for n in range(9))
        # holding brakes: the motor joints' dry friction released / engaged
        frictionloss = m.dof_frictionloss
        self._released_frictionloss = [float(frictionloss[a]) for a in self._motor_vadr_list]
        self._brake_torque_nm = float(self.options.holding_brake_torque_nm)
        self._brakes = [False] * 9
        self.friction = self._stribeck_friction()
        # motor n -> its index in the Stribeck friction's dofs (a motor without dry friction has none)
        dof_index = {} if self.friction is None else {int(v): k for k, v in enumerate(self.friction.dofs)}
        self._friction_index = [dof_index.get(a) for a in self._motor_vadr_list]
        home = desc.home_pose(platform)
        self.reset(home)

    def _stribeck_friction(self) -> StribeckFriction | None:
        """Every dof with dry friction (motor joints, passive hinges, sliders) with its Stribeck breakaway; None
        without one (ratio 1: MuJoCo's constant frictionloss as generated)."""
        ratio = self.effects.stribeck_breakaway_ratio
        m = self.model
        dofs = [v for v in range(m.nv) if m.dof_frictionloss[v] > 0.0]
        if ratio <= 1.0 or not dofs:
            return None
        fc = [float(m.dof_frictionloss[v]) for v in dofs]
        slide = int(mujoco.mjtJoint.mjJNT_SLIDE)
        vs = [self.effects.stribeck_velocity_m_s if m.jnt_type[m.dof_jntid[v]] == slide
              else self.effects.stribeck_velocity_rad_s for v in dofs]
        return StribeckFriction(m, self.data, dofs, coulomb=fc, breakaway=[ratio * f for f in fc],
                                stribeck_velocity=vs)

    # ------------------------------------------------------------------------------------ assembly
    def _assembly_qpos(self, pose: Pose, theta9: np.ndarray) -> np.ndarray:
        q = np.array(self.model.qpos0, dtype=float)
        for i in range(3):
            q[self._leg_qadr[i]] = PROJECTION @ theta9[3 * i : 3 * i + 3]
        a = self._free_qadr
        q[a : a + 3] = pose.p
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, np.ascontiguousarray(pose.Q, dtype=float).reshape(9))
        q[a + 3 : a + 7] = quat
        q[self._red_qadr] = pose.r
        return q

    def reset(self, pose: Pose) -> None:
        """Assemble the robot exactly at `pose` (inverse kinematics), at rest, zero torque, time 0.

        Every joint is set consistently (motor angles, parallelogram angles, platform pose, redundant joints);
        the spherical joints need no coordinates (connect constraints). Clears a latched fault. Releases every
        holding brake (the drives engage them: each does when it powers on).
        Raises KinematicsError for a pose the robot cannot take, PlantFault if the assembled model does not
        close its constraints (the MJCF and the kinematics disagree).
        """
        theta9 = self.kinematics.inverse(pose)
        m, d = self.model, self.data
        for n in range(9):
            self._set_brake(n, False)
        mujoco.mj_resetData(m, d)
        d.qpos[:] = self._assembly_qpos(pose, theta9)
        mujoco.mj_forward(m, d)
        if d.ne != self._ne:
            raise PlantFault(f"plant {self.platform}: {d.ne} equality rows, expected {self._ne}")
        worst, name = self._worst_violation(d)
        if not worst <= _ASSEMBLY_TOLERANCE_M:
            raise PlantFault(
                f"plant {self.platform}: assembly at the pose leaves constraint {name} open by "
                f"{worst:.3g} m (MJCF and kinematics disagree)"
            )
        mujoco.mj_getState(m, d, self._snapshots[0], _STATE_SPEC)
        self._good_qpos, self._good_qvel = self._snapshot_views[0]
        self._candidate = 1
        self._reset_core()

    # ---------------------------------------------------------------------------------- cycle API
    def axis_load(self, n: int) -> MotorAxis:
        """The AxisLoad adapter of drive n (motor order). Raises IndexError outside 0..8."""
        if not 0 <= n < 9:
            raise IndexError(f"motor index (={n}) must be in [0...8]")
        return self._axes[n]

    def set_holding_brake(self, n: int, engaged: bool) -> None:
        """Engage or release the holding brake of motor n (motor order). Raises IndexError outside 0..8."""
        if not 0 <= n < 9:
            raise IndexError(f"motor index (={n}) must be in [0...8]")
        self._set_brake(n, engaged)

    def _set_brake(self, n: int, engaged: bool) -> None:
        engaged = bool(engaged)
        self._brakes[n] = engaged
        brake = self._brake_torque_nm if engaged else 0.0
        k = self._friction_index[n] if self.friction is not None else None
        if self.friction is not None and k is not None:
            self.friction.set_brake(k, brake)
            self.friction.update()
        else:
            self.model.dof_frictionloss[self._motor_vadr_list[n]] = self._released_frictionloss[n] + brake

    def apply(self, torques_nm: np.ndarray) -> None:
        """Cycle. Store the nine motor torques (N m) for the next advance(); a bad input is a plant fault."""
        self._store_torques(torques_nm)

    def motor_label(self, i: int) -> str:
        return motor_name(i)

    def advance(self) -> PlantStatus:
        """Cycle. Advance one control period (`substeps` physics steps) with the stored torques.

        Not ok (and latched until reset) on: a bad torque input since the last advance, a non-finite state,
        any new MuJoCo warning (bad qacc/qvel/qpos, singular inertia, ...), a loop-closing constraint open by
        more than options.constraint_violation_max_m (evaluated at the start of the last physics step), or
        simulated time not where the step count says (a reset inside MuJoCo). Never raises.

        Every check runs every period, all but the time in one compiled call (plant.kernels.step_checks: the
        state snapshot and its finiteness, MuJoCo's warning counters, the equality rows' residuals against
        a prefilter); the detailed diagnosis (which dof, which warning, which constraint) runs in Python
        only when a check trips. Inside the control loop the caches are cold and every Python-level
        operation costs a microsecond or more: keep it this way (see tests/bench/bench_plant.py).
        """
        if self._fault is not None:
            return self._fault
        if self._pending is not None:
            return self._latch(f"plant input fault: {self._pending}")
        d = self.data
        friction = self.friction
        if friction is None:
            self._mj_step(self.model, d, self.substeps)
        else:
            for _ in range(self.substeps):
                friction.update()
                self._mj_step(self.model, d)
        self._steps += self.substeps
        c = self._candidate
        # the state snapshot (mj_getState's qpos | qvel), finiteness, warnings and the constraint prefilter in
        # one compiled call; each diagnosis in the order the checks had
        check = step_checks(self._qpos, self._qvel, self._snapshots[c], self._warning_count, self._warnings0_counts,
                            d.efc_pos, self._ne, self._prefilter2)
        if check == STEP_NONFINITE:
            return self._latch(self._nonfinite_reason())
        if check == STEP_WARNING:
            return self._latch(self._warning_reason())
        failed = self._time_fault()
        if failed is not None:
            return self._latch(failed)
        if check == STEP_CONSTRAINT:  # the prefilter tripped (or NaN): the exact check decides
            worst, name = self._worst_violation(d)
            if not worst <= self.options.constraint_violation_max_m:  # also catches NaN
                return self._latch(
                    f"constraint {name} open by {worst * 1000:.4g} mm (bound "
                    f"{self.options.constraint_violation_max_m * 1000:g} mm) at t = {d.time:.6f} s"
                )
        self._good_qpos, self._good_qvel = self._snapshot_views[c]
        self._candidate = c ^ 1
        return PLANT_OK

    def _nonfinite_reason(self) -> str:
        d = self.data
        bad_v = [i for i in range(self.model.nv) if not math.isfinite(float(d.qvel[i]))]
        bad_q = [i for i in range(self.model.nq) if not math.isfinite(float(d.qpos[i]))]
        extra = "; " + self._warning_reason() if self._warning_count.tobytes() != self._warnings0 else ""
        return (
            f"non-finite plant state at t = {d.time:.6f} s (velocity of dofs {bad_v[:6]}, position "
            f"coordinates {bad_q[:6]}){extra}"
        )

    def _worst_violation(self, d: mujoco.MjData) -> tuple[float, str]:
        e = d.efc_pos[: self._ne] * self._eq_scale
        worst, worst_name = 0.0, ""
        for name, first, rows in self._eq_rows:
            v = float(np.linalg.norm(e[first : first + rows]))
            if not v <= worst:  # also catches NaN
                worst, worst_name = v, name
        return worst, worst_name

    def motor_angles(self) -> np.ndarray:
        """Cycle. True motor angles theta (9,) rad, motor order (after a fault: the last good state)."""
        src = self._good_qpos if self._fault is not None else self._qpos
        return src[self._motor_qadr]

    def motor_velocities(self) -> np.ndarray:
        """Cycle. True motor velocities (9,) rad/s, motor order (after a fault: the last good state)."""
        src = self._good_qvel if self._fault is not None else self._qvel
        return src[self._motor_vadr]

    # ------------------------------------------------------------------------------ evaluation only
    def true_pose(self) -> Pose:
        """Evaluation only: the platform pose (p, Q) and redundant parameters from the plant's joints."""
        q = self._good_qpos if self._fault is not None else self._qpos
        a = self._free_qadr
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, np.array(q[a + 3 : a + 7]))
        return Pose(np.array(q[a : a + 3]), mat.reshape(3, 3), np.array(q[self._red_qadr]))

    def holding_brakes_engaged(self) -> np.ndarray:
        """Evaluation only: which motors' holding brakes are engaged (9,) bool, motor order."""
        return np.array(self._brakes, dtype=bool)

    def constraint_violations_m(self) -> dict[str, float]:
        """Evaluation only: opening (m) of each loop-closing constraint at the start of the last step."""
        e = self.data.efc_pos[: self._ne] * self._eq_scale
        return {name: float(np.linalg.norm(e[first : first + rows])) for name, first, rows in self._eq_rows}

    def holding_torques(self) -> np.ndarray:
        """Evaluation only: the nine motor torques (N m) that hold the plant still where it is now.

        Statics of the constrained mechanism: N^T (B tau - g) = 0 with N a basis of the null space of the
        equality-constraint Jacobian, B the actuators' moment arms and g MuJoCo's gravity force (at zero
        velocity). Bent links (the leg compliance) count as locked where they are: their springs carry what
        the rigid links would, so these torques hold the plant once the bending has settled. Dry friction is
        ignored (it only widens the set of holding torques). Computed on a scratch copy: the simulation state
        is not touched.
        """
        m, s = self.model, self._scratch
        s.qpos[:] = self._good_qpos if self._fault is not None else self._qpos
        s.qvel[:] = 0.0
        s.ctrl[:] = 0.0
        mujoco.mj_forward(m, s)
        jac = np.zeros((s.nefc, m.nv))
        if mujoco.mj_isSparse(m):
            mujoco.mju_sparse2dense(jac, s.efc_J, s.efc_J_rownnz, s.efc_J_rowadr, s.efc_J_colind)
        else:
            jac[:] = s.efc_J.reshape(s.nefc, m.nv)
        rows = jac[: self._ne]
        if self._flex_dofs:
            rows = np.vstack([rows, np.eye(m.nv)[self._flex_dofs]])
        _, sv, vt = np.linalg.svd(rows)
        rank = int(np.sum(sv > 1e-9 * sv[0]))
        null = vt[rank:].T
        moment = np.zeros((m.nu, m.nv))
        for n in range(m.nu):
            moment[n, self._motor_vadr[n]] = m.actuator_gear[n, 0]
        return np.linalg.lstsq(null.T @ moment.T, null.T @ s.qfrc_bias, rcond=None)[0]

    @classmethod
    def from_config(
        cls, desc: HybridDescription, platform: str, config: PlantConfig, *, period_s: float
    ) -> HybridPlant:
        """A plant from a rig file's `[plant]` table (raises ConfigError like the constructor)."""
        return cls(
            desc,
            platform,
            period_s=period_s,
            timestep_s=config.timestep_s,
            perturbation=config.perturbation,
            seed=config.seed,
            options=config.options,
            effects=config,
        )
