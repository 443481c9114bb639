"""Test oracle (the former pure-Python limit guards); no I/O, no state beyond a guard's own window.

`first_past_stop` is the executive's joint-limit check and `WindowGuard` the hybrid robot's workspace guard as
they were written with plain floats before hilgate.guard_kernels: the compiled kernels must give the same axis,
value and rate.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence


def first_past_stop(position: Sequence[float], velocity: Sequence[float], lo: Sequence[float],
                    hi: Sequence[float], t_r: float, k: float) -> int | None:
    """The first axis whose stopping point x + v (t_r + |v| k) is outside [lo, hi], or None."""
    for i, v in enumerate(velocity):
        stop = position[i] + v * (t_r + (v if v > 0.0 else -v) * k)
        if stop > hi[i] or stop < lo[i]:
            return i
    return None


class WindowGuard:
    """The stopping point of each value from its rate over the last `window` samples (a deque of lists)."""

    def __init__(self, lo: float, hi: float, t_r: float, k: float, rate: float, window: int) -> None:
        self.lo, self.hi, self.t_r, self.k, self.rate, self.window = lo, hi, t_r, k, rate, window
        self.hist: deque[list[float]] = deque(maxlen=window + 1)

    def reset(self) -> None:
        self.hist.clear()

    def __call__(self, r: list[float]) -> tuple[int, float, float] | None:
        """(index, value, rate) of the first value that cannot stop inside the limits, or None."""
        hist = self.hist
        hist.append(r)
        if len(hist) <= self.window:
            return None
        old = hist[0]
        for i, x in enumerate(r):
            v = (x - old[i]) * self.rate
            stop = x + v * (self.t_r + (v if v > 0.0 else -v) * self.k)
            if stop < self.lo or stop > self.hi:
                return i, x, v
        return None
