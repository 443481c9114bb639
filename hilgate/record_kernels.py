"""Records layer, compiled: copy one cycle's values into a record row with one call instead of a numpy setitem per
field. A row is the bytes of one row of the record's packed structured dtype (a batch's `row_bytes[i]`); every
value is written at its field's byte offset in the dtype's own byte order and width, so the row's bytes are those
a field-by-field fill would give (checked against it in tests/unit/test_record_kernels.py). The kernels take
their sources as arguments each call (no array is kept between calls) and allocate nothing: scalars pass through
the scratch slots of the caller's plan (`row_plan`) to get their bytes.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Literal

import numpy as np
from numba import types as nt

from hilgate.compiled import kernel

# The record's dtypes are little-endian (numpy's native order on every supported platform); a big-endian host
# would need byte swaps here, so it is refused where the offsets are made.
_LITTLE = np.little_endian


def row_plan(dtype: np.dtype, names: Sequence[str], kinds: Sequence[str]) -> np.ndarray:
    """What a packing kernel takes besides its sources: the byte offsets of fields `names` in a record dtype,
    each checked to be of the numpy kind given ("f8", "i8", "i2", "u1", "u2"), then two scratch slots the kernel
    puts a scalar through to read its bytes (an int64, a float64's bits): one plan per caller. Raises ValueError
    naming a missing field or a dtype that differs."""
    if not _LITTLE:
        raise ValueError("record rows are packed little-endian: this host is big-endian")
    out = np.zeros(len(names) + 2, dtype=np.int64)
    fields: Mapping[str, Any] = dtype.fields or {}
    for j, (name, kind) in enumerate(zip(names, kinds, strict=True)):
        if name not in fields:
            raise ValueError(f"record dtype has no field {name!r}")
        ft, off = fields[name][0], fields[name][1]
        base = ft.base if ft.subdtype is not None else ft
        if base != np.dtype(kind):
            raise ValueError(f"record field {name!r} is {base.str}, the packer writes {kind}")
        out[j] = off
    return out


@kernel()
def scratch(plan):  # type: ignore[no-untyped-def]
    """The plan's scratch slots: (int64[1], float64[1]) views of its last two elements."""
    n = plan.size
    return plan[n - 2:n - 1], plan[n - 1:n].view(np.float64)


@kernel()
def put_f8(row, o, v, sf):  # type: ignore[no-untyped-def]
    sf[0] = v
    b = sf.view(np.uint8)
    for j in range(8):
        row[o + j] = b[j]


@kernel()
def put_int(row, o, v, nbytes, si):  # type: ignore[no-untyped-def]
    """The low `nbytes` bytes of v (two's complement), as numpy's cast to a narrower integer keeps them."""
    si[0] = v
    b = si.view(np.uint8)
    for j in range(nbytes):
        row[o + j] = b[j]


@kernel()
def put_f8s(row, o, src, sf):  # type: ignore[no-untyped-def]
    b = sf.view(np.uint8)
    for k in range(src.size):
        sf[0] = src[k]
        ok = o + 8 * k
        for j in range(8):
            row[ok + j] = b[j]


@kernel()
def put_ints(row, o, src, nbytes, si):  # type: ignore[no-untyped-def]
    b = si.view(np.uint8)
    for k in range(src.size):
        si[0] = src[k]
        ok = o + nbytes * k
        for j in range(nbytes):
            row[ok + j] = b[j]


@kernel()
def put_f8_mat(row, o, src2d, sf):  # type: ignore[no-untyped-def]
    """A 2-D float64 array, row-major."""
    b = sf.view(np.uint8)
    m = src2d.shape[1]
    for r in range(src2d.shape[0]):
        for c in range(m):
            sf[0] = src2d[r, c]
            oc = o + 8 * (r * m + c)
            for j in range(8):
                row[oc + j] = b[j]


# The fieldbus columns every record starts with: cycle i8, time_s f8, phase u1, k_motion i8, theta, dtheta,
# torque_cmd, torque_actual f8 (n), statusword u2 (n), compute_ns i8.
BUS_FIELDS = ("cycle", "time_s", "phase", "k_motion", "theta", "dtheta", "torque_cmd", "torque_actual", "statusword",
              "compute_ns")
BUS_KINDS = ("i8", "f8", "u1", "i8", "f8", "f8", "f8", "f8", "u2", "i8")


def source(dtype: Any, ndim: int, layout: Literal["C", "A"] = "A", *, readonly: bool = True) -> Any:
    """The numba type of a source argument. A kernel is registered first with the types its sources have in a run
    (an exact match is the dispatcher's fast path), then with read-only any-layout ones, which every array of
    that dtype and rank converts to (slower to dispatch: the conversion is resolved per call)."""
    return nt.Array(dtype, ndim, layout, readonly=readonly)


ROW_ARGS = (nt.Array(nt.uint8, 2, "C"), nt.int64, nt.Array(nt.int64, 1, "C"))  # row bytes, i, plan
_C1 = source(nt.float64, 1, "C", readonly=False)
_A1 = source(nt.float64, 1)
_SCALARS = (nt.int64, nt.float64, nt.int64, nt.int64, nt.int64)


@kernel(nt.void(*ROW_ARGS, *_SCALARS, _C1, _C1, _C1, _C1, source(nt.int64, 1, "C", readonly=False)),
        *(nt.void(*ROW_ARGS, *_SCALARS, _A1, _A1, _A1, _A1, source(sw, 1)) for sw in (nt.int64, nt.uint16)))
def pack_bus(rows, i, off, cycle, time_s, phase, k_motion, compute_ns, theta, dtheta, torque_cmd,  # type: ignore[no-untyped-def]
             torque_actual, statusword):
    """Row i of a batch (`rows`: its bytes, one row a line): the fieldbus columns (BUS_FIELDS) at the offsets
    of plan `off` (`row_plan`)."""
    row = rows[i]
    si, sf = scratch(off)
    put_int(row, off[0], cycle, 8, si)
    put_f8(row, off[1], time_s, sf)
    put_int(row, off[2], phase, 1, si)
    put_int(row, off[3], k_motion, 8, si)
    put_f8s(row, off[4], theta, sf)
    put_f8s(row, off[5], dtheta, sf)
    put_f8s(row, off[6], torque_cmd, sf)
    put_f8s(row, off[7], torque_actual, sf)
    put_ints(row, off[8], statusword, 2, si)
    put_int(row, off[9], compute_ns, 8, si)


__all__ = ["BUS_FIELDS", "BUS_KINDS", "ROW_ARGS", "row_plan", "scratch", "pack_bus", "put_f8", "put_f8_mat",
           "put_f8s", "put_int", "put_ints", "source"]
