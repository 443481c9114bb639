"""Benchmark of the hybrid motion task's cycle in isolation (run on demand, never a timed test).

    python tests/bench/bench_task_cycle.py [--config config/hybrid-pa1.toml] [--kind ct-cartesian] [-n 4000]
        [--repeats 3] [--seed 1] [--torques FILE.npy] [--json]

The task and its workspace guard are built as `hilgate sim` builds them (HybridMachine.build_task and
executive_options on the rig file); the inputs are the first n samples of the reference (the move to the start,
then the test trajectory) plus small errors (normal, 1 mrad and 20 mrad/s), in the executive's own float64
arrays. Reported: median microseconds of `task.step` and of the guard per cycle (perf_counter_ns around each,
garbage collector off), and the medians of the task's own timings split ("fk", "control"). `--torques` saves
the first pass's torques (n, 9), for a bit-for-bit comparison of two checkouts. The machine's load shows in
the numbers: compare checkouts alternately in one sitting, quote medians and ratios.
"""

from __future__ import annotations

import argparse
import gc
import json
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np

from hilgate.machines.hybrid.machine import HybridMachine
from hilgate.rig.load import load_rig

ROOT = Path(__file__).resolve().parents[2]


def bench(config: Path, kind: str | None, n: int, repeats: int, seed: int) -> tuple[dict[str, Any], np.ndarray]:
    rig = load_rig(config, overrides={"controller": {"kind": kind}} if kind else None)
    machine = HybridMachine()
    task = machine.build_task(rig, None)  # type: ignore[arg-type]
    guard = machine.executive_options(rig, task).guards[0]
    ref = task.reference
    n = min(n, ref.n_samples)
    rng = np.random.default_rng(seed)
    thetas = ref.theta[:n] + rng.normal(scale=1e-3, size=(n, 9))
    rates = ref.theta_dot[:n] + rng.normal(scale=2e-2, size=(n, 9))
    pos, vel, tau = np.zeros(9), np.zeros(9), np.zeros(9)
    torques = np.zeros((n, 9))
    clock = time.perf_counter_ns
    step_ns: list[int] = []
    guard_ns: list[int] = []
    split: dict[str, list[int]] = {}
    faults = 0
    gc.collect()
    gc.disable()
    try:
        for rep in range(repeats):
            # every pass starts the forward kinematics from the reference's start (a checkout whose task keeps
            # its guess as a Pose of its own takes a fresh one)
            reset = getattr(task, "_set_guess", None)
            if reset is not None:
                reset(ref.start_pose())
            else:
                task._guess = ref.start_pose()
            for k in range(n):
                pos[:] = thetas[k]
                vel[:] = rates[k]
                now = k * task.period_s
                t0 = clock()
                st = task.step(k, now, pos, vel, tau)
                t1 = clock()
                gs = guard(now, pos, vel)
                t2 = clock()
                faults += (not st.ok) or (gs is not None and not gs.ok)
                step_ns.append(t1 - t0)
                guard_ns.append(t2 - t1)
                for name, ns in task.timings_ns.items():
                    split.setdefault(name, []).append(ns)
                if rep == 0:
                    torques[k] = tau
    finally:
        gc.enable()
    out: dict[str, Any] = {"controller": task.controller_kind, "cycles": n, "repeats": repeats, "faults": faults,
                           "step_median_us": statistics.median(step_ns) / 1e3,
                           "guard_median_us": statistics.median(guard_ns) / 1e3}
    out["split_median_us"] = {name: statistics.median(v) / 1e3 for name, v in split.items()}
    return out, torques


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default=str(ROOT / "config" / "hybrid-pa1.toml"), help="hybrid rig file")
    ap.add_argument("--kind", choices=("pid", "ct", "ct-static", "ct-cartesian"), help="default: the rig's")
    ap.add_argument("-n", type=int, default=4000, help="cycles per pass")
    ap.add_argument("--repeats", type=int, default=3, help="passes over the cycles")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--torques", help="save the first pass's torques (n, 9) to this .npy file")
    ap.add_argument("--json", action="store_true", help="print one JSON document")
    args = ap.parse_args(argv)
    res, torques = bench(Path(args.config), args.kind, args.n, args.repeats, args.seed)
    if args.torques:
        np.save(args.torques, torques)
    if args.json:
        print(json.dumps(res, indent=1))
    else:
        print(f"{res['controller']}: task.step {res['step_median_us']:.2f} µs, guard {res['guard_median_us']:.2f} µs "
              f"(median of {res['cycles']} x {res['repeats']} cycles, {res['faults']} faults); split "
              + ", ".join(f"{k} {v:.2f} µs" for k, v in res["split_median_us"].items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
