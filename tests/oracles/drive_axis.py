"""Test oracle, the former pure-Python implementation of the bench servo axis's per-SYNC numerics that the compiled
kernels of drives.axis_kernels are checked against (drives.axis_effects describes the model). `EffectsServoAxis`
here is the production axis with its synchronous step (`sample`, `follow_target_sync`) and its period's
constants (`_set_period`) done in Python on the same attributes, so that one axis of each kind, driven alike, can
be compared value by value.
"""

from __future__ import annotations

import math
from typing import Any

from drives import axis_effects
from drives import axis_kernels as K

_sin = math.sin
_exp = math.exp


def _take_pair(axis: axis_effects.EffectsServoAxis) -> tuple[float, float]:
    """The next jitter delta and its current-loop factor (the block's two rows at one index)."""
    st, _, jitter, jitter_exp = axis.rows
    i = int(st.item(0, K.JITTER_NEXT))
    delta, derived = jitter.item(0, i), jitter_exp.item(0, i)
    st[0, K.JITTER_NEXT] = i + 1
    axis.refill_blocks()
    return delta, derived


def current_loop_profile(delay_s: float, period_s: float, tau_s: float) -> tuple[float, float, float, float, float]:
    """The current loop over one period T (> 0) whose reference changes from r0 to r after the delay d (clipped
    to T), from the current i0 at its start, as a first-order lag of time constant tau (0 = none):
    i(d) = r0 + (i0 - r0) a, i(T) = r + (i(d) - r) b, mean over T = r + (r0 - r) share + (i0 - r0) ca
    + (i(d) - r) cb. Returns (a, b, ca, cb, share)."""
    delay = delay_s if delay_s < period_s else period_s
    share = delay / period_s
    if tau_s > 0.0:
        a = _exp(-delay / tau_s)
        b = _exp(-(period_s - delay) / tau_s)
        k = tau_s / period_s
        return a, b, (1.0 - a) * k, (1.0 - b) * k, share
    # no lag: the reference steps at the delay
    return (1.0 if delay == 0.0 else 0.0), (1.0 if delay >= period_s else 0.0), 0.0, 0.0, share


def motor_torque(current_nm: float, theta: float, kt_factor: float, rip: float, rip_order: float,
                 rip_phase: float, cog: float, cog_order: float, cog_phase: float, peak_nm: float) -> float:
    """The motor's torque for a current (N*m at the nominal Kt) at rotor angle theta (NaN: no ripple, no
    cogging): current x Kt_true/Kt x (1 + rip sin(rip_order theta + rip_phase)) + cog sin(cog_order theta +
    cog_phase), clipped to +-peak."""
    tau = current_nm * kt_factor
    if theta == theta:
        if rip:
            tau *= 1.0 + rip * _sin(rip_order * theta + rip_phase)
        if cog:
            tau += cog * _sin(cog_order * theta + cog_phase)
    return peak_nm if tau > peak_nm else (-peak_nm if tau < -peak_nm else tau)


def estimate_step(v: float, last_counts: int, last_t: float, counts: int, now: float, period_s: float,
                  alpha: float, filter_w: float, at_sync: bool) -> tuple[float, bool]:
    """One sample of the velocity estimator (counts/s) after a primed one: at a SYNC one period later (0.5-1.5
    periods) the low-pass on the difference over the period (alpha of the period); else, more than 1.5
    periods (or, off a SYNC, any time > 0) later, over the time that passed. Returns (estimate, whether the
    sample was taken: a second sample within half a period, or at no time, takes none)."""
    gap = now - last_t
    if period_s > 0.0 and gap < 1.5 * period_s and at_sync:
        if gap >= 0.5 * period_s:
            return v + alpha * ((counts - last_counts) / period_s - v), True
        return v, False
    if gap > 0.0:
        a = 1.0 - _exp(-filter_w * gap)
        return v + a * ((counts - last_counts) / gap - v), True
    return v, False


class EffectsServoAxis(axis_effects.EffectsServoAxis):
    """The bench axis with its synchronous step in Python (the oracle of the kernels)."""

    __slots__ = ()

    @property
    def _profile_fixed(self) -> tuple[float, float, float, float, float]:
        st = self.rows[0]
        return (st.item(0, K.PF_A), st.item(0, K.PF_B), st.item(0, K.PF_CA), st.item(0, K.PF_CB),
                st.item(0, K.PF_SHARE))

    @_profile_fixed.setter
    def _profile_fixed(self, value: tuple[float, float, float, float, float]) -> None:
        self.rows[0][0, K.PF_A:K.PF_SHARE + 1] = value

    def _set_period(self, period_s: float) -> None:
        """The period in use (0x1006, or measured; 0 = none yet) and its constants."""
        self._period_s = period_s
        self._hold_s = 1.5 * period_s if period_s > 0.0 else 0.0
        if period_s <= 0.0:
            self._inv_period = self._half_period = self._alpha = 0.0
            self._profile_fixed = (1.0, 0.0, 0.0, 0.0, 0.0)
            self._gap_lo, self._gap_hi = math.inf, 0.0  # (every estimator sample over the time it measures)
            return
        self._inv_period = 1.0 / period_s
        self._half_period = 0.5 * period_s
        self._gap_lo, self._gap_hi = 0.5 * period_s, 1.5 * period_s
        self._alpha = 1.0 - _exp(-self._filter_w * period_s)
        self._profile_fixed = current_loop_profile(self._delay_s, period_s, self._tau_s)
        # with a jitter delta: a(delay + delta) = a(delay) exp(-delta / tau), b = exp(-T / tau) / a
        tau = self._tau_s
        self._a_delay = _exp(-self._delay_s / tau) if tau > 0.0 else 0.0
        self._exp_period = _exp(-period_s / tau) if tau > 0.0 else 0.0
        self._tau_k = tau / period_s

    def sample(self) -> bool:
        """The SYNC's input step: position actual latched at the SYNC (with its jitter), the velocity estimate
        stepped; the current loop's last period committed. False (the values kept) for a failing load."""
        try:
            angle, velocity = self.load_read()
            cpr = self.counts_per_rad
            x = angle * cpr
            amp = self._cyc_amp
            if amp:
                x += amp * _sin(1.5707963267948966 * x + self._cyc_phase)
            block = self._noise
            if block is not None:
                x += block.take()
            counts = round(x)
            block = self._jitter
            if block is not None:
                delta, derived = _take_pair(self)
                if self._tau_s > 0.0:
                    self._delta_exp = derived
                position = round(x + velocity * delta * cpr)
            else:
                delta = 0.0
                position = counts
            if velocity - velocity != 0.0:  # NaN / inf: the load failed
                return False
        except Exception:  # NaN/inf (ValueError, OverflowError) or a failing load
            return False
        # the current loop's period that ends here is the one the next output step starts from
        self._cl_i0 = self._cl_i1
        self._cl_r0 = self._cl_r1
        self._theta_mid = angle + velocity * self._half_period
        self._delta_s = delta
        if self._estimating:
            now = self._clock.now_s
            if self._cycle_period_s == 0.0:
                self._measure_period(now)
            gap = now - self._est_t
            if self._gap_lo <= gap < self._gap_hi:  # (the usual case: one period since the last sample)
                v = self._est_v
                v += self._alpha * ((counts - self._est_counts) * self._inv_period - v)
                self._est_v = v
                self._est_counts = counts
                self._est_t = now
            else:
                self._step_estimate(counts, now, True)
                v = self._est_v
            speed = round(v)
        else:  # (the braking loop holds the true state of the SYNC: `ServoAxis.state`)
            now = self._clock.now_s
            if self._cycle_period_s == 0.0:
                self._measure_period(now)
            speed = round(velocity * cpr)
            self._held_angle = angle
            self._held_velocity = velocity
            self._held_t = now
        self.store_actuals(position, speed)
        return True

    def _step_estimate(self, counts: int, now: float, at_sync: bool) -> None:
        """One sample of the velocity estimator (`estimate_step`; the first one only primes it)."""
        if self._est_primed:
            v, taken = estimate_step(self._est_v, self._est_counts, self._est_t, counts, now, self._period_s,
                                     self._alpha, self._filter_w, at_sync)
            if not taken:
                return
            self._est_v = v
        self._est_primed = True
        self._est_counts = counts
        self._est_t = now

    def _measure_period(self, now: float) -> None:
        """0x1006 is not set: the period is the time since the last SYNC (its constants recomputed when it
        changes by more than rounding)."""
        gap = now - self._sync_t
        self._sync_t = now
        if 0.0 < gap < math.inf and abs(gap - self._period_s) > 1e-9 * gap:
            self._set_period(gap)

    def follow_target_sync(self) -> None:
        """The SYNC's output step in cyclic synchronous torque: the target torque through the current loop over
        the coming period, the motor's torque on the load; statusword pattern and torque actual with it."""
        target = self.target_torque
        r = target * self.permille_to_nm
        limit = self._limit_nm
        if -limit <= r <= limit:
            self.statusword = self.sw_following
            clipped = False
        else:
            r = limit if r > 0.0 else -limit
            self.statusword = self.sw_limited
            clipped = True
        if self._dynamic and self._period_s > 0.0:
            i0 = self._cl_i0
            r0 = self._cl_r0
            delta = self._delta_s
            if delta:  # this SYNC's own delay: `current_loop_profile(delay + delta)`, its exp drawn ahead
                d = self._delay_s + delta
                a = self._a_delay * self._delta_exp
                if d < self._period_s and a > 1e-300:
                    b = self._exp_period / a
                    k = self._tau_k
                    ca = (1.0 - a) * k
                    cb = (1.0 - b) * k
                    share = d * self._inv_period
                else:  # (no lag, or a delay beyond the period)
                    a, b, ca, cb, share = current_loop_profile(d, self._period_s, self._tau_s)
            else:
                a, b, ca, cb, share = self._profile_fixed
            i_d = r0 + (i0 - r0) * a  # the current when the new reference takes over
            self._cl_i1 = r + (i_d - r) * b
            mean = r + (r0 - r) * share + (i0 - r0) * ca + (i_d - r) * cb
            permille = round(mean * self.nm_to_permille)
            self.torque_actual = 32767 if permille > 32767 else (-32768 if permille < -32768 else permille)
        else:
            mean = r
            self._cl_i1 = r
            self.torque_actual = self.permille(r) if clipped else target
        self._cl_r1 = r
        torque = motor_torque(mean, self._theta_mid, self.kt_factor, self._rip, self._rip_order, self._rip_phase,
                              self._cog, self._cog_order, self._cog_phase, self._peak_nm)
        self.apply_torque(torque)



def gather(qpos: Any, qvel: Any, qadr: int, vadr: int, scale: float, home: float) -> tuple[float, float]:
    """A linked load's (angle, velocity) from the state arrays (plant.core.MotorAxis.read's formula), which the
    bank's sample kernel reads itself."""
    q, v = float(qpos[qadr]), float(qvel[vadr])
    if scale == 1.0 and home == 0.0:
        return q, v
    return (home + q) * scale, v * scale


def store_torque(torques: Any, motor: int, torque_nm: float, limit_nm: float) -> bool:
    """A torque into the torque array as plant.core.MujocoPlant._store_torque stores a valid one (finite, |torque|
    <= the limit); False, nothing stored, for an invalid one (the plant's own path reports it)."""
    if not math.isfinite(torque_nm) or abs(torque_nm) > limit_nm:
        return False
    torques[motor] = torque_nm
    return True
