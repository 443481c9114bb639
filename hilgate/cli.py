"""Command line: argument parsing and printing only; every command calls a library function."""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hilgate import foxglove_live, mcap_export, plots, show
from hilgate.config import LOCKSTEP_TIMEOUT_S
from hilgate.errors import ConfigError, HilgateError, OverrideError
from hilgate.paths import CONFIG_DIR, prepare_out_dir
from hilgate.records import claim_run_dir
from hilgate.signals import EXIT_INTERRUPTED, exit_status_of

if TYPE_CHECKING:
    from hilgate.rig.sim import RunProgress

CONTROLLERS = ("pid", "ct", "ct-static", "ct-cartesian")


def default_config(platform: str = "pa1") -> Path:
    return CONFIG_DIR / f"hybrid-{platform}.toml"


def _cmd_check_config(args: argparse.Namespace) -> int:
    from hilgate.rig.sim import check_rig_file

    summary = check_rig_file(args.file)
    print(f"{args.file}: ok — {summary}")
    return 0


def _cmd_bus_budget(args: argparse.Namespace) -> int:
    from hilgate.config import bus_load_for, parse_rig

    rig = parse_rig(args.config, enforce_budget=False)  # a bus over its limit is reported, not refused
    buses = []
    for b in rig.buses:
        load = bus_load_for(rig, b)
        buses.append({
            "bus": b.name, "interface": b.interface, "channel": b.channel, "fd": b.fd,
            "bitrate": b.bitrate, "data_bitrate": b.data_bitrate if b.fd else None,
            "period_us": rig.executive.period_s * 1e6, "us_per_cycle": load.total_us_per_cycle,
            "load_percent": load.load_percent, "limit_percent": b.load_limit_percent,
            "enforced": not b.is_virtual, "ok": load.load_percent <= b.load_limit_percent,
            "frames": [{"name": f.frame.name, "can_id": f.frame.can_id, "payload_bytes": f.frame.payload_bytes,
                        "per_cycle": f.frame.per_cycle, "us": f.time_us} for f in load.frames],
        })
    if args.json:
        print(json.dumps({"config": str(args.config), "rate_hz": rig.executive.rate_hz, "buses": buses}, indent=1))
    else:
        print(f"{args.config}: {rig.executive.rate_hz} Hz, period {rig.executive.period_s * 1e6:.0f} µs")
        for row in buses:
            fmt = f"CAN FD {row['bitrate'] / 1e6:g}/{row['data_bitrate'] / 1e6:g} Mbit/s" if row["fd"] else \
                f"classic {row['bitrate'] / 1e6:g} Mbit/s"
            verdict = "ok" if row["ok"] else ("OVER LIMIT" if row["enforced"] else "over limit (virtual bus)")
            print(f"  bus {row['bus']} ({row['interface']}:{row['channel']}, {fmt}): "
                  f"{row['us_per_cycle']:.1f} µs/cycle = {row['load_percent']:.1f} % (limit "
                  f"{row['limit_percent']:g} %) {verdict}")
            for f in row["frames"]:
                print(f"      {f['name']:<22} 0x{f['can_id']:03X} {f['payload_bytes']:>2} B x{f['per_cycle']:<6.3g}"
                      f" {f['us']:7.2f} µs")
    return 0 if all(row["ok"] or not row["enforced"] for row in buses) else 2


def _cmd_sim(args: argparse.Namespace) -> int:
    from hilgate.machines.registry import machine
    from hilgate.rig.sim import SimOptions, run_sim
    from hilgate.rig.summary import delivery_note

    out = prepare_out_dir(args.out)
    config = Path(args.config) if args.config else default_config(args.platform or "pa1")
    with claim_run_dir(out) as claim:  # one run per directory, up to its last file (run.mcap)
        opts = SimOptions(config=config, platform=args.platform, controller=args.controller, clock=args.clock,
                          duration_s=args.duration, out_dir=out, seed=args.seed,
                          progress=not args.quiet, plots=not args.no_plots, extra_overrides=_set_overrides(args),
                          hook_factories=_live_view(args), run_dir_claim=claim)
        progress = _Progress() if opts.progress else None
        try:
            summary = run_sim(opts, progress=progress.update if progress is not None else None,
                              install_signals=True)
        finally:
            if progress is not None:
                progress.close()
        machine(summary["kind"]).print_summary(summary)
        note = delivery_note(summary)
        if note:
            print(f"  {note}")
        print(f"wrote {out}/summary.json")
        _write_mcap(args, out)
    if summary["outcome"] == "interrupted":
        print(f"interrupted by {summary['stop_reason']}: the drives were quick-stopped, disabled and stopped "
              f"(clean: {summary['shutdown_clean']}); the run's files cover it up to there")
        return exit_status_of(summary["stop_reason"])
    return 0 if not summary["faults"] else 3


class _Progress:
    """A tqdm bar of the motion cycles out of the task's total, the phase and the cycle count beside it
    (made at the first report: a refused rig prints no bar)."""

    def __init__(self) -> None:
        self._bar: Any = None

    def update(self, p: RunProgress) -> None:
        if self._bar is None:
            from tqdm import tqdm

            self._bar = tqdm(unit="cyc", total=p.motion_total, mininterval=0.5, leave=False)
        bar = self._bar
        bar.total = p.motion_total  # known once the move to the start is planned (at enable)
        bar.set_description(f"hilgate sim: {p.phase}", refresh=False)
        bar.set_postfix_str(f"cycle {p.cycle}", refresh=False)
        bar.update(min(p.motion_cycle, p.motion_total) - bar.n)  # an increment, as tqdm wants

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


def _mm(value: float | None) -> str:
    """A run's position RMSE for its progress line: none when it ran no motion (stopped before the trajectory)."""
    return "none (no motion scored)" if value is None else f"{value:.4f} mm"


def _cmd_compare(args: argparse.Namespace) -> int:
    from hilgate.campaign.compare import run_compare

    out = prepare_out_dir(args.out)

    def report(i: int, n: int, r: dict[str, Any]) -> None:
        if not args.quiet:
            what = r.get("error") or (f"position RMSE {_mm(r.get('position_rmse_mm'))}, "
                                      f"{len(r.get('faults', []))} fault(s)"
                                      + (", stopped early" if r.get("stopped_early") else ""))
            print(f"  [{i}/{n}] {r.get('key')}: {what}", flush=True)

    variants = () if args.c2_variants == ["none"] else (tuple(args.c2_variants) if args.c2_variants else None)
    result = run_compare(out_dir=out, seeds=tuple(args.seeds), duration_s=args.duration, c2_variants=variants,
                         overrides=_set_overrides(args), report=report,
                         workers=args.workers, scheduler=args.scheduler)
    n_c2 = len(result["c2_study"].get("runs", []))
    print(f"wrote {out}/report.md and {out}/compare.json ({len(result['runs'])} runs, {n_c2} of the C2 study)")
    print(f"  plant seed(s) {' '.join(map(str, args.seeds))}: `hilgate sim` uses the rig file's seed unless given "
          "--seed, so its figures are those of another plant (report.md, \"Why `hilgate sim` gives another PA1/C3 "
          "figure\")")
    return 0


def _cmd_effects(args: argparse.Namespace) -> int:
    from hilgate.campaign.effects_study import run_effects

    out = prepare_out_dir(args.out)

    def report(i: int, n: int, r: dict[str, Any]) -> None:
        if not args.quiet:
            what = r.get("error") or (f"position RMSE {_mm(r.get('position_rmse_mm'))}"
                                      + (", stopped early" if r.get("stopped_early") else ""))
            print(f"  [{i}/{n}] {r.get('effect')} {r.get('platform')} {r.get('controller')} seed {r.get('seed')}: "
                  f"{what}", flush=True)

    doc = run_effects(out_dir=out, seeds=tuple(args.seeds), duration_s=args.duration, platforms=tuple(args.platforms),
                      controllers=tuple(args.controllers), cases=tuple(args.effects) if args.effects else None,
                      keep_records=args.keep_records, report=report, workers=args.workers,
                      scheduler=args.scheduler)
    print(f"wrote {out}/effects.md, effects.json and effects.png ({len(doc['rows'])} runs)")
    return 0


def _seed(text: str) -> int:
    """argparse type of a plant seed: an integer >= 0."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer seed") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"{text!r}: a seed must be >= 0")
    return v


def _cmd_kinematics(args: argparse.Namespace) -> int:
    from hilgate.machines.hybrid import studies
    from hilgate.machines.hybrid.machine import load_robot
    from hilgate.rig.load import load_rig

    rig = load_rig(args.config)
    if rig.rig.kind != "hybrid":
        raise HilgateError(f"kinematics: {args.config} is a {rig.rig.kind!r} rig; the FK/IK benchmark and the "
                           "noise study are those of the hybrid robot (config/hybrid-pa1.toml, -pa2, -pa3)")
    _desc, kin = load_robot(rig)
    if args.bench:
        result = dict(studies.kinematics_bench(kin, n=args.samples, seed=1))
    else:
        result = dict(studies.noise_study(kin, n_samples=args.samples, seed=1))
    if args.json:
        print(json.dumps(result, indent=1))
    else:
        for k, v in result.items():
            print(f"{k:>28}: {v}")
    return 0


def _rig_endpoint(args: argparse.Namespace) -> tuple[str, str, Any]:
    """The endpoint, rig name and SessionSecurity of a telemetry client: the options, else the rig file's
    (its CA and connect certificate when the endpoint is tls/). Raises ConfigError naming what is wrong."""
    from hilgate.rig.load import load_rig
    from hilgate.telemetry_session import SessionSecurity, endpoint_problem

    rig = load_rig(args.config) if args.config else load_rig(default_config("pa1"))
    endpoint = args.connect or rig.telemetry.endpoint
    problem = endpoint_problem(endpoint)
    if problem is not None:
        flag = "--connect" if args.connect else f"{rig.path}: telemetry.endpoint"
        raise ConfigError(f"{flag} {endpoint!r}: {problem}")
    names = {"root_ca_certificate": "--tls-root-ca", "certificate": "--tls-cert", "private_key": "--tls-key"}
    security: SessionSecurity | None
    if args.tls_root_ca or args.tls_cert or args.tls_key:
        security = SessionSecurity(root_ca_certificate=args.tls_root_ca, certificate=args.tls_cert,
                                   private_key=args.tls_key, names=names)
    else:
        section = SessionSecurity.from_section(rig.telemetry, base_dir=rig.path.parent)
        security = None if section is None or not section.uses_tls else SessionSecurity(
            root_ca_certificate=section.root_ca_certificate, certificate=section.certificate,
            private_key=section.private_key, names=section.names)
    if endpoint.startswith("tls/") and (security is None or security.root_ca_certificate is None):
        raise ConfigError(f"{endpoint!r} is a TLS endpoint: give --tls-root-ca PEM, the CA certificate that signed "
                          "the gateway's (and --tls-cert/--tls-key if the gateway asks for mutual TLS)")
    return endpoint, (args.rig or rig.rig.name), security


def _cmd_monitor(args: argparse.Namespace) -> int:
    from hilgate.monitor import monitor

    endpoint, rig, security = _rig_endpoint(args)
    state = monitor(endpoint, rig, args.duration, security=security)
    if state.statuses == 0 and state.stats_received == 0 and state.events_received == 0 \
            and state.query_status is None:
        print(f"hilgate monitor: nothing answered on {endpoint} for rig '{rig}' (no status, no event, no answer "
              "to query/status): is the gateway running, with telemetry enabled, on this endpoint?",
              file=sys.stderr)
        return 1
    return 0


def _cmd_record(args: argparse.Namespace) -> int:
    from hilgate.errors import HilgateTimeoutError
    from hilgate.monitor import record

    endpoint, rig, security = _rig_endpoint(args)
    out = prepare_out_dir(args.out)
    with claim_run_dir(out):  # one run per output directory
        try:
            res = record(endpoint, rig, out, duration_s=args.duration, max_samples=args.max_samples,
                         security=security)
        except HilgateTimeoutError as err:
            print(f"hilgate record: nothing answered on {endpoint} for rig '{rig}': {err}", file=sys.stderr)
            return 1
    span = "" if res.first_cycle is None else f", cycles {res.first_cycle}..{res.last_cycle}"
    print(f"wrote {out}: {res.samples} samples in {res.batches} batches{span} (ended by {res.ended_by or '?'}; "
          f"end of stream {'seen' if res.stream_end_seen else 'NOT seen'})")
    print(f"  missed samples {res.missed_samples} (batches {res.missed_batches}), dropped at source "
          f"{res.dropped_at_source}, malformed {res.malformed}, foreign layout {res.foreign_layout}")
    print(f"  complete: {'yes' if res.complete else 'NO (record.json says complete: false)'}")
    return 0 if res.complete else 3


def _cmd_faults(args: argparse.Namespace) -> int:
    from hilgate.campaign.faults import run_campaign

    result = run_campaign(prepare_out_dir(args.out), config=Path(args.config) if args.config else default_config(),
                          overrides=_set_overrides(args), workers=args.workers, scheduler=args.scheduler,
                          report=lambda text: print(text, file=sys.stderr))
    rows = result["rows"]
    failed = [r for r in rows if not r["pass"]]
    for r in rows:
        mark = "pass" if r["pass"] else "FAIL"
        print(f"  [{mark}] {r['fault']}: {r['reaction']} — measured {r['measured_cycles']} cycles "
              f"(bound {r['bound_cycles']})")
    print(f"wrote {args.out}/faults.json and faults.md: {len(rows) - len(failed)}/{len(rows)} rows pass")
    return 0 if not failed else 1


def _parallel_options(p: argparse.ArgumentParser) -> None:
    """--workers and --scheduler of the commands whose independent runs go to hilgate.campaign.parallel."""
    p.add_argument("--workers", type=int, metavar="N",
                   help="local worker processes (default: the cores this process may use; 1: one run after the other "
                        "in this process)")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="run on the Dask cluster of this scheduler instead of local workers (its workers must import "
                        "hilgate and see --out)")


def _cmd_design(args: argparse.Namespace) -> int:
    from hilgate.machines.delta_gough import design

    func = design.design_delta if args.machine == "delta" else design.design_gough
    result = func(prepare_out_dir(args.out))
    print(json.dumps({k: v for k, v in result.items() if not isinstance(v, (list, dict))}, indent=1, default=str))
    print(f"wrote {args.out}")
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from hilgate.service import run_gateway

    if (args.foxglove or args.mcap) and not args.out:
        raise HilgateError("run: --foxglove and --mcap read the run record: give --out DIR")
    out = prepare_out_dir(args.out) if args.out else None
    with claim_run_dir(out) if out is not None else contextlib.nullcontext() as claim:
        code = int(run_gateway(args.config, clock=args.clock, duration_s=args.duration, out_dir=out,
                               reset_faults=args.reset_faults,
                               lockstep_timeout_s=args.lockstep_timeout, overrides=_bus_overrides(args),
                               hook_factories=_live_view(args), run_dir_claim=claim))
        if out is not None:
            _write_mcap(args, out)
    return code


def _live_view(args: argparse.Namespace) -> tuple[Any, ...]:
    """The hook factory of `--foxglove` (the live view reads the run record's rows), or none."""
    if not getattr(args, "foxglove", None):
        return ()
    from hilgate import foxglove_live

    def factory(rig: Any, recorder: Any, task: Any) -> Any:
        if recorder is None:
            raise HilgateError("--foxglove reads the run record: give --out DIR")
        return foxglove_live.live_view_from_args(args, rig=rig, record=recorder.writer, task=task)

    return (factory,)


def _write_mcap(args: argparse.Namespace, out: Path) -> None:
    """`--mcap`: run.mcap beside the run record, after the run."""
    from hilgate import mcap_export

    mc = mcap_export.mcap_options_from_args(args)
    if mc is not None and (out / "record.json").exists():
        print(f"wrote {mc.write(out)}")
        summary = out / "summary.json"
        if summary.exists():  # its list of the run's files, with run.mcap now
            from hilgate.rig.summary import write_summary

            write_summary(out, json.loads(summary.read_text()))


def _cmd_drives(args: argparse.Namespace) -> int:
    from hilgate.emulation import run_drives

    return int(run_drives(args.config, clock=args.clock, overrides=_bus_overrides(args),
                          silence_timeout_s=args.silence_timeout))


def _bus_overrides(args: argparse.Namespace) -> dict[str, dict[str, Any]]:
    ov = _set_overrides(args)
    if args.interface:
        ov.setdefault("bus", {})["interface"] = args.interface
    return ov


def _set_overrides(args: argparse.Namespace) -> dict[str, dict[str, Any]]:
    """The `--set section.key=value` options as rig-file overrides (value: a TOML value, else a string); a key
    of a sub-table is dotted further (`trajectory.ramp.settle_s=0.01`) and merges into the file's sub-table."""
    import tomllib

    ov: dict[str, dict[str, Any]] = {}
    for item in getattr(args, "set", None) or []:
        key, sep, text = item.partition("=")
        path = [part.strip() for part in key.split(".")]
        if not sep or len(path) < 2 or not all(path):
            raise HilgateError(f"--set {item!r}: expected SECTION.KEY=VALUE, e.g. executive.rate_hz=500 "
                               "(SECTION.TABLE.KEY=VALUE for a key of a sub-table)")
        try:
            value = tomllib.loads(f"v = {text.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = text.strip()
        table = ov.setdefault(path[0], {})
        for part in path[1:-1]:
            sub = table.setdefault(part, {})
            if not isinstance(sub, dict):
                raise HilgateError(f"--set {item!r}: {'.'.join(path[:-1])} was set to a value before, "
                                   "not a table")
            table = sub
        table[path[-1]] = value
    return ov


_SET_HELP = ("override a rig-file key, e.g. --set executive.rate_hz=500 (repeatable; [[bus]] and [[axis]] keys "
             "apply to every bus / axis; a sub-table's key: trajectory.ramp.settle_s=0.01)")


_INTERFACE_HELP = ("open every bus of the rig file with this python-can interface instead (channels kept), "
                   "e.g. 'unix': two processes of one host without SocketCAN")


# the rig-file keys the options of `sim`, `run` and `drives` stand for: (option, its argparse dest)
_FLAG_OF_KEY = {"rig.platform": ("--platform", "platform"), "controller.kind": ("--controller", "controller"),
                "executive.clock": ("--clock", "clock"), "executive.duration_s": ("--duration", "duration"),
                "plant.seed": ("--seed", "seed"), "bus.interface": ("--interface", "interface")}


def _flags_of(items: tuple[str, ...], args: argparse.Namespace) -> str:
    """"section.key=value" override items as the command-line options that set them (--set for the rest)."""
    out = []
    for item in items:
        key, _, value = item.partition("=")
        flag, dest = _FLAG_OF_KEY.get(key, ("", ""))
        given = dest and getattr(args, dest, None) is not None
        out.append(f"{flag} {value.strip(chr(39))}" if given else f"--set {key}={value}")
    return "command line (" + ", ".join(out) + ")"


def _seconds(text: str) -> float:
    """argparse type of --duration: seconds > 0 (the rig file's 0 means the whole trajectory)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not (v > 0.0 and v < float("inf")):
        raise argparse.ArgumentTypeError(f"{text!r}: must be > 0 seconds (leave --duration out for the whole "
                                         "trajectory)")
    return v


def _wall_seconds(text: str) -> float:
    """argparse type of monitor's and record's --duration: wall seconds > 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not (v > 0.0 and v < float("inf")):
        raise argparse.ArgumentTypeError(f"{text!r}: must be > 0 seconds (leave --duration out to run until Ctrl-C)")
    return v


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hilgate", description="hilgate: a hardware-in-the-loop servo gateway "
                                "(CiA-402 cyclic synchronous torque over python-can, emulated drives, MuJoCo plant)")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("sim", help="gateway + emulated drives + MuJoCo plant in one process")
    s.add_argument("--config", help="rig file (default: config/hybrid-<platform>.toml)")
    s.add_argument("--platform", choices=("pa1", "pa2", "pa3"),
                   help="hybrid rigs: the articulated platform (default: the rig file's; refused on other machines)")
    s.add_argument("--controller", choices=CONTROLLERS + ("joint", "measured"),
                   help="hybrid rigs: pid, ct, ct-static, ct-cartesian; delta-gough rig: joint, measured")
    s.add_argument("--clock", choices=("lockstep", "realtime"),
                   help="lockstep: simulated time, as fast as the machine goes; realtime: the rig's rate on the "
                        "monotonic clock (default: the rig file's executive.clock)")
    s.add_argument("--duration", type=_seconds, help="seconds of the test trajectory, > 0 (default: the rig "
                   "file's executive.duration_s; 0 there means the whole trajectory)")
    s.add_argument("--out", default="out", help="output directory (default: out)")
    s.add_argument("--seed", type=int, help="plant perturbation seed (default: the rig file's)")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    s.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", help=_SET_HELP)
    foxglove_live.add_live_options(s)
    mcap_export.add_mcap_options(s)
    s.set_defaults(func=_cmd_sim)

    from hilgate.campaign.c2_study import VARIANT_NAMES

    c = sub.add_parser("compare", help="the four controllers on PA1 and PA3, beside the paper's Tables 4-9")
    c.add_argument("--out", default="out/compare", help="output directory (default: %(default)s)")
    c.add_argument("--seeds", type=_seed, nargs="+", default=[1, 2, 3], metavar="SEED",
                   help="plant perturbation seeds, one run of each controller per seed (default: 1 2 3)")
    c.add_argument("--duration", type=_seconds, help="seconds of each test trajectory, > 0 (default: the whole one)")
    c.add_argument("--c2-variants", nargs="+", choices=(*VARIANT_NAMES, "none"), metavar="VARIANT",
                   help="cases of the C2 study run besides the shipped robot: C1 and C2 on each, every seed "
                   f"(default: all of them, {' '.join(VARIANT_NAMES)}; 'none' for none)")
    _parallel_options(c)
    c.add_argument("--quiet", action="store_true", help="no line per run (only where the report was written)")
    c.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                   help=_SET_HELP + "; applied to every run (the C2 study's variants on top)")
    c.set_defaults(func=_cmd_compare)

    x = sub.add_parser("effects", help="one realistic effect at a time from nominal, and all: what each moves")
    x.add_argument("--out", default="out/effects", help="output directory (default: %(default)s)")
    x.add_argument("--seeds", type=_seed, nargs="+", default=[1, 2, 3], metavar="SEED",
                   help="plant seeds, one run of each case per seed (default: 1 2 3)")
    x.add_argument("--duration", type=_seconds, help="seconds of each test trajectory, > 0 (default: the whole "
                   "one, about 9 s; 2.6 s holds the translations)")
    x.add_argument("--platforms", nargs="+", choices=("pa1", "pa3"), default=["pa1", "pa3"],
                   help="platforms (default: pa1 pa3)")
    x.add_argument("--controllers", nargs="+", choices=CONTROLLERS, default=["ct", "ct-cartesian"],
                   help="controllers (default: ct ct-cartesian, the paper's C1 and C3)")
    x.add_argument("--effects", nargs="+", metavar="CASE",
                   help="cases to run: nominal, all, effect names of hilgate.campaign.effects (default: every "
                   "one; an unknown name is refused with the known ones)")
    x.add_argument("--keep-records", action="store_true",
                   help="keep each run's record (record.bin, about 13 MB per run) beside its summary.json")
    x.add_argument("--quiet", action="store_true", help="no line per run")
    _parallel_options(x)
    x.set_defaults(func=_cmd_effects)

    k = sub.add_parser("check-config", help="validate a rig file")
    k.add_argument("file", help="the rig file to check (refused with the key and value named, exit 2)")
    k.set_defaults(func=_cmd_check_config)

    b = sub.add_parser("bus-budget", help="worst-case CAN load per bus and cycle")
    b.add_argument("--config", required=True, help="rig file")
    b.add_argument("--json", action="store_true", help="print JSON instead of the table")
    b.set_defaults(func=_cmd_bus_budget)

    m = sub.add_parser("kinematics", help="FK/IK benchmark or the paper's noise study")
    m.add_argument("--config", required=True, help="a hybrid rig file (config/hybrid-pa1.toml, -pa2, -pa3)")
    g = m.add_mutually_exclusive_group(required=True)
    g.add_argument("--bench", action="store_true", help="time the forward and inverse kinematics")
    g.add_argument("--study", choices=("noise",), help="noise: the paper's sensor-noise study of the FK")
    m.add_argument("--samples", type=int, default=2000, help="poses sampled (default: %(default)s)")
    m.add_argument("--json", action="store_true", help="print JSON instead of the table")
    m.set_defaults(func=_cmd_kinematics)

    f = sub.add_parser("faults", help="the fault-injection campaign (measured reactions, in cycles)")
    f.add_argument("--config", help="rig file (default: config/hybrid-pa1.toml); every scenario that applies to "
                   "its machine runs")
    f.add_argument("--out", default="out/faults", help="output directory (default: %(default)s)")
    f.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                   help=_SET_HELP + "; applied to every scenario's rig")
    _parallel_options(f)
    f.set_defaults(func=_cmd_faults)

    d = sub.add_parser("design", help="design studies of the second seed (linear Delta, Gough metrology)")
    d.add_argument("machine", choices=("delta", "gough"),
                   help="delta: the linear Delta's design criteria; gough: the measuring platform's optimisation")
    d.add_argument("--out", default="out/design", help="output directory (default: %(default)s)")
    d.set_defaults(func=_cmd_design)

    r = sub.add_parser("run", help="the gateway alone against its configured buses (systemd service)")
    r.add_argument("--config", required=True, help="rig file")
    r.add_argument("--clock", choices=("lockstep", "realtime"),
                   help="lockstep: wait for every TPDO of a cycle (virtual buses only); realtime: the rig's rate "
                        "(default: the rig file's executive.clock)")
    r.add_argument("--duration", type=_seconds, help="seconds of the test trajectory, > 0 (default: the rig "
                   "file's executive.duration_s; 0 there means the whole trajectory)")
    r.add_argument("--out", help="write the run record and summary.json here")
    r.add_argument("--reset-faults", action="store_true",
                   help="explicitly reset drives that are in FAULT (or hold an error) before enabling")
    r.add_argument("--lockstep-timeout", type=float, default=LOCKSTEP_TIMEOUT_S,
                   help="lockstep across processes: longest wait for a cycle's TPDOs (wall seconds, default "
                        "%(default)s); after a timeout the run is no longer cycle-exact and later waits are "
                        "one period long")
    r.add_argument("--interface", help=_INTERFACE_HELP)
    r.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", help=_SET_HELP)
    foxglove_live.add_live_options(r)
    mcap_export.add_mcap_options(r)
    r.set_defaults(func=_cmd_run)

    e = sub.add_parser("drives", help="the emulated drives and the plant alone against the configured buses")
    e.add_argument("--config", required=True, help="rig file")
    e.add_argument("--clock", choices=("lockstep", "realtime"), help="drive-side time (default: the rig file's)")
    e.add_argument("--interface", help=_INTERFACE_HELP)
    e.add_argument("--silence-timeout", type=float, default=LOCKSTEP_TIMEOUT_S, metavar="S",
                   help="lockstep: wall seconds without a frame from the gateway before the drives' time runs on "
                        "by itself (their SYNC and heartbeat watches then react); raise it on a loaded machine "
                        "(default %(default)s)")
    e.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", help=_SET_HELP)
    e.set_defaults(func=_cmd_drives)

    for name, func, helptext in (("monitor", _cmd_monitor, "live view of a running gateway (Zenoh)"),
                                 ("record", _cmd_record, "record a running gateway's samples (Zenoh)")):
        r = sub.add_parser(name, help=helptext)
        r.add_argument("--connect", help="Zenoh endpoint (default: the rig file's telemetry.endpoint)")
        r.add_argument("--config", help="rig file (for the endpoint and rig name; default hybrid-pa1)")
        r.add_argument("--rig", help="rig name (default: the rig file's)")
        r.add_argument("--duration", type=_wall_seconds, help="stop after this many seconds (wall, > 0; default: "
                       "until Ctrl-C" + (" or the end of the gateway's stream" if name == "record" else "") + ")")
        r.add_argument("--tls-root-ca", metavar="PEM", help="tls/ endpoints: the CA certificate that verifies the "
                       "gateway (default: the rig file's telemetry.tls_root_ca_certificate)")
        r.add_argument("--tls-cert", metavar="PEM", help="mutual TLS: this client's certificate (with --tls-key)")
        r.add_argument("--tls-key", metavar="PEM", help="mutual TLS: the private key of --tls-cert")
        if name == "record":
            r.add_argument("--out", required=True, help="output directory of the run record")
            r.add_argument("--max-samples", type=int, help="stop after this many samples")
        r.set_defaults(func=func)
    show.register(sub)
    mcap_export.register(sub)
    plots.register(sub)
    return p


class _ConsoleStatus(logging.StreamHandler):  # type: ignore[type-arg]
    """The status lines of `run` / `drives` on stderr (one such handler at a time)."""


def _console_status(command: str) -> None:
    """The services say on the console what they wait for and what they did (their STATUS= lines)."""
    status = logging.getLogger("hilgate.status")
    for h in [h for h in status.handlers if isinstance(h, _ConsoleStatus)]:
        status.removeHandler(h)
    console = _ConsoleStatus(sys.stderr)
    console.setFormatter(logging.Formatter(f"hilgate {command}: %(message)s"))
    status.addHandler(console)
    status.setLevel(logging.INFO)
    status.propagate = False


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    if args.command in ("run", "drives") and not args.verbose:
        _console_status(args.command)
    try:
        return int(args.func(args))
    except OverrideError as err:
        print(f"hilgate {args.command}: error: {_flags_of(err.keys, args)}: {err.detail} (the rig file {err.path} "
              "is valid without it)", file=sys.stderr)
        return 2
    except HilgateError as err:
        print(f"hilgate {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
