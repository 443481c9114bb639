"""Robot model layer, kinematics of the (6+3)-dof hybrid robot (seed 001, section 2); no I/O, no clock.

Leg: s_i = A_i + rho e(theta1) + z z_hat, rho = r_s + L2 cos theta2 + L3 cos theta3,
z = h_s + L2 sin theta2 + L3 sin theta3 (theta2, theta3 absolute angles from the horizontal; the
parallelogram makes the distal link's absolute angle the angle of motor 3). Platform: Table 1 of seed 001
(conventions in description.py). Forward kinematics: eq. (1) gives q_z from the three tips, which also
fixes the plane of the platform; what is left is a planar problem in three unknowns (the platform origin
in that plane and the rotation about q_z), with the redundant parameters eliminated:
PA1: |p + Q b_i - s_i| = l_i (Table 2); PA2/PA3: (Q n_i)^T (s_i - p - Q b_i) = 0. It is solved by Newton's
method (3x3, plain floats: numpy costs more than the arithmetic at this size) started from the previous
solution, moved rigidly onto the new tips by a closed-form 2-D fit; the redundant parameters then follow in
closed form. `forward` runs in the cycle: it never raises and never returns NaN.
Every per-cycle formula is a compiled kernel (hilgate.machines.hybrid.kernels, numba): the Python here and in
the parts checks inputs, packs constants and words failures; the former pure-Python formulas are the tests'
oracles (tests/oracles/).

The code is in one module per part, all composed by `HybridKinematics` here: leg_kinematics (the legs: tips,
analytic IK, limits, leg Jacobians, leg frames), platform_geometry (Table 1, the planar constraints and
their conditioning, the platform frames), forward_kinematics (`forward`, `FkResult`), velocity_kinematics
(`platform_jacobian`, `PlatformJacobian`, the velocities) and rotations (helpers). This module
keeps the inverse kinematics of the whole robot, the constraint check and the pose sampling, and re-exports
the names its users import.
"""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np

from hilgate import compiled
from hilgate.compiled import f64
from hilgate.errors import KinematicsError
from hilgate.machines.hybrid import kernels as K
from hilgate.machines.hybrid.description import HybridDescription, Pose
from hilgate.machines.hybrid.forward_kinematics import FkResult, ForwardKinematics
from hilgate.machines.hybrid.leg_kinematics import LegKinematics
from hilgate.machines.hybrid.platform_geometry import PlatformGeometry
from hilgate.machines.hybrid.rotations import (
    euler_zyx,
    orientation_angle,
    orientation_error,
    rotation_about,
    rotation_zyx,
)
from hilgate.machines.hybrid.velocity_kinematics import PlatformJacobian, VelocityKinematics

_ik_solve = K.ik_solve
_IK_OK = K.IK_OK
_empty = np.empty

__all__ = ["FkResult", "HybridKinematics", "PlatformJacobian", "euler_zyx", "orientation_angle",
           "orientation_error", "rotation_about", "rotation_zyx"]


class HybridKinematics:
    """Kinematics of the hybrid robot with one platform type ('pa1', 'pa2' or 'pa3').

    Joint vector theta9 = [theta1, theta2, theta3] of leg 1, then leg 2, then leg 3 (motor n = 3 (leg-1) +
    (joint-1)). Legs are indexed i = 0, 1, 2 in the API and named "leg 1".."leg 3" in messages.
    Pose.r holds beta_i (rad, PA1) or d_i (m, PA2/PA3).
    In the cycle: `forward`, `tips`, `leg_fk`, `leg_jacobian`, `tip_velocities_from_joints`,
    `platform_jacobian` (never raise on finite input), `platform_velocity` (raises numpy's LinAlgError
    only for an exactly singular K).
    Outside the cycle: `inverse`, `leg_ik` (raise KinematicsError), `sample_pose`, `joint_velocities`, frames.
    The platform constants (b, n, t) are read once, at construction.

    Parts (one object each, built at construction): LegKinematics, PlatformGeometry, ForwardKinematics and
    VelocityKinematics; the methods here forward to them, except `inverse`, `constraint_residuals` and
    `sample_pose`. The platform constants b, n, t (and their floats _b3, _n3, _t3) and the accepted range of
    the redundant parameters (_r_accept) are the parts' own, reached through properties, and `copy.copy`
    copies the parts: rebinding one of them on a copy leaves the original alone.
    """

    def __init__(self, desc: HybridDescription, platform: str) -> None:
        plat = desc.platform(platform)
        self.desc = desc
        self.platform = platform
        self._cond_limit = desc.fk.condition_limit
        self._ik_info = np.zeros(K.IK_INFO)
        self._assemble(LegKinematics(desc.legs), PlatformGeometry(plat))

    def _assemble(self, legs: LegKinematics, geometry: PlatformGeometry) -> None:
        """Wire the parts around these legs and this platform (at construction, and in __copy__)."""
        self._legs = legs
        self._geometry = geometry
        self._forward_kinematics = ForwardKinematics(self.desc, self.platform, legs, geometry)
        self._velocity = VelocityKinematics(legs, geometry)
        self.revolute = geometry.revolute
        self.joint_limits = legs.joint_limits  # (3, 2)
        self.redundancy_limits = geometry.redundancy_limits
        self.redundancy_neutral = geometry.redundancy_neutral
        self.redundancy_unit = geometry.redundancy_unit
        # constants that the tests' reference formulas read
        self._psi, self._rs, self._L2, self._L3 = legs.psi, legs.rs, legs.L2, legs.L3
        self._alpha, self._l = geometry.alpha, geometry.lengths

    def __copy__(self) -> HybridKinematics:
        new = type(self).__new__(type(self))
        new.__dict__.update(self.__dict__)
        new._assemble(copy.copy(self._legs), copy.copy(self._geometry))
        new._r_accept = self._r_accept
        return new

    # ------------------------------------------------------------ the parts' constants
    @property
    def leg_params(self) -> np.ndarray:
        """The legs' constants in the kernels' LEG layout (hilgate.machines.hybrid.kernels)."""
        return self._legs.params

    @property
    def platform_params(self) -> np.ndarray:
        """The platform's constants and FK settings in the kernels' PLAT layout."""
        return self._geometry.params

    @property
    def b(self) -> np.ndarray:
        """(3, 3) rows b_i, platform frame."""
        return self._geometry.b

    @b.setter
    def b(self, value: np.ndarray) -> None:
        self._geometry.b = value

    @property
    def n(self) -> np.ndarray:
        """(3, 3) rows n_i, the slider normals (PA2/PA3; z' for PA1), platform frame."""
        return self._geometry.n

    @n.setter
    def n(self, value: np.ndarray) -> None:
        self._geometry.n = value

    @property
    def t(self) -> np.ndarray:
        """(3, 3) rows t_i, the slider axes (PA2/PA3; zeros for PA1), platform frame."""
        return self._geometry.t

    @t.setter
    def t(self, value: np.ndarray) -> None:
        self._geometry.t = value

    @property
    def _b3(self) -> list[tuple[float, float, float]]:
        return self._geometry.b3

    @_b3.setter
    def _b3(self, value: list[tuple[float, float, float]]) -> None:
        self._geometry.b3 = value

    @property
    def _n3(self) -> list[tuple[float, float, float]]:
        return self._geometry.n3

    @_n3.setter
    def _n3(self, value: list[tuple[float, float, float]]) -> None:
        self._geometry.n3 = value

    @property
    def _t3(self) -> list[tuple[float, float, float]]:
        return self._geometry.t3

    @_t3.setter
    def _t3(self, value: list[tuple[float, float, float]]) -> None:
        self._geometry.t3 = value

    @property
    def _r_accept(self) -> tuple[float, float]:
        return self._forward_kinematics.r_accept

    @_r_accept.setter
    def _r_accept(self, value: tuple[float, float]) -> None:
        self._forward_kinematics.r_accept = value

    # ------------------------------------------------------------------ legs (LegKinematics)
    def leg_fk(self, i: int, theta3: np.ndarray | list[float] | tuple[float, ...]) -> np.ndarray:
        """Tip S_i of leg i (0, 1, 2) from its three joint angles (rad), base frame, m."""
        return self._legs.leg_fk(i, theta3)

    def leg_jacobian(self, i: int, theta3: np.ndarray | list[float] | tuple[float, ...]) -> np.ndarray:
        """d s_i / d theta_i (3x3, columns theta1, theta2, theta3), base frame."""
        return self._legs.leg_jacobian(i, theta3)

    def leg_ik(self, i: int, s: np.ndarray, *, check_limits: bool = True) -> np.ndarray:
        """Joint angles of leg i (0, 1, 2) putting its tip at s (base frame), on the description's elbow.

        Raises KinematicsError naming the leg and the reason (see LegKinematics.leg_ik).
        """
        return self._legs.leg_ik(i, s, check_limits=check_limits)

    def within_joint_limits(self, theta9: np.ndarray) -> bool:
        """True if every motor angle and every parallelogram angle is within its limits."""
        return self._legs.within_joint_limits(theta9)

    def tips(self, theta9: np.ndarray | list[float]) -> np.ndarray:
        """(3, 3) rows s_i: the three leg tips from the nine joint angles."""
        return self._legs.tips(theta9)

    def tip_velocities_from_joints(self, theta9: np.ndarray, dtheta9: np.ndarray) -> np.ndarray:
        """(3, 3) rows s_i_dot = J_i theta_i_dot (J_i = leg_jacobian(i, theta_i), unrolled)."""
        return self._legs.tip_velocities_from_joints(theta9, dtheta9)

    def link_frames(self, i: int, theta3: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """World placements (R, origin) of leg i's bodies (frames of description.py) and its tip."""
        return self._legs.link_frames(i, theta3)

    # -------------------------------------------------------------- platform (PlatformGeometry)
    def platform_tips_local(self, r: np.ndarray) -> np.ndarray:
        """(3, 3) rows: the spherical joints in the platform frame for redundant parameters r (Table 1)."""
        return self._geometry.platform_tips_local(r)

    def platform_tips(self, pose: Pose) -> np.ndarray:
        """(3, 3) rows s_i = p + Q (...) of Table 1: the spherical joints in the base frame."""
        return self._geometry.platform_tips(pose)

    def redundant_joint_points(self, pose: Pose) -> np.ndarray:
        """(3, 3) rows p + Q b_i: the redundant joints (PA1) or neutral slider points (PA2, PA3)."""
        return self._geometry.redundant_joint_points(pose)

    def platform_condition(self, pose: Pose) -> float:
        """Condition number (infinity norm, rotation scaled by the joint radius) of the planar constraints."""
        return self._geometry.platform_condition(pose)

    def platform_frames(self, pose: Pose) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """World placements (R, origin) of the platform body and its redundant links/sliders."""
        return self._geometry.platform_frames(pose)

    # -------------------------------------------------------- forward (ForwardKinematics, cycle)
    def forward(self, theta9: np.ndarray | list[float], guess: Pose) -> FkResult:
        """Platform pose and redundant parameters from the nine joint angles; runs inside the cycle.

        Started from `guess` (the previous solution); never raises, never returns NaN: on failure ok is
        False and `reason` says why (see ForwardKinematics.forward).
        """
        return self._forward_kinematics.forward(theta9, guess)

    def forward_into(self, theta9: np.ndarray | list[float], guess: Pose, out: Pose) -> tuple[int, int, float, str]:
        """`forward` into out's arrays (they may be the guess's): (code, iterations, residual, reason), code 0 on
        success (see ForwardKinematics.forward_into). The cycle's form: nothing is allocated."""
        return self._forward_kinematics.forward_into(theta9, guess, out)

    def fk_failure(self, code: int, info: np.ndarray) -> str:
        """The reason of a kernels.fk_solve failure code (its info; ForwardKinematics.reason)."""
        return self._forward_kinematics.reason(code, info)

    def _newton(self, cx: float, cy: float, phi: float, sig: list[tuple[float, float]]
                ) -> tuple[float, float, float, str | None, int, float, list[float]]:
        """ForwardKinematics.newton (the tests call it to find the other assembly modes)."""
        return self._forward_kinematics.newton(cx, cy, phi, sig)

    # ------------------------------------------------------------- jacobians (VelocityKinematics)
    def platform_jacobian(self, pose: Pose, s: np.ndarray | None = None) -> PlatformJacobian:
        """K of eq. (7) and the frames u_i, v_i, w_i (Fig. 3) at `pose`; s = the tips (default: from pose)."""
        return self._velocity.platform_jacobian(pose, s)

    def tip_velocities(self, pose: Pose, p_dot: np.ndarray, omega: np.ndarray, r_dot: np.ndarray
                       ) -> np.ndarray:
        """(3, 3) rows s_i_dot = p_dot + omega x (s_i - p) + r_i_dot ds_i/dr_i (Table 1 differentiated)."""
        return self._velocity.tip_velocities(pose, p_dot, omega, r_dot)

    def platform_velocity(self, pose: Pose, s_dot: np.ndarray,
                          jp: PlatformJacobian | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(p_dot, omega, r_dot) from the tip velocities (eq. 6); jp: the platform_jacobian at `pose` if at
        hand. Raises numpy's LinAlgError only if K is exactly singular."""
        return self._velocity.platform_velocity(pose, s_dot, jp)

    def joint_velocities(self, theta9: np.ndarray, pose: Pose, p_dot: np.ndarray, omega: np.ndarray,
                         r_dot: np.ndarray) -> np.ndarray:
        """theta9_dot for a platform twist and redundancy rates: J_i^-1 s_i_dot for each leg."""
        return self._velocity.joint_velocities(theta9, pose, p_dot, omega, r_dot)

    # ------------------------------------------------------------------ inverse, checks, sampling
    def inverse(self, pose: Pose, *, check_singularity: bool = True) -> np.ndarray:
        """theta9 for a platform pose and redundant parameters (Table 1, then each leg's analytic IK).

        Raises KinematicsError for a non-finite or non-orthonormal pose, a redundant parameter outside its
        limits, a leg out of reach or outside its joint limits, or (check_singularity) a pose too close to
        a singularity of the platform (condition number of the planar constraints above the limit).
        """
        legs, geometry = self._legs, self._geometry
        info = self._ik_info
        if compiled.is_frozen(_ik_solve):  # numba checks the types, the kernel the shapes
            theta = _empty(9)
            try:
                code = _ik_solve(legs.params, geometry.params, pose.p, pose.Q, pose.r, check_singularity is True,
                                 theta, info)
            except (AttributeError, TypeError):
                code = K.IK_BAD_SHAPE
            if code == _IK_OK:
                return theta
            if code != K.IK_BAD_SHAPE:
                raise KinematicsError(self.ik_failure(code, info, pose.p, pose.Q, pose.r))
        try:
            p, Q, r = pose.p, pose.Q, pose.r
            p, Q, r = f64(p), f64(Q), f64(r)
        except (AttributeError, TypeError, ValueError) as err:
            raise KinematicsError(f"pose is not a Pose of numbers: {err}") from err
        if p.ndim != 1 or Q.ndim != 2 or r.ndim != 1:
            raise KinematicsError(f"pose is not a Pose of numbers: shapes {p.shape}, {Q.shape}, {r.shape}")
        if p.shape != (3,) or r.shape != (3,) or Q.shape != (3, 3):
            raise KinematicsError("pose must have p (3,), Q (3, 3) and r (3,)")
        theta = np.empty(9)
        code = K.ik_solve(legs.params, geometry.params, p, Q, r, check_singularity is True, theta, info)
        if code != K.IK_OK:
            raise KinematicsError(self.ik_failure(code, info, p, Q, r))
        return theta

    def ik_failure(self, code: int, info: np.ndarray, p: np.ndarray, Q: np.ndarray, r: np.ndarray) -> str:
        """The message of an ik_solve failure code (kernels.ik_solve's info)."""
        geometry = self._geometry
        if code == K.IK_NOT_FINITE:
            return "pose is not finite"
        if code == K.IK_BAD_SHAPE:
            return "pose must have p (3,), Q (3, 3) and r (3,)"
        if code == K.IK_NOT_ROTATION:
            return f"Q is not a rotation matrix (|Q^T Q - I| = {info[0]:.3g}, det {info[1]:.3g})"
        if code == K.IK_REDUNDANCY:
            lo, hi = self.redundancy_limits
            return (f"leg {int(info[2]) + 1}: redundant parameter {geometry.format_redundancy(float(info[0]))} "
                    f"outside its limits [{geometry.format_redundancy(lo)}, {geometry.format_redundancy(hi)}]")
        if code == K.IK_SINGULAR:
            return (f"pose too close to a singularity of the platform (condition number {info[0]:.3g} > "
                    f"{self._cond_limit:.3g})")
        i, leg_code = int(info[2]), int(info[4])
        s = self.platform_tips(Pose(p, Q, r))[i]
        theta = np.zeros(3)
        try:
            theta = self._legs.leg_ik(i, s, check_limits=False)
        except KinematicsError as err:
            return str(err)
        return self._legs.leg_failure(i, leg_code, float(info[3] if leg_code == K.LEG_JOINT_LIMIT else info[0]),
                                      theta, (float(s[0]), float(s[1]), float(s[2])))

    # ------------------------------------------------------------------ batches (trajectory sampling)
    def inverse_many(self, p: np.ndarray, Q: np.ndarray, r: np.ndarray) -> np.ndarray:
        """theta (N, 9) of N poses (p (N, 3), Q (N, 3, 3), r (N, 3)), as `inverse` without the singularity
        check. Raises KinematicsError whose `sample` attribute is the index of the first pose that fails."""
        p = f64(p).reshape(-1, 3)
        Q = f64(Q).reshape(-1, 3, 3)
        r = f64(r).reshape(-1, 3)
        theta = np.empty((p.shape[0], 9))
        info = np.empty(K.IK_INFO)
        bad = K.ik_many(self._legs.params, self._geometry.params, p, Q, r, theta, info)
        if bad >= 0:
            code = int(K.ik_solve(self._legs.params, self._geometry.params, p[bad], Q[bad], r[bad], False,
                                  np.empty(9), info))
            err = KinematicsError(self.ik_failure(code, info, p[bad], Q[bad], r[bad]))
            err.sample = int(bad)  # type: ignore[attr-defined]
            raise err
        return theta

    def leg_jacobians_many(self, theta: np.ndarray) -> np.ndarray:
        """The leg Jacobians (N, 3, 3, 3) of N joint vectors (N, 9)."""
        return _batch(K.leg_jacobians_many, self._legs.params, theta, 9, (3, 3, 3))

    def tips_many(self, theta: np.ndarray) -> np.ndarray:
        """The tips (N, 3, 3) of N joint vectors (N, 9)."""
        return _batch(K.leg_tips_many, self._legs.params, theta, 9, (3, 3))

    def platform_condition_many(self, r: np.ndarray) -> np.ndarray:
        """platform_condition (N,) at N redundancy vectors (N, 3)."""
        return _batch(K.condition_many, self._geometry.params, r, 3, ())

    def platform_tips_local_many(self, r: np.ndarray) -> np.ndarray:
        """The spherical joints in the platform frame (N, 3, 3) of N redundancy vectors (N, 3)."""
        return _batch(K.local_tips_many, self._geometry.params, r, 3, (3, 3))

    def constraint_residuals(self, theta9: np.ndarray, pose: Pose) -> np.ndarray:
        """The constraints of Table 2 at (theta9, pose): leg tips vs the platform, and Q^T Q = I.

        PA1: |p + Q b_i - s_i|^2 - l_i^2 and q_z.(p + Q b_i - s_i); PA2/PA3: (Q n_i).(s_i - p - Q b_i) and
        q_z.(s_i - p - Q b_i); then the six orthonormality conditions of Q. Used to check results.
        """
        geometry = self._geometry
        s = self._legs.tips(theta9)
        Q = pose.Q
        out = []
        for i in range(3):
            d = s[i] - pose.p - Q @ geometry.b[i]
            if geometry.revolute:
                out.append(float(d @ d) - geometry.lengths[i] ** 2)
            else:
                out.append(float((Q @ geometry.n[i]) @ d))
            out.append(float(Q[:, 2] @ d))
        qq = Q.T @ Q - np.eye(3)
        out += [qq[0, 0], qq[1, 1], qq[2, 2], qq[0, 1], qq[0, 2], qq[1, 2]]
        return np.array(out)

    def sample_pose(self, rng: np.random.Generator, *, max_tries: int = 1000) -> tuple[Pose, np.ndarray]:
        """A random pose inside the description's workspace that the robot can reach, and its theta9.

        Position uniform in the workspace cylinder, tilt axis uniform in the horizontal plane, tilt angle with
        uniform cos over [0, tilt_max], rotation about the platform normal uniform in +-torsion_max,
        redundant parameters uniform in their limits; poses that violate a limit are drawn again.
        Raises KinematicsError if max_tries draws all fail.
        """
        ws = self.desc.workspace
        center = np.array(ws.center_m)
        lo, hi = self.redundancy_limits
        tmax = math.radians(ws.tilt_max_deg)
        last = ""
        for _ in range(max_tries):
            rad = ws.horizontal_radius_m * math.sqrt(rng.uniform())
            ang = rng.uniform(-math.pi, math.pi)
            p = center + np.array([rad * math.cos(ang), rad * math.sin(ang),
                                   rng.uniform(-ws.vertical_half_range_m, ws.vertical_half_range_m)])
            tilt = math.acos(rng.uniform(math.cos(tmax), 1.0))
            az = rng.uniform(-math.pi, math.pi)
            torsion = math.radians(rng.uniform(-ws.torsion_max_deg, ws.torsion_max_deg))
            tilt_axis = np.array([math.cos(az), math.sin(az), 0.0])
            Q = rotation_about(tilt_axis, tilt) @ rotation_zyx(torsion, 0.0, 0.0)
            r = rng.uniform(lo, hi, size=3)
            pose = Pose(p, Q, r)
            try:
                theta = self.inverse(pose)
            except KinematicsError as err:
                last = str(err)
                continue
            return pose, theta
        raise KinematicsError(f"no reachable pose in {max_tries} draws from the workspace (last: {last})")


def _batch(kernel: Any, params: np.ndarray, x: object, width: int, shape: tuple[int, ...]) -> np.ndarray:
    """A batch kernel's result (N, *shape) for N rows of `width` values."""
    rows = f64(x).reshape(-1, width)
    out = np.empty((rows.shape[0], *shape))
    kernel(params, rows, out)
    return out
