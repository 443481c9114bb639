"""The hybrid task's record columns, compiled: one call writes them into a record row (see hilgate.record_kernels);
the task's `fill_record` (field by field) is the same row's reference."""

from __future__ import annotations

from numba import types as nt

from hilgate.compiled import kernel
from hilgate.machines.hybrid.control_kernels import R_P, R_Q, R_R, R_TH
from hilgate.record_kernels import ROW_ARGS, put_f8_mat, put_f8s, put_int, scratch, source

TASK_FIELDS = ("k_ref", "theta_d", "p_est", "Q_est", "r_est", "p_d", "Q_d", "r_d", "fk_ok", "fk_iterations",
               "saturated", "fk_ns", "control_ns")
TASK_KINDS = ("i8", "f8", "f8", "f8", "f8", "f8", "f8", "f8", "u1", "i2", "u1", "i8", "i8")


_F = nt.float64
_POSE = (source(_F, 1, "C", readonly=False), source(_F, 2, "C", readonly=False), source(_F, 1, "C", readonly=False))
_ANY_POSE = (source(_F, 1), source(_F, 2), source(_F, 1))
_INTS = (nt.int64, nt.int64, nt.int64, nt.int64)


@kernel(nt.void(*ROW_ARGS, nt.int64, nt.int64, source(_F, 2, "C", readonly=False), nt.boolean, *_POSE, *_INTS),
        nt.void(*ROW_ARGS, nt.int64, nt.int64, source(_F, 2), nt.boolean, *_ANY_POSE, *_INTS))
def pack_task(rows, i, off, k, ramp_cycles, ref, have_pose, pe_p, pe_Q, pe_r,  # type: ignore[no-untyped-def]
              fk_iterations, saturated, fk_ns, control_ns):
    """Row i: sample k of the packed reference `ref` (the trajectory's `packed` rows, control_kernels' REF
    layout: theta, p, Q row-major, r), the pose estimate when `have_pose`, and the counters, at the offsets of
    plan `off` (TASK_FIELDS); before the first cycle (k < 0) only k_ref = -1 and fk_ok = 0, as `fill_record`
    writes them."""
    row = rows[i]
    si, sf = scratch(off)
    if k < 0:
        put_int(row, off[0], -1, 8, si)
        put_int(row, off[8], 0, 1, si)
        return
    put_int(row, off[0], k - ramp_cycles, 8, si)
    put_f8s(row, off[1], ref[k, R_TH:R_TH + 9], sf)
    put_f8s(row, off[5], ref[k, R_P:R_P + 3], sf)
    put_f8s(row, off[6], ref[k, R_Q:R_Q + 9], sf)
    put_f8s(row, off[7], ref[k, R_R:R_R + 3], sf)
    if have_pose:
        put_f8s(row, off[2], pe_p, sf)
        put_f8_mat(row, off[3], pe_Q, sf)
        put_f8s(row, off[4], pe_r, sf)
        put_int(row, off[8], 1, 1, si)
    else:
        put_int(row, off[8], 0, 1, si)
    put_int(row, off[9], fk_iterations, 2, si)
    put_int(row, off[10], saturated, 1, si)
    put_int(row, off[11], fk_ns, 8, si)
    put_int(row, off[12], control_ns, 8, si)
