"""Executive layer, the compiled part of the limit guards (hilgate.compiled, numba); no I/O, no clock, no bus.

It owns the stopping point, x + v (t_r + |v| k) with k = 1 / (2 a): where an axis at x moving at v comes to rest
after the reaction time t_r and braking at a (k = 0 for an extrapolation t_r ahead without braking), the one
implementation of that formula. `first_past_stop` judges axes from their measured velocities (the executive's
joint-limit guard, hilgate.guards); `first_past_stop_of_rate` from the rate of a signal over a window of
samples it keeps in a ring (the hybrid robot's workspace guard). NaN compares false: an axis without a value is
not judged. Each takes its settings in one array (fewer arguments: each costs the call about 0.1 us).
"""

from __future__ import annotations

from hilgate.compiled import kernel

_A1 = "float64[::1]"

# first_past_stop's settings: t_r, k, then per axis i its limits at LIMITS + 2 i (low, high)
T_R, K, LIMITS = 0, 1, 2
# first_past_stop_of_rate's state: samples held, rate, low, high (every value's), t_r, k, then the value and rate
# of the one that trips
HELD, RATE, LOW, HIGH, W_T_R, W_K, FOUND_X, FOUND_V, RATE_STATE = 0, 1, 2, 3, 4, 5, 6, 7, 8


@kernel()
def stopping_point(x, v, t_r, k):  # type: ignore[no-untyped-def]
    """x + v (t_r + |v| k)."""
    return x + v * (t_r + abs(v) * k)


@kernel(f"int64({_A1}, {_A1}, {_A1})")
def first_past_stop(x, v, settings):  # type: ignore[no-untyped-def]
    """The first axis i whose stopping point from x[i] at v[i] is outside its limits, -1 if none; -2 when x, v
    and the settings' limits are not of one length."""
    n = x.shape[0]
    if v.shape[0] != n or settings.shape[0] != LIMITS + 2 * n:
        return -2
    t_r, k = settings[T_R], settings[K]
    for i in range(n):
        stop = stopping_point(x[i], v[i], t_r, k)
        if stop > settings[LIMITS + 2 * i + 1] or stop < settings[LIMITS + 2 * i]:
            return i
    return -1


@kernel(f"int64({_A1}, float64[:, ::1], {_A1})")
def first_past_stop_of_rate(x, ring, state):  # type: ignore[no-untyped-def]
    """x (n,) is the next sample of a signal, number state[HELD] (0, 1, ...; counted here); ring (m, n) holds the
    last m samples (x is stored in row HELD % m). Once m samples are held, v = (x - the sample m - 1 before it) *
    state[RATE] (1 / (m - 1) periods) and the result is the first i whose stopping point from x[i] at v[i] is
    outside [state[LOW], state[HIGH]] (state[FOUND_X], state[FOUND_V]: its value and rate), else -1; -1 before.
    -2 (nothing stored) when the sizes differ."""
    m = ring.shape[0]
    n = x.shape[0]
    if ring.shape[1] != n or state.shape[0] < RATE_STATE or m < 2 or not state[HELD] >= 0.0:
        return -2
    held = int(state[HELD])
    state[HELD] = held + 1
    row = held % m
    for i in range(n):
        ring[row, i] = x[i]
    if held < m - 1:
        return -1
    old = (held + 1) % m
    rate, lo, hi, t_r, k = state[RATE], state[LOW], state[HIGH], state[W_T_R], state[W_K]
    for i in range(n):
        v = (x[i] - ring[old, i]) * rate
        stop = stopping_point(x[i], v, t_r, k)
        if stop > hi or stop < lo:
            state[FOUND_X] = x[i]
            state[FOUND_V] = v
            return i
    return -1
