"""The hybrid robot's task-level guard: the platform's redundant parameters must be stopped inside their limits.

An executive guard (`hilgate.executive`, run inside the cycle after the task's step, never raises).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hilgate import guard_kernels as GK
from hilgate.compiled import compile_all, f64
from hilgate.executive import TaskStatus

_first_past_stop_of_rate = GK.first_past_stop_of_rate


class WorkspaceGuard:
    """Executive guard (inside the cycle, after the task's step): quick stop before the platform's redundant
    parameters (PA1: beta_i, PA2/PA3: d_i) leave their limits, from the task's pose estimate.

    The stopping point is r + v (t_r + |v| / 2a): v the rate of the estimate over the last `window` cycles
    (encoder quantisation makes a one-cycle difference noisy), t_r `reaction_s`, and a twice the largest
    acceleration of r in the planned test trajectory (at least the trajectory's own peak angular, PA1, or
    horizontal, PA2/PA3, acceleration), so that the planned motion itself, which stops short of the limits,
    is never refused. One compiled call a cycle (hilgate.guard_kernels.first_past_stop_of_rate, which keeps the
    window's estimates in a ring). Never raises; returns None (no fault) or a TaskStatus.
    """

    def __init__(self, task: Any, limits: tuple[float, float], *, period_s: float, reaction_s: float,
                 window: int = 8) -> None:
        self.lo, self.hi = float(limits[0]), float(limits[1])
        self.task = task
        self.period_s = period_s
        self.reaction_s = float(reaction_s)
        self.window = window
        r = np.asarray(task.test.r, dtype=float)
        acc = float(np.abs(np.diff(r, n=2, axis=0)).max()) / period_s**2 if len(r) > 2 else 0.0
        traj = task.config.trajectory  # the plan's own peak accelerations bound it from below
        floor = traj.angular_peak_acceleration_rad_s2 if self.hi - self.lo > 0.2 else \
            traj.horizontal_peak_acceleration_m_s2
        self.deceleration = 2.0 * max(acc, float(floor))
        n = r.shape[1] if r.ndim == 2 else 3  # (the platform's three)
        self._ring = np.zeros((window + 1, n))  # the last window + 1 estimates (first_past_stop_of_rate)
        self._state = np.zeros(GK.RATE_STATE)
        self._state[[GK.RATE, GK.LOW, GK.HIGH, GK.W_T_R, GK.W_K]] = (1.0 / (window * period_s), self.lo, self.hi,
                                                                     self.reaction_s, 0.5 / self.deceleration)
        self.trips = 0
        compile_all(("hilgate.guard_kernels",))

    def __call__(self, now_s: float, position_rad: np.ndarray, velocity_rad_s: np.ndarray) -> Any:
        pose = self.task.pose_est
        if pose is None:
            self._state[GK.HELD] = 0.0  # the window starts again
            return None
        try:
            i = _first_past_stop_of_rate(pose.r, self._ring, self._state)
        except TypeError:  # not a float64 array (the task's estimate is one): converted
            i = _first_past_stop_of_rate(f64(pose.r), self._ring, self._state)
        if i == -1:
            return None
        if i == -2:
            return TaskStatus(False, "limits", f"platform redundant parameters: {len(pose.r)} values, the guard "
                              f"watches {self._ring.shape[1]}")
        x, v = float(self._state[GK.FOUND_X]), float(self._state[GK.FOUND_V])
        self.trips += 1
        lo, hi, t_r = self.lo, self.hi, self.reaction_s
        return TaskStatus(False, "limits", f"platform redundant parameter {i + 1} at {x:.4g}, rate "
                          f"{v:.3g}/s cannot stop inside its limits [{lo:.4g}, {hi:.4g}] "
                          f"(reaction {t_r * 1000:.0f} ms, braking {self.deceleration:.3g}/s^2)")
