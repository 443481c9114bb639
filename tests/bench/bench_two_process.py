"""Benchmark: gateway and drives in two processes over the `unix` CAN interface — what the platform allows.

Part 1, the round trip: a child process echoes each frame (UnixBus, receive_all + send); the parent sends
one frame and waits for the answer, `--pings` times, paced 0.3 ms apart. Two ways of waiting on each
side: blocking in select() (what `hilgate drives` and the gateway's TPDO wait do), and spinning on
non-blocking reads. A third way, for comparison with what the `unix` interface costs: the same echo of one
classic frame's 16 bytes (a Linux can_frame) through a one-slot mailbox in shared memory (multiprocessing's
SharedMemory: a sequence number and the frame each way), both sides spinning on the sequence number; no system
call per frame. Reports median, p90, p99 and max in µs. A 2 kHz cycle has 0.5 ms for SYNC → TPDOs → control →
RPDOs; the round trip of this part is the floor of the first step.
Part 2, the rig: `hilgate drives` and `hilgate run --clock realtime` (config/vcan-pa1.toml with
`--interface unix`, `--set executive.rate_hz=R`) for each rate of `--rates` (default 2000 1000 500),
`--duration` seconds of trajectory (default 1.0): outcome, cycles, overruns, lateness median/p99, compute
median/p99, TPDO waits that timed out, the first fault, position RMSE.
Run: `.venv/bin/python tests/bench/bench_two_process.py [--pings N] [--rates R ...] [--duration S] [--json]`.
It asserts nothing. A socket directory under /tmp is made and removed.
"""

from __future__ import annotations

import argparse
import json
import os
import select
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]
RIG = REPO / "config" / "vcan-pa1.toml"

_ECHO = r"""
import select, sys, time
from hilgate.unixcan import UnixBus
from hilgate.transport import make_message
spin = sys.argv[1] == "spin"
b = UnixBus("ping")
print("ready", flush=True)
t_end = time.monotonic() + 120
while time.monotonic() < t_end:
    if not spin:
        select.select([b.fileno()], [], [], 0.1)
    for m in b.receive_all():
        if m.arbitration_id == 0x7FF:
            b.shutdown()
            sys.exit(0)
        b.send(make_message(m.arbitration_id + 0x100, bytes(m.data), fd=True))
"""


_SHM_ECHO = r"""
import struct, sys, time
from multiprocessing import resource_tracker, shared_memory
shm = shared_memory.SharedMemory(name=sys.argv[1])
resource_tracker.unregister(shm._name, "shared_memory")  # the parent made it and unlinks it (Python 3.11)
box = shm.buf
seq = box[0:16].cast("q")  # [0]: the parent's sequence number, [1]: the echo's
frame = struct.Struct("=IB3x8s")
print("ready", flush=True)
last = 0
t_end = time.monotonic() + 120
while time.monotonic() < t_end:
    k = seq[0]
    if k == last:
        continue
    if k < 0:
        break
    can_id, dlc, data = frame.unpack_from(box, 16)
    frame.pack_into(box, 32, can_id + 0x100, dlc, data)
    last = seq[1] = k
seq.release()
del box
shm.close()
"""


def shm_round_trip(pings: int, env: dict[str, str]) -> dict[str, float]:
    """The echo of one frame through shared memory, both sides spinning (see the module docstring)."""
    import struct
    from multiprocessing import shared_memory

    shm = shared_memory.SharedMemory(create=True, size=64)
    box = shm.buf
    assert box is not None  # (None only after close)
    seq = box[0:16].cast("q")
    child: subprocess.Popen[str] | None = None
    try:
        seq[0] = seq[1] = 0
        child = subprocess.Popen([sys.executable, "-c", _SHM_ECHO, shm.name], stdout=subprocess.PIPE, text=True,
                                 env=env, cwd=str(REPO))
        assert child.stdout is not None
        if child.stdout.readline().strip() != "ready":
            raise RuntimeError("shared-memory echo child did not start")
        frame = struct.Struct("=IB3x8s")
        rtt: list[float] = []
        for k in range(1, pings + 1):
            t0 = time.perf_counter()
            frame.pack_into(box, 16, 0x080, 0, b"")
            seq[0] = k
            while seq[1] != k:
                if time.perf_counter() - t0 > 1.0:
                    break
            rtt.append((time.perf_counter() - t0) * 1e6)
            if frame.unpack_from(box, 32)[0] != 0x180:
                raise RuntimeError("shared-memory echo: wrong frame back")
            time.sleep(0.0003)
        seq[0] = -1
        child.wait(30)
        return _pct(rtt)
    finally:
        if child is not None and child.poll() is None:
            child.kill()
            child.wait(10)
        seq.release()
        del box
        shm.close()
        shm.unlink()


def _pct(xs: list[float]) -> dict[str, float]:
    s = sorted(xs)
    return {"median": statistics.median(s), "p90": s[int(0.9 * (len(s) - 1))], "p99": s[int(0.99 * (len(s) - 1))],
            "max": s[-1]}


def round_trip(pings: int, spin: bool, env: dict[str, str]) -> dict[str, float]:
    from hilgate.transport import make_message
    from hilgate.unixcan import UnixBus

    child = subprocess.Popen([sys.executable, "-c", _ECHO, "spin" if spin else "block"], stdout=subprocess.PIPE,
                             text=True, env=env, cwd=str(REPO))
    try:
        assert child.stdout is not None
        if child.stdout.readline().strip() != "ready":
            raise RuntimeError("echo child did not start")
        bus = UnixBus("ping", rescan_s=0.0)
        rtt: list[float] = []
        frame = make_message(0x080, b"", fd=True)
        try:
            for _ in range(pings):
                t0 = time.perf_counter()
                bus.send(frame)
                while True:
                    if not spin:
                        select.select([bus.fileno()], [], [], 0.5)
                    if bus.receive_all():
                        break
                    if time.perf_counter() - t0 > 1.0:
                        break
                rtt.append((time.perf_counter() - t0) * 1e6)
                time.sleep(0.0003)
            bus.send(make_message(0x7FF, b""))
        finally:
            bus.shutdown()
        child.wait(30)
        return _pct(rtt)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait(10)


def rig_run(rate_hz: int, duration_s: float, env: dict[str, str], work: Path) -> dict[str, Any]:
    hilgate = [sys.executable, "-m", "hilgate.cli"]
    common = ["--config", str(RIG), "--interface", "unix", "--set", f"executive.rate_hz={rate_hz}"]
    out = work / f"run-{rate_hz}"
    drives = subprocess.Popen([*hilgate, "drives", *common, "--clock", "realtime"], env=env, cwd=str(REPO),
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        time.sleep(4.0)  # imports and boot-up
        gw = subprocess.run([*hilgate, "run", *common, "--clock", "realtime", "--duration", str(duration_s),
                             "--out", str(out)], env=env, cwd=str(REPO), capture_output=True, text=True,
                            timeout=300)
    finally:
        drives.send_signal(signal.SIGTERM)
        try:
            drives.wait(30)
        except subprocess.TimeoutExpired:
            drives.kill()
    path = out / "summary.json"
    if not path.is_file():
        return {"rate_hz": rate_hz, "exit": gw.returncode, "error": gw.stderr[-500:]}
    s = json.loads(path.read_text())
    c = s.get("cycle", {})
    return {"rate_hz": rate_hz, "exit": gw.returncode, "outcome": s.get("outcome"), "cycles": s.get("cycles"),
            "overruns": c.get("overruns"), "lateness_us": c.get("lateness_us", {}),
            "compute_us": c.get("compute_us", {}), "tpdo_wait_timeouts": (s.get("link") or {}).get("timeouts"),
            "tpdo_waits": (s.get("link") or {}).get("waits"),
            "first_fault": (s.get("faults") or [{}])[0].get("cause"), "position_rmse_mm": s.get("position_rmse_mm")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pings", type=int, default=3000)
    ap.add_argument("--rates", type=int, nargs="*", default=[2000, 1000, 500])
    ap.add_argument("--duration", type=float, default=1.0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="hg2p"))
    env = dict(os.environ, HILGATE_CAN_DIR=str(work / "can"),
               PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    os.environ["HILGATE_CAN_DIR"] = env["HILGATE_CAN_DIR"]
    try:
        result: dict[str, Any] = {"round_trip_us": {}, "rig": []}
        for spin in (False, True):
            name = "spinning" if spin else "blocking (select)"
            result["round_trip_us"][name] = r = round_trip(args.pings, spin, env)
            if not args.json:
                print(f"round trip, {name:18s}: median {r['median']:7.1f}  p90 {r['p90']:7.1f}  "
                      f"p99 {r['p99']:7.1f}  max {r['max']:8.1f} us")
        result["round_trip_us"]["shared memory"] = r = shm_round_trip(args.pings, env)
        if not args.json:
            print(f"round trip, {'shared memory':18s}: median {r['median']:7.1f}  p90 {r['p90']:7.1f}  "
                  f"p99 {r['p99']:7.1f}  max {r['max']:8.1f} us")
        for rate in args.rates:
            row = rig_run(rate, args.duration, env, work)
            result["rig"].append(row)
            if not args.json:
                lat, comp = row.get("lateness_us", {}), row.get("compute_us", {})
                print(f"rig {rate:5d} Hz: exit {row['exit']} {row.get('outcome')}, {row.get('cycles')} cycles, "
                      f"{row.get('overruns')} overruns, lateness median {lat.get('median', float('nan')):.0f} / "
                      f"p99 {lat.get('p99', float('nan')):.0f} us, compute median "
                      f"{comp.get('median', float('nan')):.0f} / p99 {comp.get('p99', float('nan')):.0f} us, "
                      f"TPDO waits timed out {row.get('tpdo_wait_timeouts')}/{row.get('tpdo_waits')}, "
                      f"position RMSE {row.get('position_rmse_mm')}, first fault: {row.get('first_fault')}")
        if args.json:
            print(json.dumps(result, indent=1))
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
