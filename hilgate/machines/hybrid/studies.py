"""Robot model layer, studies of the hybrid robot's kinematics: noise study (seed 001, Table 3) and timing.

Run on demand (CLI `hilgate kinematics`, tests/bench/bench_kinematics.py), never inside a control cycle.
`kinematics_bench` reads the monotonic performance counter to time the solvers; nothing else here reads
a clock, and nothing does I/O.
"""

from __future__ import annotations

import gc
import math
import statistics
import time
from typing import Any

import numpy as np

from hilgate import compiled
from hilgate.machines.hybrid.description import Pose
from hilgate.machines.hybrid.kinematics import HybridKinematics, orientation_angle, rotation_about

# Seed 001, Table 3 (simulation, joint noise |delta| <= 1e-3 rad): RMSE of the forward kinematics.
PAPER_TABLE3: dict[str, dict[str, Any]] = {
    "pa1": {"position_rmse_mm": 0.0397, "orientation_rmse_deg": 0.1737, "redundancy_rmse": 0.0024,
            "redundancy_unit": "deg"},
    "pa3": {"position_rmse_mm": 0.0351, "orientation_rmse_deg": 0.1030, "redundancy_rmse": 0.0697,
            "redundancy_unit": "mm"},
}


def noise_study(kin: HybridKinematics, n_samples: int, seed: int, *,
                noise_rad: float = 1e-3) -> dict[str, Any]:
    """Table 3 of seed 001: RMSE of the forward kinematics when every joint angle carries uniform noise.

    Poses are drawn uniformly in the description's workspace (the paper used its test trajectory); theta
    comes from the exact inverse kinematics, each of the nine angles gets an independent uniform error in
    [-noise_rad, noise_rad], the forward kinematics starts from the true pose (the previous solution of a
    trajectory). Returns position_rmse_mm, orientation_rmse_deg (angle phi between the frames),
    redundancy_rmse (deg for PA1, mm for PA2/PA3, over all three components), redundancy_unit, and
    samples, failures, noise_rad, platform, paper (Table 3's figures when the paper has them).
    """
    rng = np.random.default_rng(seed)
    pos2 = ang2 = red2 = 0.0
    failures = 0
    done = 0
    red_scale = math.degrees(1.0) if kin.revolute else 1000.0
    for _ in range(n_samples):
        pose, theta = kin.sample_pose(rng)
        noisy = theta + rng.uniform(-noise_rad, noise_rad, size=9)
        res = kin.forward(noisy, pose)
        if not res.ok:
            failures += 1
            continue
        done += 1
        pos2 += float(np.sum((res.pose.p - pose.p) ** 2))
        ang2 += orientation_angle(res.pose.Q, pose.Q) ** 2
        red2 += float(np.sum((res.pose.r - pose.r) ** 2)) / 3.0
    n = max(done, 1)
    return {
        "platform": kin.platform,
        "samples": done,
        "failures": failures,
        "noise_rad": noise_rad,
        "position_rmse_mm": 1000.0 * math.sqrt(pos2 / n),
        "orientation_rmse_deg": math.degrees(math.sqrt(ang2 / n)),
        "redundancy_rmse": red_scale * math.sqrt(red2 / n),
        "redundancy_unit": "deg" if kin.revolute else "mm",
        "paper": PAPER_TABLE3.get(kin.platform),
    }


def _neighbour(pose: Pose, rng: np.random.Generator, step_m: float, step_rad: float, step_r: float) -> Pose:
    """The pose one control period earlier for a motion of the given size per period (a random direction)."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    dp = rng.normal(size=3)
    dp *= step_m / np.linalg.norm(dp)
    dr = rng.uniform(-step_r, step_r, 3)
    return Pose(pose.p + dp, rotation_about(axis, step_rad) @ pose.Q, pose.r + dr)


def kinematics_bench(kin: HybridKinematics, n: int, seed: int, *, step_m: float = 5e-4,
                     step_rad: float = 5e-3) -> dict[str, Any]:
    """Time the forward and inverse kinematics on n random workspace poses (CPython, this machine).

    The forward kinematics starts, as in the cycle, from the previous period's solution: a pose
    step_m and step_rad away (1 m/s and 10 rad/s at 2 kHz by default) with the redundant parameters up to
    0.1 % of their range away. Garbage collection is off while timing. The kernels are compiled first, as
    the motion task compiles them before any cycle (compiled.compile_all). Returns fk_median_us,
    fk_p99_us, fk_iterations_median, fk_iterations_max, fk_failures, ik_median_us, platform, n, and
    fk_into_median_us: the same solves in the cycle's form (`forward_into`: the solution written into
    preallocated arrays, nothing allocated), timed in the same loop, and its failures (fk_into_failures).
    """
    compiled.compile_all(("hilgate.machines.hybrid.kernels",))
    rng = np.random.default_rng(seed)
    lo, hi = kin.redundancy_limits
    samples = [kin.sample_pose(rng) for _ in range(n)]
    guesses = [_neighbour(p, rng, step_m, step_rad, 0.001 * (hi - lo)) for p, _ in samples]
    fk_ns: list[int] = []
    fk_into_ns: list[int] = []
    ik_ns: list[int] = []
    out = Pose(np.empty(3), np.empty((3, 3)), np.empty(3))
    iterations: list[int] = []
    failures = into_failures = 0
    clock = time.perf_counter_ns
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        for (pose, theta), guess in zip(samples, guesses, strict=True):
            t0 = clock()
            res = kin.forward(theta, guess)
            t1 = clock()
            kin.inverse(pose)
            t2 = clock()
            code = kin.forward_into(theta, guess, out)[0]
            t3 = clock()
            into_failures += code != 0
            fk_ns.append(t1 - t0)
            ik_ns.append(t2 - t1)
            fk_into_ns.append(t3 - t2)
            iterations.append(res.iterations)
            failures += not res.ok
    finally:
        if was_enabled:
            gc.enable()
    fk_sorted = sorted(fk_ns)
    return {
        "platform": kin.platform,
        "n": n,
        "fk_median_us": statistics.median(fk_ns) / 1000.0,
        "fk_p99_us": fk_sorted[min(len(fk_sorted) - 1, int(0.99 * len(fk_sorted)))] / 1000.0,
        "fk_iterations_median": statistics.median(iterations),
        "fk_iterations_max": max(iterations),
        "fk_failures": failures,
        "ik_median_us": statistics.median(ik_ns) / 1000.0,
        "fk_into_median_us": statistics.median(fk_into_ns) / 1000.0,
        "fk_into_failures": into_failures,
    }
