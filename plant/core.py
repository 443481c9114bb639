"""Plant layer, the core every machine's MuJoCo plant shares: the step status, the checks that make any
anomaly a latched plant fault (a bad torque input, a new MuJoCo warning, a MuJoCo reset behind our back), the
drives' motor adapters, and the period/timestep ratio. It never talks to a bus, reads a clock or logs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from hilgate.errors import ConfigError


@dataclass(frozen=True)
class PlantStatus:
    """Result of one `advance()`: ok, or not ok with a reason that names what failed."""

    ok: bool
    reason: str = ""


PLANT_OK = PlantStatus(True, "")


def compute_substeps(period_s: float, timestep_s: float) -> int:
    """Number of physics steps per control period; the period must be a whole number of timesteps.

    Raises ConfigError (like dm_control's compute_n_steps) for a non-positive value or a ratio that is not
    an integer to within 1e-9 relative.
    """
    if not (math.isfinite(period_s) and period_s > 0.0):
        raise ConfigError(f"period_s (={period_s!r}) must be a positive number of seconds")
    if not (math.isfinite(timestep_s) and timestep_s > 0.0):
        raise ConfigError(f"timestep_s (={timestep_s!r}) must be a positive number of seconds")
    ratio = period_s / timestep_s
    n = round(ratio)
    if n < 1 or abs(ratio - n) > 1e-9 * max(1.0, ratio):
        raise ConfigError(
            f"control period_s (={period_s!r}) is not a whole number of physics timestep_s "
            f"(={timestep_s!r}): ratio {ratio!r}; choose a timestep that divides the period"
        )
    return int(n)


class MotorAxis:
    """The AxisLoad of one drive: motor i of a plant, whose joint coordinate q (qpos address `qadr`, dof
    `vadr`) gives the motor angle (home + q) x scale (a ball screw: scale = 2 pi / lead; a direct drive: 1).

    Cycle methods: `read()` -> (motor angle rad, velocity rad/s) at the current state (after a plant fault:
    the last good state, so that a drive never sees NaN); `apply_torque(torque_nm)` stores the motor torque
    for the next `advance()` (a bad value becomes a plant fault at the next advance, never raises);
    `set_holding_brake(engaged)` engages / releases the motor's holding brake from the next `advance()` on.
    """

    __slots__ = ("_plant", "motor", "_qadr", "_vadr", "_scale", "_home")

    def __init__(self, plant: MujocoPlant, motor: int, qadr: int, vadr: int, *, scale: float = 1.0,
                 home: float = 0.0) -> None:
        self._plant = plant
        self.motor = motor
        self._qadr = qadr
        self._vadr = vadr
        self._scale = scale
        self._home = home

    def read(self) -> tuple[float, float]:
        qpos, qvel = self._plant.motor_state()
        if self._scale == 1.0 and self._home == 0.0:
            return float(qpos[self._qadr]), float(qvel[self._vadr])
        return (self._home + float(qpos[self._qadr])) * self._scale, float(qvel[self._vadr]) * self._scale

    def apply_torque(self, torque_nm: float) -> None:
        self._plant._store_torque(self.motor, torque_nm)

    def set_holding_brake(self, engaged: bool) -> None:
        self._plant._set_brake(self.motor, engaged)

    def bank_link(self) -> tuple[MujocoPlant, int, int, float, float, int, float]:
        """What a bank of drives (`drives.bank`) needs to do `read` and `apply_torque` of this motor in one
        compiled call with the plant's other motors: (the plant, whose `motor_state()` gives the state arrays
        `read` reads now and `motor_torques` the array `apply_torque` stores a valid torque in; qpos address,
        dof address, scale, home, motor index, the largest valid |torque|). An invalid torque (not finite, or
        beyond it) goes through `apply_torque`, which makes it the plant fault."""
        p = self._plant
        return p, self._qadr, self._vadr, self._scale, self._home, self.motor, p._torque_limit_nm


class MujocoPlant:
    """What every plant's `advance()` relies on. A subclass sets, before calling `_init_core`: `model`,
    `data`, `timestep_s`, `substeps`; and it provides `_set_brake(i, engaged)` and `motor_label(i)`.

    Inputs: motor torques through `_store_torque(i, torque)` (validated against the peak torque, a bad one
    latched as an input fault for the next advance). Outputs: `status`, `faulted`, `time_s`."""

    fault_prefix = "plant"
    model: Any
    data: Any
    timestep_s: float
    substeps: int
    # the state now and the last good state (what the drives read after a fault), set by the subclass
    _qpos: np.ndarray
    _qvel: np.ndarray
    _good_qpos: np.ndarray
    _good_qvel: np.ndarray

    def _init_core(self, *, n_motors: int, peak_torque_nm: float, torque_tolerance_rel: float) -> None:
        self._peak_nm = float(peak_torque_nm)
        self._torque_limit_nm = self._peak_nm * (1.0 + torque_tolerance_rel)
        self._ctrl = self.data.ctrl
        self._fault: PlantStatus | None = None
        self._pending: str | None = None
        self._steps = 0
        self._half_step_s = 0.5 * self.timestep_s
        self._warning_count = self.data.warning.number
        self._warnings0 = self._warning_count.tobytes()
        self._warnings0_counts = self._warning_count.copy()  # the same, as the compiled checks take it
        self._n_motors = n_motors

    def _reset_core(self) -> None:
        """After a reset of the MuJoCo state: no fault, no pending input, steps and warnings from here."""
        self._fault = None
        self._pending = None
        self._steps = 0
        self._warnings0 = self._warning_count.tobytes()
        self._warnings0_counts[:] = self._warning_count

    def motor_state(self) -> tuple[np.ndarray, np.ndarray]:
        """(qpos, qvel) the motors' `read` reads now: the state, or after a fault the last good state."""
        return (self._qpos, self._qvel) if self._fault is None else (self._good_qpos, self._good_qvel)

    @property
    def motor_torques(self) -> np.ndarray:
        """The array `_store_torque` stores a valid torque in (MuJoCo's ctrl)."""
        return self._ctrl  # type: ignore[no-any-return]

    def motor_label(self, i: int) -> str:
        return f"motor {i}"

    def _set_brake(self, i: int, engaged: bool) -> None:
        raise NotImplementedError

    # -- inputs --------------------------------------------------------------------------------------------
    def _store_torque(self, i: int, torque_nm: float) -> None:
        try:
            tau = float(torque_nm)
        except (TypeError, ValueError):
            self._input_fault(f"torque of {self.motor_label(i)} is not a number: {torque_nm!r}")
            self._ctrl[i] = 0.0
            return
        if not math.isfinite(tau):
            self._input_fault(f"non-finite torque {tau!r} N m on {self.motor_label(i)}")
            self._ctrl[i] = 0.0
        elif abs(tau) > self._torque_limit_nm:
            self._input_fault(
                f"torque {tau:.6g} N m on {self.motor_label(i)} exceeds the motor peak {self._peak_nm:g} N m")
            self._ctrl[i] = 0.0
        else:
            self._ctrl[i] = tau

    def _store_torques(self, torques_nm: Any) -> None:
        """All the motor torques (N m) for the next advance(); a bad input is a plant fault."""
        try:
            t = np.asarray(torques_nm, dtype=float)
        except (TypeError, ValueError):
            self._input_fault("torque input is not numeric")
            return
        if t.shape != (self._n_motors,):
            self._input_fault(f"torque input has shape {t.shape}, expected ({self._n_motors},)")
            return
        for i in range(self._n_motors):
            self._store_torque(i, float(t[i]))

    def _input_fault(self, reason: str) -> None:
        if self._pending is None:
            self._pending = reason

    # -- the checks of a step --------------------------------------------------------------------------------
    def _step_fault(self) -> str | None:
        """After the physics steps of a period: a new MuJoCo warning, or simulated time not where the step
        count says (MuJoCo reset the simulation). Two C-level comparisons; the diagnosis only on a trip."""
        if self._warning_count.tobytes() != self._warnings0:
            return self._warning_reason()
        return self._time_fault()

    def _time_fault(self) -> str | None:
        """Simulated time not where the step count says (MuJoCo reset the simulation), or None."""
        t = self.data.time
        if abs(t - self._steps * self.timestep_s) > self._half_step_s:
            return (f"simulated time {t:.6f} s is not {self._steps} steps of {self.timestep_s} s "
                    "(MuJoCo reset the simulation)")
        return None

    def _latch(self, reason: str) -> PlantStatus:
        self._fault = PlantStatus(False, f"{self.fault_prefix}: {reason}")
        return self._fault

    def _warning_reason(self) -> str:
        now = self.data.warning.number
        before = np.frombuffer(self._warnings0, dtype=now.dtype)
        parts = [f"{mujoco.mjtWarning(i).name} x{int(now[i] - before[i])} "
                 f"(info {int(self.data.warning.lastinfo[i])})" for i in range(len(now)) if now[i] != before[i]]
        return f"MuJoCo warning at t = {self.data.time:.6f} s: " + ", ".join(parts)

    # -- outputs ---------------------------------------------------------------------------------------------
    @property
    def faulted(self) -> bool:
        return self._fault is not None

    @property
    def status(self) -> PlantStatus:
        """The latched fault, or ok."""
        return self._fault if self._fault is not None else PLANT_OK

    @property
    def time_s(self) -> float:
        """Simulated time since the last reset (s)."""
        return float(self.data.time)
