"""Drive side, the per-SYNC numerics of one servo axis: encoder sample, CST torque, braking torque, its values.

The small separable unit under the CiA-402 servo profile (`drives.drive`): it holds the process values the
PDOs carry (controlword, statusword, target torque, torque / position / velocity actual, modes) and does the
arithmetic of a cycle on them - the load's angle and velocity quantised to counts, the latched target torque
applied with its limit, the braking velocity loop and the standstill test of a ramp. It must not
decide anything of the state machine (the profile sets the scales, the statusword patterns and which torque
applies), sends no frame, reads no clock (the time is its drive's `now_s`), never raises for a failing load (it
reports a status or counts).

The drive samples at SYNC (the design's timing model: the state at kT, then the TxPDO, then the torque). A
braking ramp (quick stop, halt, fault reaction) runs on the drive's ticks, which come at any time between two
SYNCs (in one process after the plant has stepped, across processes whenever frames arrive): while SYNCs come
it works on the state held from the last SYNC's sample, so that its torque and its standstill test (hence
torque actual and the statusword the next TxPDO carries) are those of the SYNC instants, whenever the ticks
come. Once no SYNC sampled for 1.5 periods (a lost SYNC; 0x1006 not set) the ramp reads the load on its ticks.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from drives.load import AxisLoad

_INT32_MIN, _INT32_MAX = -(1 << 31), (1 << 31) - 1
_INT16_MIN, _INT16_MAX = -(1 << 15), (1 << 15) - 1


class ServoAxis:
    """Process values and numerics of one axis.

    Inputs: the load (`read()`, `apply_torque()`), `target_torque` (per mille of the rated torque, set by the
    profile from an RPDO or SDO), the scales (`set_torque_scale`) and the CST statusword patterns
    (`sw_following` / `sw_limited`, set by the profile). Outputs: `position_actual` (counts, int32 wrap-around),
    `velocity_actual` (counts/s), `torque_nm` (applied to the load), `torque_actual` (per mille), `statusword`.
    Inside the cycle: `sample()` (the SYNC's input step), `follow_target_sync()` (the SYNC's output step in
    cyclic synchronous torque), `follow_target()` (the same outside the synchronous step), `braking_torque()`,
    `velocity()`, `set_torque()`, `set_torque_off()`. Outside it: `refresh()` (an SDO read of a process value),
    `set_cycle_period()` (the set points' period changed: 0x60C2, else 0x1006), `reset_effects()` (reset node).
    A failing load call is counted in `counters.load_errors` (`sample` reports it instead).

    This is the ideal axis: the plant's true velocity rounded to counts/s, the target torque applied exactly.
    `drives.axis_effects.EffectsServoAxis` is the bench drive on top of it.
    """

    __slots__ = (
        # the per-SYNC values first, in the order a SYNC uses them
        "load_read", "counts_per_rad", "position_actual", "velocity_actual", "target_torque", "permille_to_nm",
        "torque_limit_nm", "statusword", "sw_following", "sw_limited", "torque_actual", "torque_nm",
        "load_apply", "counters",
        # the others
        "controlword", "mode_of_operation", "mode_display", "nm_to_permille", "peak_torque_nm",
        "braking_damping_nms", "standstill_velocity_rad_s", "braking_integral_per_s", "_brake_integral_rad",
        "_brake_last_angle", "_clock", "_held_angle", "_held_velocity", "_held_t", "_hold_s",
    )

    def __init__(self, load: AxisLoad, counters: Any, *, counts_per_turn: int, peak_torque_nm: float,
                 braking_damping_nms: float, standstill_velocity_rad_s: float,
                 braking_integral_per_s: float = 0.0, clock: Any = None) -> None:
        self.load_read: Callable[[], tuple[float, float]] = load.read
        self.load_apply: Callable[[float], None] = load.apply_torque
        self.counters = counters  # has load_errors
        self.counts_per_rad = counts_per_turn / (2.0 * math.pi)
        self.peak_torque_nm = peak_torque_nm
        self.braking_damping_nms = braking_damping_nms
        self.standstill_velocity_rad_s = standstill_velocity_rad_s
        self.braking_integral_per_s = braking_integral_per_s
        self._brake_integral_rad = 0.0  # the integral of the velocity since the ramp began (its displacement)
        self._brake_last_angle = math.nan
        self.controlword = 0
        self.statusword = 0
        self.sw_following = 0
        self.sw_limited = 0
        self.target_torque = 0
        self.torque_actual = 0
        self.position_actual = 0
        self.velocity_actual = 0
        self.mode_of_operation = 0
        self.mode_display = 0
        self.torque_nm = 0.0  # torque applied to the load now
        self.permille_to_nm = 0.0
        self.nm_to_permille = 0.0
        self.torque_limit_nm = 0.0
        # the state the last SYNC sampled (the braking loop's input while SYNCs come); `clock` has `now_s` (the
        # drive; None: no clock, the braking loop reads the load on every call)
        self._clock = clock
        self._held_angle = self._held_velocity = math.nan
        self._held_t = -math.inf
        self._hold_s = 0.0  # 1.5 periods of 0x1006 (0: not set, nothing held)

    def set_torque_scale(self, rated_torque_mnm: int, max_torque_permille: int) -> None:
        """Motor rated torque 0x6076 (mN*m; below 1 taken as 1) and max torque 0x6072 (per mille of it): the
        scale of target / actual torque and the limit (at most the motor's peak)."""
        rated_mnm = max(rated_torque_mnm, 1)
        self.permille_to_nm = rated_mnm * 1e-6
        self.nm_to_permille = 1e6 / rated_mnm
        limit = max_torque_permille * self.permille_to_nm
        self.torque_limit_nm = min(limit, self.peak_torque_nm)

    def sample(self) -> bool:
        """Position actual (counts, int32 wrap-around) and velocity actual (counts/s, clamped) from the load;
        False (the values kept) when the load returned NaN/inf or failed: a sensor fault."""
        try:
            angle, velocity = self.load_read()
            position = round(angle * self.counts_per_rad)
            speed = round(velocity * self.counts_per_rad)
        except Exception:  # NaN/inf (ValueError, OverflowError) or a failing load
            return False
        self.store_actuals(position, speed)
        clock = self._clock
        if clock is not None:
            self._held_angle = angle
            self._held_velocity = velocity
            self._held_t = clock.now_s
        return True

    def refresh(self) -> bool:
        """An SDO read of position or velocity actual (outside the synchronous step): the values now; False
        as `sample`. (The state held for the braking loop stays the SYNC's.)"""
        held = self._held_angle, self._held_velocity, self._held_t
        ok = self.sample()
        self._held_angle, self._held_velocity, self._held_t = held
        return ok

    def set_cycle_period(self, period_s: float) -> None:
        """The period of the set points (0x60C2, else 0x1006; s; 0 = not set) changed: how long a SYNC's sample
        holds."""
        self._hold_s = 1.5 * period_s if period_s > 0.0 else 0.0

    def state(self) -> tuple[float, float]:
        """(angle rad, velocity rad/s) the braking loop works on: the last SYNC's sample while it is less than
        1.5 periods old, else the load's now. Raises as the load's read does."""
        clock = self._clock
        if clock is not None and clock.now_s - self._held_t < self._hold_s:
            return self._held_angle, self._held_velocity
        angle, velocity = self.load_read()
        return float(angle), float(velocity)

    def reset_effects(self) -> None:
        """Reset node: the state of the bench effects back to power-on (the ideal axis has none but the
        sample held for the braking loop)."""
        self._held_t = -math.inf

    def follow_target(self) -> None:
        """Cyclic synchronous torque: the target torque, clipped to the limit, on the load; the statusword
        pattern `sw_following` (or `sw_limited` when clipped) and torque actual with it."""
        torque = self.clipped_target(self.torque_limit_nm)
        self.apply_torque(torque)

    follow_target_sync = follow_target  # (the ideal axis has no current loop: the same step at SYNC)

    def store_actuals(self, position: int, speed: int) -> None:
        """Position actual (int32, wrapping around as a drive's counter does) and velocity actual (clamped to
        int32) from counts."""
        if not _INT32_MIN <= position <= _INT32_MAX:
            position = (position - _INT32_MIN) % (1 << 32) + _INT32_MIN
        if not _INT32_MIN <= speed <= _INT32_MAX:
            speed = _INT32_MAX if speed > 0 else _INT32_MIN
        self.position_actual = position
        self.velocity_actual = speed

    def apply_torque(self, torque_nm: float) -> None:
        """`torque_nm` on the load (a failing load counted, never raised into the cycle)."""
        self.torque_nm = torque_nm
        try:
            self.load_apply(torque_nm)
        except Exception:
            self.counters.load_errors += 1

    def clipped_target(self, limit: float) -> float:
        """The target torque in N*m clipped to +-`limit`; sets the statusword pattern (`sw_following`, or
        `sw_limited` when clipped) and torque actual with it."""
        target = self.target_torque
        torque = target * self.permille_to_nm
        if -limit <= torque <= limit:
            self.statusword = self.sw_following
            self.torque_actual = target
            return torque
        torque = limit if torque > 0.0 else -limit
        self.statusword = self.sw_limited
        self.torque_actual = self.permille(torque)
        return torque

    def set_torque(self, torque_nm: float) -> None:
        """A torque that does not follow the target (braking, or 0 with the power stage off) on the load."""
        self.apply_torque(torque_nm)
        self.torque_actual = self.permille(torque_nm)

    def set_torque_off(self) -> None:
        """The power stage is off (or drives no torque): 0 on the load."""
        self.set_torque(0.0)

    def velocity(self) -> float:
        """The velocity (rad/s) the braking loop works on (`state`); NaN when the load fails."""
        try:
            return self.state()[1]
        except Exception:  # a broken load must not stop the drive's own reaction
            return math.nan

    def start_braking(self) -> None:
        """A braking ramp (or halt) begins here: its velocity loop's integral starts at zero."""
        self._brake_integral_rad = 0.0
        try:
            self._brake_last_angle = self.state()[0]
        except Exception:
            self._brake_last_angle = math.nan

    def braking_torque(self, limit_nm: float) -> tuple[float, bool]:
        """The braking velocity loop toward standstill, -D * (omega + w_i * integral of omega), clipped to
        +-limit_nm, and whether standstill is reached; (0, False) when the velocity is unknown.

        The integral (the displacement since `start_braking`, accumulated from the load's angle, so calling
        this twice in one tick adds nothing) holds a constant load (a carriage under gravity) still where
        damping alone would let it sink at tau_load / D; it is not accumulated while the torque is clipped."""
        try:
            angle, velocity = self.state()
        except Exception:  # a broken load must not stop the drive's own reaction
            return 0.0, False
        return self._braking_from(angle, velocity, limit_nm)

    def _braking_from(self, angle: float, velocity: float, limit_nm: float) -> tuple[float, bool]:
        """`braking_torque` from an angle and a velocity (the load's, or the drive's own estimate)."""
        if velocity != velocity:
            return 0.0, False
        integral = self._brake_integral_rad
        last = self._brake_last_angle
        if angle == angle:
            if last == last:
                integral += angle - last
            self._brake_last_angle = angle
        torque = -self.braking_damping_nms * (velocity + self.braking_integral_per_s * integral)
        if torque > limit_nm:
            torque = limit_nm
        elif torque < -limit_nm:
            torque = -limit_nm
        else:
            self._brake_integral_rad = integral  # (anti-windup: kept only while not clipped)
        return torque, self.at_standstill(velocity)

    def at_standstill(self, velocity: float) -> bool:
        """Whether a braking ramp at this velocity is complete."""
        return abs(velocity) <= self.standstill_velocity_rad_s

    def permille(self, torque_nm: float) -> int:
        """A torque in per mille of the rated torque, saturated to INTEGER16."""
        permille = round(torque_nm * self.nm_to_permille)
        return _INT16_MAX if permille > _INT16_MAX else (_INT16_MIN if permille < _INT16_MIN else permille)
