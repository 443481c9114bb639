"""Records layer, compiled: the candump text of a batch of frames in one call (the frame log of hilgate.records).

A batch is what the frame log took off its buses over several drains, as flat arrays (no Python object per
frame): per frame its kind (the index of its line's text after the time stamp and before the data digits:
` channel ID#`, ` channel ID##F`, or a remote frame's whole ` channel ID#R4`), its data length and its time stamp;
all data bytes one after the other; per drain its end and whether its frames are sorted by time (a drain over
several channels, as `candump -L any` logs them: a stable sort, frames of one instant in channel order).
`render` writes every line, `(stamp) channel ID#DATA\\n`, into an output buffer and returns the bytes written:
the stamp as Python's `({:017.6f})` writes it (rounded from the double's exact value, ties to even; formatted
once for a run of lines with the same stamp), the data bytes as upper-case hex digits. Stamps of STAMP_LIMIT
seconds or more in magnitude, inf and NaN are left to Python: `render` returns -1 and the frame log writes the
batch with `render_python`, the same in plain Python (Python's sort orders a NaN as the log always did).
"""

from __future__ import annotations

import math

import numpy as np
from numba import types as nt

from hilgate.compiled import kernel

_HEX = np.frombuffer(b"0123456789ABCDEF", dtype=np.uint8).copy()
# a byte's two hex digits as one little-endian uint16: the high digit first in memory
_HEX2 = (_HEX[np.arange(256) >> 4].astype(np.uint16) | (_HEX[np.arange(256) & 15].astype(np.uint16) << 8))
if not np.little_endian:  # pragma: no cover - every supported host is little-endian
    _HEX2 = _HEX2.byteswap()

STAMP_LIMIT = 2.0**31  # seconds: a time stamp of this magnitude or more (or NaN, inf) is written by Python
STAMP_MAX = 20  # bytes of a stamp text below STAMP_LIMIT: "(-2147483648.000000)"

_U8 = nt.Array(nt.uint8, 1, "C")
_BYTES = nt.Array(nt.uint8, 1, "C", readonly=True)  # np.frombuffer of a bytes object
_I64 = nt.Array(nt.int64, 1, "C")
_IN_I64 = nt.Array(nt.int64, 1, "C", readonly=True)  # np.frombuffer of packed bytes
_IN_F64 = nt.Array(nt.float64, 1, "C", readonly=True)


@kernel()
def micros(a):  # type: ignore[no-untyped-def]
    """round(a * 10**6) for 0 <= a < STAMP_LIMIT, exactly as Python's `%.6f` rounds it (to nearest, ties to
    even, from the double's exact binary value: a = m * 2**e, so a * 10**6 = m * 15625 * 2**(e + 6)); in int64."""
    if a == 0.0:
        return 0
    f, ex = math.frexp(a)
    m = np.int64(f * 9007199254740992.0)  # f * 2**53: exact, f in [0.5, 1)
    s = 53 - ex - 6  # a * 10**6 = m * 15625 / 2**s, with s >= 16 below STAMP_LIMIT
    if s >= 68:  # m * 15625 < 2**67 <= 2**(s - 1): under one half
        return 0
    lo0 = (m & 0xFFFFFFFF) * 15625  # m * 15625 = hi * 2**32 + lo, hi < 2**36, lo < 2**32
    hi = (m >> 32) * 15625 + (lo0 >> 32)
    lo = lo0 & 0xFFFFFFFF
    if s < 32:
        q = (hi << (32 - s)) | (lo >> s)
        rem = lo & ((1 << s) - 1)
        half = 1 << (s - 1)
        above = rem > half
        tie = rem == half
    elif s == 32:
        q = hi
        above = lo > 0x80000000
        tie = lo == 0x80000000
    else:  # the remainder (hi's low s - 32 bits, lo) against one half, 2**(s - 33) * 2**32
        q = hi >> (s - 32)  # s <= 67: hi < 2**36 shifted by at most 35
        hr = hi & ((1 << (s - 32)) - 1)
        hh = np.int64(1) << (s - 33)
        above = hr > hh or (hr == hh and lo > 0)
        tie = hr == hh and lo == 0
    if above or (tie and (q & 1) == 1):
        q += 1
    return q


@kernel()
def put_stamp(out, pos, t):  # type: ignore[no-untyped-def]
    """Write `({t:017.6f})` at out[pos] (|t| < STAMP_LIMIT); return the position after it."""
    neg = math.copysign(1.0, t) < 0.0
    r = micros(-t if neg else t)
    whole = r // 1000000
    frac = r - whole * 1000000
    digits = 1
    w = whole
    while w >= 10:
        w //= 10
        digits += 1
    width = 9 if neg else 10
    if digits > width:
        width = digits
    out[pos] = 40  # (
    pos += 1
    if neg:
        out[pos] = 45  # -
        pos += 1
    for j in range(width - 1, -1, -1):
        out[pos + j] = 48 + whole % 10
        whole //= 10
    pos += width
    out[pos] = 46  # .
    for j in range(6, 0, -1):
        out[pos + j] = 48 + frac % 10
        frac //= 10
    out[pos + 7] = 41  # )
    return pos + 8


@kernel(nt.int64(_U8, _IN_I64, _IN_I64, _BYTES, _IN_F64, _BYTES, _I64, _IN_I64, _BYTES, _I64))
def render(out, kinds, lengths, data, stamps, kind_text, kind_off, drain_ends, drain_sorted, order):  # type: ignore[no-untyped-def]
    """Write the batch's lines into `out` (at least STAMP_MAX + the longest kind text + 1 bytes a frame, and two a
    data byte) and return how many bytes; -1, with nothing written, when a time stamp is not below STAMP_LIMIT
    in magnitude (or is NaN).

    Frame i: kind `kinds[i]` (text `kind_text[kind_off[k]:kind_off[k + 1]]`), `lengths[i]` data bytes (its
    bytes follow frame i-1's in `data`), time stamp `stamps[i]`. Drain d holds frames `drain_ends[d-1]` (0 for
    the first) to `drain_ends[d]`; when `drain_sorted[d]`, they are written in a stable sort by stamp, else as
    they came. `order` is scratch of one int64 a frame.
    """
    n = kinds.size
    for i in range(n):
        if not abs(stamps[i]) < STAMP_LIMIT:
            return -1
    # the order of the lines: each drain in arrival order, or sorted by time (stable)
    start = 0
    for d in range(drain_ends.size):
        end = drain_ends[d]
        if drain_sorted[d] != 0 and end - start > 64:
            order[start:end] = np.argsort(stamps[start:end], kind="mergesort") + start
        else:
            for i in range(start, end):
                order[i] = i
            if drain_sorted[d] != 0:  # insertion sort: stable, no allocation
                for i in range(start + 1, end):
                    k = order[i]
                    t = stamps[k]
                    j = i - 1
                    while j >= start and stamps[order[j]] > t:
                        order[j + 1] = order[j]
                        j -= 1
                    order[j + 1] = k
        start = end
    # the lines; every index unsigned (numba then leaves out the wrap-around of negative indices: half the time)
    offs = np.empty(n + 1, dtype=np.uint64)
    offs[0] = 0
    for i in range(n):
        offs[i + 1] = offs[i] + np.uint64(lengths[i])
    one = np.uint64(1)
    two = np.uint64(2)
    pos = np.uint64(0)
    last_bits = np.int64(0)
    last_start = np.uint64(0)
    last_size = np.uint64(0)
    stamped = False
    bits = stamps.view(np.int64)
    for ii in range(n):
        f = np.uint64(order[ii])
        if stamped and bits[f] == last_bits:  # the stamp of the line before (by bits: -0.0 apart from 0.0)
            for j in range(last_start, last_start + last_size):
                out[pos] = out[j]
                pos += one
        else:
            last_start = pos
            pos = np.uint64(put_stamp(out, np.int64(pos), stamps[f]))
            last_size = pos - last_start
            last_bits = bits[f]
            stamped = True
        k = np.uint64(kinds[f])
        for j in range(np.uint64(kind_off[k]), np.uint64(kind_off[k + one])):
            out[pos] = kind_text[j]
            pos += one
        for j in range(offs[f], offs[f + one]):
            h = _HEX2[data[j]]
            out[pos] = np.uint8(h & 0xFF)
            out[pos + one] = np.uint8(h >> 8)
            pos += two
        out[pos] = 10
        pos += one
    return np.int64(pos)


def render_python(kinds: list[int], lengths: list[int], data: bytes, stamps: list[float], stamp_texts: list[str],
                  kind_texts: list[str], drain_ends: list[int], drain_sorted: list[bool]) -> str:
    """`render` in plain Python, with the stamp text of each frame given in `stamp_texts` (frame by frame):
    the text of the batch."""
    offs = [0]
    for n in lengths:
        offs.append(offs[-1] + n)
    lines: list[str] = []
    start = 0
    for end, by_time in zip(drain_ends, drain_sorted, strict=True):
        idx = range(start, end)
        order = sorted(idx, key=stamps.__getitem__) if by_time else idx
        lines += [stamp_texts[i] + kind_texts[kinds[i]] + data[offs[i]:offs[i + 1]].hex().upper() for i in order]
        start = end
    return "".join(line + "\n" for line in lines)


__all__ = ["STAMP_LIMIT", "STAMP_MAX", "micros", "put_stamp", "render", "render_python"]
