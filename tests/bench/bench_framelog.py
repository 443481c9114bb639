"""Benchmark: the candump frame log's cost per cycle, the batched, compiled log (hilgate.records.FrameLog on
LoopbackListener endpoints) against the former one (tests/oracles/frame_log.py on LoopbackBus endpoints), in one
process, in alternating blocks, on the frames of a cycle of the default `hilgate sim` (three buses, each a SYNC
and three 12-byte CAN FD TPDOs at one instant, three 4-byte RPDOs a microsecond later: 21 frames).

Reports the medians over the blocks of the drain time per cycle (the drains and the final close, with the writes
they make), their ratio and the load average, and checks that both files are the same bytes. `--cpu` times with
the thread's CPU clock (steadier on a shared machine; its reading costs about a microsecond, so the ratio is
conservative). Run: `PYTHONPATH=. .venv/bin/python tests/bench/bench_framelog.py [--blocks N] [--cycles N]
[--cpu]`. It asserts nothing but the equality of the files.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from hilgate.canframe import Frame  # noqa: E402
from hilgate.records import FrameLog  # noqa: E402
from hilgate.transport import LoopbackBus, LoopbackListener  # noqa: E402
from tests.oracles.frame_log import FrameLog as FormerFrameLog  # noqa: E402

LEGS = ("leg1", "leg2", "leg3")
TPDO = b"\x40\x02\x9b\xfe\xff\xff\x00\x00\x00\x00\x00\x00"


def block(new: bool, cycles: int, tag: str, clock: Any) -> tuple[float, str]:
    """Drain `cycles` cycles' frames into one log; (µs per cycle, sha1 of the file)."""
    gw = {leg: LoopbackBus(f"{tag}{leg}") for leg in LEGS}
    emu = {leg: LoopbackBus(f"{tag}{leg}") for leg in LEGS}
    now = [0.0]
    for b in gw.values():
        b.set_clock(lambda: now[0])
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "frames.log"
        log: Any = (FrameLog(path, {leg: LoopbackListener(f"{tag}{leg}") for leg in LEGS}) if new
                    else FormerFrameLog(path, {leg: LoopbackBus(f"{tag}{leg}") for leg in LEGS}))
        total = 0
        for k in range(cycles):
            now[0] = k * 0.0005
            for i, leg in enumerate(LEGS):
                gw[leg].send(Frame(0x080, bytearray()))
                emu[leg].send_many([Frame(0x181 + 3 * i + j, bytearray(TPDO), True, True) for j in range(3)])
            now[0] = k * 0.0005 + 1e-6
            for i, leg in enumerate(LEGS):
                gw[leg].send_many([Frame(0x201 + 3 * i + j, bytearray(4), True, True) for j in range(3)])
            for b in (*emu.values(), *gw.values()):
                b.receive_all()
            t0 = clock()
            log.drain()
            total += clock() - t0
        t0 = clock()
        log.close()
        total += clock() - t0
        digest = hashlib.sha1(path.read_bytes()).hexdigest()
    for b in (*gw.values(), *emu.values()):
        b.shutdown()
    return total / cycles / 1000.0, digest


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--blocks", type=int, default=6)
    ap.add_argument("--cycles", type=int, default=5000)
    ap.add_argument("--cpu", action="store_true", help="time with the thread's CPU clock")
    args = ap.parse_args()
    clock = time.thread_time_ns if args.cpu else time.perf_counter_ns
    block(True, 100, "warm-", clock)  # numba's cache, numpy's lazy imports
    times: dict[str, list[float]] = {"former": [], "new": []}
    digests: set[str] = set()
    for r in range(args.blocks):
        for name in ("former", "new"):
            us, digest = block(name == "new", args.cycles, f"b{r}{name}-", clock)
            times[name].append(us)
            digests.add(digest)
    former, new = statistics.median(times["former"]), statistics.median(times["new"])
    print(f"former {former:.2f} µs/cycle, new {new:.2f} µs/cycle, ratio {new / former:.3f} "
          f"(medians of {args.blocks} blocks of {args.cycles} cycles; load {os.getloadavg()[0]:.2f})")
    if len(digests) != 1:
        raise SystemExit(f"the two logs differ: {sorted(digests)}")


if __name__ == "__main__":
    main()
