"""Rig layer, the in-process simulation (`hilgate sim`): the gateway and the far side of one rig on in-process
buses, in one thread, for every machine.

The gateway (master, executive, motion task, record, telemetry) is exactly the one `hilgate run` builds
(`hilgate.rig.gateway`); only the buses are in-process `LoopbackBus` endpoints and the far side
(`hilgate.rig.far_side`: emulated drives, encoders and the MuJoCo plant) answers on them. Nothing from the
plant reaches the gateway except CAN frames; the plant's truth is recorded (columns `true_*`) for the
evaluation only. Time: in lockstep the simulated time of every clock (frames, drives, plant) is what the
runner advances; in realtime the executive's cycles follow the monotonic clock and the far side is polled in
the same thread.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from drives.drive import DriveParameters
from hilgate.cycle import LoopResult, cycle_clock, run_cycles
from hilgate.executive import Phase
from hilgate.fieldbus.waiter import LockstepWaiter, RealtimeWaiter
from hilgate.plots import write_run_plots
from hilgate.records import FrameLog, RunDirClaim, claim_run_dir
from hilgate.rig.far_side import build_far_side, far_side_of
from hilgate.rig.gateway import Gateway, HookFactory, build_gateway
from hilgate.rig.load import load_rig, machine_of
from hilgate.rig.mujoco_log import MUJOCO_LOG_NAME, route_mujoco_warnings
from hilgate.rig.summary import plain_counters, run_summary, write_summary
from hilgate.signals import signal_handlers, signal_name
from hilgate.transport import LoopbackBus, LoopbackListener

_RUN_IDS = itertools.count(1)

PostCycleHook = Callable[["SimRig", int, float], "bool | None"]


@dataclass
class SimOptions:
    """One in-process run: the rig file and what the command line changes of it."""

    config: Path
    platform: str | None = None
    controller: str | None = None
    clock: str | None = None
    duration_s: float | None = None
    out_dir: Path = Path("out")
    seed: int | None = None
    progress: bool = True
    plots: bool = True
    frame_log: bool | None = None
    # test hooks: (cycle of motion, node id, error code) — force a drive fault during motion
    inject_drive_fault: tuple[int, int, int] | None = None
    extra_overrides: dict[str, dict[str, Any]] = field(default_factory=dict)
    # explicit reset at boot: NMT reset node instead of reset communication (clears the drives' faults)
    reset_faults: bool = False
    # the plant keeps moving one period at a time when no SYNC comes (a silent or lossy gateway)
    free_run: bool = False
    # more executive hooks made once the record exists, e.g. a Foxglove live view: factory(rig, recorder, task)
    hook_factories: tuple[HookFactory, ...] = ()
    # the caller's claim on out_dir (`claim_run_dir`), kept by the caller; None: the run claims it itself
    run_dir_claim: RunDirClaim | None = None


@dataclass(frozen=True)
class RunProgress:
    """Where a run is: the cycle count, the executive's phase, and the motion cycle out of the task's total
    (the move to the start, the test trajectory, the hold after it; boot, enabling and stopping are not
    motion cycles)."""

    cycle: int
    phase: str
    motion_cycle: int
    motion_total: int


def rig_overrides(opts: SimOptions) -> dict[str, dict[str, Any]]:
    """The rig-file overrides the options stand for."""
    ov: dict[str, dict[str, Any]] = {k: dict(v) for k, v in opts.extra_overrides.items()}
    if opts.platform:
        ov.setdefault("rig", {})["platform"] = opts.platform
    if opts.clock:
        ov.setdefault("executive", {})["clock"] = opts.clock
    if opts.duration_s is not None:
        ov.setdefault("executive", {})["duration_s"] = opts.duration_s
    if opts.controller:
        ov.setdefault("controller", {})["kind"] = opts.controller
    if opts.seed is not None:
        ov.setdefault("plant", {})["seed"] = opts.seed
    if opts.frame_log is not None:
        ov.setdefault("record", {})["frame_log"] = opts.frame_log
    return ov


class SimPeer:
    """The far side as the cycle loop's peer: `poll(now_s)` runs the emulator (drives, encoders and, on each
    complete set of SYNCs, the plant); `poll_ns` is the time spent there, for the benchmark split."""

    def __init__(self, emulator: Any) -> None:
        self.emulator = emulator
        self.poll_ns = 0

    def poll(self, now_s: float) -> int:
        t0 = time.perf_counter_ns()
        n = int(self.emulator.poll(now_s))
        self.poll_ns += time.perf_counter_ns() - t0
        return n


class SimRig:
    """One in-process rig, built by `build_sim(opts)` (no bus traffic yet).

    The steps of `run_sim` are methods so that a fault campaign can act between them and between cycles:
    `configure()`, `arm()`, `run()` (cycles until DONE or a limit; `post_cycle_hooks` run after each cycle),
    `idle()` (the gateway silent, as if killed or stopped: only the far side runs on simulated time),
    `restart_gateway()` (a new gateway on the same drives, as after a crash), `shutdown()`, `close()`,
    `summary()`. Simulated time runs on across all of them. Parts: `gateway` (and its `master`, `ex`,
    `task`, `recorder`, `telemetry`), `far` (and its `plant`, `emulator`, `drives`, `encoders`), the buses.
    """

    def __init__(self, opts: SimOptions) -> None:
        self.opts = opts
        rig = self.rig = load_rig(opts.config, overrides=rig_overrides(opts), emulated_drive=DriveParameters)
        self.machine = machine_of(rig)
        ex_cfg = self.ex_cfg = rig.executive
        T = self.period_s = ex_cfg.period_s
        out = self.out = Path(opts.out_dir)
        # one run per output directory: a second run into it is refused (RunDirBusyError) before any file
        self._own_claim = opts.run_dir_claim is None
        self.claim = claim_run_dir(out) if opts.run_dir_claim is None else opts.run_dir_claim
        self.wall0 = time.perf_counter()
        self._closed = False
        self.stop_reason: str | None = None  # set by request_stop (SIGINT/SIGTERM/SIGHUP): end the loop, shut down
        self.post_cycle_hooks: list[PostCycleHook] = []
        self.results: list[LoopResult] = []
        # in-process buses: one gateway endpoint, one far-side endpoint, one frame-log endpoint per bus
        run_id = next(_RUN_IDS)
        self.clock_now = [0.0]  # the simulated time stamped on every frame the gateway sends
        self.channels = {b.name: f"sim{run_id}-{b.name}" for b in rig.buses}
        log_buses: dict[str, LoopbackListener] = {}
        self.emu_buses: dict[str, LoopbackBus] = {}
        self.gw_buses: dict[str, LoopbackBus] = {}
        try:
            self.emu_buses = {name: LoopbackBus(ch, fd=rig.bus(name).fd) for name, ch in self.channels.items()}
            self.gw_buses = self._gateway_buses()
            log_buses = ({name: LoopbackListener(ch) for name, ch in self.channels.items()}  # as the bus name
                         if rig.record.frame_log else {})
            self.frame_log: FrameLog | None = FrameLog(out / "frames.log", log_buses) if log_buses else None
            # the gateway first: its motion task samples and checks the trajectory before any plant exists
            self._build_gateway(out, frame_log=self.frame_log)
            self.far = build_far_side(rig, self.emu_buses, free_run_period_s=T if opts.free_run else None)
            self.plant = self.far.plant
            self.emulator = self.far.emulator
            self.drives = self.far.drives
            self.peer = SimPeer(self.emulator)
            self.waiter = LockstepWaiter(self.emulator.poll, on_wait=self._set_now)
            self.now_s = 0.0  # simulated time of the next cycle
            self.injected_at: int | None = None
            self._unroute_warnings = route_mujoco_warnings(out / MUJOCO_LOG_NAME)
        except BaseException:  # nothing was sent: close what was opened, release the directory, then refuse
            for bus in itertools.chain(self.gw_buses.values(), self.emu_buses.values(), log_buses.values()):
                bus.shutdown()
            self.release()
            raise

    # -- parts --------------------------------------------------------------------------------------------
    def _gateway_buses(self) -> dict[str, LoopbackBus]:
        buses = {name: LoopbackBus(ch, fd=self.rig.bus(name).fd) for name, ch in self.channels.items()}
        for b in buses.values():
            b.set_clock(self._clock)
        return buses

    def _clock(self) -> float:
        return self.clock_now[0]

    def _set_now(self, t: float) -> None:
        self.clock_now[0] = t

    def _build_gateway(self, out: Path, *, frame_log: FrameLog | None) -> None:
        truth = (far_side_of(self.rig.rig.kind).truth_fields(), self._fill_truth)
        self.gateway: Gateway = build_gateway(self.rig, self.gw_buses, out_dir=out, frame_log=frame_log,
                                              header={"seed": self.seed}, record_extra=truth,
                                              hook_factories=self.opts.hook_factories)
        self.master = self.gateway.master
        self.ex = self.gateway.executive
        self.task: Any = self.gateway.task
        self.recorder = self.gateway.recorder
        self.telemetry = self.gateway.telemetry

    def _fill_truth(self, cols: dict[str, Any], i: int) -> None:
        """Record columns of the plant's truth (evaluation only), as the devices last sampled it."""
        self.far.stepper.fill_truth(cols, i)

    @property
    def seed(self) -> Any:
        """The plant's perturbation seed of this run (None when the machine's plant has none)."""
        return getattr(self.rig.machine.plant, "seed", None)

    @property
    def desc(self) -> Any:
        """The hybrid robot's description (hybrid rigs only)."""
        return self.task.desc

    # -- lifecycle ----------------------------------------------------------------------------------------
    def configure(self, *, reset_faults: bool | None = None) -> None:
        """Boot and configure every node through the gateway (raises like Executive.configure)."""
        reset = self.opts.reset_faults if reset_faults is None else reset_faults
        # the drives are powered before the gateway starts (as on a rig): their power-on boot-ups are on the
        # bus before the master's reset, which drops them as left-overs and waits for the reset's own
        self.emulator.poll(self.now_s)
        self.ex.configure(self.waiter, boot_timeout_s=self.ex_cfg.boot_timeout_s, reset_faults=reset)
        self.now_s = self.waiter.now()
        self.clock_now[0] = self.now_s

    def arm(self, *, reset_faults: bool = False) -> None:
        self.ex.arm(reset_faults=reset_faults)

    def run(self, *, max_cycles: int | None = None, progress: Callable[[RunProgress], None] | None = None,
            lateness_s: Callable[[int], float] | None = None) -> LoopResult:
        """Cycles from the current simulated time until the executive is DONE, `max_cycles` pass, the plant
        faults (recorded as a fault, the run stops) or a post-cycle hook returns False."""
        T = self.period_s
        ex = self.ex
        stepper = self.far.stepper
        inject = self.opts.inject_drive_fault
        hooks = self.post_cycle_hooks

        def post_cycle(k: int, now_s: float) -> bool:
            self.clock_now[0] = now_s + T
            go_on = True
            st = stepper.status
            if st is not None and not st.ok and ex.phase is not Phase.DONE:
                ex.fault(now_s, "plant", st.reason)  # recorded in the cycle the plant reported it
                stepper.status = None
                go_on = False
            if inject is not None and ex.k_motion == inject[0] and self.injected_at is None:
                for d in self.drives:
                    if d.node_id == inject[1]:
                        d.inject_fault(inject[2])
                        self.injected_at = ex.k
            for h in hooks:
                if h(self, k, now_s) is False:
                    go_on = False
            if self.stop_reason is not None:
                ex.events.append({"cycle": ex.k, "time_s": now_s, "event": "signal",
                                  "detail": f"{self.stop_reason}: quick stop, disable, NMT stop"})
                go_on = False
            return go_on

        start_s = self.now_s
        if self.ex_cfg.clock == "lockstep":  # cycles on the period grid k T (configuration ends anywhere)
            start_s = math.ceil(start_s / T - 1e-9) * T
        self.clock_now[0] = start_s
        limit = ex.stats.capacity if max_cycles is None else max_cycles
        clock = cycle_clock(self.ex_cfg.clock, period_s=T, start_s=start_s, lateness_s=lateness_s)
        on_progress = None
        if progress is not None:
            def on_progress(k: int) -> None:
                task = ex.task
                progress(RunProgress(cycle=k, phase=ex.phase.value, motion_cycle=max(ex.k_motion, 0),
                                     motion_total=int(task.n_cycles) + ex.hold_after_cycles))
        result = run_cycles(ex, clock, peer=self.peer, max_cycles=limit, gc_off=self.ex_cfg.gc_off_in_cycle,
                            on_progress=on_progress, post_cycle=post_cycle)
        self.now_s = start_s + result.cycles * T if self.ex_cfg.clock == "lockstep" else self.waiter.now()
        self.results.append(result)
        return result

    def idle(self, n_cycles: int, *, each: PostCycleHook | None = None) -> None:
        """The gateway is silent for n_cycles periods (killed, or stopped by SIGSTOP): nothing is sent or
        received on its side; the far side keeps polling on advancing simulated time (with `free_run`, the
        plant keeps moving). `each(sim, i, now_s)` runs after each period."""
        T = self.period_s
        for i in range(n_cycles):
            now = self.now_s
            self.clock_now[0] = now
            self.peer.poll(now)
            if each is not None:
                each(self, i, now)
            self.now_s = now + T
        self.clock_now[0] = self.now_s

    def restart_gateway(self, out_dir: Path) -> None:
        """A new gateway process on the same drives (after a crash): the old gateway endpoints close
        without a word (what SIGKILL does), new ones open on the same channels with a new master,
        executive, recorder (in `out_dir`) and telemetry. Call configure() and arm() next."""
        self.gateway.close()
        for b in self.gw_buses.values():
            b.shutdown()
        self.gw_buses = self._gateway_buses()
        self.frame_log = None
        self.waiter = LockstepWaiter(self.emulator.poll, start_s=self.now_s, on_wait=self._set_now)
        self._build_gateway(Path(out_dir), frame_log=None)

    def request_stop(self, signum: int, frame: Any = None) -> None:
        """Signal handler (SIGINT, SIGTERM, SIGHUP): the loop ends after this cycle; the shutdown follows."""
        if self.stop_reason is None:
            self.stop_reason = signal_name(signum)

    def shutdown(self, **timeouts: Any) -> bool:
        """The master's shutdown: quick stop, disable, NMT stop (cycles through a waiter at the current time).
        `timeouts`: Master.shutdown's quick_stop_timeout_s / disable_timeout_s."""
        lockstep = self.ex_cfg.clock == "lockstep"
        waiter = LockstepWaiter(self.emulator.poll, start_s=self.now_s, on_wait=self._set_now) if lockstep \
            else RealtimeWaiter(self.emulator.poll)
        clean = bool(self.master.shutdown(waiter, **timeouts))
        if lockstep:
            self.now_s = waiter.now()
        return clean

    def close(self, *, release: bool = True) -> None:
        """Close the record, the telemetry and every bus endpoint, and give the output directory back unless
        `release` is False (then `release()` after the last file; safe to call twice)."""
        if not self._closed:
            self._closed = True
            self._unroute_warnings()
            try:
                self.gateway.close(interrupted_by=self.stop_reason)  # the recorder closes the frame log
            finally:
                for b in itertools.chain(self.gw_buses.values(), self.emu_buses.values()):
                    b.shutdown()
        if release:
            self.release()

    def release(self) -> None:
        """Give the output directory back (its own claim only; a claim passed in is the caller's; safe twice)."""
        if self._own_claim:
            self.claim.release()

    def summary(self, *, write: bool = True) -> dict[str, Any]:
        """summary.json of the run (after close())."""
        result = LoopResult(cycles=sum(r.cycles for r in self.results), wall_s=sum(r.wall_s for r in self.results),
                            sim_s=sum(r.sim_s for r in self.results))
        summary = run_summary(self.gateway, result, wall_total_s=time.perf_counter() - self.wall0)
        stepper = self.far.stepper
        cyc = max(result.cycles, 1)
        summary["seed"] = self.seed
        summary["fieldbus"]["drives"] = plain_counters(self.emulator.counters)
        summary["plant_steps"] = stepper.steps
        summary["peer_us_per_cycle"] = {"drives_and_plant": self.peer.poll_ns / cyc / 1000.0,
                                        "plant": stepper.ns / cyc / 1000.0}
        summary["recorder_us_per_cycle"] = (self.recorder.ns if self.recorder is not None else 0) / cyc / 1000.0
        opts = self.opts
        if opts.inject_drive_fault is not None:
            summary["injected_fault"] = {"node": opts.inject_drive_fault[1], "code": opts.inject_drive_fault[2],
                                         "cycle": self.injected_at}
        if write:
            write_summary(self.out, summary)
        return summary


def build_sim(opts: SimOptions) -> SimRig:
    """Build (and check) everything of one in-process run; no bus traffic yet. Raises ConfigError."""
    return SimRig(opts)


def run_sim(opts: SimOptions, *, progress: Callable[[RunProgress], None] | None = None,
            install_signals: bool = False) -> dict[str, Any]:
    """Run one simulation and write summary.json, the run record, the frame log and plots into out_dir.

    Raises ConfigError (bad rig, before any bus traffic; RunDirBusyError: another run holds out_dir, which
    is held from before the first file to after the last), HilgateError (configuration of the drives
    failed: the gateway never enabled; an SdoAbortedError carries the abort code and the object) and
    LifecycleError (a drive was found faulted at configuration: an explicit reset is needed,
    `SimOptions.reset_faults`). Faults during motion are not raised: they are in `faults`.
    `progress(RunProgress)` is called every 200 cycles. With `install_signals` (the command line), SIGINT,
    SIGTERM and SIGHUP end the run after the cycle they came in: the drives are quick-stopped, disabled and
    stopped as at the end of the trajectory, and the summary says `"outcome": "interrupted"` with the signal.
    """
    sim = build_sim(opts)
    try:
        try:
            with signal_handlers(sim.request_stop) if install_signals else contextlib.nullcontext():
                sim.configure()
                sim.arm()
                sim.run(progress=progress)
                clean = sim.shutdown()
        finally:
            sim.close(release=False)
        summary = sim.summary(write=False)
        summary["outcome"] = ("interrupted" if sim.stop_reason is not None else "fault" if summary["faults"]
                              else "done")
        summary["stop_reason"] = sim.stop_reason
        summary["shutdown_clean"] = clean
        if opts.plots:
            written = write_run_plots(sim.out) + sim.machine.plot(sim.out, summary)
            summary["plots"] = [p.name for p in written]
        write_summary(sim.out, summary)
    finally:
        sim.release()  # the output directory is held until its last file is written
    return summary


def check_rig_file(path: str | Path) -> str:
    """Load a rig file and check it against its machine; returns a one-line summary. Raises ConfigError
    naming the file and field (before any bus traffic)."""
    rig = load_rig(path, emulated_drive=DriveParameters)
    return machine_of(rig).describe(rig)


__all__ = ["RunProgress", "SimOptions", "SimRig", "build_sim", "check_rig_file", "rig_overrides", "run_sim"]
