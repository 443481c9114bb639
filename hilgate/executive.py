"""Executive layer: owns time, the lifecycle and the fixed-rate cycle; must not know robots or transports.

Cycle k (DESIGN.md, timing model): SYNC out → (peer runs) → TPDOs in → task (estimate + control law) →
RPDOs out → statistics. Every component gets `now_s` from here; nothing below reads the clock. The
hot path never raises: a failing component returns a status, and the executive turns it into a quick
stop of every axis with the cycle and the cause recorded. The loop that calls the cycle, with its clock,
is `hilgate.cycle.run_cycles`; the fault rules it applies are in `hilgate.guards`.
"""

from __future__ import annotations

import enum
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from hilgate.cycle import CycleStats
from hilgate.errors import LifecycleError
from hilgate.fieldbus.cia402 import State402, decode_state
from hilgate.fieldbus.waiter import Waiter
from hilgate.guards import LossWindow, StoppingPointGuard, classify_event, event_fields


class Phase(enum.Enum):
    UNCONFIGURED = "unconfigured"
    CONFIGURED = "configured"
    ENABLING = "enabling"
    RUNNING = "running"
    STOPPING = "stopping"
    DONE = "done"


@dataclass(frozen=True)
class Fault:
    """A fault and its reaction, as recorded: the cycle, time, source and cause."""

    cycle: int
    time_s: float
    source: str  # drive, emcy, heartbeat, tpdo, tpdo-loss, limits, torque, task sources (fk, limits,
    # control, trajectory), plant, transport, overrun, enable, peer
    cause: str
    node: int | None = None
    code: int | None = None

    def as_dict(self) -> dict[str, Any]:
        return {"cycle": self.cycle, "time_s": self.time_s, "source": self.source, "cause": self.cause,
                "node": self.node, "code": self.code}


@dataclass
class TaskStatus:
    ok: bool = True
    source: str = "task"
    reason: str = ""


class MotionTask(Protocol):
    """The application above the fieldbus: estimation and control. Runs inside the cycle; never raises.

    `step` writes the axes' torques into `torque_out` and returns a status; `timings_ns` carries the split
    of its own compute (e.g. {"fk": ns, "control": ns}) for the statistics. `prepare` (optional, outside
    the cycle, at `arm()`) plans what `start` needs from the measured position.
    """

    timings_ns: dict[str, int]

    @property
    def n_cycles(self) -> int: ...

    def start(self, k: int, now_s: float, position_rad: np.ndarray, velocity_rad_s: np.ndarray) -> TaskStatus: ...

    def step(self, k: int, now_s: float, position_rad: np.ndarray, velocity_rad_s: np.ndarray,
             torque_out: np.ndarray) -> TaskStatus: ...


class NodeInfo(Protocol):
    """What the executive reads of a node of the bus to name it in a fault."""

    @property
    def name(self) -> str: ...

    @property
    def node_id(self) -> int: ...


class Fieldbus(Protocol):
    """The executive ↔ fieldbus seam: what the executive needs of the CiA-301/402 master
    (hilgate.fieldbus.master.Master is the implementation; tests use doubles).

    Per axis (servo drives, in axis order): `position_rad`, `velocity_rad_s`, `torque_actual_nm`,
    `statusword`, `state`, `last_emcy`. Per node (every node the master watches: the axes first, then
    other devices such as encoders): `nodes`, `tpdo_age_cycles`, and `tpdo_all_fresh` (every age is 0 after the
    last `collect`; False when unknown: the executive then reads the ages). Blocking configuration steps take a
    Waiter and raise; the hot path (`send_sync`, `collect`, `set_torque_nm`, `send_rpdos`, `request_state`,
    `drain_events`) never raises.
    """

    period_s: float
    position_rad: np.ndarray
    velocity_rad_s: np.ndarray
    torque_actual_nm: np.ndarray
    statusword: np.ndarray
    tpdo_age_cycles: np.ndarray
    tpdo_all_fresh: bool
    state: list[State402]
    last_emcy: list[Any]

    @property
    def counters(self) -> dict[str, int]: ...

    @property
    def axes(self) -> Sequence[NodeInfo]: ...

    @property
    def nodes(self) -> Sequence[NodeInfo]: ...

    def boot(self, waiter: Waiter, timeout_s: float, *, reset_node: bool = False) -> None: ...

    def configure(self, waiter: Waiter) -> None: ...

    def read_drive_states(self, waiter: Waiter) -> None: ...

    def start(self) -> None: ...

    def send_sync(self, now_s: float) -> bool: ...

    def collect(self, now_s: float) -> None: ...

    def set_torque_nm(self, torques: Any) -> bool: ...

    def send_rpdos(self, now_s: float) -> bool: ...

    def request_state(self, target: State402, axes: Sequence[int] | None = None) -> bool: ...

    def drain_events(self) -> list[Any]: ...

    def shutdown(self, waiter: Waiter, *, quick_stop_timeout_s: float = ..., disable_timeout_s: float = ...,
                 standstill_rad_s: float = ..., release: bool = ..., release_timeout_s: float = ...) -> bool: ...


class Hooks(Protocol):
    """Optional observers called once per cycle, outside the timed compute (records, telemetry). A hook
    with a `split_name` attribute is also timed on its own, into `stats.split(split_name)`. A hook with an
    `on_idle()` method is called between cycles too (`Executive.idle`: the loop's idle time), for work that
    must not run in a cycle (encoding a log)."""

    def on_cycle(self, k: int, now_s: float, ex: Executive) -> None: ...

    def on_fault(self, fault: Fault) -> None: ...


Guard = Callable[[float, np.ndarray, np.ndarray], "TaskStatus | None"]


def _prepare_splits(stats: CycleStats, hooks: _HookSet, task: Any) -> None:
    """Every timing split's array now (before the loop), in the order the cycles would make them: each is a few
    hundred KiB whose pages are written when it is made (`CycleStats.split`), not in the first cycle recording it."""
    stats.split("frames")
    stats.split("task")
    hooks.prepare(stats)
    for name in getattr(task, "timings_ns", {}):
        stats.split(name)


class _HookSet:
    """The executive's hooks, called after each cycle; those with a `split_name` attribute are timed on their
    own into `stats.split(split_name)`, all of them together into `stats.split("hooks")`."""

    def __init__(self, hooks: Sequence[Hooks]) -> None:
        self.hooks = list(hooks)
        self._split_names = [getattr(h, "split_name", None) for h in self.hooks]
        self.idle = [f for f in (getattr(h, "on_idle", None) for h in self.hooks) if callable(f)]
        # per hook: its on_cycle and its own split's array (None: timed only with the others), and the "hooks"
        # array, for the CycleStats they were taken from (`_arrays`)
        self._stats: CycleStats | None = None
        self._timed: list[tuple[Callable[[int, float, Executive], None], np.ndarray | None]] = []
        self._all: np.ndarray | None = None

    def _arrays(self, s: CycleStats) -> None:
        self._timed = [(h.on_cycle, None if name is None else s.split(name))
                       for h, name in zip(self.hooks, self._split_names, strict=True)]
        self._all = s.split("hooks")
        self._stats = s

    def prepare(self, s: CycleStats) -> None:
        """The hooks' split arrays in `s` now (before the loop), as their first `run` would make them."""
        if self.hooks and s is not self._stats:
            self._arrays(s)

    def run(self, ex: Executive, now_s: float, i: int) -> None:
        if not self.hooks:
            return
        s = ex.stats
        k = ex.k
        if i >= s.capacity:
            for h in self.hooks:
                h.on_cycle(k, now_s, ex)
            return
        if s is not self._stats:
            self._arrays(s)
        clock = time.perf_counter_ns
        th0 = clock()
        for on_cycle, split in self._timed:
            if split is None:
                on_cycle(k, now_s, ex)
            else:
                t_h = clock()
                on_cycle(k, now_s, ex)
                split[i] = clock() - t_h
        self._all[i] = clock() - th0  # type: ignore[index]  # set with _stats

    def run_idle(self, stats: CycleStats) -> None:
        """The hooks' `on_idle`, their time summed into `stats.idle_ns`."""
        if self.idle:
            t0 = time.perf_counter_ns()
            for f in self.idle:
                f()
            stats.idle_ns += time.perf_counter_ns() - t0


def _limit_guard(limits_rad: np.ndarray | None, n_axes: int, reaction_s: float, deceleration_rad_s2: float,
                 lookahead_s: float | None) -> StoppingPointGuard | None:
    """The executive's joint-limit guard (None without limits); LifecycleError for limits of the wrong shape."""
    if limits_rad is None:
        return None
    if np.shape(limits_rad) != (n_axes, 2):
        raise LifecycleError(f"position_limits_rad must be ({n_axes}, 2), got shape {np.shape(limits_rad)}")
    return StoppingPointGuard(limits_rad, reaction_s=reaction_s, deceleration=deceleration_rad_s2,
                              lookahead_s=lookahead_s)


class Executive:
    """The fixed-rate cycle and lifecycle of one rig.

    Inputs: a Fieldbus (the master), a MotionTask, the state wanted per phase. Outputs: RPDOs each cycle,
    `faults`, `events`, `counters`, `stats`. `begin_cycle` and `finish_cycle` run inside the cycle (never
    raise).

    Fault rules checked every cycle (each one records a `Fault` and quick-stops every axis):
    - no TPDO from an axis for `missing_tpdo_cycles` cycles in a row (the node is named);
    - more than `tpdo_loss_max` cycles without a TPDO from one axis within the last
      `tpdo_loss_window_cycles` cycles (the frame-loss tolerance; `counters["tpdo_missed"]` counts
      every axis-cycle without a fresh TPDO while enabling or running);
    - an EMCY, a heartbeat timeout, an unexpected boot-up or NMT state, an axis leaving OPERATION ENABLED;
    - a failed CAN send (bus-off, ENOBUFS): detected in the cycle it happens;
    - `max_consecutive_overruns` late cycles in a row (lateness above one period);
    - a non-finite torque from the task (every axis is sent 0 that cycle);
    - with `position_limits_rad` (n, 2): an axis whose stopping point leaves its limits, so that the quick
      stop starts before the limit. The stopping point is the position after `limit_reaction_s` at the
      measured velocity plus the braking distance v^2 / (2 `limit_deceleration_rad_s2`) (`limit_lookahead_s`
      instead: the position extrapolated that far ahead, no braking term);
    - every `guards` entry (task-level predicates, e.g. the workspace, run after the task's step):
      `guard(now_s, position_rad, velocity_rad_s) -> TaskStatus | None` (None or ok: no fault);
    - the task's own status (forward kinematics, joint limits, control law).
    Re-enabling: `arm()` refuses (LifecycleError naming nodes and causes) while a fault is not
    acknowledged: a fault recorded by this executive, or a drive found in FAULT or with an active error
    (statusword warning bit) by `configure()`. The explicit reset is `arm(reset_faults=True)` (CiA-402
    fault reset of faulted axes; the task restarts from the measured pose) or
    `configure(..., reset_faults=True)` (NMT reset node: the drives' own error state is cleared too).
    """

    def __init__(self, *, master: Fieldbus, task: MotionTask, period_s: float, n_axes: int,
                 missing_tpdo_cycles: int, max_consecutive_overruns: int, enable_timeout_s: float,
                 stop_timeout_s: float, hooks: Sequence[Hooks] = (), capacity: int = 0,
                 hold_after_cycles: int = 0, tpdo_loss_window_cycles: int = 1000, tpdo_loss_max: int = 50,
                 position_limits_rad: np.ndarray | None = None, limit_reaction_s: float = 0.002,
                 limit_deceleration_rad_s2: float = 50.0, guards: Sequence[Guard] = (),
                 limit_lookahead_s: float | None = None) -> None:
        self._State402 = State402
        self.master = master
        self.task = task
        self.period_s = period_s
        self.period_ns = round(period_s * 1e9)
        self.n_axes = n_axes
        self.missing_tpdo_cycles = missing_tpdo_cycles
        self.max_consecutive_overruns = max_consecutive_overruns
        self.enable_cycles = max(1, round(enable_timeout_s / period_s))
        self.stop_cycles = max(1, round(stop_timeout_s / period_s))
        self._hooks = _HookSet(hooks)
        self.phase = Phase.UNCONFIGURED
        self.faults: list[Fault] = []
        self.events: list[dict[str, Any]] = []
        self._untimed: list[dict[str, Any]] = []  # events whose time is the next cycle's (arm())
        self.k = 0  # cycles since the executive started cycling
        self.last_now_s = 0.0  # time of the cycle being finished (hooks read it)
        self.k_motion = -1  # index into the task's reference (-1 before motion)
        self.motion_started_k: int | None = None
        self.stop_started_k: int | None = None
        self.stopped_k: int | None = None
        self.first_fault_k: int | None = None
        self.quick_stopped_k: int | None = None
        self.hold_after_cycles = hold_after_cycles
        self.torque = np.zeros(n_axes)
        self.torque_command = self.torque  # what was passed to the master this cycle (N·m)
        self._zero = np.zeros(n_axes)
        self.stats = CycleStats(capacity or 1)
        self._phase_k = 0
        self._t_begin = 0
        self._t_sync_ns = 0
        self._last_begin_ns = 0
        self._send_errors_seen = 0
        # frame-loss tolerance: cycles with a missing TPDO in the sliding window, per node
        self.loss = LossWindow(len(master.nodes), window_cycles=tpdo_loss_window_cycles, max_missed=tpdo_loss_max)
        self.guards = list(guards)
        # the joint-limit guard: the quick stop starts before an axis's stopping point leaves its limits
        self.limit_guard = _limit_guard(position_limits_rad, n_axes, limit_reaction_s, limit_deceleration_rad_s2,
                                        limit_lookahead_s)
        self.counters: dict[str, int] = {"tpdo_missed": 0, "torque_invalid_cycles": 0, "arm_refused": 0,
                                         "resets": 0}
        self.pending_faults: list[dict[str, Any]] = []  # drives found faulted by configure()
        self._started = False  # NMT start sent (by the first arm() after configure())
        self._disable_first: list[int] = []  # axes armed from QUICK STOP ACTIVE: disabled, then enabled
        self._unacknowledged: list[Fault] = []  # faults since the last (explicit) arm

    @property
    def hooks(self) -> tuple[Hooks, ...]:
        """The hooks, in call order (change them with `add_hook` or by assigning a new sequence)."""
        return tuple(self._hooks.hooks)

    @hooks.setter
    def hooks(self, hooks: Sequence[Hooks]) -> None:
        self._hooks = _HookSet(hooks)

    def add_hook(self, hook: Hooks) -> None:
        """One more hook, called after the others (outside the cycle: between runs)."""
        self._hooks = _HookSet([*self._hooks.hooks, hook])

    @property
    def done(self) -> bool:
        return self.phase is Phase.DONE

    def idle(self) -> None:
        """Between cycles (the cycle loop calls it in its idle time, never inside a cycle): the hooks'
        `on_idle`; its time is summed into `stats.idle_ns`."""
        self._hooks.run_idle(self.stats)

    # -- lifecycle (blocking, outside the cycle) --------------------------------------------------------
    def configure(self, waiter: Waiter, *, boot_timeout_s: float, reset_faults: bool = False) -> None:
        """NMT boot, SDO configuration of every drive (checked), drive health check; no NMT start yet.

        The health check reads each drive's statusword, position and velocity over SDO
        (`master.read_drive_states`): a drive in FAULT (or FAULT REACTION ACTIVE) or with the warning bit
        set (statusword bit 7: an active error, e.g. the loss of SYNC or of the master's heartbeat it
        reacted to) is listed in `pending_faults`, and `arm()` then refuses without an explicit reset. (A
        gateway that crashed, or ended on a fault, leaves its drives watching its heartbeat, which stops:
        they hold that error. A clean end releases them first: `Master.shutdown(release=True)`.)
        `reset_faults=True` is that reset at boot: NMT reset node (the drives' application and error state
        restart) instead of reset communication.
        The drives stay PRE-OPERATIONAL: `arm()` starts them (NMT start) as its last step, right before
        the cycle loop, so that from their first SYNC on the SYNC stream and the master's heartbeat never
        pause (a drive watches both only once it has seen them; a pause between a configuration cycle
        and the loop would outlast its SYNC timeout in realtime).
        Raises on any failure (SdoAbortedError with the abort code and the object,
        HilgateTimeoutError, ConfigurationCheckError, TransportError): nothing is enabled then.
        """
        if self.phase is not Phase.UNCONFIGURED:
            raise LifecycleError(f"configure() in phase {self.phase.value}")
        if reset_faults:
            self.master.boot(waiter, boot_timeout_s, reset_node=True)
            self.counters["resets"] += 1
            self.event(waiter.now(), "reset", how="NMT reset node at boot")
        else:
            self.master.boot(waiter, boot_timeout_s)
        self.master.configure(waiter)
        self.pending_faults = drive_health(self.master, waiter)
        for p in self.pending_faults:
            self.event(waiter.now(), "drive-fault-at-configure", **p)
        self._started = False
        self.phase = Phase.CONFIGURED

    def reset_reasons(self) -> list[str]:
        """Why `arm()` needs an explicit reset now (empty: it does not)."""
        return reset_reasons(self.master, self.pending_faults, self._unacknowledged,
                             configured=self.phase is Phase.CONFIGURED)

    def event(self, now_s: float | None, kind: str, **fields: Any) -> None:
        """Append an event: its cycle, `time_s` on the executive's clock (the record's `time_s`), kind, fields.
        `now_s` None (arm(): what it starts goes out with the next cycle's frames): the time of that cycle,
        set when it begins."""
        ev = {"cycle": self.k, "time_s": now_s, "event": kind, **fields}
        self.events.append(ev)
        if now_s is None:
            self._untimed.append(ev)

    def arm(self, *, reset_faults: bool = False) -> None:
        """Start cycling towards OPERATION ENABLED (zero torque until every axis is enabled).

        Allowed after configure() and, to re-enable, after a run ended (phase DONE). Refuses with
        LifecycleError, naming each node and cause, while a fault is not acknowledged (see
        `reset_reasons()`), unless `reset_faults=True`: the explicit reset, which acknowledges the faults
        and makes the master fault-reset the faulted axes. The task restarts from the measured pose
        (`MotionTask.start` once every axis is enabled), so re-enabling never makes a jump.
        """
        if self.phase not in (Phase.CONFIGURED, Phase.DONE):
            raise LifecycleError(f"arm() in phase {self.phase.value}")
        reasons = self.reset_reasons()
        if reasons and not reset_faults:
            self.counters["arm_refused"] += 1
            self.event(self.last_now_s, "arm-refused", reasons=reasons)  # (no cycle follows)
            raise LifecycleError("arm() refused: an explicit reset is required (arm(reset_faults=True), "
                                 "hilgate run --reset-faults): " + "; ".join(reasons))
        if reasons:
            self.counters["resets"] += 1
            self.event(None, "reset", how="explicit fault reset at arm", reasons=reasons)
        self.pending_faults = []
        self._unacknowledged = []
        if self.phase is Phase.DONE:  # re-enable: a new motion from the measured pose
            self.k_motion = -1
            self.motion_started_k = None
            self.stop_started_k = None
            self.stopped_k = None
            self.quick_stopped_k = None
            self.loss.clear()
            self.stats.consecutive_overruns = 0
        # plan what the task needs at enable now, outside the cycle (a ramp takes tens of ms to sample)
        prepare = getattr(self.task, "prepare", None)
        if callable(prepare):
            st = prepare(self.master.position_rad)
            if not st.ok:
                self.event(None, "prepare", detail=st.reason)
        _prepare_splits(self.stats, self._hooks, self.task)
        self._set_phase(Phase.ENABLING, None)
        S = self._State402
        self.master.request_state(S.OPERATION_ENABLED)
        # an axis still braking in QUICK STOP ACTIVE is disabled first (transition 12): transition 16 back
        # to OPERATION ENABLED exists only for the quick stop options 5..8 (0x605A), not the ramps 1..4
        self._disable_first = [i for i, st in enumerate(self.master.state) if st is S.QUICK_STOP_ACTIVE]
        if self._disable_first:
            self.master.request_state(S.SWITCH_ON_DISABLED, axes=self._disable_first)
        if not self._started:
            # last: NMT start, and the loop's first SYNC follows (configure() explains why nothing may
            # come between them)
            self.master.start()
            self._started = True

    # -- the cycle ---------------------------------------------------------------------------------------
    def begin_cycle(self, now_s: float) -> None:
        """Step 1 of the cycle: SYNC on every bus."""
        self._t_begin = time.perf_counter_ns()
        if self._untimed:  # events of arm(): at the first cycle after it
            for ev in self._untimed:
                ev["time_s"] = now_s
            self._untimed.clear()
        self.master.send_sync(now_s)
        self._t_sync_ns = time.perf_counter_ns() - self._t_begin

    def finish_cycle(self, now_s: float, *, lateness_ns: int = 0) -> None:
        """Steps 3–4: collect TPDOs, check faults, run the task, send RPDOs, statistics."""
        m = self.master
        t0 = time.perf_counter_ns()
        m.collect(now_s)
        t1 = time.perf_counter_ns()
        self._check_fieldbus(now_s)
        phase = self.phase
        torque = self._zero
        tk0 = tk1 = t1
        if phase is Phase.RUNNING:
            km = self.k_motion
            if km >= self.task.n_cycles + self.hold_after_cycles:
                self._begin_stop(now_s, normal=True)
            else:
                tk0 = time.perf_counter_ns()
                try:
                    st = self.task.step(min(km, self.task.n_cycles - 1), now_s, m.position_rad,
                                        m.velocity_rad_s, self.torque)
                except Exception as err:  # a task bug must not stop the cycle: it is a fault like any other
                    st = TaskStatus(False, "task", f"task step raised {err!r}")
                tk1 = time.perf_counter_ns()
                if st.ok and self.guards:
                    for guard in self.guards:
                        gs = guard(now_s, m.position_rad, m.velocity_rad_s)
                        if gs is not None and not gs.ok:
                            st = gs
                            break
                if st.ok:
                    torque = self.torque
                    self.k_motion = km + 1
                else:
                    self.fault(now_s, st.source, st.reason)
        elif phase is Phase.ENABLING:
            self._step_enabling(now_s)
        elif phase is Phase.STOPPING:
            self._step_stopping(now_s)
        if m.set_torque_nm(torque) is False and torque is not self._zero:
            # a non-finite torque: nothing of this command reaches a drive (every axis gets 0), quick stop
            m.set_torque_nm(self._zero)
            self.counters["torque_invalid_cycles"] += 1
            bad = [m.axes[i].node_id for i in range(self.n_axes) if not math.isfinite(float(torque[i]))]
            self.fault(now_s, "torque", f"non-finite torque command for node(s) {bad}: every axis sent 0")
            torque = self._zero
        self.torque_command = torque
        t2 = time.perf_counter_ns()
        m.send_rpdos(now_s)
        t3 = time.perf_counter_ns()
        self._check_send_errors(now_s)
        # statistics: the gateway's own work is SYNC + collect..send (in lockstep the peer runs in between)
        s = self.stats
        i = s.n
        s.record(compute_ns=self._t_sync_ns + (t3 - t0), lateness_ns=lateness_ns,
                 period_ns=self._t_begin - self._last_begin_ns if self._last_begin_ns else self.period_ns,
                 frames_ns=(t1 - t0) + (t3 - t2) + self._t_sync_ns, task_ns=tk1 - tk0,
                 task_timings_ns=self.task.timings_ns if phase is Phase.RUNNING else None)
        self._last_begin_ns = self._t_begin
        if lateness_ns > self.period_ns:
            s.overruns += 1
            s.consecutive_overruns += 1
            if s.consecutive_overruns == self.max_consecutive_overruns:
                self.fault(now_s, "overrun", f"{s.consecutive_overruns} consecutive overruns "
                           f"(limit {self.max_consecutive_overruns})")
        else:
            s.consecutive_overruns = 0
        self.last_now_s = now_s
        self._hooks.run(self, now_s, i)
        self.k += 1

    # -- phases ------------------------------------------------------------------------------------------
    def _set_phase(self, phase: Phase, now_s: float | None) -> None:
        self.phase = phase
        self._phase_k = self.k
        self.event(now_s, "phase", phase=phase.value)

    def _step_enabling(self, now_s: float) -> None:
        states = self.master.state
        if self._disable_first and all(states[i] is not self._State402.QUICK_STOP_ACTIVE
                                       for i in self._disable_first):
            self.master.request_state(self._State402.OPERATION_ENABLED, axes=self._disable_first)
            self._disable_first = []
        if all(s is self._State402.OPERATION_ENABLED for s in states):
            try:
                st = self.task.start(self.k, now_s, self.master.position_rad, self.master.velocity_rad_s)
            except Exception as err:  # caught per component, like step
                st = TaskStatus(False, "task", f"task start raised {err!r}")
            if not st.ok:
                self.fault(now_s, st.source, st.reason)
                return
            self.motion_started_k = self.k
            self.k_motion = 0
            self._set_phase(Phase.RUNNING, now_s)
        elif self.k - self._phase_k > self.enable_cycles:
            late = [f"{i + 1}:{s.name}" for i, s in enumerate(states) if s is not self._State402.OPERATION_ENABLED]
            self.fault(now_s, "enable", f"axes not in OPERATION_ENABLED after {self.enable_cycles} cycles: "
                       + ", ".join(late))

    def _begin_stop(self, now_s: float, *, normal: bool, cause: str = "end of motion") -> None:
        self.stop_started_k = self.k
        self._set_phase(Phase.STOPPING, now_s)
        self.master.request_state(self._State402.QUICK_STOP_ACTIVE)
        if not normal:
            self.event(now_s, "reaction", reaction="quick stop", cause=cause)

    def _step_stopping(self, now_s: float) -> None:
        S = self._State402
        states = self.master.state
        if self.quick_stopped_k is None and all(s in (S.QUICK_STOP_ACTIVE, S.SWITCH_ON_DISABLED, S.FAULT,
                                                          S.NOT_READY_TO_SWITCH_ON) for s in states):
            self.quick_stopped_k = self.k
            self.event(now_s, "quick-stopped", states=[s.name for s in states])
        done = all(s in (S.SWITCH_ON_DISABLED, S.FAULT, S.NOT_READY_TO_SWITCH_ON, S.READY_TO_SWITCH_ON)
                   for s in states)
        if done or self.k - self._phase_k > self.stop_cycles:
            if not done:
                left = [f"{i + 1}:{s.name}" for i, s in enumerate(states)]
                self.event(now_s, "stop-timeout", states=left)
            self.stopped_k = self.k
            self._set_phase(Phase.DONE, now_s)

    # -- faults ------------------------------------------------------------------------------------------
    def fault(self, now_s: float, source: str, cause: str, *, node: int | None = None,
              code: int | None = None) -> None:
        """Record a fault and quick-stop every axis (idempotent for the reaction; every fault is recorded)."""
        f = Fault(self.k, now_s, source, cause, node, code)
        self.faults.append(f)
        self._unacknowledged.append(f)
        for h in self.hooks:
            h.on_fault(f)
        if self.first_fault_k is None:
            self.first_fault_k = self.k
        if self.phase in (Phase.RUNNING, Phase.ENABLING):
            self._begin_stop(now_s, normal=False, cause=f"{source}: {cause}")

    def _check_fieldbus(self, now_s: float) -> None:
        m = self.master
        for ev in m.drain_events():
            kind, text, is_fault, code = classify_event(ev)
            self.event(now_s, kind, node=ev.node_id, detail=text, **event_fields(ev))
            if is_fault and self.phase in (Phase.RUNNING, Phase.ENABLING, Phase.STOPPING):
                self.fault(now_s, kind, text, node=ev.node_id, code=code)
        if self.phase in (Phase.RUNNING, Phase.ENABLING):
            if not m.tpdo_all_fresh:  # else every age is 0
                age = m.tpdo_age_cycles
                worst = int(age.argmax())
                oldest = int(age[worst])
                if oldest > 0:  # a node without a fresh TPDO this cycle
                    missed = age > 0
                    self.counters["tpdo_missed"] += int(np.count_nonzero(missed))
                    self.loss.add(self.k, missed)
                if oldest >= self.missing_tpdo_cycles:
                    nd = m.nodes[worst]
                    self.fault(now_s, "tpdo", f"no TPDO from node {nd.node_id} ({nd.name}) for "
                               f"{oldest} cycles (limit {self.missing_tpdo_cycles})", node=nd.node_id)
            lossy, n_lost = self.loss.worst(self.k)
            if n_lost > self.loss.max_missed and self.phase in (Phase.RUNNING, Phase.ENABLING):
                nd = m.nodes[lossy]
                self.fault(now_s, "tpdo-loss", f"{n_lost} cycles without a TPDO from node {nd.node_id} "
                           f"({nd.name}) in the last {self.loss.window_cycles} cycles (tolerance "
                           f"{self.loss.max_missed})", node=nd.node_id)
            if self.phase is Phase.RUNNING and self.limit_guard is not None:
                i = self.limit_guard.check(m.position_rad, m.velocity_rad_s)
                if i is not None:
                    ax = m.axes[i]
                    self.fault(now_s, "limits", f"node {ax.node_id} ({ax.name}) " + self.limit_guard.describe(
                        i, float(m.position_rad[i]), float(m.velocity_rad_s[i])), node=ax.node_id)
            states = m.state
            S = self._State402
            if self.phase is Phase.RUNNING and states.count(S.OPERATION_ENABLED) != len(states):
                for i, s in enumerate(states):
                    if s is not S.OPERATION_ENABLED:
                        ax = m.axes[i]
                        self.fault(now_s, "drive", f"node {ax.node_id} ({ax.name}) left OPERATION_ENABLED: "
                                   f"{s.name}", node=ax.node_id)
                        break

    def _check_send_errors(self, now_s: float) -> None:
        n = self.master.counters.get("send_errors", 0)
        if n != self._send_errors_seen:  # a send failed in this cycle
            self._send_errors_seen = n
            if self.phase in (Phase.RUNNING, Phase.ENABLING):
                self.fault(now_s, "transport", f"CAN send failed in this cycle ({n} send errors so far): "
                           "bus-off or send buffer full")


def reset_reasons(m: Fieldbus, pending: Sequence[dict[str, Any]], unacknowledged: Sequence[Fault], *,
                  configured: bool) -> list[str]:
    """Why re-enabling needs an explicit reset: the drives found faulted at configuration (`pending`), the
    faults not acknowledged, and (after a run) the axes in FAULT. Empty: it does not."""
    reasons = [f"node {p['node']} ({p['axis']}) found in {p['state']} (statusword 0x{p['statusword']:04X}"
               + ("" if p["error_code"] is None else f", EMCY 0x{p['error_code']:04X}")
               + ("; warning: an active error" if p["statusword"] & 0x0080 else "") + ") at configuration"
               for p in pending]
    reasons += [f"fault at cycle {f.cycle} ({f.source}{'' if f.node is None else f', node {f.node}'}): "
                f"{f.cause}" for f in unacknowledged[:5]]
    if len(unacknowledged) > 5:
        reasons.append(f"... and {len(unacknowledged) - 5} more faults")
    for ax, st in zip(m.axes, m.state, strict=False):
        if st in (State402.FAULT, State402.FAULT_REACTION_ACTIVE) and not configured:
            reasons.append(f"node {ax.node_id} is in {st.name}")
    return reasons


def drive_health(m: Fieldbus, waiter: Waiter) -> list[dict[str, Any]]:
    """Drives found faulted or with an active error (blocking, over SDO, before NMT start): one dict per
    drive in FAULT or FAULT REACTION ACTIVE or with the statusword's warning bit 7 set."""
    m.read_drive_states(waiter)
    out: list[dict[str, Any]] = []
    for i, ax in enumerate(m.axes):
        statusword = int(m.statusword[i])
        state = decode_state(statusword)
        if state in (State402.FAULT, State402.FAULT_REACTION_ACTIVE) or statusword & 0x0080:
            emcy = m.last_emcy[i]
            out.append({"node": ax.node_id, "axis": ax.name, "state": state.name, "statusword": statusword,
                        "error_code": None if emcy is None else int(emcy.error_code)})
    return out


__all__ = ["Executive", "Fault", "Fieldbus", "Hooks", "MotionTask", "Phase", "TaskStatus"]
