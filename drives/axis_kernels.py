"""Drive side, the compiled numerics of a bench servo axis (`drives.axis_effects`): the one implementation of the
encoder, SYNC jitter, velocity estimator, current loop and motor formulas, as numba kernels (`hilgate.compiled`)
over rows of plain float64 arrays, one row per axis, so that one call steps every axis of a bus (`drives.bank`)
or a single one (the axis's own methods, on its own row). No I/O, no clock, no object; a kernel never raises
(a failing input is a status). The model is described in `drives.axis_effects`; the former pure-Python code is
the test oracle in tests/oracles/drive_axis.py.

Layouts: `ST` the state of an axis (float64, ST_SIZE: its constants, the period's constants, the estimator,
the current loop, the sample held for the braking loop, the indices of its random blocks); `IN` a SYNC's inputs
(angle, velocity, whether the load read succeeded, target torque, whether the output step runs); `OUT` its
outputs (status, position and velocity actual as integral floats in int32 range (wrapped, clamped), torque on the
load, torque actual, whether clipped, whether the torque was stored). Random numbers come from blocks of BLOCK
values drawn ahead (rows of the `noise`, `jitter` and `jitter_exp` arrays; the drawing stays in Python): the
kernels return how many blocks they used up, which the caller refills before the next call. A bank of axes
(`drives.bank`) holds all of one axis in one row of one array (`B_` layout: ST, IN, OUT, the link to its load's
arrays, the three blocks), so that its kernels (`sample_bank`, `follow_bank`) take one array, not six; the axis's
own arrays are views of that row. Integers are exact in a float64 below 2^53 and rounding is `np.rint` (half to
even, as Python's `round`).
"""

from __future__ import annotations

import math

import numpy as np

from hilgate.compiled import kernel

BLOCK = 2048  # random numbers drawn at a time

# ---- ST: one axis's state ------------------------------------------------------------------------------
# constants (set outside the cycle)
(CPR, CYC_AMP, CYC_PHASE, NOISE_ON, JITTER_ON, TAU_S, ESTIMATING, CYCLE_PERIOD, FILTER_W, DELAY_S, DYNAMIC,
 PERMILLE_TO_NM, NM_TO_PERMILLE, LIMIT_NM, KT, RIP, RIP_ORDER, RIP_PHASE, COG, COG_ORDER, COG_PHASE,
 PEAK) = range(22)
# the period in use and its constants (`set_period`)
(PERIOD, HOLD_S, INV_PERIOD, HALF_PERIOD, GAP_LO, GAP_HI, ALPHA, PF_A, PF_B, PF_CA, PF_CB, PF_SHARE, A_DELAY,
 EXP_PERIOD, TAU_K) = range(22, 37)
# what changes every SYNC
(SYNC_T, EST_T, EST_COUNTS, EST_V, EST_PRIMED, CL_I0, CL_R0, CL_I1, CL_R1, THETA_MID, DELTA_S, DELTA_EXP,
 HELD_ANGLE, HELD_VELOCITY, HELD_T, NOISE_NEXT, JITTER_NEXT) = range(37, 54)
ST_SIZE = 54
# ---- IN / OUT: a SYNC's inputs and outputs -----------------------------------------------------------------
IN_ANGLE, IN_VELOCITY, IN_READ_OK, IN_TARGET, IN_FOLLOW = range(5)
IN_SIZE = 5
OUT_STATUS, OUT_POSITION, OUT_SPEED, OUT_TORQUE, OUT_TORQUE_ACTUAL, OUT_LIMITED, OUT_STORED = range(7)
OUT_SIZE = 7
# ---- a bank's row (`drives.bank`): everything of one axis in one row of one array, so that a kernel call for every
# axis of a bus takes one array: ST, IN, OUT, the axis's link to its load's arrays (set when the bank is built), its
# three random blocks
B_ST = 0
B_IN = B_ST + ST_SIZE
B_OUT = B_IN + IN_SIZE
B_LINK = B_OUT + OUT_SIZE
# the link: L_GATHER 1 = the sample reads angle and velocity from the state arrays the call is given (qpos at
# L_QADR, qvel at L_VADR, the motor's angle (home + q) * scale: `plant.core.MotorAxis.read`), else IN_ANGLE and
# IN_VELOCITY; L_SINK 1 = the output step stores a valid torque (finite, |torque| <= L_LIMIT) at L_MOTOR of the
# torque array (`plant.core.MujocoPlant._store_torque`; OUT_STORED says whether it did: an invalid torque takes
# the load's own path, which reports it)
L_GATHER, L_QADR, L_VADR, L_SCALE, L_HOME, L_SINK, L_MOTOR, L_LIMIT = range(8)
LINK_SIZE = 8
B_NOISE = B_LINK + LINK_SIZE
B_JITTER = B_NOISE + BLOCK
B_JITTER_EXP = B_JITTER + BLOCK
BANK_SIZE = B_JITTER_EXP + BLOCK
# sample status: OK; FAILED (the load failed or returned NaN/inf; the state kept but for the random numbers the
# sample had drawn when the value failed: none when the angle read failed or was infinite with a cyclic error,
# the noise when the counts were not finite, the noise and the jitter after)
OK, FAILED = 0.0, 1.0

_A2 = "float64[:, ::1]"
_HALF_PI = 1.5707963267948966
_INT32_MIN, _INT32_MAX, _TWO_32 = -2147483648.0, 2147483647.0, 4294967296.0


@kernel()
def current_loop_profile(delay_s, period_s, tau_s):  # type: ignore[no-untyped-def]
    """The current loop over one period T (> 0) whose reference changes from r0 to r after the delay d (clipped
    to T), from the current i0 at its start, as a first-order lag of time constant tau (0 = none):
    i(d) = r0 + (i0 - r0) a, i(T) = r + (i(d) - r) b, mean over T = r + (r0 - r) share + (i0 - r0) ca
    + (i(d) - r) cb. Returns (a, b, ca, cb, share)."""
    delay = delay_s if delay_s < period_s else period_s
    share = delay / period_s
    if tau_s > 0.0:
        a = math.exp(-delay / tau_s)
        b = math.exp(-(period_s - delay) / tau_s)
        k = tau_s / period_s
        return a, b, (1.0 - a) * k, (1.0 - b) * k, share
    # no lag: the reference steps at the delay
    return (1.0 if delay == 0.0 else 0.0), (1.0 if delay >= period_s else 0.0), 0.0, 0.0, share


@kernel()
def _motor(s, current_nm, theta):  # type: ignore[no-untyped-def]
    """The motor's torque for a current (N*m at the nominal Kt) at rotor angle theta (NaN: no ripple, no
    cogging): current x Kt_true/Kt x (1 + rip sin(rip_order theta + rip_phase)) + cog sin(cog_order theta +
    cog_phase), clipped to +-peak. `s` is the axis's state row."""
    tau = current_nm * s[KT]
    if theta == theta:
        if s[RIP] != 0.0:
            tau *= 1.0 + s[RIP] * math.sin(s[RIP_ORDER] * theta + s[RIP_PHASE])
        if s[COG] != 0.0:
            tau += s[COG] * math.sin(s[COG_ORDER] * theta + s[COG_PHASE])
    peak = s[PEAK]
    return peak if tau > peak else (-peak if tau < -peak else tau)


@kernel()
def _set_period(s, period_s):  # type: ignore[no-untyped-def]
    """The period in use (0x1006, or measured; 0 = none yet) and its constants, into the state row `s`."""
    s[PERIOD] = period_s
    s[HOLD_S] = 1.5 * period_s if period_s > 0.0 else 0.0
    if period_s <= 0.0:
        s[INV_PERIOD] = s[HALF_PERIOD] = s[ALPHA] = 0.0
        s[PF_A], s[PF_B], s[PF_CA], s[PF_CB], s[PF_SHARE] = 1.0, 0.0, 0.0, 0.0, 0.0
        s[GAP_LO], s[GAP_HI] = np.inf, 0.0  # (every estimator sample over the time it measures)
        return
    s[INV_PERIOD] = 1.0 / period_s
    s[HALF_PERIOD] = 0.5 * period_s
    s[GAP_LO], s[GAP_HI] = 0.5 * period_s, 1.5 * period_s
    s[ALPHA] = 1.0 - math.exp(-s[FILTER_W] * period_s)
    tau = s[TAU_S]
    s[PF_A], s[PF_B], s[PF_CA], s[PF_CB], s[PF_SHARE] = current_loop_profile(s[DELAY_S], period_s, tau)
    # with a jitter delta: a(delay + delta) = a(delay) exp(-delta / tau), b = exp(-T / tau) / a
    s[A_DELAY] = math.exp(-s[DELAY_S] / tau) if tau > 0.0 else 0.0
    s[EXP_PERIOD] = math.exp(-period_s / tau) if tau > 0.0 else 0.0
    s[TAU_K] = tau / period_s


@kernel()
def _estimate(s, counts, now, at_sync):  # type: ignore[no-untyped-def]
    """One sample of the velocity estimator (counts/s; the first one only primes it): after a primed one, at a
    SYNC one period later (0.5-1.5 periods) the low-pass on the difference over the period (alpha of the
    period); else, more than 1.5 periods (or, off a SYNC, any time > 0) later, over the time that passed. A
    second sample within half a period, or at no time, takes none."""
    if s[EST_PRIMED] != 0.0:
        v = s[EST_V]
        period_s = s[PERIOD]
        gap = now - s[EST_T]
        if period_s > 0.0 and gap < 1.5 * period_s and at_sync:
            if not gap >= 0.5 * period_s:
                return
            v = v + s[ALPHA] * ((counts - s[EST_COUNTS]) / period_s - v)
        elif gap > 0.0:
            a = 1.0 - math.exp(-s[FILTER_W] * gap)
            v = v + a * ((counts - s[EST_COUNTS]) / gap - v)
        else:
            return
        s[EST_V] = v
    s[EST_PRIMED] = 1.0
    s[EST_COUNTS] = counts
    s[EST_T] = now


@kernel()
def _encoder(s, angle):  # type: ignore[no-untyped-def]
    """(False, NaN) where Python's math.sin would raise (an infinite argument), else (True, x): the encoder's
    reading of the angle in counts before its noise, x = theta counts_per_rad + A sin(pi/2 x + phi)."""
    x = angle * s[CPR]
    amp = s[CYC_AMP]
    if amp != 0.0:
        arg = _HALF_PI * x + s[CYC_PHASE]
        if math.isinf(arg):
            return False, np.nan
        x += amp * math.sin(arg)
    return True, x


@kernel()
def _sample_one(s, angle, velocity, read_ok, now, noise, jitter, jitter_exp, out):  # type: ignore[no-untyped-def]
    """The SYNC's input step of one axis (state row `s`, its block rows, its output row): position actual
    latched at the SYNC (with its jitter), the velocity estimate stepped; the current loop's last period
    committed. Returns the number of blocks used up."""
    out[OUT_STATUS] = FAILED
    if read_ok == 0.0:
        return 0
    used = 0
    cpr = s[CPR]
    counted, x = _encoder(s, angle)
    if not counted:
        return 0  # (nothing drawn)
    if s[NOISE_ON] != 0.0:
        i = int(s[NOISE_NEXT])
        x += noise[i]
        s[NOISE_NEXT] = i + 1
        if i + 1 >= BLOCK:
            used += 1
    if not math.isfinite(x):
        return used
    counts = np.rint(x)
    if s[JITTER_ON] != 0.0:
        i = int(s[JITTER_NEXT])
        delta = jitter[i]
        if s[TAU_S] > 0.0:
            s[DELTA_EXP] = jitter_exp[i]
        s[JITTER_NEXT] = i + 1
        if i + 1 >= BLOCK:
            used += 1
        p = x + velocity * delta * cpr
        if not math.isfinite(p):
            return used
        position = np.rint(p)
    else:
        delta = 0.0
        position = counts
    if not math.isfinite(velocity):
        return used
    # the current loop's period that ends here is the one the next output step starts from
    s[CL_I0] = s[CL_I1]
    s[CL_R0] = s[CL_R1]
    s[THETA_MID] = angle + velocity * s[HALF_PERIOD]
    s[DELTA_S] = delta
    if s[CYCLE_PERIOD] == 0.0:  # 0x1006 not set: the period is the time since the last SYNC
        gap = now - s[SYNC_T]
        s[SYNC_T] = now
        if 0.0 < gap < np.inf and abs(gap - s[PERIOD]) > 1e-9 * gap:
            _set_period(s, gap)
    if s[ESTIMATING] != 0.0:
        gap = now - s[EST_T]
        if s[GAP_LO] <= gap < s[GAP_HI]:  # (the usual case: one period since the last sample)
            v = s[EST_V]
            v += s[ALPHA] * ((counts - s[EST_COUNTS]) * s[INV_PERIOD] - v)
            s[EST_V] = v
            s[EST_COUNTS] = counts
            s[EST_T] = now
        else:
            _estimate(s, counts, now, True)
            v = s[EST_V]
        speed = np.rint(v)
    else:  # (the braking loop holds the true state of the SYNC)
        speed = np.rint(velocity * cpr)
        s[HELD_ANGLE] = angle
        s[HELD_VELOCITY] = velocity
        s[HELD_T] = now
    out[OUT_STATUS] = OK
    # int32 as `drives.axis.ServoAxis.store_actuals` takes them: position wrapping around (its residue mod 2^32 in
    # [-2^31, 2^31): exact for integral floats, a floating remainder is exact), velocity clamped
    if not _INT32_MIN <= position <= _INT32_MAX:
        position = position % _TWO_32
        if position > _INT32_MAX:
            position -= _TWO_32
    if not _INT32_MIN <= speed <= _INT32_MAX:
        speed = _INT32_MAX if speed > 0.0 else _INT32_MIN
    out[OUT_POSITION] = position
    out[OUT_SPEED] = speed
    return used


@kernel()
def _follow_one(s, target, out):  # type: ignore[no-untyped-def]
    """The SYNC's output step of one axis in cyclic synchronous torque: the target torque (per mille) through
    the current loop over the coming period; the motor's torque, torque actual and whether clipped in `out`."""
    r = target * s[PERMILLE_TO_NM]
    limit = s[LIMIT_NM]
    clipped = False
    if not -limit <= r <= limit:
        r = limit if r > 0.0 else -limit
        clipped = True
    if s[DYNAMIC] != 0.0 and s[PERIOD] > 0.0:
        i0 = s[CL_I0]
        r0 = s[CL_R0]
        delta = s[DELTA_S]
        if delta != 0.0:  # this SYNC's own delay: `current_loop_profile(delay + delta)`, its exp drawn ahead
            d = s[DELAY_S] + delta
            a = s[A_DELAY] * s[DELTA_EXP]
            if d < s[PERIOD] and a > 1e-300:
                b = s[EXP_PERIOD] / a
                k = s[TAU_K]
                ca = (1.0 - a) * k
                cb = (1.0 - b) * k
                share = d * s[INV_PERIOD]
            else:  # (no lag, or a delay beyond the period)
                a, b, ca, cb, share = current_loop_profile(d, s[PERIOD], s[TAU_S])
        else:
            a, b, ca, cb, share = s[PF_A], s[PF_B], s[PF_CA], s[PF_CB], s[PF_SHARE]
        i_d = r0 + (i0 - r0) * a  # the current when the new reference takes over
        s[CL_I1] = r + (i_d - r) * b
        mean = r + (r0 - r) * share + (i0 - r0) * ca + (i_d - r) * cb
        permille = np.rint(mean * s[NM_TO_PERMILLE])
    else:
        mean = r
        s[CL_I1] = r
        permille = np.rint(r * s[NM_TO_PERMILLE]) if clipped else target
    s[CL_R1] = r
    out[OUT_TORQUE_ACTUAL] = 32767.0 if permille > 32767.0 else (-32768.0 if permille < -32768.0 else permille)
    out[OUT_LIMITED] = 1.0 if clipped else 0.0
    out[OUT_TORQUE] = _motor(s, mean, s[THETA_MID])


# -- the kernels called from Python (rows: every axis of a bus, or one) -----------------------------------
@kernel(f"int64({_A2}, {_A2}, float64, {_A2}, {_A2}, {_A2}, {_A2})")
def sample_rows(st, inputs, now, noise, jitter, jitter_exp, out):  # type: ignore[no-untyped-def]
    """`_sample_one` for every row; returns the number of random blocks used up (to refill)."""
    used = 0
    for i in range(st.shape[0]):
        row = inputs[i]
        used += _sample_one(st[i], row[IN_ANGLE], row[IN_VELOCITY], row[IN_READ_OK], now, noise[i], jitter[i],
                            jitter_exp[i], out[i])
    return used


@kernel(f"void({_A2}, {_A2}, {_A2})")
def follow_rows(st, inputs, out):  # type: ignore[no-untyped-def]
    """`_follow_one` for every row whose IN_FOLLOW is set."""
    for i in range(st.shape[0]):
        if inputs[i, IN_FOLLOW] != 0.0:
            _follow_one(st[i], inputs[i, IN_TARGET], out[i])


@kernel()
def _gather(link, qpos, qvel):  # type: ignore[no-untyped-def]
    """(angle, velocity) of a linked load from its state arrays, as `plant.core.MotorAxis.read` computes them."""
    q = qpos[int(link[L_QADR])]
    v = qvel[int(link[L_VADR])]
    scale = link[L_SCALE]
    home = link[L_HOME]
    if scale == 1.0 and home == 0.0:
        return q, v
    return (home + q) * scale, v * scale


@kernel(f"int64({_A2}, float64, float64[::1], float64[::1])")
def sample_bank(bank, now, qpos, qvel):  # type: ignore[no-untyped-def]
    """`_sample_one` for every row of a bank (B_ layout); a row whose IN_READ_OK is set and whose load is linked
    (L_GATHER) reads its angle and velocity from `qpos` / `qvel` first. Returns the number of random blocks used
    up (to refill)."""
    used = 0
    for i in range(bank.shape[0]):
        r = bank[i]
        read_ok = r[B_IN + IN_READ_OK]
        angle = r[B_IN + IN_ANGLE]
        velocity = r[B_IN + IN_VELOCITY]
        if read_ok != 0.0 and r[B_LINK + L_GATHER] != 0.0:
            angle, velocity = _gather(r[B_LINK:B_NOISE], qpos, qvel)
        used += _sample_one(r[B_ST:B_IN], angle, velocity, read_ok, now, r[B_NOISE:B_JITTER],
                            r[B_JITTER:B_JITTER_EXP], r[B_JITTER_EXP:BANK_SIZE], r[B_OUT:B_LINK])
    return used


@kernel(f"void({_A2}, float64[::1])")
def follow_bank(bank, torques):  # type: ignore[no-untyped-def]
    """`_follow_one` for every row of a bank whose IN_FOLLOW is set (cleared here); the torque of a row whose load
    is linked (L_SINK) stored in `torques` when it is valid (OUT_STORED)."""
    for i in range(bank.shape[0]):
        r = bank[i]
        if r[B_IN + IN_FOLLOW] == 0.0:
            continue
        r[B_IN + IN_FOLLOW] = 0.0
        out = r[B_OUT:B_LINK]
        _follow_one(r[B_ST:B_IN], r[B_IN + IN_TARGET], out)
        out[OUT_STORED] = 0.0
        if r[B_LINK + L_SINK] != 0.0:
            tau = out[OUT_TORQUE]
            if math.isfinite(tau) and abs(tau) <= r[B_LINK + L_LIMIT]:
                torques[int(r[B_LINK + L_MOTOR])] = tau
                out[OUT_STORED] = 1.0


@kernel(f"void({_A2}, float64)")
def set_period(st, period_s):  # type: ignore[no-untyped-def]
    """`_set_period` of row 0."""
    _set_period(st[0], period_s)


@kernel(f"Tuple((boolean, float64))({_A2}, float64)")
def encoder(st, angle):  # type: ignore[no-untyped-def]
    """`_encoder` of row 0 (an SDO read, a sample on a tick)."""
    return _encoder(st[0], angle)


@kernel(f"float64({_A2}, float64, float64)")
def motor_torque(st, current_nm, theta):  # type: ignore[no-untyped-def]
    """`_motor` of row 0."""
    return _motor(st[0], current_nm, theta)


@kernel(f"void({_A2}, float64, float64)")
def tick_estimate(st, counts, now):  # type: ignore[no-untyped-def]
    """`_estimate` of row 0 off a SYNC (on a tick, SYNC lost)."""
    _estimate(st[0], counts, now, False)


@kernel("UniTuple(float64, 5)(float64, float64, float64)")
def loop_profile(delay_s, period_s, tau_s):  # type: ignore[no-untyped-def]
    """`current_loop_profile` (for the tests and reports)."""
    return current_loop_profile(delay_s, period_s, tau_s)
