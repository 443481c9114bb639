"""Robot model layer, the compiled kinematics of the hybrid robot (seed 001, section 2, Tables 1-2, eqs. 1, 6-8);
no I/O, no clock, no state. The one implementation of every per-cycle kinematic formula, as numba kernels
(hilgate.compiled) on plain float64 arrays: the legs' tips and Jacobians and their analytic inverse, the
platform's Table-1 tips, the planar constraints of the forward kinematics with their Newton solve (`fk_solve`),
the analytic inverse kinematics of the whole robot (`ik_solve`, also in batches for trajectory sampling), K of
eq. 7 with the frames u_i, v_i, w_i, c_i (`platform_jacobian`) and the twist from the tip velocities (eq. 6,
K block-triangular in a basis (e1, e2, w): `_twist`). The Python classes of leg_kinematics, platform_geometry,
forward_kinematics and velocity_kinematics pack the constants (`LEG`, `PLAT` layouts below), call these and turn
status codes into messages; the laws' kernels are in control_kernels. Kernels never raise: a failure is a code.
"""

from __future__ import annotations

import math

import numpy as np

from hilgate.compiled import kernel

# ---- LEG: the legs' constants (float64, LEG_SIZE) -------------------------------------------------------
PSI, AX, AY, L2, L3, RS, HS, ELBOW_UP, JL, PL = 0, 3, 6, 9, 10, 11, 12, 13, 14, 20
LEG_SIZE = 22
# ---- PLAT: the platform's constants and the FK settings (float64, PLAT_SIZE) ------------------------------
REV, SCALE, B3, ALPHA, LEN, INVLEN, HALFLEN, T3, N3, NB = 0, 1, 2, 11, 14, 17, 20, 23, 32, 41
TOL, MAXIT, CONDLIM, RACC_LO, RACC_HI, NEUT, RLIM_LO, RLIM_HI = 44, 45, 46, 47, 48, 49, 55, 56
PLAT_SIZE = 57

# Newton failure codes (ForwardKinematics turns them into the reasons)
N_OK, N_DIVERGED, N_SLOW, N_NOCONV, N_ILLCOND, N_MODE = 0, 1, 2, 3, 4, 5
# fk_solve codes; info = [iterations, residual, code1, value1, leg1, code2, value2, leg2]
FK_OK, FK_NOT_FINITE, FK_COLLINEAR, FK_BAD_GUESS, FK_NEWTON, FK_BAD_SHAPE = 0, 1, 2, 3, 4, 5
FK_INFO = 8
# leg IK codes
LEG_OK, LEG_NOT_FINITE, LEG_ON_AXIS, LEG_OUT_OF_REACH, LEG_JOINT_LIMIT, LEG_PARALLELOGRAM = 0, 1, 2, 3, 4, 5
# ik_solve codes; info = [value_a, value_b, leg, joint, leg code]
IK_OK, IK_NOT_ROTATION, IK_REDUNDANCY, IK_LEG, IK_SINGULAR, IK_NOT_FINITE, IK_BAD_SHAPE = 0, 1, 2, 3, 4, 5, 6
IK_INFO = 5

_A1 = "float64[::1]"
_A2 = "float64[:, ::1]"
_A3 = "float64[:, :, ::1]"
_A4 = "float64[:, :, :, ::1]"

TWO_PI = 2.0 * math.pi


@kernel()
def wrap_angle(a: float) -> float:
    """Angle wrapped to (-pi, pi]."""
    a = np.fmod(a + math.pi, TWO_PI)
    if a <= 0.0:
        a += TWO_PI
    return a - math.pi


# ------------------------------------------------------------------------------------------------ legs
@kernel()
def leg_tip(LEG, i, t1, t2, t3):  # type: ignore[no-untyped-def]
    """Tip S_i of leg i: A_i + rho e(theta1) + z z_hat (leg_kinematics docstring)."""
    a = LEG[PSI + i] + t1
    rho = LEG[RS] + LEG[L2] * math.cos(t2) + LEG[L3] * math.cos(t3)
    z = LEG[HS] + LEG[L2] * math.sin(t2) + LEG[L3] * math.sin(t3)
    return LEG[AX + i] - rho * math.cos(a), LEG[AY + i] - rho * math.sin(a), z


@kernel()
def leg_tip_jacobian(LEG, i, t1, t2, t3, tip, jac):  # type: ignore[no-untyped-def]
    """Tip S_i into tip (3,) and d s_i / d theta_i (row-major) into jac (9,)."""
    a = LEG[PSI + i] + t1
    ca, sa = math.cos(a), math.sin(a)
    c2, s2 = math.cos(t2), math.sin(t2)
    c3, s3 = math.cos(t3), math.sin(t3)
    l2, l3 = LEG[L2], LEG[L3]
    rho = LEG[RS] + l2 * c2 + l3 * c3
    tip[0] = LEG[AX + i] - rho * ca
    tip[1] = LEG[AY + i] - rho * sa
    tip[2] = LEG[HS] + l2 * s2 + l3 * s3
    l2s2, l3s3 = l2 * s2, l3 * s3
    jac[0], jac[1], jac[2] = rho * sa, l2s2 * ca, l3s3 * ca
    jac[3], jac[4], jac[5] = -rho * ca, l2s2 * sa, l3s3 * sa
    jac[6], jac[7], jac[8] = 0.0, l2 * c2, l3 * c3


@kernel(f"void({_A1}, int64, float64, float64, float64, {_A1}, {_A2})")
def leg_fk_jacobian(LEG, i, t1, t2, t3, tip, jac):  # type: ignore[no-untyped-def]
    """Tip S_i into tip (3,) and d s_i / d theta_i into jac (3, 3) (columns theta1, theta2, theta3)."""
    leg_tip_jacobian(LEG, i, t1, t2, t3, tip, jac.reshape(9))


@kernel(f"void({_A1}, {_A1}, {_A2})")
def leg_tips(LEG, th, out):  # type: ignore[no-untyped-def]
    """out (3, 3) rows s_i: the three tips from the nine joint angles th."""
    for i in range(3):
        x, y, z = leg_tip(LEG, i, th[3 * i], th[3 * i + 1], th[3 * i + 2])
        out[i, 0], out[i, 1], out[i, 2] = x, y, z


@kernel(f"void({_A1}, {_A1}, {_A2}, {_A2})")
def leg_tips_jacobians(LEG, th, tips, jac):  # type: ignore[no-untyped-def]
    """tips (3, 3) and jac (3, 9): the tips and the row-major leg Jacobians d s_i / d theta_i."""
    for i in range(3):
        leg_tip_jacobian(LEG, i, th[3 * i], th[3 * i + 1], th[3 * i + 2], tips[i], jac[i])


@kernel(f"void({_A1}, {_A1}, {_A1}, {_A2})")
def leg_tip_velocities(LEG, th, dth, out):  # type: ignore[no-untyped-def]
    """out (3, 3) rows s_i_dot = J_i theta_i_dot."""
    tip = np.empty(3)
    jac = np.empty(9)
    for i in range(3):
        o = 3 * i
        leg_tip_jacobian(LEG, i, th[o], th[o + 1], th[o + 2], tip, jac)
        for r in range(3):
            out[i, r] = jac[3 * r] * dth[o] + jac[3 * r + 1] * dth[o + 1] + jac[3 * r + 2] * dth[o + 2]


@kernel()
def leg_ik(LEG, i, sx, sy, sz, out):  # type: ignore[no-untyped-def]
    """Joint angles of leg i for the tip (sx, sy, sz) into out (3,), on the description's elbow, without the limit
    check. Returns (code, value): LEG_NOT_FINITE, LEG_ON_AXIS, LEG_OUT_OF_REACH (value: shoulder to tip, m)."""
    hx, hy = sx - LEG[AX + i], sy - LEG[AY + i]
    if not (math.isfinite(hx) and math.isfinite(hy) and math.isfinite(sz)):
        return LEG_NOT_FINITE, 0.0
    rho = math.hypot(hx, hy)
    if rho < 1e-9:
        return LEG_ON_AXIS, 0.0
    t1 = wrap_angle(math.atan2(hy, hx) - LEG[PSI + i] - math.pi)
    x = rho - LEG[RS]
    z = sz - LEG[HS]
    l2, l3 = LEG[L2], LEG[L3]
    d2 = x * x + z * z
    c = (d2 - l2 * l2 - l3 * l3) / (2.0 * l2 * l3)
    if c > 1.0 or c < -1.0:
        return LEG_OUT_OF_REACH, math.sqrt(d2)
    g = math.acos(c)
    if LEG[ELBOW_UP] != 0.0:
        g = -g
    t2 = wrap_angle(math.atan2(z, x) - math.atan2(l3 * math.sin(g), l2 + l3 * math.cos(g)))
    out[0], out[1], out[2] = t1, t2, wrap_angle(t2 + g)
    return LEG_OK, 0.0


@kernel(f"int64({_A1}, {_A2})")
def first_outside(x, limits):  # type: ignore[no-untyped-def]
    """The first n with x[n] outside [limits[n, 0], limits[n, 1]] (or not a number), -1 if none."""
    for n in range(x.shape[0]):
        if not limits[n, 0] <= x[n] <= limits[n, 1]:
            return n
    return -1


@kernel(f"UniTuple(int64, 2)({_A1}, {_A1})")
def leg_limits(LEG, t):  # type: ignore[no-untyped-def]
    """(code, joint) of the first limit a leg's angles t (3,) break: LEG_JOINT_LIMIT or LEG_PARALLELOGRAM."""
    for j in range(3):
        if not LEG[JL + 2 * j] <= t[j] <= LEG[JL + 2 * j + 1]:
            return LEG_JOINT_LIMIT, j
    par = t[1] - t[2]
    if not LEG[PL] <= par <= LEG[PL + 1]:
        return LEG_PARALLELOGRAM, 0
    return LEG_OK, 0


@kernel(f"int64({_A1}, int64, float64, float64, float64, {_A1}, boolean)")
def leg_ik_checked(LEG, i, sx, sy, sz, out, check):  # type: ignore[no-untyped-def]
    """leg_ik and (check) leg_limits; returns the code, out[0:3] the angles; out[3] the reach or the joint."""
    code, value = leg_ik(LEG, i, sx, sy, sz, out)
    out[3] = value
    if code != LEG_OK or not check:
        return code
    code, j = leg_limits(LEG, out)
    out[3] = j
    return code


# -------------------------------------------------------------------------------------------- platform
@kernel()
def local_tip(PLAT, i, ri):  # type: ignore[no-untyped-def]
    """Spherical joint i in the platform frame for its redundant parameter ri (Table 1)."""
    bx, by, bz = PLAT[B3 + 3 * i], PLAT[B3 + 3 * i + 1], PLAT[B3 + 3 * i + 2]
    if PLAT[REV] != 0.0:
        ang = PLAT[ALPHA + i] + ri
        return bx + PLAT[LEN + i] * math.cos(ang), by + PLAT[LEN + i] * math.sin(ang), bz
    return bx + ri * PLAT[T3 + 3 * i], by + ri * PLAT[T3 + 3 * i + 1], bz + ri * PLAT[T3 + 3 * i + 2]


@kernel(f"void({_A1}, {_A1}, {_A2})")
def local_tips(PLAT, r, out):  # type: ignore[no-untyped-def]
    """out (3, 3): the spherical joints in the platform frame for redundant parameters r."""
    for i in range(3):
        x, y, z = local_tip(PLAT, i, r[i])
        out[i, 0], out[i, 1], out[i, 2] = x, y, z


@kernel(f"void({_A1}, {_A1}, {_A2}, {_A1}, {_A2})")
def platform_tips(PLAT, p, Q, r, out):  # type: ignore[no-untyped-def]
    """out (3, 3) rows s_i = p + Q (local tip i): the spherical joints in the base frame."""
    for i in range(3):
        x, y, z = local_tip(PLAT, i, r[i])
        for a in range(3):
            out[i, a] = p[a] + (Q[a, 0] * x + Q[a, 1] * y + Q[a, 2] * z)


@kernel()
def inv3(a, b, c, d, e, f, g, h, k):  # type: ignore[no-untyped-def]
    """(det, inverse row-major) of [[a, b, c], [d, e, f], [g, h, k]] (adjugate / determinant); the inverse is
    zeros when det is 0 or not finite."""
    A = e * k - f * h
    B = f * g - d * k
    C = d * h - e * g
    det = a * A + b * B + c * C
    if det == 0.0 or not math.isfinite(det):
        return det, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    s = 1.0 / det
    return det, (A * s, (c * h - b * k) * s, (b * f - c * e) * s,
                 B * s, (a * k - c * g) * s, (c * d - a * f) * s,
                 C * s, (b * g - a * h) * s, (a * e - b * d) * s)


@kernel()
def condition3(m, inv, scale):  # type: ignore[no-untyped-def]
    """Condition number (infinity norm) of the 3x3 m (row-major tuple) with its third column scaled by
    1/scale, from its inverse inv."""
    cs = 1.0 / scale
    n1 = max(abs(m[0]) + abs(m[1]) + abs(m[2]) * cs, abs(m[3]) + abs(m[4]) + abs(m[5]) * cs,
             abs(m[6]) + abs(m[7]) + abs(m[8]) * cs)
    n2 = max(abs(inv[0]) + abs(inv[1]) + abs(inv[2]), abs(inv[3]) + abs(inv[4]) + abs(inv[5]),
             scale * (abs(inv[6]) + abs(inv[7]) + abs(inv[8])))
    return n1 * n2


@kernel()
def constraint_row(PLAT, i, c, s, cx, cy, sx, sy):  # type: ignore[no-untyped-def]
    """Planar constraint i of the FK and its Jacobian row (f_i, df_i/dcx, df_i/dcy, df_i/dphi) at (cx, cy, phi),
    c, s = cos phi, sin phi, for the tip (sx, sy) in the platform plane (constraints' formulas)."""
    if PLAT[REV] != 0.0:
        bx, by = PLAT[B3 + 3 * i], PLAT[B3 + 3 * i + 1]
        k, h = PLAT[INVLEN + i], PLAT[HALFLEN + i]
        rx, ry = c * bx - s * by, s * bx + c * by
        vx, vy = cx + rx - sx, cy + ry - sy
        return (vx * vx + vy * vy) * 0.5 * k - h, vx * k, vy * k, (vy * rx - vx * ry) * k
    nx, ny = PLAT[N3 + 3 * i], PLAT[N3 + 3 * i + 1]
    rx, ry = c * nx - s * ny, s * nx + c * ny
    wx, wy = sx - cx, sy - cy
    return rx * wx + ry * wy - PLAT[NB + i], -rx, -ry, rx * wy - ry * wx


@kernel()
def constraints(PLAT, cx, cy, phi, sig):  # type: ignore[no-untyped-def]
    """The planar constraints of the FK at (cx, cy, phi) for the tips sig (3, 2) in the platform plane, and
    their Jacobian: (f (3-tuple), J (row-major 9-tuple)). PA1: (|c + R b_i - sigma_i|^2 - l_i^2) / (2 l_i);
    PA2/PA3: (R n_i).(sigma_i - c) - n_i.b_i. Plain scalars: nothing is allocated (it runs in every Newton
    step)."""
    c, s = math.cos(phi), math.sin(phi)
    f0, j0, j1, j2 = constraint_row(PLAT, 0, c, s, cx, cy, sig[0, 0], sig[0, 1])
    f1, j3, j4, j5 = constraint_row(PLAT, 1, c, s, cx, cy, sig[1, 0], sig[1, 1])
    f2, j6, j7, j8 = constraint_row(PLAT, 2, c, s, cx, cy, sig[2, 0], sig[2, 1])
    return (f0, f1, f2), (j0, j1, j2, j3, j4, j5, j6, j7, j8)


@kernel(f"float64({_A1}, {_A2})")
def condition_at(PLAT, local):  # type: ignore[no-untyped-def]
    """Condition number of the planar constraints for the spherical joints local (3, 2) (platform plane)."""
    _, m = constraints(PLAT, 0.0, 0.0, 0.0, local)
    det, inv = inv3(m[0], m[1], m[2], m[3], m[4], m[5], m[6], m[7], m[8])
    if det == 0.0 or not math.isfinite(det):
        return math.inf
    return condition3(m, inv, PLAT[SCALE])


@kernel()
def rigid_fit(sig, P):  # type: ignore[no-untyped-def]
    """Closed-form planar rigid fit (cx, cy, phi) of platform points P (3, 2) onto the tips sig (3, 2)."""
    pcx, pcy = (P[0, 0] + P[1, 0] + P[2, 0]) / 3.0, (P[0, 1] + P[1, 1] + P[2, 1]) / 3.0
    scx, scy = (sig[0, 0] + sig[1, 0] + sig[2, 0]) / 3.0, (sig[0, 1] + sig[1, 1] + sig[2, 1]) / 3.0
    num = den = 0.0
    for i in range(3):
        ax, ay, bx, by = P[i, 0] - pcx, P[i, 1] - pcy, sig[i, 0] - scx, sig[i, 1] - scy
        num += ax * by - ay * bx
        den += ax * bx + ay * by
    phi = math.atan2(num, den)
    c, s = math.cos(phi), math.sin(phi)
    return scx - (c * pcx - s * pcy), scy - (s * pcx + c * pcy), phi


@kernel()
def redundancy(PLAT, cx, cy, phi, sig, out):  # type: ignore[no-untyped-def]
    """The redundant parameters into out (3,) that put the spherical joints on the tips sig (3, 2)."""
    c, s = math.cos(phi), math.sin(phi)
    for i in range(3):
        wx, wy = sig[i, 0] - cx, sig[i, 1] - cy
        lx, ly = c * wx + s * wy, -s * wx + c * wy
        bx, by = PLAT[B3 + 3 * i], PLAT[B3 + 3 * i + 1]
        if PLAT[REV] != 0.0:
            out[i] = wrap_angle(math.atan2(ly - by, lx - bx) - PLAT[ALPHA + i])
        else:
            out[i] = (lx - bx) * PLAT[T3 + 3 * i] + (ly - by) * PLAT[T3 + 3 * i + 1]


@kernel(f"UniTuple(float64, 7)({_A1}, float64, float64, float64, {_A2}, {_A1})")
def newton(PLAT, cx, cy, phi, sig, r):  # type: ignore[no-untyped-def]
    """Newton on the planar constraints from (cx, cy, phi); returns (cx, cy, phi, code, steps, |f|, value) with
    r (3,) the redundant parameters when code is N_OK; value: the condition number (N_ILLCOND) or the leg
    (N_MODE). Stops when |f| <= tolerance after one more (polishing) step and a last evaluation."""
    tol = PLAT[TOL]
    max_iter = int(PLAT[MAXIT])
    scale = PLAT[SCALE]
    polished = False
    res = math.inf
    it = 0
    for it in range(max_iter + 2):
        f, m = constraints(PLAT, cx, cy, phi, sig)
        res = math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2])
        if not math.isfinite(res):
            return cx, cy, phi, float(N_DIVERGED), float(it), math.inf, 0.0
        if polished:
            if res > 0.01 * tol:  # Newton converges quadratically unless the solution is not isolated
                return cx, cy, phi, float(N_SLOW), float(it), res, 0.0
            break
        if res <= tol:
            polished = True  # one more Newton step brings |f| to rounding level, then re-evaluate
        elif it >= max_iter:
            return cx, cy, phi, float(N_NOCONV), float(it), res, 0.0
        det, inv = inv3(m[0], m[1], m[2], m[3], m[4], m[5], m[6], m[7], m[8])
        if det == 0.0 or not math.isfinite(det):
            cond = math.inf
        else:
            cond = condition3(m, inv, scale) if polished else 0.0
        if not cond <= PLAT[CONDLIM]:
            return cx, cy, phi, float(N_ILLCOND), float(it), res, cond
        dx = inv[0] * f[0] + inv[1] * f[1] + inv[2] * f[2]
        dy = inv[3] * f[0] + inv[4] * f[1] + inv[5] * f[2]
        dp = inv[6] * f[0] + inv[7] * f[1] + inv[8] * f[2]
        # damping: at most 0.2 rad and one joint radius per step (keeps far starts on their branch)
        d = abs(dp) * 5.0
        d2 = (dx * dx + dy * dy) / (scale * scale)
        if d > 1.0 or d2 > 1.0:
            d = max(d, math.sqrt(d2))
            dx, dy, dp = dx / d, dy / d, dp / d
        cx -= dx
        cy -= dy
        phi -= dp
    redundancy(PLAT, cx, cy, phi, sig, r)
    for i in range(3):
        if not PLAT[RACC_LO] <= r[i] <= PLAT[RACC_HI]:
            return cx, cy, phi, float(N_MODE), float(it), res, float(i)
    return cx, cy, phi, float(N_OK), float(it), res, 0.0


@kernel(f"int64({_A1}, {_A1}, {_A1}, {_A1}, {_A2}, {_A1}, {_A1}, {_A2}, {_A1}, {_A1})")
def fk_solve(LEG, PLAT, th, gp, gQ, gr, p, Q, r, info):  # type: ignore[no-untyped-def]
    """Forward kinematics (forward_kinematics docstring): the pose into p (3,), Q (3, 3), r (3,) from the nine
    joint angles th and the guess (gp, gQ, gr); returns an FK_* code, info (FK_INFO,) the iterations, the
    residual and the Newton codes of both starts. p, Q, r may be the guess's own arrays: they are written only
    on success. FK_BAD_SHAPE (nothing computed, info untouched) when an array has not its size (info: FK_INFO)."""
    if (th.shape[0] != 9 or gp.shape[0] != 3 or gQ.shape[0] != 3 or gQ.shape[1] != 3 or gr.shape[0] != 3
            or p.shape[0] != 3 or Q.shape[0] != 3 or Q.shape[1] != 3 or r.shape[0] != 3 or info.shape[0] < FK_INFO):
        return FK_BAD_SHAPE
    for j in range(FK_INFO):
        info[j] = 0.0
    info[1] = math.inf
    total = 0.0
    for j in range(9):
        total += th[j]
    if not math.isfinite(total):
        return FK_NOT_FINITE
    work = np.empty(24)  # one allocation: the tips s (3, 3), sig and P (3, 2), the redundant parameters rr (3,)
    s = work[0:9].reshape((3, 3))
    leg_tips(LEG, th, s)
    ux, uy, uz = s[1, 0] - s[0, 0], s[1, 1] - s[0, 1], s[1, 2] - s[0, 2]
    vx, vy, vz = s[2, 0] - s[0, 0], s[2, 1] - s[0, 1], s[2, 2] - s[0, 2]
    # eq. (1): q_z = (s1 - s2) x (s1 - s3), normalised
    nx, ny, nz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
    nn = math.sqrt(nx * nx + ny * ny + nz * nz)
    if not nn > 1e-12 * (ux * ux + uy * uy + uz * uz + vx * vx + vy * vy + vz * vz):
        return FK_COLLINEAR
    nx, ny, nz = nx / nn, ny / nn, nz / nn
    # in-plane basis: e1 = the guess's q_x projected on the plane (so the guess has rotation angle 0)
    start_phi = 0.0
    gx, gy, gz = gQ[0, 0], gQ[1, 0], gQ[2, 0]
    dot = gx * nx + gy * ny + gz * nz
    e1x, e1y, e1z = gx - dot * nx, gy - dot * ny, gz - dot * nz
    ne = math.sqrt(e1x * e1x + e1y * e1y + e1z * e1z)
    if not ne > 0.1:
        gx, gy, gz = gQ[0, 1], gQ[1, 1], gQ[2, 1]
        dot = gx * nx + gy * ny + gz * nz
        e1x, e1y, e1z = gx - dot * nx, gy - dot * ny, gz - dot * nz
        ne = math.sqrt(e1x * e1x + e1y * e1y + e1z * e1z)
        if not ne > 0.1:
            return FK_BAD_GUESS
        start_phi = -0.5 * math.pi  # e1 taken from q_y: the start angle turns by -90 degrees
    e1x, e1y, e1z = e1x / ne, e1y / ne, e1z / ne
    e2x, e2y, e2z = ny * e1z - nz * e1y, nz * e1x - nx * e1z, nx * e1y - ny * e1x
    ox = (s[0, 0] + s[1, 0] + s[2, 0]) / 3.0
    oy = (s[0, 1] + s[1, 1] + s[2, 1]) / 3.0
    oz = (s[0, 2] + s[1, 2] + s[2, 2]) / 3.0
    sig = work[9:15].reshape((3, 2))
    for i in range(3):
        dx, dy, dz = s[i, 0] - ox, s[i, 1] - oy, s[i, 2] - oz
        sig[i, 0] = dx * e1x + dy * e1y + dz * e1z
        sig[i, 1] = dx * e2x + dy * e2y + dz * e2z
    # start: rigid planar fit of the platform, with the guess's redundant parameters, onto the tips (first-order
    # exact for a rigid motion of the platform since the guess); else the guess itself
    P = work[15:21].reshape((3, 2))
    for i in range(3):
        x, y, _ = local_tip(PLAT, i, gr[i])
        P[i, 0], P[i, 1] = x, y
    cx0, cy0, phi0 = rigid_fit(sig, P)
    if not (math.isfinite(cx0) and math.isfinite(cy0) and math.isfinite(phi0)):
        dx, dy, dz = gp[0] - ox, gp[1] - oy, gp[2] - oz
        cx0, cy0, phi0 = dx * e1x + dy * e1y + dz * e1z, dx * e2x + dy * e2y + dz * e2z, start_phi
    for i in range(3):
        P[i, 0], P[i, 1] = PLAT[NEUT + 2 * i], PLAT[NEUT + 2 * i + 1]
    if not (math.isfinite(cx0) and math.isfinite(cy0)):
        cx0, cy0, phi0 = rigid_fit(sig, P)
    rr = work[21:24]
    cx, cy, phi, code, steps, res, value = newton(PLAT, cx0, cy0, phi0, sig, rr)
    info[0] = steps
    info[1] = res
    if code != N_OK:  # failed from the guess: restart from the closed-form fit of the neutral platform
        info[2], info[3] = code, value if code != N_SLOW and code != N_NOCONV else res
        if code == N_MODE:
            info[4] = value
            info[3] = rr[int(value)]
        fx, fy, fphi = rigid_fit(sig, P)
        cx2, cy2, phi2, code2, steps2, res2, value2 = newton(PLAT, fx, fy, fphi, sig, rr)
        info[0] = steps + steps2
        if code2 != N_OK:
            info[5], info[6] = code2, value2 if code2 != N_SLOW and code2 != N_NOCONV else res2
            if code2 == N_MODE:
                info[7] = value2
                info[6] = rr[int(value2)]
            return FK_NEWTON
        cx, cy, phi, res = cx2, cy2, phi2, res2
        info[1] = res
    c, sn = math.cos(phi), math.sin(phi)
    Q[0, 0], Q[1, 0], Q[2, 0] = c * e1x + sn * e2x, c * e1y + sn * e2y, c * e1z + sn * e2z
    Q[0, 1], Q[1, 1], Q[2, 1] = -sn * e1x + c * e2x, -sn * e1y + c * e2y, -sn * e1z + c * e2z
    Q[0, 2], Q[1, 2], Q[2, 2] = nx, ny, nz
    p[0] = ox + cx * e1x + cy * e2x
    p[1] = oy + cx * e1y + cy * e2y
    p[2] = oz + cx * e1z + cy * e2z
    for i in range(3):
        r[i] = rr[i]
    return FK_OK


# ------------------------------------------------------------------------------------ inverse kinematics
@kernel(f"int64({_A1}, {_A1}, {_A1}, {_A2}, {_A1}, boolean, {_A1}, {_A1})")
def ik_solve(LEG, PLAT, p, Q, r, check_singularity, theta, info):  # type: ignore[no-untyped-def]
    """theta (9,) for the pose (p, Q, r): Table 1, then each leg's analytic IK and limits; returns an IK_* code
    (IK_NOT_FINITE for a non-finite pose),
    info (IK_INFO,) what failed (IK_NOT_ROTATION: |Q^T Q - I|, det; IK_REDUNDANCY: r_i, -, leg; IK_LEG: value,
    -, leg, joint, leg code; IK_SINGULAR: the condition number); IK_BAD_SHAPE (nothing computed) when an array has
    not its size."""
    if (p.shape[0] != 3 or Q.shape[0] != 3 or Q.shape[1] != 3 or r.shape[0] != 3 or theta.shape[0] != 9
            or info.shape[0] < IK_INFO):
        return IK_BAD_SHAPE
    for j in range(IK_INFO):
        info[j] = 0.0
    total = p[0] + p[1] + p[2] + r[0] + r[1] + r[2]
    for a in range(3):
        total += Q[a, 0] + Q[a, 1] + Q[a, 2]
    if not math.isfinite(total):
        return IK_NOT_FINITE
    ortho = 0.0
    for a in range(3):
        for b in range(a, 3):
            d = Q[0, a] * Q[0, b] + Q[1, a] * Q[1, b] + Q[2, a] * Q[2, b] - (1.0 if a == b else 0.0)
            ortho = max(ortho, abs(d))
    det = (Q[0, 0] * (Q[1, 1] * Q[2, 2] - Q[1, 2] * Q[2, 1]) - Q[0, 1] * (Q[1, 0] * Q[2, 2] - Q[1, 2] * Q[2, 0])
           + Q[0, 2] * (Q[1, 0] * Q[2, 1] - Q[1, 1] * Q[2, 0]))
    if ortho > 1e-9 or det < 0.0 or not math.isfinite(ortho):
        info[0], info[1] = ortho, det
        return IK_NOT_ROTATION
    for i in range(3):
        if not PLAT[RLIM_LO] - 1e-12 <= r[i] <= PLAT[RLIM_HI] + 1e-12:
            info[0], info[2] = r[i], i
            return IK_REDUNDANCY
    scratch = np.empty(10)  # one allocation: local (3, 2), leg (4,)
    local = scratch[0:6].reshape((3, 2))
    leg = scratch[6:10]
    for i in range(3):
        lx, ly, _ = local_tip(PLAT, i, r[i])
        local[i, 0], local[i, 1] = lx, ly
        code = leg_ik_checked(LEG, i, p[0] + Q[0, 0] * lx + Q[0, 1] * ly, p[1] + Q[1, 0] * lx + Q[1, 1] * ly,
                              p[2] + Q[2, 0] * lx + Q[2, 1] * ly, leg, True)
        if code != LEG_OK:
            info[2], info[4] = i, code
            if code == LEG_JOINT_LIMIT:
                info[3] = leg[3]
                info[0] = leg[int(leg[3])]
            elif code == LEG_PARALLELOGRAM:
                info[0] = leg[1] - leg[2]
            else:
                info[0] = leg[3]
            return IK_LEG
        theta[3 * i], theta[3 * i + 1], theta[3 * i + 2] = leg[0], leg[1], leg[2]
    if check_singularity:
        cond = condition_at(PLAT, local)
        if not cond <= PLAT[CONDLIM]:
            info[0] = cond
            return IK_SINGULAR
    return IK_OK


@kernel(f"int64({_A1}, {_A1}, {_A2}, {_A3}, {_A2}, {_A2}, {_A1})")
def ik_many(LEG, PLAT, p, Q, r, theta, info):  # type: ignore[no-untyped-def]
    """ik_solve (without the singularity check) of N poses (p (N, 3), Q (N, 3, 3), r (N, 3)) into theta (N, 9);
    returns -1, or the first sample that fails (info then says why, as ik_solve)."""
    for n in range(p.shape[0]):
        if ik_solve(LEG, PLAT, p[n], Q[n], r[n], False, theta[n], info) != IK_OK:
            return n
    return -1


@kernel(f"void({_A1}, {_A2}, {_A4})")
def leg_jacobians_many(LEG, theta, out):  # type: ignore[no-untyped-def]
    """The leg Jacobians (N, 3, 3, 3) of N joint vectors theta (N, 9)."""
    tip = np.empty(3)
    jac = np.empty(9)
    for n in range(theta.shape[0]):
        for i in range(3):
            leg_tip_jacobian(LEG, i, theta[n, 3 * i], theta[n, 3 * i + 1], theta[n, 3 * i + 2], tip, jac)
            for a in range(3):
                for b in range(3):
                    out[n, i, a, b] = jac[3 * a + b]


@kernel(f"void({_A1}, {_A2}, {_A3})")
def leg_tips_many(LEG, theta, out):  # type: ignore[no-untyped-def]
    """The tips (N, 3, 3) of N joint vectors theta (N, 9)."""
    for n in range(theta.shape[0]):
        leg_tips(LEG, theta[n], out[n])


@kernel(f"void({_A1}, {_A2}, {_A1})")
def condition_many(PLAT, r, out):  # type: ignore[no-untyped-def]
    """The condition numbers (N,) of the planar constraints at N redundancy vectors r (N, 3)."""
    local = np.empty((3, 2))
    for n in range(r.shape[0]):
        for i in range(3):
            x, y, _ = local_tip(PLAT, i, r[n, i])
            local[i, 0], local[i, 1] = x, y
        out[n] = condition_at(PLAT, local)


@kernel(f"void({_A1}, {_A2}, {_A3})")
def local_tips_many(PLAT, r, out):  # type: ignore[no-untyped-def]
    """The spherical joints in the platform frame (N, 3, 3) of N redundancy vectors r (N, 3)."""
    for n in range(r.shape[0]):
        local_tips(PLAT, r[n], out[n])


# ------------------------------------------------------------------------------ velocities and statics
@kernel()
def leg_frame(PLAT, i, p, Q, sx, sy, sz):  # type: ignore[no-untyped-def]
    """(u_i, c_i) at the tip s_i: PA1 u_i = a_i / |a_i| with a_i = (p + Q b_i) - s_i and c_i = d s_i / d beta_i
    = a_i x q_z; PA2/PA3 u_i = Q n_i, c_i = Q t_i (velocity_kinematics docstring)."""
    wx, wy, wz = Q[0, 2], Q[1, 2], Q[2, 2]
    if PLAT[REV] != 0.0:
        bx, by, bz = PLAT[B3 + 3 * i], PLAT[B3 + 3 * i + 1], PLAT[B3 + 3 * i + 2]
        ax = (p[0] + (Q[0, 0] * bx + Q[0, 1] * by + Q[0, 2] * bz)) - sx
        ay = (p[1] + (Q[1, 0] * bx + Q[1, 1] * by + Q[1, 2] * bz)) - sy
        az = (p[2] + (Q[2, 0] * bx + Q[2, 1] * by + Q[2, 2] * bz)) - sz
        norm = math.sqrt(ax * ax + ay * ay + az * az)
        return (ax / norm, ay / norm, az / norm), (ay * wz - az * wy, az * wx - ax * wz, ax * wy - ay * wx)
    o = 3 * i
    nx, ny, nz = PLAT[N3 + o], PLAT[N3 + o + 1], PLAT[N3 + o + 2]
    tx, ty, tz = PLAT[T3 + o], PLAT[T3 + o + 1], PLAT[T3 + o + 2]
    return ((Q[0, 0] * nx + Q[0, 1] * ny + Q[0, 2] * nz, Q[1, 0] * nx + Q[1, 1] * ny + Q[1, 2] * nz,
             Q[2, 0] * nx + Q[2, 1] * ny + Q[2, 2] * nz),
            (Q[0, 0] * tx + Q[0, 1] * ty + Q[0, 2] * tz, Q[1, 0] * tx + Q[1, 1] * ty + Q[1, 2] * tz,
             Q[2, 0] * tx + Q[2, 1] * ty + Q[2, 2] * tz))


@kernel(f"void({_A1}, {_A1}, {_A2}, {_A1}, {_A2}, boolean, {_A1})")
def platform_jacobian(PLAT, p, Q, r, s, use_s, out):  # type: ignore[no-untyped-def]
    """K of eq. 7 (36, row-major), then u, v, w, lever s_i - p, c_i = d s_i / d r_i (9 each, rows) into out
    (81,), at the pose (p, Q, r) with the tips s (3, 3) when use_s, else the tips of the pose."""
    tips = s
    if not use_s:
        tips = np.empty((3, 3))
        platform_tips(PLAT, p, Q, r, tips)
    wx, wy, wz = Q[0, 2], Q[1, 2], Q[2, 2]
    for i in range(3):
        sx, sy, sz = tips[i, 0], tips[i, 1], tips[i, 2]
        lx, ly, lz = sx - p[0], sy - p[1], sz - p[2]
        (ux, uy, uz), (cx, cy, cz) = leg_frame(PLAT, i, p, Q, sx, sy, sz)
        k = 12 * i
        out[k], out[k + 1], out[k + 2] = ux, uy, uz
        out[k + 3], out[k + 4], out[k + 5] = ly * uz - lz * uy, lz * ux - lx * uz, lx * uy - ly * ux
        out[k + 6], out[k + 7], out[k + 8] = wx, wy, wz
        out[k + 9], out[k + 10], out[k + 11] = ly * wz - lz * wy, lz * wx - lx * wz, lx * wy - ly * wx
        o = 3 * i
        out[36 + o], out[37 + o], out[38 + o] = ux, uy, uz
        out[45 + o], out[46 + o], out[47 + o] = wy * uz - wz * uy, wz * ux - wx * uz, wx * uy - wy * ux
        out[54 + o], out[55 + o], out[56 + o] = wx, wy, wz
        out[63 + o], out[64 + o], out[65 + o] = lx, ly, lz
        out[72 + o], out[73 + o], out[74 + o] = cx, cy, cz


@kernel()
def basis(wx, wy, wz):  # type: ignore[no-untyped-def]
    """e1 = w x (the base axis least aligned with w), e2 = w x e1: with w an orthogonal basis (e1, e2, w)."""
    awx, awy, awz = abs(wx), abs(wy), abs(wz)
    if awx <= awy and awx <= awz:
        e1x, e1y, e1z = 0.0, wz, -wy
    elif awy <= awz:
        e1x, e1y, e1z = -wz, 0.0, wx
    else:
        e1x, e1y, e1z = wy, -wx, 0.0
    return (e1x, e1y, e1z), (wy * e1z - wz * e1y, wz * e1x - wx * e1z, wx * e1y - wy * e1x)


@kernel()
def k_blocks(PLAT, p, Q, tips, e1, e2, frames, blocks):  # type: ignore[no-untyped-def]
    """frames (3, 9) = u_i, c_i, lever_i at the tips (leg_frame), then frame_blocks."""
    for i in range(3):
        sx, sy, sz = tips[i, 0], tips[i, 1], tips[i, 2]
        (ux, uy, uz), (cx, cy, cz) = leg_frame(PLAT, i, p, Q, sx, sy, sz)
        f = frames[i]
        f[0], f[1], f[2], f[3], f[4], f[5] = ux, uy, uz, cx, cy, cz
        f[6], f[7], f[8] = sx - p[0], sy - p[1], sz - p[2]
    frame_blocks(frames, Q[0, 2], Q[1, 2], Q[2, 2], e1, e2, blocks)


@kernel()
def frame_blocks(frames, wx, wy, wz, e1, e2, blocks):  # type: ignore[no-untyped-def]
    """K of eq. 7 in the basis (e1, e2, w): blocks (27,) rows of W3 (on b3, a1, a2), U3 (on b1, b2, a3) and X
    (u rows on b3, a1, a2) of each leg, from frames (3, 9) u_i, c_i, lever_i. With p' = b1 e1 + b2 e2 + b3 w
    and omega = a1 e1 + a2 e2 + a3 w, K's w rows hold (b3, a1, a2) only (computed_torque docstring)."""
    e1x, e1y, e1z = e1
    e2x, e2y, e2z = e2
    ww = wx * wx + wy * wy + wz * wz
    for i in range(3):
        f = frames[i]
        ux, uy, uz, lx, ly, lz = f[0], f[1], f[2], f[6], f[7], f[8]
        mx, my, mz = ly * uz - lz * uy, lz * ux - lx * uz, lx * uy - ly * ux  # l_i x u_i
        o = 9 * i
        blocks[o] = ww
        blocks[o + 1] = lx * e2x + ly * e2y + lz * e2z
        blocks[o + 2] = -ww * (lx * e1x + ly * e1y + lz * e1z)
        blocks[o + 3] = ux * e1x + uy * e1y + uz * e1z
        blocks[o + 4] = ux * e2x + uy * e2y + uz * e2z
        blocks[o + 5] = mx * wx + my * wy + mz * wz
        blocks[o + 6] = ux * wx + uy * wy + uz * wz
        blocks[o + 7] = mx * e1x + my * e1y + mz * e1z
        blocks[o + 8] = mx * e2x + my * e2y + mz * e2z


@kernel()
def block_inverses(blocks):  # type: ignore[no-untyped-def]
    """(ok, W3^-1, U3^-1) of k_blocks' blocks; ok False when det W3 det U3 (a multiple of det K) is zero."""
    b = blocks
    dw, Wi = inv3(b[0], b[1], b[2], b[9], b[10], b[11], b[18], b[19], b[20])
    du, Ui = inv3(b[3], b[4], b[5], b[12], b[13], b[14], b[21], b[22], b[23])
    return dw != 0.0 and du != 0.0, Wi, Ui


@kernel()
def twist(blocks, Wi, Ui, e1, e2, w, yu, yw):  # type: ignore[no-untyped-def]
    """The twist (p', omega) with K [p'; omega] = [u_i.s_i', w_i.s_i'] (eq. 6): (b3, a1, a2) = W3^-1 y_w,
    (b1, b2, a3) = U3^-1 (y_u - X (b3, a1, a2))."""
    b3 = Wi[0] * yw[0] + Wi[1] * yw[1] + Wi[2] * yw[2]
    a1 = Wi[3] * yw[0] + Wi[4] * yw[1] + Wi[5] * yw[2]
    a2 = Wi[6] * yw[0] + Wi[7] * yw[1] + Wi[8] * yw[2]
    y0 = yu[0] - (blocks[6] * b3 + blocks[7] * a1 + blocks[8] * a2)
    y1 = yu[1] - (blocks[15] * b3 + blocks[16] * a1 + blocks[17] * a2)
    y2 = yu[2] - (blocks[24] * b3 + blocks[25] * a1 + blocks[26] * a2)
    b1 = Ui[0] * y0 + Ui[1] * y1 + Ui[2] * y2
    b2 = Ui[3] * y0 + Ui[4] * y1 + Ui[5] * y2
    a3 = Ui[6] * y0 + Ui[7] * y1 + Ui[8] * y2
    e1x, e1y, e1z = e1
    e2x, e2y, e2z = e2
    wx, wy, wz = w
    return ((b1 * e1x + b2 * e2x + b3 * wx, b1 * e1y + b2 * e2y + b3 * wy, b1 * e1z + b2 * e2z + b3 * wz),
            (a1 * e1x + a2 * e2x + a3 * wx, a1 * e1y + a2 * e2y + a3 * wy, a1 * e1z + a2 * e2z + a3 * wz))


@kernel()
def redundancy_rate(f, w, pdot, omega, sdx, sdy, sdz):  # type: ignore[no-untyped-def]
    """(r_i', v_i . c_i): r_i' = v_i.(s_i' - p' - omega x l_i) / v_i.c_i, v_i = w x u_i, frames f (9,)."""
    ux, uy, uz, cx, cy, cz, lx, ly, lz = f[0], f[1], f[2], f[3], f[4], f[5], f[6], f[7], f[8]
    wx, wy, wz = w
    ox, oy, oz = omega
    vx, vy, vz = wy * uz - wz * uy, wz * ux - wx * uz, wx * uy - wy * ux
    relx = sdx - pdot[0] - (oy * lz - oz * ly)
    rely = sdy - pdot[1] - (oz * lx - ox * lz)
    relz = sdz - pdot[2] - (ox * ly - oy * lx)
    vc = vx * cx + vy * cy + vz * cz
    return (vx * relx + vy * rely + vz * relz) / vc, vc


@kernel(f"boolean({_A2}, float64, float64, float64, {_A2}, {_A1})")
def platform_velocity(frames, wx, wy, wz, s_dot, out):  # type: ignore[no-untyped-def]
    """(p', omega, r') into out (9,) from the tip velocities s_dot (3, 3), with the frames (3, 9) u_i, c_i,
    lever_i and w = q_z of the pose (platform_jacobian's); False when K is singular."""
    w = (wx, wy, wz)
    e1, e2 = basis(wx, wy, wz)
    blocks = np.empty(27)
    frame_blocks(frames, wx, wy, wz, e1, e2, blocks)
    ok, Wi, Ui = block_inverses(blocks)
    if not ok:
        return False
    yu = np.empty(3)
    yw = np.empty(3)
    for i in range(3):
        f = frames[i]
        yu[i] = f[0] * s_dot[i, 0] + f[1] * s_dot[i, 1] + f[2] * s_dot[i, 2]
        yw[i] = wx * s_dot[i, 0] + wy * s_dot[i, 1] + wz * s_dot[i, 2]
    pdot, omega = twist(blocks, Wi, Ui, e1, e2, w, yu, yw)
    for a in range(3):
        out[a], out[3 + a] = pdot[a], omega[a]
    for i in range(3):
        out[6 + i], _ = redundancy_rate(frames[i], w, pdot, omega, s_dot[i, 0], s_dot[i, 1], s_dot[i, 2])
    return True
