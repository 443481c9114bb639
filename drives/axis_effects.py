"""Drive side, the per-SYNC numerics of a servo axis as a bench drive has them: encoder, velocity estimate,
current loop, motor torque, SYNC jitter.

`EffectsServoAxis` is `drives.axis.ServoAxis` with what a real servo drive and its motor put between the
CANopen objects and the plant (each a field of `drives.drive.DriveParameters`, with its source; each off
exactly at its `IDEAL_DRIVE` value). Like the ideal axis it decides nothing of the state machine, sends no
frame, reads no clock (time is its drive's `now_s`) and never raises for a failing load. Its numerics are the
kernels of `drives.axis_kernels` (the one implementation of each formula; the state of the axis is one row of
float64, `ST`, which the attributes below read and write, so that the bank of a bus (`drives.bank`) steps it in
place with the other axes of the bus); random numbers come from blocks drawn ahead.

The model, per SYNC k (period T from 0x60C2, else 0x1006, the instant kT where the plant has its state):

- Encoder. The drive's count of the rotor angle theta: x = theta * counts_per_rad + e(x) + n, counts =
  round(x), with the cyclic error e(x) = A sin(pi/2 x + phi) (one quadrature cycle = 4 counts) and a Gaussian
  noise n drawn per sample.
- Sampling. The drive samples at the SYNC, kT + delta_k (delta_k the SYNC jitter, uniform in [0, J)):
  position actual 0x6064 is the count of theta(kT) + omega(kT) delta_k (the rotor moved on meanwhile: the
  plant's motion, not a measurement of velocity). Its velocity estimator keeps the SYNC grid, as a drive's
  own clock does: v_k = v_(k-1) + alpha ((c_k - c_(k-1)) / T - v_(k-1)), c the counts at kT, alpha = 1 -
  exp(-2 pi f_v T) (a first-order low-pass, exactly discretised), and 0x606C = round(v_k). The plant's
  velocity never enters it. While no SYNC comes (a lost SYNC: a braking ramp runs on the drive's ticks), the
  estimator samples on the ticks once a SYNC is half a period overdue, over the time that passed.
- Current loop. The target torque becomes a current reference r (N*m at the nominal Kt), clipped to 0x6072,
  the motor peak and the drive's current limit (peak current x Kt). The current i follows r as a first-order
  lag (time constant tau_c = 1 / (2 pi f_c)) behind a delay d = current_loop_delay_s + delta_k: over [kT, kT +
  d) it still follows the previous reference. The plant holds one torque per period (one MuJoCo step per
  period on the hybrid rig), so the drive gives it the exact mean of i over the period: the impulse, hence
  the velocity at every period end, is exact; the position differs by the first moment of the profile within
  the period, a bounded offset (tests/unit/test_drive_effects.py measures it against a finely stepped
  current: below a tenth of a count for the hybrid's rotor inertia). Torque actual 0x6077 is that mean current
  times the nominal Kt (what the drive measures). The lag and the delay act in the synchronous step of cyclic
  synchronous torque; a torque applied outside it (a braking ramp, an SDO write of 0x6071, a state change)
  reaches the current at once.
- Motor. tau = clip(i_mean (Kt_true / Kt) (1 + r_rip sin(6 p theta_m + phi_r)) + c sin(N_cog theta_m + phi_c),
  +-peak torque), theta_m = theta + omega T / 2 (the angle mid-period), Kt_true / Kt = 1 + u tol (u uniform in
  [-1, 1] per drive), N_cog = lcm(2 p, slots). With the power stage off the torque is 0.
- The braking loops (quick stop, halt, fault reaction) use the drive's own estimate and its quantised angle.

Per-drive draws come from numpy generators seeded with (effects_seed, node id, stream): the torque-constant
factor and the three phases from stream 0, the encoder noise from stream 1, the jitter from stream 2.
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from drives import axis_kernels as K
from drives.axis import ServoAxis
from drives.load import AxisLoad
from hilgate.compiled import compile_all

_TWO_PI = 2.0 * math.pi
_BLOCK = K.BLOCK


class EffectParameters(Protocol):
    """What the effects axis reads of `drives.drive.DriveParameters` (read-only)."""

    @property
    def effects_seed(self) -> int: ...

    @property
    def velocity_from_positions(self) -> bool: ...

    @property
    def velocity_filter_hz(self) -> float: ...

    @property
    def encoder_noise_counts(self) -> float: ...

    @property
    def encoder_cyclic_error_counts(self) -> float: ...

    @property
    def current_loop_bandwidth_hz(self) -> float: ...

    @property
    def current_loop_delay_s(self) -> float: ...

    @property
    def torque_constant_nm_a(self) -> float: ...

    @property
    def peak_current_a(self) -> float: ...

    @property
    def torque_constant_tolerance_rel(self) -> float: ...

    @property
    def motor_pole_pairs(self) -> int: ...

    @property
    def motor_slots(self) -> int: ...

    @property
    def torque_ripple_rel(self) -> float: ...

    @property
    def cogging_torque_nm(self) -> float: ...

    @property
    def sync_jitter_s(self) -> float: ...


class _Clock(Protocol):
    now_s: float


class _Field:
    """An attribute of the axis held in its state row (`EffectsServoAxis.rows`: column `column` of ST)."""

    __slots__ = ("column",)

    def __init__(self, column: int) -> None:
        self.column = column

    def __get__(self, axis: Any, owner: type | None = None) -> Any:
        if axis is None:
            return self
        return axis.rows[0].item(0, self.column)

    def __set__(self, axis: Any, value: float) -> None:
        axis.rows[0][0, self.column] = value


class _Block:
    """Random numbers of one stream of an axis, drawn `_BLOCK` at a time into row 0 of the axis's `values`
    array (and `derived`, a function of them, beside it), read at the index in column `column` of its state
    row: `refill()` draws the next block when the index has reached `_BLOCK` (the kernels report it), `take()`
    reads one (outside the synchronous step)."""

    __slots__ = ("_axis", "_draw", "_derive", "_values", "_derived", "_column")

    def __init__(self, axis: EffectsServoAxis, draw: Callable[[int], Any], values: int, column: int,
                 derive: Callable[[Any], Any] | None = None, derived: int = 0) -> None:
        self._axis = axis
        self._draw = draw
        self._derive = derive
        self._values = values  # index of the values array in `axis.rows`
        self._derived = derived
        self._column = column
        self._fill()

    def _fill(self) -> None:
        rows = self._axis.rows
        drawn = self._draw(_BLOCK)
        rows[self._values][0, :] = drawn
        if self._derive is not None:
            rows[self._derived][0, :] = self._derive(drawn)
        rows[0][0, self._column] = 0.0

    def refill(self) -> None:
        """The next block, if this one is used up."""
        if self._axis.rows[0].item(0, self._column) >= _BLOCK:
            self._fill()

    def take(self) -> float:
        rows = self._axis.rows
        i = int(rows[0].item(0, self._column))
        value: float = rows[self._values].item(0, i)
        rows[0][0, self._column] = i + 1
        self.refill()
        return value


def _stream(seed: int, node_id: int, stream: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(node_id), stream]))


def new_rows(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The state arrays of n axes, n rows each: (state ST, noise block, jitter block, jitter's current-loop
    factor block)."""
    return np.zeros((n, K.ST_SIZE)), np.zeros((n, _BLOCK)), np.zeros((n, _BLOCK)), np.zeros((n, _BLOCK))


def new_io(n: int) -> tuple[array, array, np.ndarray, np.ndarray]:
    """The inputs (IN) and outputs (OUT) of the kernels for n axes: Python `array`s of floats, which the caller
    reads and writes (a Python float each, no numpy scalar), and the 2-d numpy views of them the kernels take."""
    ins = array("d", bytes(8 * K.IN_SIZE * n))
    outs = array("d", bytes(8 * K.OUT_SIZE * n))
    return ins, outs, np.frombuffer(ins).reshape(n, K.IN_SIZE), np.frombuffer(outs).reshape(n, K.OUT_SIZE)


def new_bank(n: int) -> tuple[np.ndarray, Any]:
    """The array of a bank of n axes (`drives.bank`: one row each, `axis_kernels.B_` layout, zeros) and a flat
    view of it, which the caller reads and writes by `row * BANK_SIZE + column` (a Python float each, no numpy
    scalar)."""
    bank = np.zeros((n, K.BANK_SIZE))
    flat = memoryview(bank).cast("B").cast("d")  # type: ignore[arg-type]  # (a numpy array is a buffer)
    return bank, flat


def bank_rows(bank: np.ndarray, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """An axis's `rows` (state, noise, jitter, jitter factor) in row i of a bank's array: views."""
    return (bank[i:i + 1, K.B_ST:K.B_IN], bank[i:i + 1, K.B_NOISE:K.B_JITTER],
            bank[i:i + 1, K.B_JITTER:K.B_JITTER_EXP], bank[i:i + 1, K.B_JITTER_EXP:K.BANK_SIZE])


class EffectsServoAxis(ServoAxis):
    """A `ServoAxis` with the bench effects (see the module docstring for the model).

    Inputs and outputs as `ServoAxis`; besides, `clock` (the drive: its `now_s` is the time of the SYNC or
    tick being handled), `node_id` (mixed into the seed) and `params` (`EffectParameters`). Outputs also:
    `kt_factor` (the motor's true / nominal torque constant), `velocity_estimate_rad_s`, `sync_offset_s` (this
    SYNC's jitter). Inside the cycle: `sample`, `follow_target_sync`, `follow_target`, `set_torque`,
    `set_torque_off`, `braking_torque`, `velocity`. `rows` (state, noise, jitter, jitter factor: one row each)
    is where the numeric state is; `move_rows` puts it into rows of a bank's arrays (`drives.bank`), and
    `finish_sample` / `finish_follow` turn a kernel's output row into the process values.
    """

    __slots__ = ("rows", "_io", "_noise", "_jitter", "_jitter_s", "_i_limit_nm", "_noise_sigma")

    # the state the kernels work on (ST), ServoAxis's part of it included
    counts_per_rad = _Field(K.CPR)
    permille_to_nm = _Field(K.PERMILLE_TO_NM)
    nm_to_permille = _Field(K.NM_TO_PERMILLE)
    _held_angle = _Field(K.HELD_ANGLE)
    _held_velocity = _Field(K.HELD_VELOCITY)
    _held_t = _Field(K.HELD_T)
    _hold_s = _Field(K.HOLD_S)
    _cyc_amp = _Field(K.CYC_AMP)
    _cyc_phase = _Field(K.CYC_PHASE)
    _tau_s = _Field(K.TAU_S)
    _estimating = _Field(K.ESTIMATING)
    _cycle_period_s = _Field(K.CYCLE_PERIOD)
    _filter_w = _Field(K.FILTER_W)
    _delay_s = _Field(K.DELAY_S)
    _dynamic = _Field(K.DYNAMIC)
    _limit_nm = _Field(K.LIMIT_NM)
    kt_factor = _Field(K.KT)
    _rip = _Field(K.RIP)
    _rip_order = _Field(K.RIP_ORDER)
    _rip_phase = _Field(K.RIP_PHASE)
    _cog = _Field(K.COG)
    _cog_order = _Field(K.COG_ORDER)
    _cog_phase = _Field(K.COG_PHASE)
    _peak_nm = _Field(K.PEAK)
    _period_s = _Field(K.PERIOD)
    _inv_period = _Field(K.INV_PERIOD)
    _half_period = _Field(K.HALF_PERIOD)
    _gap_lo = _Field(K.GAP_LO)
    _gap_hi = _Field(K.GAP_HI)
    _alpha = _Field(K.ALPHA)
    _a_delay = _Field(K.A_DELAY)
    _exp_period = _Field(K.EXP_PERIOD)
    _tau_k = _Field(K.TAU_K)
    _sync_t = _Field(K.SYNC_T)
    _est_t = _Field(K.EST_T)
    _est_counts = _Field(K.EST_COUNTS)
    _est_v = _Field(K.EST_V)
    _est_primed = _Field(K.EST_PRIMED)
    _cl_i0 = _Field(K.CL_I0)
    _cl_r0 = _Field(K.CL_R0)
    _cl_i1 = _Field(K.CL_I1)
    _cl_r1 = _Field(K.CL_R1)
    _theta_mid = _Field(K.THETA_MID)
    _delta_s = _Field(K.DELTA_S)
    _delta_exp = _Field(K.DELTA_EXP)

    def __init__(self, load: AxisLoad, counters: Any, *, counts_per_turn: int, peak_torque_nm: float,
                 braking_damping_nms: float, standstill_velocity_rad_s: float, braking_integral_per_s: float,
                 clock: _Clock, node_id: int, params: EffectParameters) -> None:
        compile_all(("drives.axis_kernels",))  # (once: every kernel ready before any cycle)
        self.rows: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] = new_rows(1)
        st = self.rows[0]
        self._io = new_io(1)  # (the per-node calls' own IN / OUT)
        super().__init__(load, counters, counts_per_turn=counts_per_turn, peak_torque_nm=peak_torque_nm,
                         braking_damping_nms=braking_damping_nms,
                         standstill_velocity_rad_s=standstill_velocity_rad_s,
                         braking_integral_per_s=braking_integral_per_s, clock=clock)
        p = params
        draws = _stream(p.effects_seed, node_id, 0).uniform(size=4)  # always four, in this order
        # encoder
        self._cyc_amp = float(p.encoder_cyclic_error_counts)
        self._cyc_phase = _TWO_PI * float(draws[1])
        self._noise_sigma = float(p.encoder_noise_counts)
        sigma = self._noise_sigma
        noise_rng = _stream(p.effects_seed, node_id, 1)
        self._noise = (_Block(self, lambda n: noise_rng.standard_normal(n) * sigma, 1, K.NOISE_NEXT)
                       if sigma > 0.0 else None)
        jitter_rng = _stream(p.effects_seed, node_id, 2)
        self._jitter_s = float(p.sync_jitter_s)
        jitter = self._jitter_s
        bandwidth = float(p.current_loop_bandwidth_hz)
        self._tau_s = 1.0 / (_TWO_PI * bandwidth) if bandwidth > 0.0 else 0.0
        tau = self._tau_s
        # the jitter delta and, beside it, exp(-delta / tau): the current loop's factor of this SYNC's delay
        self._jitter = _Block(self, lambda n: jitter_rng.uniform(0.0, jitter, n), 2, K.JITTER_NEXT,
                              (lambda d: np.exp(-d / tau)) if tau > 0.0 else None, 3) if jitter > 0.0 else None
        st[0, K.NOISE_ON] = 1.0 if self._noise is not None else 0.0
        st[0, K.JITTER_ON] = 1.0 if self._jitter is not None else 0.0
        # velocity estimator
        self._estimating = bool(p.velocity_from_positions)
        self._filter_w = _TWO_PI * float(p.velocity_filter_hz)
        # current loop
        self._delay_s = float(p.current_loop_delay_s)
        self._dynamic = self._tau_s > 0.0 or self._delay_s > 0.0 or self._jitter is not None
        kt = float(p.torque_constant_nm_a)
        self._i_limit_nm = float(p.peak_current_a) * kt if p.peak_current_a > 0.0 else math.inf
        # motor
        self.kt_factor = 1.0 + float(p.torque_constant_tolerance_rel) * (2.0 * float(draws[0]) - 1.0)
        self._rip = float(p.torque_ripple_rel)
        self._rip_order = 6.0 * p.motor_pole_pairs
        self._rip_phase = _TWO_PI * float(draws[2])
        self._cog = float(p.cogging_torque_nm)
        self._cog_order = float(math.lcm(2 * p.motor_pole_pairs, p.motor_slots))
        self._cog_phase = _TWO_PI * float(draws[3])
        self._peak_nm = float(peak_torque_nm)
        self._limit_nm = 0.0
        self._cycle_period_s = 0.0
        self._set_period(0.0)
        self._delta_exp = 1.0
        self.reset_effects()

    def move_rows(self, rows: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]) -> None:
        """Hold the numeric state in `rows` from now on (one row each of a bank's state, noise, jitter and
        jitter factor arrays: views), with what it holds now."""
        for new, old in zip(rows, self.rows, strict=True):
            new[...] = old
        self.rows = rows

    def refill_blocks(self) -> None:
        """The random blocks a kernel used up, drawn again (before the next kernel call)."""
        if self._noise is not None:
            self._noise.refill()
        if self._jitter is not None:
            self._jitter.refill()

    # ======================================================================================================
    # settings (outside the cycle)
    # ======================================================================================================
    def reset_effects(self) -> None:
        """Power-on / reset node: no sample yet, no current."""
        super().reset_effects()
        self._est_t = -math.inf
        self._sync_t = -math.inf
        self._est_primed = False
        self._est_counts = 0
        self._est_v = 0.0
        self._cl_i0 = self._cl_r0 = self._cl_i1 = self._cl_r1 = 0.0
        self._theta_mid = 0.0
        self._delta_s = 0.0

    def set_cycle_period(self, period_s: float) -> None:
        """The set points' period (0x60C2, else 0x1006; s; 0 = not set: the period is then measured between
        SYNCs): the constants of the estimator and of the current loop's profile."""
        self._cycle_period_s = period_s if period_s > 0.0 else 0.0
        self._set_period(self._cycle_period_s)

    def _set_period(self, period_s: float) -> None:
        """The period in use (0x1006, or measured; 0 = none yet) and its constants."""
        K.set_period(self.rows[0], period_s)

    def set_torque_scale(self, rated_torque_mnm: int, max_torque_permille: int) -> None:
        super().set_torque_scale(rated_torque_mnm, max_torque_permille)
        limit = self.torque_limit_nm
        self._limit_nm = self._i_limit_nm if self._i_limit_nm < limit else limit

    @property
    def velocity_estimate_rad_s(self) -> float:
        """The drive's own velocity estimate (rad/s)."""
        return self._est_v / self.counts_per_rad

    @property
    def sync_offset_s(self) -> float:
        """The jitter of the last SYNC: its sampling instant after the SYNC grid (s)."""
        return self._delta_s

    # ======================================================================================================
    # the synchronous step (every SYNC)
    # ======================================================================================================
    def sample(self) -> bool:
        """The SYNC's input step: position actual latched at the SYNC (with its jitter), the velocity estimate
        stepped; the current loop's last period committed. False (the values kept) for a failing load."""
        ins, outs, inputs, out = self._io
        try:
            ins[K.IN_ANGLE], ins[K.IN_VELOCITY] = self.load_read()
        except Exception:  # a failing load (or one that returns no pair of numbers)
            return False
        ins[K.IN_READ_OK] = 1.0
        st, noise, jitter, jitter_exp = self.rows
        if K.sample_rows(st, inputs, float(self._clock.now_s), noise, jitter, jitter_exp, out):
            self.refill_blocks()
        return self.finish_sample(outs[K.OUT_STATUS], outs[K.OUT_POSITION], outs[K.OUT_SPEED])

    def finish_sample(self, status: float, position: float, speed: float) -> bool:
        """A sample kernel's outputs (OUT_STATUS, OUT_POSITION, OUT_SPEED): position and velocity actual;
        False when the sample failed."""
        if status:
            return False
        self.position_actual = int(position)  # (in int32 already: the kernel wraps and clamps as store_actuals)
        self.velocity_actual = int(speed)
        return True

    def follow_target_sync(self) -> None:
        """The SYNC's output step in cyclic synchronous torque: the target torque through the current loop over
        the coming period, the motor's torque on the load; statusword pattern and torque actual with it."""
        ins, outs, inputs, out = self._io
        ins[K.IN_TARGET] = self.target_torque
        ins[K.IN_FOLLOW] = 1.0
        K.follow_rows(self.rows[0], inputs, out)
        self.finish_follow(outs[K.OUT_TORQUE], outs[K.OUT_TORQUE_ACTUAL], outs[K.OUT_LIMITED])

    def finish_follow(self, torque: float, torque_actual: float, limited: float, stored: float = 0.0) -> None:
        """A follow kernel's outputs (OUT_TORQUE, OUT_TORQUE_ACTUAL, OUT_LIMITED, OUT_STORED): statusword
        pattern, torque actual, the torque on the load (`stored`: the kernel stored it in the load's array
        already, as `apply_torque` would have)."""
        self.statusword = self.sw_limited if limited else self.sw_following
        self.torque_actual = int(torque_actual)
        if stored:
            self.torque_nm = torque
        else:
            self.apply_torque(torque)

    # ======================================================================================================
    # outside the synchronous step
    # ======================================================================================================
    def refresh(self) -> bool:
        """An SDO read: position actual counted from the angle now (no noise drawn, no jitter), velocity actual
        the estimate (or the load's, not estimating). The estimator and the current loop are not stepped."""
        try:
            angle, velocity = self.load_read()
            counted, x = K.encoder(self.rows[0], float(angle))
            if not counted:
                return False
            position = round(x)
            speed = round(self._est_v) if self._estimating else round(velocity * self.counts_per_rad)
            if velocity - velocity != 0.0:
                return False
        except Exception:
            return False
        self.store_actuals(position, speed)
        return True

    def follow_target(self) -> None:
        """Cyclic synchronous torque outside the synchronous step (a state change, an SDO write): the clipped
        target reaches the current at once; the motor's torque on the load."""
        r = self.clipped_target(self._limit_nm)
        self._cl_i1 = self._cl_r1 = r
        self._apply_now(r)

    def set_torque(self, torque_nm: float) -> None:
        """A torque that does not follow the target (a braking ramp), clipped to the current limit, reaching
        the current at once; the motor's torque on the load, torque actual the drive's view of it."""
        r = torque_nm
        limit = self._i_limit_nm
        if r > limit:
            r = limit
        elif r < -limit:
            r = -limit
        self._cl_i1 = self._cl_r1 = r
        self._apply_now(r)
        self.torque_actual = self.permille(r)

    def set_torque_off(self) -> None:
        """The power stage off: no current, no torque (cogging included: the holding brake holds the motor)."""
        self._cl_i1 = self._cl_r1 = 0.0
        self.apply_torque(0.0)
        self.torque_actual = 0

    def _apply_now(self, current_nm: float) -> None:
        """The motor's torque for a current (N*m at the nominal Kt) at the rotor's angle now, on the load."""
        try:
            theta = float(self.load_read()[0])
        except Exception:
            theta = self._theta_mid
        self.apply_torque(K.motor_torque(self.rows[0], current_nm, theta))

    # -- the braking loops on the drive's own estimate ------------------------------------------------------
    def _tick_sample(self) -> None:
        """On a tick (a braking ramp): a sample of the estimator when no SYNC brought one for 1.5 periods
        (a lost SYNC); else nothing."""
        now = self._clock.now_s
        if self._est_primed and not now - self._est_t >= 1.5 * self._period_s:
            return
        try:
            counted, x = K.encoder(self.rows[0], float(self.load_read()[0]))
            if not counted:
                return
            if self._noise is not None:
                x += self._noise.take()
            counts = round(x)
        except Exception:  # a broken load: the estimate stays
            return
        K.tick_estimate(self.rows[0], float(counts), float(now))

    def velocity(self) -> float:
        """The drive's velocity estimate (rad/s), or the load's when not estimating; NaN when the load fails."""
        if not self._estimating:
            return super().velocity()
        self._tick_sample()
        return self._est_v / self.counts_per_rad

    def start_braking(self) -> None:
        """A braking ramp begins: its integral from zero, from the drive's own (quantised) angle."""
        if not self._estimating:
            super().start_braking()
            return
        self._tick_sample()
        self._brake_integral_rad = 0.0
        self._brake_last_angle = self._est_counts / self.counts_per_rad if self._est_primed else math.nan

    def braking_torque(self, limit_nm: float) -> tuple[float, bool]:
        """The braking loop of `ServoAxis`, on the drive's estimate and quantised angle when estimating."""
        if not self._estimating:
            return super().braking_torque(limit_nm)
        self._tick_sample()
        if not self._est_primed:
            return 0.0, False
        cpr = self.counts_per_rad
        return self._braking_from(self._est_counts / cpr, self._est_v / cpr, limit_nm)
