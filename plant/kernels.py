"""Plant layer, the compiled part of a plant's period (hilgate.compiled, numba): the work around `mj_step` that
ran as several numpy operations and binding calls per physics step. No MuJoCo call, no bus, no clock.

- `stribeck_speeds` / `stribeck_limits`: the two halves of plant.friction's friction limits around the
  exponential, which stays numpy's (`np.exp` on the whole array): numba's scalar exp differs from numpy's
  vectorised one in the last bit for about one value in a hundred, and the plant's trajectory would follow;
  the rest is the same operations in the same order, so the limits are bit for bit the former ones.
- `step_checks`: after the physics steps of a period, the snapshot of (qpos, qvel) (what mj_getState with
  qpos | qvel writes), whether it is finite, whether MuJoCo's warning counters moved, and whether the
  equality rows' residuals pass the prefilter of the constraint check (sum of squares against a bound).
"""

from __future__ import annotations

import math

from hilgate.compiled import kernel

#: step_checks results, in the order the plant reports them
STEP_OK, STEP_NONFINITE, STEP_WARNING, STEP_CONSTRAINT = 0, 1, 2, 3


@kernel("void(float64[::1], int64[::1], float64[::1], float64[::1])")
def stribeck_speeds(qvel, dofs, neg_inv_v2, out):  # type: ignore[no-untyped-def]
    """out[k] = v * v * neg_inv_v2[k] with v the velocity of dof dofs[k]: the exponent of the Stribeck term."""
    for k in range(dofs.shape[0]):
        v = qvel[dofs[k]]
        out[k] = v * v * neg_inv_v2[k]


@kernel("void(float64[::1], int64[::1], float64[::1], float64[::1], float64[::1])")
def stribeck_limits(e, dofs, extra, base, frictionloss):  # type: ignore[no-untyped-def]
    """frictionloss[dofs[k]] = e[k] * extra[k] + base[k] (e: the exponential of the Stribeck term)."""
    for k in range(dofs.shape[0]):
        frictionloss[dofs[k]] = e[k] * extra[k] + base[k]


@kernel("int64(float64[::1], float64[::1], float64[::1], int32[:], int32[::1], float64[::1], int64, float64)")
def step_checks(qpos, qvel, snapshot, warnings, warnings0, efc_pos, ne, prefilter2):  # type: ignore[no-untyped-def]
    """Copy qpos then qvel into `snapshot`; STEP_NONFINITE if their sum of squares is not finite, else
    STEP_WARNING if `warnings` (MuJoCo's counters: a strided view of its warning structs) differs from
    `warnings0`, else STEP_CONSTRAINT if the sum of squares of the
    first `ne` entries of `efc_pos` is not <= prefilter2 (NaN included), else STEP_OK."""
    nq = qpos.shape[0]
    s = 0.0
    for i in range(nq):
        x = qpos[i]
        snapshot[i] = x
        s += x * x
    for i in range(qvel.shape[0]):
        x = qvel[i]
        snapshot[nq + i] = x
        s += x * x
    if not math.isfinite(s):
        return STEP_NONFINITE
    for i in range(warnings.shape[0]):
        if warnings[i] != warnings0[i]:
            return STEP_WARNING
    e2 = 0.0
    for i in range(ne):
        e2 += efc_pos[i] * efc_pos[i]
    if not e2 <= prefilter2:
        return STEP_CONSTRAINT
    return STEP_OK
