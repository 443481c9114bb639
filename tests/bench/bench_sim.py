"""Benchmark: the default experiment (`hilgate sim`: PA1, Cartesian compensation) end to end.

Reports, from one run each:
- lockstep: speed factor (simulated / wall seconds of the cycle loop), the gateway's compute per cycle
  (median, p99 µs) split into frames (SYNC, collect, RPDOs), FK, control law and hooks (record/telemetry),
  and the far side of the bus (nine emulated drives + MuJoCo plant) per cycle, the recorder per cycle and the
  idle work between cycles (the frame log's encoding);
- the host during the lockstep run (/proc/stat, all CPUs): the per cent of CPU time stolen by the hypervisor (of
  all, and of the time busy or stolen) and busy, which the percentiles' noise follows;
- the host's own spread, just before the lockstep run: a fixed piece of plain Python work (the same
  instructions every time, about the size of the gateway's compute) timed CALIBRATION_REPEATS times, median,
  p99 and their ratio (`host.fixed_work_us`): what p99 / median the machine gives to work that never varies;
- realtime at 2 kHz (in-process, the same work against absolute monotonic deadlines): lateness
  percentiles (p99, p99.9, max) and the overrun count. Overruns are measured, not treated as faults here
  (max_consecutive_overruns is raised for the benchmark);
- the kinematics (`hilgate kinematics --config config/hybrid-pa1.toml --bench --json`: FK, IK medians);
- start-up: the wall time of `hilgate sim --duration 0.01` as a new process, with a cold kernel cache (an empty
  NUMBA_CACHE_DIR), a warm one (the same directory again), and a warm one with the modules' bytecode cached too
  (`warm_bytecode_s`: a private PYTHONPYCACHEPREFIX filled by a run before, as an installed package has its .pyc
  files; `warm_s` compiles every module from source when the environment sets PYTHONDONTWRITEBYTECODE), and the
  kernels' compile_all time in this process; each also as CPU seconds (`warm_cpu_s`, ...: user + system time of
  the process, steadier than the wall time on a shared machine). `--startup-repeats N` measures them N times,
  alternating between the checkouts with `--baseline`, and reports the medians; `--startup-only` measures
  nothing else;
- with `--compare`, the wall time of `hilgate compare --duration D` on 1 worker and on the local cores.
`--baseline DIR` measures another checkout (e.g. the main branch) the same way in the same sitting, one after
the other, and prints both columns and their ratio (its own bench_sim.py gives the figures it knows).
Run: `.venv/bin/python tests/bench/bench_sim.py [--duration S] [--baseline DIR] [--compare] [--startup-repeats N]
[--startup-only] [--json]`. It
asserts nothing; figures on a shared machine are noisy: compare within one run, quote medians and ratios.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "config" / "hybrid-pa1.toml"


def _run(clock: str, duration_s: float | None, out: Path) -> dict[str, Any]:
    from hilgate.rig.sim import SimOptions, run_sim

    return run_sim(SimOptions(config=CONFIG, clock=clock, duration_s=duration_s, out_dir=out, progress=False,
                              plots=False, frame_log=(clock == "lockstep"),
                              extra_overrides={"executive": {"max_consecutive_overruns": 100000}}))


def _cpu_ticks() -> list[int] | None:
    """The machine's CPU time in clock ticks by kind, all CPUs (/proc/stat `cpu`: user nice system idle iowait irq
    softirq steal ...); None where there is no /proc/stat."""
    try:
        with open("/proc/stat") as fh:
            return [int(x) for x in fh.readline().split()[1:9]]
    except (OSError, ValueError):
        return None


def _host_share(before: list[int] | None, after: list[int] | None) -> dict[str, float] | None:
    """Of the machine's CPU time between two `_cpu_ticks`: the share the hypervisor gave to others (steal) and the
    share busy here, in per cent: the host's part in the noise of the cycle's percentiles."""
    if before is None or after is None:
        return None
    d = [b - a for a, b in zip(before, after, strict=True)]
    total = sum(d)
    if total <= 0:
        return None
    busy = d[0] + d[1] + d[2] + d[5] + d[6]
    return {"steal_pct": 100.0 * d[7] / total, "busy_pct": 100.0 * busy / total,
            "steal_pct_of_busy": 100.0 * d[7] / max(1, busy + d[7])}


CALIBRATION_REPEATS = 20000


def _fixed_work(n: int = 40) -> int:
    """Plain Python work that never varies (dictionary, attribute and integer operations)."""
    acc = 0
    table: dict[int, int] = {}
    for i in range(n):
        for j in range(8):
            acc = (acc * 31 + i * j) & 0xFFFF
            table[j] = acc
        acc += len(table)
    return acc


def host_spread(repeats: int = CALIBRATION_REPEATS) -> dict[str, float]:
    """Median, p99, p99.9 (µs) of `_fixed_work` timed `repeats` times, and p99 / median: percentiles as the
    cycle's figures have them (`CycleStats.summary`: numpy's, interpolated)."""
    import numpy as np

    clock = time.perf_counter_ns
    times = np.empty(repeats, dtype=np.int64)
    for _ in range(100):  # (warm)
        _fixed_work()
    for i in range(repeats):
        t0 = clock()
        _fixed_work()
        times[i] = clock() - t0
    med, p99, p99_9 = (float(x) / 1000.0 for x in np.percentile(times, [50, 99, 99.9]))
    return {"median": med, "p99": p99, "p99_9": p99_9, "p99_over_median": p99 / med}


def in_process(duration_s: float | None, realtime_s: float) -> dict[str, Any]:
    """The lockstep and realtime figures of this checkout, in this process."""
    res: dict[str, Any] = {}
    t0 = time.perf_counter()
    from hilgate import compiled

    report = compiled.compile_all()
    res["compile_all_s_in_process"] = time.perf_counter() - t0
    res["kernels"] = report.kernels
    res["host"] = {"fixed_work_us": host_spread()}
    with tempfile.TemporaryDirectory() as tmp:
        ticks0 = _cpu_ticks()
        s = _run("lockstep", duration_s, Path(tmp) / "lockstep")
        host = _host_share(ticks0, _cpu_ticks())
        c = s["cycle"]
        res["lockstep"] = {
            "cycles": s["cycles"], "sim_s": s["sim_s"], "wall_s": s["wall_s"], "speed_factor": s["speed_factor"],
            "compute_us": c["compute_us"],
            "split_us": {k: {"median": v.get("median"), "p99": v.get("p99")} for k, v in c["split_us"].items()},
            "peer_us_per_cycle": s["peer_us_per_cycle"], "recorder_us_per_cycle": s["recorder_us_per_cycle"],
            "idle_us_per_cycle": c.get("idle_us_per_cycle"),
            "faults": s["faults"], "position_rmse_mm": s["position_rmse_mm"],
            "host": host,
        }
        r = _run("realtime", realtime_s, Path(tmp) / "realtime")
        rc = r["cycle"]
        res["realtime"] = {
            "cycles": r["cycles"], "overruns": rc["overruns"],
            "overrun_rate": rc["overruns"] / max(1, r["cycles"]), "lateness_us": rc["lateness_us"],
            "period_us": rc["period_us"], "compute_us": rc["compute_us"], "faults": r["faults"],
        }
    return res


def _env(tree: Path, **extra: str) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(tree)
    env.update(extra)
    return env


def _cli(tree: Path, args: list[str], *, drop: tuple[str, ...] = (), **env: str) -> tuple[float, str]:
    t0 = time.perf_counter()
    full = _env(tree, **env)
    for name in drop:
        full.pop(name, None)
    done = subprocess.run([sys.executable, "-m", "hilgate.cli", *args], cwd=tree, env=full,
                          capture_output=True, text=True, check=True)
    return time.perf_counter() - t0, done.stdout


_SIM = ["sim", "--duration", "0.01", "--no-plots", "--quiet"]


def _startup_wall(tree: Path, tmp: str, label: str) -> tuple[float, float]:
    """One `hilgate sim --duration 0.01` of `tree` as a new process, its kernel cache in tmp/numba: `cold_s`
    (tmp/numba must not exist yet), `warm_s`, or `warm_bytecode_s` (the bytecode in tmp/pyc: a first run fills
    it, untimed, when it is not there). Returns (wall s, CPU s: user + system of the process; steadier than
    the wall time on a shared machine)."""
    drop: tuple[str, ...] = ()
    env = {"NUMBA_CACHE_DIR": f"{tmp}/numba"}
    if label == "warm_bytecode_s":
        drop, env["PYTHONPYCACHEPREFIX"] = ("PYTHONDONTWRITEBYTECODE",), f"{tmp}/pyc"
        if not Path(f"{tmp}/pyc").exists():
            _cli(tree, [*_SIM, "--out", f"{tmp}/out-pyc-fill"], drop=drop, **env)
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    wall, _ = _cli(tree, [*_SIM, "--out", f"{tmp}/out-{label}"], drop=drop, **env)
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)


STARTUP_FIGURES = ("cold_s", "warm_s", "warm_bytecode_s")


def _cpu_label(label: str) -> str:
    return label.removesuffix("_s") + "_cpu_s"


def startup(tree: Path) -> dict[str, float]:
    """Wall (and CPU) seconds of `hilgate sim --duration 0.01` as a new process: cold kernel cache, then warm,
    then warm with the modules' bytecode cached."""
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for label in STARTUP_FIGURES:
            out[label], out[_cpu_label(label)] = _startup_wall(tree, tmp, label)
    return out


def startup_alternating(trees: dict[str, Path], repeats: int) -> dict[str, dict[str, Any]]:
    """The start-up figures of each checkout `repeats` times, each figure alternating between the checkouts
    (cold A, cold B, warm A, warm B, ...: each repetition with its own empty kernel cache): the medians, every
    value, and the load average before and after."""
    names = [n for label in STARTUP_FIGURES for n in (label, _cpu_label(label))]
    values: dict[str, dict[str, list[float]]] = {name: {k: [] for k in names} for name in trees}
    load0 = os.getloadavg()
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as tmp:
            for label in STARTUP_FIGURES:
                for name, tree in trees.items():
                    wall, cpu = _startup_wall(tree, f"{tmp}/{name}", label)
                    values[name][label].append(wall)
                    values[name][_cpu_label(label)].append(cpu)
    load1 = os.getloadavg()
    out: dict[str, dict[str, Any]] = {}
    for name, vs in values.items():
        med: dict[str, Any] = {k: statistics.median(v) for k, v in vs.items()}
        med["values"] = {k: [round(x, 3) for x in v] for k, v in vs.items()}
        med["loadavg"] = [load0, load1]
        out[name] = med
    return out


def kinematics(tree: Path) -> dict[str, Any]:
    _, text = _cli(tree, ["kinematics", "--config", str(tree / "config" / "hybrid-pa1.toml"), "--bench", "--json"])
    return dict(json.loads(text))


def compare_walls(tree: Path, duration_s: float) -> dict[str, float]:
    """Wall seconds of `hilgate compare --duration D` on 1 worker and on the local cores (default); a checkout
    whose compare has no --workers runs its runs one after the other: its one figure is the sequential one."""
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for label, extra in (("sequential_s", ["--workers", "1"]), ("parallel_s", [])):
            args = ["compare", "--duration", str(duration_s), "--quiet", "--out", f"{tmp}/{label}"]
            try:
                wall, _ = _cli(tree, [*args, *extra])
            except subprocess.CalledProcessError as err:
                if not extra or err.returncode != 2:  # 2: the command line refused (no --workers there)
                    raise
                wall, _ = _cli(tree, args)
                out[label] = wall
                break
            out[label] = wall
    return out


def measure(tree: Path, args: argparse.Namespace) -> dict[str, Any]:
    """Every figure of a checkout, each from its own processes (its bench_sim.py for the run figures)."""
    cmd = [sys.executable, str(tree / "tests" / "bench" / "bench_sim.py"), "--json", "--inner",
           "--realtime-duration", str(args.realtime_duration)]
    if args.duration is not None:
        cmd += ["--duration", str(args.duration)]
    done = subprocess.run(cmd, cwd=tree, env=_env(tree), capture_output=True, text=True)
    if done.returncode != 0 and "--inner" in done.stderr:  # a checkout whose bench has no --inner
        cmd.remove("--inner")
        done = subprocess.run(cmd, cwd=tree, env=_env(tree), capture_output=True, text=True)
    res: dict[str, Any] = json.loads(done.stdout)
    res["kinematics"] = kinematics(tree)
    if args.compare:
        res["compare"] = compare_walls(tree, args.compare_duration)
    res["loadavg"] = os.getloadavg()
    return res


FIGURES = [
    ("gateway compute median µs", ("lockstep", "compute_us", "median")),
    ("gateway compute p99 µs", ("lockstep", "compute_us", "p99")),
    ("host fixed work median µs", ("host", "fixed_work_us", "median")),
    ("host fixed work p99 µs", ("host", "fixed_work_us", "p99")),
    ("frames median µs", ("lockstep", "split_us", "frames", "median")),
    ("frames p99 µs", ("lockstep", "split_us", "frames", "p99")),
    ("fk median µs", ("lockstep", "split_us", "fk", "median")),
    ("fk p99 µs", ("lockstep", "split_us", "fk", "p99")),
    ("control median µs", ("lockstep", "split_us", "control", "median")),
    ("control p99 µs", ("lockstep", "split_us", "control", "p99")),
    ("hooks median µs", ("lockstep", "split_us", "hooks", "median")),
    ("hooks p99 µs", ("lockstep", "split_us", "hooks", "p99")),
    ("far side µs/cycle", ("lockstep", "peer_us_per_cycle", "drives_and_plant")),
    ("plant µs/cycle", ("lockstep", "peer_us_per_cycle", "plant")),
    ("recorder µs/cycle", ("lockstep", "recorder_us_per_cycle")),
    ("idle work µs/cycle (frame log)", ("lockstep", "idle_us_per_cycle")),
    ("lockstep speed factor", ("lockstep", "speed_factor")),
    ("host CPU stolen % of busy", ("lockstep", "host", "steal_pct_of_busy")),
    ("realtime lateness p99 µs", ("realtime", "lateness_us", "p99")),
    ("realtime lateness p99.9 µs", ("realtime", "lateness_us", "p99_9")),
    ("realtime lateness max µs", ("realtime", "lateness_us", "max")),
    ("realtime overruns", ("realtime", "overruns")),
    ("kinematics fk median µs", ("kinematics", "fk_median_us")),
    ("kinematics ik median µs", ("kinematics", "ik_median_us")),
    ("kinematics fk (cycle's form) median µs", ("kinematics", "fk_into_median_us")),
    ("start-up cold s", ("startup", "cold_s")),
    ("start-up warm s", ("startup", "warm_s")),
    ("start-up warm, bytecode s", ("startup", "warm_bytecode_s")),
    ("start-up warm CPU s", ("startup", "warm_cpu_s")),
    ("start-up warm, bytecode CPU s", ("startup", "warm_bytecode_cpu_s")),
    ("compare sequential s", ("compare", "sequential_s")),
    ("compare parallel s", ("compare", "parallel_s")),
]


def _get(d: Any, path: tuple[str, ...]) -> Any:
    for k in path:
        if not isinstance(d, dict) or k not in d:
            return None
        d = d[k]
    return d


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=None, help="trajectory seconds (default: all of it)")
    ap.add_argument("--realtime-duration", type=float, default=1.0)
    ap.add_argument("--baseline", type=Path, help="another checkout to measure the same way (e.g. main)")
    ap.add_argument("--compare", action="store_true", help="also time hilgate compare, sequential and parallel")
    ap.add_argument("--compare-duration", type=float, default=2.0)
    ap.add_argument("--startup-repeats", type=int, default=1, metavar="N",
                    help="start-up figures: medians of N measurements, alternating between the checkouts")
    ap.add_argument("--startup-only", action="store_true", help="the start-up figures only")
    ap.add_argument("--inner", action="store_true", help=argparse.SUPPRESS)  # the run figures only, in-process
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if args.inner:
        print(json.dumps(in_process(args.duration, args.realtime_duration), indent=1))
        return
    trees = {"this": ROOT}
    if args.baseline is not None:
        trees = {"baseline": args.baseline.resolve(), "this": ROOT}
    if args.startup_repeats < 1:
        ap.error(f"--startup-repeats {args.startup_repeats}: must be >= 1")
    res: dict[str, Any] = {name: ({"loadavg": os.getloadavg()} if args.startup_only else measure(tree, args))
                           for name, tree in trees.items()}
    for name, figures in startup_alternating(trees, args.startup_repeats).items():
        res[name]["startup"] = figures
    if args.json:
        print(json.dumps(res, indent=1))
        return
    names = list(res)
    print(f"{'figure':<30}" + "".join(f"{n:>14}" for n in names) + ("   ratio" if len(names) == 2 else ""))
    for label, path in FIGURES:
        vals = [_get(res[n], path) for n in names]
        if all(v is None for v in vals):
            continue
        cells = "".join(f"{v:>14.2f}" if isinstance(v, (int, float)) else f"{'-':>14}" for v in vals)
        ratio = ""
        if len(vals) == 2 and all(isinstance(v, (int, float)) and v for v in vals):
            ratio = f"   {vals[0] / vals[1]:.2f}x"
        print(f"{label:<30}{cells}{ratio}")
    for n in names:
        print(f"load average during '{n}': {res[n]['loadavg']}; around its start-up figures (before, after): "
              f"{res[n]['startup']['loadavg']}")


if __name__ == "__main__":
    main()
