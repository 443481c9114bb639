"""Fieldbus layer, the compiled part of the master's hot path (hilgate.compiled, numba); no I/O, no clock, no bus.
It owns the conversion of the cycle's target torques into the RPDOs' per-mille values (`torque_permille`: x 1e6 /
0x6076, clipped to +-0x6072, rounded half to even; NaN or inf sent as 0), the one implementation of that formula
(the servo profile, hilgate.fieldbus.servo, calls it and keeps the counters), and the decoding of the process
image's received TPDO bytes into per-node values (`gather_fields`: every field of one layout in one
call; the process image, hilgate.fieldbus.pdo, builds their tables).
"""

from __future__ import annotations

import numpy as np

from hilgate.compiled import kernel


@kernel("UniTuple(int64, 2)(float64[::1], float64[::1], float64[::1], int64[::1], boolean[::1], boolean[::1])")
def torque_permille(torque, permille_per_nm, max_permille, out, invalid, clipped):  # type: ignore[no-untyped-def]
    """out[a] = the per-mille target torque of axis a; invalid[a] (sent 0) and clipped[a] (to +-max) set where
    they apply. Returns (invalid count, clipped count)."""
    n_invalid = n_clipped = 0
    for a in range(torque.shape[0]):
        p = torque[a] * permille_per_nm[a]
        hi = max_permille[a]
        invalid[a] = False
        clipped[a] = False
        if -hi <= p <= hi:
            out[a] = int(np.rint(p))
        elif p - p == 0.0:  # finite, beyond 0x6072
            out[a] = int(np.rint(hi)) if p > 0.0 else -int(np.rint(hi))
            clipped[a] = True
            n_clipped += 1
        else:  # NaN or inf (also from an overflowing product)
            out[a] = 0
            invalid[a] = True
            n_invalid += 1
    return n_invalid, n_clipped


@kernel()
def _field_int(buffer, at, size, signed):  # type: ignore[no-untyped-def]
    """The little-endian integer of `size` bytes at buffer[at] (two's complement when `signed`), as int64 (an
    unsigned 64-bit value of 2**63 or more wraps, as numpy's unsafe cast to int64 does)."""
    v = 0
    for b in range(size - 1, -1, -1):
        v = (v << 8) | buffer[at + b]
    if signed and size < 8 and v >= 1 << (8 * size - 1):
        v -= 1 << (8 * size)
    return v


@kernel()
def _field_float(buffer, at, size, signed):  # type: ignore[no-untyped-def]
    """The same integer as float64, rounded once (an unsigned 64-bit value from its two halves)."""
    if size == 8 and not signed:
        return _field_int(buffer, at + 4, 4, False) * 4294967296.0 + _field_int(buffer, at, 4, False)
    return float(_field_int(buffer, at, size, signed))


@kernel("void(uint8[::1], int64, int64[::1], int64[:, ::1], float64[:, ::1], float64[:, ::1], int64[:, ::1])")
def gather_fields(buffer, record_size, nodes, fields, scale, out, out_int):  # type: ignore[no-untyped-def]
    """TPDO fields of one layout into per-node values: record r of `buffer` (at r * record_size) belongs to node
    column nodes[r] (< 0: not gathered); field f of it, `fields[f]` = (byte offset, size in bytes, signed, row),
    goes, when row >= 0, times scale[row, column] to out[row, column] (SI values), else unscaled to
    out_int[-1 - row, column] (a statusword, encoder steps). The one decoder of the process image's TPDOs."""
    for r in range(nodes.shape[0]):
        a = nodes[r]
        if a < 0:
            continue
        base = r * record_size
        for f in range(fields.shape[0]):
            at = base + fields[f, 0]
            size = fields[f, 1]
            signed = fields[f, 2] != 0
            row = fields[f, 3]
            if row >= 0:
                out[row, a] = _field_float(buffer, at, size, signed) * scale[row, a]
            else:
                out_int[-1 - row, a] = _field_int(buffer, at, size, signed)
