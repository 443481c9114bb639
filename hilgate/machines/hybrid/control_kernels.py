"""Control layer, the compiled control laws of seed 001 (eqs. 13, 14, 19, 20-22, 25, 26); no I/O, no clock, no
hidden state. The one implementation of each law's per-cycle arithmetic as numba kernels on float64 arrays:
the PID (`pid_law`), and the computed-torque laws C1-C3 in two halves around the one Pinocchio call of the
cycle (`ct_prepare`: leg tips and Jacobians, the platform's tip forces of the law and the RNEA input
q_tree = A theta, a_tree = A (theta_d'' + Kv e' + Kp e); `ct_finish`: tau = A^T rnea + J_i^T f_i, clipped).
The laws, their constants (`CT` layout below) and the packed reference rows (`REF` layout, one row per sample,
built once per trajectory: JointTrajectory.packed) are described in hilgate.machines.hybrid.controllers.
"""

from __future__ import annotations

import math

import numpy as np

from hilgate.compiled import kernel
from hilgate.machines.hybrid.kernels import (
    FK_BAD_SHAPE,
    FK_INFO,
    FK_OK,
    basis,
    block_inverses,
    first_outside,
    fk_solve,
    inv3,
    k_blocks,
    leg_tips_jacobians,
    redundancy_rate,
    twist,
)

# ---- REF: one packed reference row (float64, REF_SIZE) -------------------------------------------------
R_TH, R_THD, R_THDD, R_P, R_Q, R_PD, R_OM, R_PDD, R_OMD, R_R, R_RD, R_SDD = 0, 9, 18, 27, 30, 39, 42, 45, 48, 51, 54, 57
REF_SIZE = 66
# ---- CT: the computed-torque laws' constants (float64, CT_SIZE) -------------------------------------------
C_KP, C_KV, C_G, C_M, C_RG, C_IG, C_KPP, C_KDP, C_KPO, C_KDO, C_KPR, C_KDR, C_INERTIAL = (
    0, 3, 6, 9, 10, 13, 22, 25, 28, 31, 34, 37, 40)
CT_SIZE = 41
# ---- the work buffer of ct_prepare / ct_finish (float64, WORK_SIZE) ---------------------------------------
W_Q, W_A, W_JAC, W_F = 0, 15, 30, 57
WORK_SIZE = 66
# ct_prepare codes
CT_OK, CT_SINGULAR, CT_JOINTS_NOT_FINITE, CT_POSE_NOT_FINITE, CT_BAD_SHAPE = 0, 1, 2, 3, 4
# ---- STATE: the hybrid motion task's cycle state (float64, STATE_SIZE), ct_cycle's in/out: the pose (p, Q
# row-major, r: the FK's guess, overwritten by its solution), the FK's info (kernels.FK_INFO), the codes of
# the three stages (S_FK: fk_solve's, S_LIMIT: the first motor outside its limits or -1, S_CT: ct_prepare's)
# and ct_prepare's work buffer
S_P, S_Q, S_R, S_INFO, S_FK, S_LIMIT, S_CT, S_WORK = 0, 3, 12, 15, 23, 24, 25, 26
STATE_SIZE = S_WORK + WORK_SIZE
# ct_cycle's codes below 0 (0 and above: every stage succeeded, the value is the Newton iterations)
CY_REFUSED, CY_BAD_SHAPE = -1, -2

_A1 = "float64[::1]"
_A2 = "float64[:, ::1]"


@kernel()
def equal_share(CT, ref, forces):  # type: ignore[no-untyped-def]
    """C1 (eq. 14): f_i = -m g / 3 at each tip, or m/3 (s_d,i'' - g) with the inertial share."""
    m3 = CT[C_M] / 3.0
    for i in range(3):
        for a in range(3):
            acc = ref[R_SDD + 3 * i + a] if CT[C_INERTIAL] != 0.0 else 0.0
            forces[3 * i + a] = m3 * (acc - CT[C_G + a]) if CT[C_INERTIAL] != 0.0 else -m3 * CT[C_G + a]


@kernel()
def rotate_inertia(CT, Q, x0, x1, x2):  # type: ignore[no-untyped-def]
    """I_G x = Q (I_g (Q^T x))."""
    l0 = Q[0, 0] * x0 + Q[1, 0] * x1 + Q[2, 0] * x2
    l1 = Q[0, 1] * x0 + Q[1, 1] * x1 + Q[2, 1] * x2
    l2 = Q[0, 2] * x0 + Q[1, 2] * x1 + Q[2, 2] * x2
    n0 = CT[C_IG] * l0 + CT[C_IG + 1] * l1 + CT[C_IG + 2] * l2
    n1 = CT[C_IG + 3] * l0 + CT[C_IG + 4] * l1 + CT[C_IG + 5] * l2
    n2 = CT[C_IG + 6] * l0 + CT[C_IG + 7] * l1 + CT[C_IG + 8] * l2
    return (Q[0, 0] * n0 + Q[0, 1] * n1 + Q[0, 2] * n2, Q[1, 0] * n0 + Q[1, 1] * n1 + Q[1, 2] * n2,
            Q[2, 0] * n0 + Q[2, 1] * n1 + Q[2, 2] * n2)


@kernel()
def platform_forces(PLAT, CT, cartesian, p, Q, r, thd, tips, jac, ref, forces):  # type: ignore[no-untyped-def]
    """C2 (eqs. 15-18) or C3 (eqs. 20-22, 25, 18): the tip forces f_Si (9,) at the measured pose; False when K is
    singular. K in block-triangular form (kernels.k_blocks): C2 solves K^T lam = W, C3 also K x = y for the
    measured twist."""
    w = (Q[0, 2], Q[1, 2], Q[2, 2])
    wx, wy, wz = w
    e1, e2 = basis(wx, wy, wz)
    e1x, e1y, e1z = e1
    e2x, e2y, e2z = e2
    scratch = np.empty(69)  # one allocation: frames (3, 9), blocks (27,), sdot (3, 3), yu, yw (3,)
    frames = scratch[0:27].reshape((3, 9))
    blocks = scratch[27:54]
    k_blocks(PLAT, p, Q, tips, e1, e2, frames, blocks)
    ok, Wi, Ui = block_inverses(blocks)
    if not ok:
        return False
    rx = Q[0, 0] * CT[C_RG] + Q[0, 1] * CT[C_RG + 1] + Q[0, 2] * CT[C_RG + 2]  # r = Q r_g
    ry = Q[1, 0] * CT[C_RG] + Q[1, 1] * CT[C_RG + 1] + Q[1, 2] * CT[C_RG + 2]
    rz = Q[2, 0] * CT[C_RG] + Q[2, 1] * CT[C_RG + 1] + Q[2, 2] * CT[C_RG + 2]
    m = CT[C_M]
    gx, gy, gz = CT[C_G], CT[C_G + 1], CT[C_G + 2]
    sdot = scratch[54:63].reshape((3, 3))  # C3's tip velocities (read by C3 only)
    pdot = (0.0, 0.0, 0.0)
    omega = (0.0, 0.0, 0.0)
    if not cartesian:
        # C2: [f_tt; tau_tt] = [-m g; m g x r] (eqs. 15, 16); the v components are zero (eq. 17)
        mgx, mgy, mgz = m * gx, m * gy, m * gz
        fx, fy, fz = -mgx, -mgy, -mgz
        tx, ty, tz = mgy * rz - mgz * ry, mgz * rx - mgx * rz, mgx * ry - mgy * rx
    else:
        # C3: the measured twist from s_i' = J_i theta_i' (eq. 6)
        yu = scratch[63:66]
        yw = scratch[66:69]
        for i in range(3):
            J = jac[i]
            a, b, c = thd[3 * i], thd[3 * i + 1], thd[3 * i + 2]
            for j in range(3):
                sdot[i, j] = J[3 * j] * a + J[3 * j + 1] * b + J[3 * j + 2] * c
            f = frames[i]
            yu[i] = f[0] * sdot[i, 0] + f[1] * sdot[i, 1] + f[2] * sdot[i, 2]
            yw[i] = wx * sdot[i, 0] + wy * sdot[i, 1] + wz * sdot[i, 2]
        pdot, omega = twist(blocks, Wi, Ui, e1, e2, w, yu, yw)
        ox, oy, oz = omega
        alx, aly, alz = ref[R_OMD], ref[R_OMD + 1], ref[R_OMD + 2]
        # eq. 20: e_phi = 1/2 sum_k q_k x q_kd (columns k of Q, Q_d = ref[R_Q:] row-major)
        ephi0 = ephi1 = ephi2 = 0.0
        for c in range(3):
            d0, d1, d2 = ref[R_Q + c], ref[R_Q + 3 + c], ref[R_Q + 6 + c]
            ephi0 += Q[1, c] * d2 - Q[2, c] * d1
            ephi1 += Q[2, c] * d0 - Q[0, c] * d2
            ephi2 += Q[0, c] * d1 - Q[1, c] * d0
        ephi = (0.5 * ephi0, 0.5 * ephi1, 0.5 * ephi2)
        # feed-forward: Newton-Euler of the nominal platform at (p_d'', omega_d'), measured Q and omega,
        # f = m (a_G - g), a_G = p'' + alpha x r + omega x (omega x r)
        wrx, wry, wrz = oy * rz - oz * ry, oz * rx - ox * rz, ox * ry - oy * rx
        fx = m * (ref[R_PDD] + (aly * rz - alz * ry) + (oy * wrz - oz * wry) - gx)
        fy = m * (ref[R_PDD + 1] + (alz * rx - alx * rz) + (oz * wrx - ox * wrz) - gy)
        fz = m * (ref[R_PDD + 2] + (alx * ry - aly * rx) + (ox * wry - oy * wrx) - gz)
        # tau = I_G alpha + omega x I_G omega + r x f
        iax, iay, iaz = rotate_inertia(CT, Q, alx, aly, alz)
        iwx, iwy, iwz = rotate_inertia(CT, Q, ox, oy, oz)
        tx = iax + (oy * iwz - oz * iwy) + (ry * fz - rz * fy)
        ty = iay + (oz * iwx - ox * iwz) + (rz * fx - rx * fz)
        tz = iaz + (ox * iwy - oy * iwx) + (rx * fy - ry * fx)
        # eq. 22: + the PD terms
        fx = fx + CT[C_KPP] * (ref[R_P] - p[0]) + CT[C_KDP] * (ref[R_PD] - pdot[0])
        fy = fy + CT[C_KPP + 1] * (ref[R_P + 1] - p[1]) + CT[C_KDP + 1] * (ref[R_PD + 1] - pdot[1])
        fz = fz + CT[C_KPP + 2] * (ref[R_P + 2] - p[2]) + CT[C_KDP + 2] * (ref[R_PD + 2] - pdot[2])
        tx = tx + CT[C_KPO] * ephi[0] + CT[C_KDO] * (ref[R_OM] - ox)
        ty = ty + CT[C_KPO + 1] * ephi[1] + CT[C_KDO + 1] * (ref[R_OM + 1] - oy)
        tz = tz + CT[C_KPO + 2] * ephi[2] + CT[C_KDO + 2] * (ref[R_OM + 2] - oz)
    # eq. 8: lam_u = U3^-T (f.e1, f.e2, tau.w), lam_w = W3^-T ((f.w, tau.e1, tau.e2) - X^T lam_u)
    h0 = fx * e1x + fy * e1y + fz * e1z
    h1 = fx * e2x + fy * e2y + fz * e2z
    h2 = tx * wx + ty * wy + tz * wz
    lu0 = Ui[0] * h0 + Ui[3] * h1 + Ui[6] * h2
    lu1 = Ui[1] * h0 + Ui[4] * h1 + Ui[7] * h2
    lu2 = Ui[2] * h0 + Ui[5] * h1 + Ui[8] * h2
    b = blocks
    h0 = fx * wx + fy * wy + fz * wz - (b[6] * lu0 + b[15] * lu1 + b[24] * lu2)
    h1 = tx * e1x + ty * e1y + tz * e1z - (b[7] * lu0 + b[16] * lu1 + b[25] * lu2)
    h2 = tx * e2x + ty * e2y + tz * e2z - (b[8] * lu0 + b[17] * lu1 + b[26] * lu2)
    lu = (lu0, lu1, lu2)
    lw = (Wi[0] * h0 + Wi[3] * h1 + Wi[6] * h2, Wi[1] * h0 + Wi[4] * h1 + Wi[7] * h2,
          Wi[2] * h0 + Wi[5] * h1 + Wi[8] * h2)
    # eq. 18: f_Si = (u_i.f) u_i + (w.f) w (+ (v_i.f) v_i, C3 eq. 25: v_i.f = sign(v_i.c_i) (k_p,i e_r,i +
    # k_d,i e_r,i'))
    for i in range(3):
        f = frames[i]
        ux, uy, uz = f[0], f[1], f[2]
        a, c = lu[i], lw[i]
        if not cartesian:
            forces[3 * i] = a * ux + c * wx
            forces[3 * i + 1] = a * uy + c * wy
            forces[3 * i + 2] = a * uz + c * wz
            continue
        rate, vc = redundancy_rate(f, w, pdot, omega, sdot[i, 0], sdot[i, 1], sdot[i, 2])
        fv = CT[C_KPR + i] * (ref[R_R + i] - r[i]) + CT[C_KDR + i] * (ref[R_RD + i] - rate)
        if vc <= 0.0:
            fv = -fv
        vx, vy, vz = wy * uz - wz * uy, wz * ux - wx * uz, wx * uy - wy * ux
        forces[3 * i] = a * ux + c * wx + fv * vx
        forces[3 * i + 1] = a * uy + c * wy + fv * vy
        forces[3 * i + 2] = a * uz + c * wz + fv * vz
    return True


@kernel(f"int64({_A1}, {_A1}, {_A1}, int64, {_A1}, {_A1}, boolean, {_A1}, {_A2}, {_A1}, {_A2}, int64, {_A1})")
def ct_prepare(LEG, PLAT, CT, mode, th, thd, has_pose, p, Q, r, ref, k, work):  # type: ignore[no-untyped-def]
    """First half of C1-C3 (mode 1, 2, 3) at sample k (clamped) of the packed reference ref (N, REF_SIZE): the
    leg Jacobians (work[W_JAC:]), the tip forces (work[W_F:]; C1's equal share when mode is 1 or there is no
    pose) and the RNEA input q_tree, a_tree (work[W_Q:], work[W_A:]). Returns CT_OK, CT_SINGULAR (K), or
    CT_JOINTS_NOT_FINITE / CT_POSE_NOT_FINITE (then nothing is computed); CT_BAD_SHAPE (nothing computed) when an
    array has not its size."""
    if (th.shape[0] != 9 or thd.shape[0] != 9 or ref.shape[1] != REF_SIZE or work.shape[0] < WORK_SIZE
            or (has_pose and (p.shape[0] != 3 or Q.shape[0] != 3 or Q.shape[1] != 3 or r.shape[0] != 3))):
        return CT_BAD_SHAPE
    total = 0.0
    for j in range(9):
        total += th[j] + thd[j]
    if not math.isfinite(total):
        return CT_JOINTS_NOT_FINITE
    if has_pose:
        for a in range(3):
            total += p[a] + r[a] + Q[a, 0] + Q[a, 1] + Q[a, 2]
        if not math.isfinite(total):
            return CT_POSE_NOT_FINITE
    n = ref.shape[0]
    kk = 0 if k < 0 else (n - 1 if k >= n else k)
    row = ref[kk]
    scratch = np.empty(36)  # one allocation: tips (3, 3), jac (3, 9)
    tips = scratch[0:9].reshape((3, 3))
    jac = scratch[9:36].reshape((3, 9))
    leg_tips_jacobians(LEG, th, tips, jac)
    for i in range(3):
        for j in range(9):
            work[W_JAC + 9 * i + j] = jac[i, j]
    forces = work[W_F:W_F + 9]
    if mode == 1 or not has_pose:
        equal_share(CT, row, forces)
    elif not platform_forces(PLAT, CT, mode == 3, p, Q, r, thd, tips, jac, row, forces):
        return CT_SINGULAR
    # a = theta_d'' + Kv e' + Kp e; q_tree = A theta, a_tree = A a per leg: (x1, x2, x3 - x2, x3, x2 - x3)
    for i in range(3):
        o = 3 * i
        a0 = joint_acceleration(CT, row, th, thd, o, 0)
        a1 = joint_acceleration(CT, row, th, thd, o, 1)
        a2 = joint_acceleration(CT, row, th, thd, o, 2)
        t = 5 * i
        work[W_Q + t], work[W_Q + t + 1], work[W_Q + t + 2] = th[o], th[o + 1], th[o + 2] - th[o + 1]
        work[W_Q + t + 3], work[W_Q + t + 4] = th[o + 2], th[o + 1] - th[o + 2]
        work[W_A + t], work[W_A + t + 1], work[W_A + t + 2] = a0, a1, a2 - a1
        work[W_A + t + 3], work[W_A + t + 4] = a2, a1 - a2
    return CT_OK


@kernel()
def joint_acceleration(CT, row, th, thd, o, j):  # type: ignore[no-untyped-def]
    """theta_d'' + Kv e' + Kp e of motor o + j (joint j of its leg) on the reference row."""
    m = o + j
    return row[R_THDD + m] + CT[C_KV + j] * (row[R_THD + m] - thd[m]) + CT[C_KP + j] * (row[R_TH + m] - th[m])


@kernel(f"int64({_A1}, {_A1}, {_A1}, {_A2}, int64, {_A1}, {_A1}, {_A2}, int64, {_A1})")
def ct_cycle(LEG, PLAT, CT, LIM, mode, th, thd, ref, k, state):  # type: ignore[no-untyped-def]
    """The compiled part of a motion-task cycle of C1-C3 (mode 1, 2, 3) before the RNEA, in one call: the forward
    kinematics (kernels.fk_solve, started from the pose in state and writing its solution there), the joint
    limits LIM (9, 2) (kernels.first_outside) and, with the motors inside them, ct_prepare (with the pose when
    the forward kinematics succeeded) into state[S_WORK:]. Returns the Newton iterations (>= 0) when every
    stage succeeded; CY_REFUSED when one did not (its code in state[S_FK], state[S_LIMIT], state[S_CT]: the
    motion task words them); CY_BAD_SHAPE (nothing computed) when an array has not its size."""
    if (th.shape[0] != 9 or thd.shape[0] != 9 or LIM.shape[0] != 9 or LIM.shape[1] != 2
            or ref.shape[1] != REF_SIZE or state.shape[0] != STATE_SIZE):
        return CY_BAD_SHAPE
    p = state[S_P:S_P + 3]
    Q = state[S_Q:S_Q + 9].reshape((3, 3))
    r = state[S_R:S_R + 3]
    fk = fk_solve(LEG, PLAT, th, p, Q, r, p, Q, r, state[S_INFO:S_INFO + FK_INFO])
    if fk == FK_BAD_SHAPE:
        return CY_BAD_SHAPE
    state[S_FK] = fk
    n = first_outside(th, LIM)
    state[S_LIMIT] = n
    state[S_CT] = CT_OK
    if n >= 0:
        return CY_REFUSED
    ct = ct_prepare(LEG, PLAT, CT, mode, th, thd, fk == FK_OK, p, Q, r, ref, k, state[S_WORK:S_WORK + WORK_SIZE])
    state[S_CT] = ct
    if fk != FK_OK or ct != CT_OK:
        return CY_REFUSED
    return int(state[S_INFO])


@kernel()
def clip(tau, limit):  # type: ignore[no-untyped-def]
    """tau clipped to +-limit in place; the number clipped, or -1 (tau zeroed) when a value is not finite."""
    for j in range(tau.shape[0]):
        if not math.isfinite(tau[j]):
            tau[:] = 0.0
            return -1
    n_sat = 0
    for j in range(tau.shape[0]):
        if tau[j] > limit:
            tau[j] = limit
            n_sat += 1
        elif tau[j] < -limit:
            tau[j] = -limit
            n_sat += 1
    return n_sat


@kernel(f"int64({_A1}, {_A1}, float64, {_A1})")
def ct_finish(work, u, limit, tau):  # type: ignore[no-untyped-def]
    """Second half of C1-C3: tau (9,) = A^T u + J_i^T f_i (u: the RNEA torques of the tree, (15,)), clipped to
    +-limit; returns the number clipped, or -1 (tau zeroed) when the result is not finite; -2 (nothing written)
    when an array has not its size."""
    if tau.shape[0] != 9 or u.shape[0] != 15 or work.shape[0] < WORK_SIZE:
        return -2
    for i in range(3):
        t = 5 * i
        J = work[W_JAC + 9 * i:W_JAC + 9 * i + 9]
        fx, fy, fz = work[W_F + 3 * i], work[W_F + 3 * i + 1], work[W_F + 3 * i + 2]
        tau[3 * i] = u[t] + (J[0] * fx + J[3] * fy + J[6] * fz)
        tau[3 * i + 1] = u[t + 1] - u[t + 2] + u[t + 4] + (J[1] * fx + J[4] * fy + J[7] * fz)
        tau[3 * i + 2] = u[t + 2] + u[t + 3] - u[t + 4] + (J[2] * fx + J[5] * fy + J[8] * fz)
    return clip(tau, limit)


@kernel(f"int64({_A2}, {_A1}, {_A1}, {_A2}, int64, {_A1}, float64, {_A1}, float64, {_A1})")
def pid_law(gains, th, thd, ref, k, integral, dt, tau, limit, integral_out):  # type: ignore[no-untyped-def]
    """C0 (eq. 13) per motor j: tau_j = kp e_j + ki I_j + kv e'_j, I_j = integral_j + e_j dt clamped to
    +-gains[j, 3]; gains (9, 4) = kp, ki, kv, integral limit. tau clipped to +-limit; returns the number clipped,
    or -1 (tau zeroed) when the result is not finite."""
    n = ref.shape[0]
    row = ref[0 if k < 0 else (n - 1 if k >= n else k)]
    for j in range(9):
        kp, ki, kv, lim = gains[j, 0], gains[j, 1], gains[j, 2], gains[j, 3]
        e = row[R_TH + j] - th[j]
        ij = integral[j] + e * dt
        if ij > lim:
            ij = lim
        elif ij < -lim:
            ij = -lim
        integral_out[j] = ij
        tau[j] = kp * e + ki * ij + kv * (row[R_THD + j] - thd[j])
    return clip(tau, limit)


def pack_reference(traj: object) -> np.ndarray:
    """The packed reference rows (N, REF_SIZE) of a trajectory (REF layout), C-contiguous and writeable."""
    names = ("theta", "theta_dot", "theta_ddot", "p", "Q", "p_dot", "omega", "p_ddot", "omega_dot", "r", "r_dot",
             "s_ddot")
    cols = [np.asarray(getattr(traj, name), dtype=float) for name in names]
    n = cols[0].shape[0]
    out = np.ascontiguousarray(np.concatenate([c.reshape(n, -1) for c in cols], axis=1))
    assert out.shape[1] == REF_SIZE
    return out


__all__ = ["CT_SIZE", "REF_SIZE", "STATE_SIZE", "WORK_SIZE", "ct_cycle", "ct_finish", "ct_prepare", "inv3",
           "pack_reference", "pid_law"]
