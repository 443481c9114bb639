"""Executive layer: owns time, the lifecycle and the fixed-rate cycle; must not know robots or transports.

Cycle k (DESIGN.md, timing model): SYNC out → (peer runs) → TPDOs in → task (estimate + control law) →
RPDOs out → statistics. Every component gets `now_s` from here; nothing below reads the clock. The
hot path never raises: a failing component returns a status, and the executive turns it into a quick
stop of every axis with the cycle and the cause recorded.
"""

from __future__ import annotations

import enum
import gc
import logging
import math
import os
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from hilgate.errors import HilgateTimeoutError, LifecycleError

log = logging.getLogger(__name__)


class Waiter(Protocol):
    """Lets the other side of the bus run while a blocking protocol step (SDO, boot-up) waits."""

    def now(self) -> float: ...

    def wait(self, timeout_s: float) -> None: ...


class Peer(Protocol):
    """What runs on the far side of the bus in one process (emulated drives + plant); None on a real rig."""

    def poll(self, now_s: float) -> int: ...


class LockstepWaiter:
    """Simulated time: each wait runs the peer once and advances the simulated clock by `step_s`."""

    def __init__(self, peer: Peer | None, *, start_s: float = 0.0, step_s: float = 50e-6,
                 on_wait: Callable[[float], None] | None = None) -> None:
        self._t = start_s
        self._peer = peer
        self._step_s = step_s
        self._on_wait = on_wait

    def now(self) -> float:
        return self._t

    def advance_to(self, t_s: float) -> None:
        self._t = max(self._t, t_s)

    def wait(self, timeout_s: float) -> None:
        if self._peer is not None:
            self._peer.poll(self._t)
        self._t += min(max(timeout_s, 1e-6), self._step_s)
        if self._on_wait is not None:
            self._on_wait(self._t)


class RealtimeWaiter:
    """Monotonic time; waits sleep briefly (a peer in another process answers meanwhile)."""

    def __init__(self, peer: Peer | None = None, *, on_wait: Callable[[float], None] | None = None) -> None:
        self._peer = peer
        self._on_wait = on_wait

    def now(self) -> float:
        return time.monotonic()

    def wait(self, timeout_s: float) -> None:
        if self._peer is not None:
            self._peer.poll(self.now())
        time.sleep(min(max(timeout_s, 0.0), 200e-6))
        if self._on_wait is not None:
            self._on_wait(self.now())


class Phase(enum.Enum):
    UNCONFIGURED = "unconfigured"
    CONFIGURED = "configured"
    ENABLING = "enabling"
    RUNNING = "running"
    STOPPING = "stopping"
    DONE = "done"


@dataclass(frozen=True)
class Fault:
    """A fault and its reaction, as recorded: the cycle, simulated/monotonic time, source and cause."""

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

    `step` writes nine (or n) torques into `torque_out` and returns a status; `timings_ns` carries
    the split of its own compute (e.g. {"fk": ns, "control": ns}) for the statistics.
    """

    @property
    def n_cycles(self) -> int: ...

    def start(self, k: int, now_s: float, position_rad: np.ndarray, velocity_rad_s: np.ndarray) -> TaskStatus: ...

    def step(self, k: int, now_s: float, position_rad: np.ndarray, velocity_rad_s: np.ndarray,
             torque_out: np.ndarray) -> TaskStatus: ...

    timings_ns: dict[str, int]


class Fieldbus(Protocol):
    """What the executive needs of the CiA-301/402 master (hilgate.fieldbus.master.Master)."""

    position_rad: np.ndarray
    velocity_rad_s: np.ndarray
    torque_actual_nm: np.ndarray
    statusword: np.ndarray
    tpdo_age_cycles: np.ndarray

    def send_sync(self, now_s: float) -> None: ...

    def collect(self, now_s: float) -> None: ...

    def send_rpdos(self, now_s: float) -> None: ...

    def set_torque_nm(self, torques: np.ndarray) -> Any: ...


class Hooks(Protocol):
    """Optional observers called once per cycle, outside the timed compute (records, telemetry). A hook
    with a `split_name` attribute is also timed on its own, into `stats.split(split_name)`."""

    def on_cycle(self, k: int, now_s: float, ex: Executive) -> None: ...

    def on_fault(self, fault: Fault) -> None: ...


@dataclass
class CycleStats:
    """Per-cycle timings, preallocated; summarised in µs by `summary()`."""

    capacity: int
    compute_ns: np.ndarray = field(init=False)
    period_ns: np.ndarray = field(init=False)
    lateness_ns: np.ndarray = field(init=False)
    split_ns: dict[str, np.ndarray] = field(init=False, default_factory=dict)
    n: int = 0
    overruns: int = 0
    consecutive_overruns: int = 0
    skipped_periods: int = 0  # realtime: periods without a cycle after a stall (run_cycles)

    def __post_init__(self) -> None:
        self.compute_ns = np.zeros(self.capacity, dtype=np.int64)
        self.period_ns = np.zeros(self.capacity, dtype=np.int64)
        self.lateness_ns = np.zeros(self.capacity, dtype=np.int64)

    def split(self, name: str) -> np.ndarray:
        arr = self.split_ns.get(name)
        if arr is None:
            arr = self.split_ns[name] = np.zeros(self.capacity, dtype=np.int64)
        return arr

    def summary(self) -> dict[str, Any]:
        n = self.n

        def pct(a: np.ndarray) -> dict[str, float]:
            if n == 0:
                return {}
            x = a[:n] / 1000.0
            return {"min": float(x.min()), "median": float(np.median(x)), "p99": float(np.percentile(x, 99)),
                    "p99_9": float(np.percentile(x, 99.9)), "max": float(x.max())}

        out: dict[str, Any] = {"cycles": n, "overruns": self.overruns, "skipped_periods": self.skipped_periods,
                               "compute_us": pct(self.compute_ns), "period_us": pct(self.period_ns[1:n + 1]
                                                                                  if n > 1 else self.period_ns),
                               "lateness_us": pct(self.lateness_ns)}
        out["split_us"] = {k: pct(v) for k, v in self.split_ns.items()}
        return out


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

    def __init__(self, *, master: Any, task: MotionTask, period_s: float, n_axes: int,
                 missing_tpdo_cycles: int, max_consecutive_overruns: int, enable_timeout_s: float,
                 stop_timeout_s: float, hooks: Sequence[Hooks] = (), capacity: int = 0,
                 hold_after_cycles: int = 0, tpdo_loss_window_cycles: int = 1000, tpdo_loss_max: int = 50,
                 position_limits_rad: np.ndarray | None = None, limit_reaction_s: float = 0.002,
                 limit_deceleration_rad_s2: float = 50.0,
                 guards: Sequence[Callable[[float, np.ndarray, np.ndarray], TaskStatus | None]] = (),
                 limit_lookahead_s: float | None = None) -> None:
        from hilgate.fieldbus.cia402 import State402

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
        self.hooks = list(hooks)
        self.phase = Phase.UNCONFIGURED
        self.faults: list[Fault] = []
        self.events: list[dict[str, Any]] = []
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
        # frame-loss tolerance: cycles with a missing TPDO in the sliding window, per axis
        if tpdo_loss_window_cycles < 1 or tpdo_loss_max < 0:
            raise LifecycleError(f"tpdo_loss_window_cycles (={tpdo_loss_window_cycles}) must be >= 1 and "
                                 f"tpdo_loss_max (={tpdo_loss_max}) >= 0")
        self.tpdo_loss_window_cycles = tpdo_loss_window_cycles
        self.tpdo_loss_max = tpdo_loss_max
        self._loss_events: deque[tuple[int, np.ndarray]] = deque()
        self._loss_counts = np.zeros(n_axes, dtype=np.int64)
        # look-ahead position guard
        if limit_lookahead_s is not None:  # the first form: pure extrapolation x + v * lookahead, no braking term
            limit_reaction_s, limit_deceleration_rad_s2 = limit_lookahead_s, math.inf
        if not (limit_reaction_s >= 0.0 and limit_deceleration_rad_s2 > 0.0):
            raise LifecycleError(f"limit_reaction_s (={limit_reaction_s}) must be >= 0 and "
                                 f"limit_deceleration_rad_s2 (={limit_deceleration_rad_s2}) > 0")
        self.limit_reaction_s = float(limit_reaction_s)
        self.limit_deceleration_rad_s2 = float(limit_deceleration_rad_s2)
        self.guards = list(guards)
        self.position_limits_rad: np.ndarray | None = None
        if position_limits_rad is not None:
            lim = np.asarray(position_limits_rad, dtype=float)
            if lim.shape != (n_axes, 2) or not (lim[:, 0] < lim[:, 1]).all():
                raise LifecycleError(f"position_limits_rad must be ({n_axes}, 2) with low < high, got {lim!r}")
            self.position_limits_rad = lim
            self._lim_lo: list[float] = lim[:, 0].tolist()
            self._lim_hi: list[float] = lim[:, 1].tolist()
        self.counters: dict[str, int] = {"tpdo_missed": 0, "torque_invalid_cycles": 0, "arm_refused": 0,
                                         "resets": 0}
        self.pending_faults: list[dict[str, Any]] = []  # drives found faulted by configure()
        self._started = False  # NMT start sent (by the first arm() after configure())
        self._disable_first: list[int] = []  # axes armed from QUICK STOP ACTIVE: disabled, then enabled
        self._unacknowledged: list[Fault] = []  # faults since the last (explicit) arm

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
            self.events.append({"cycle": self.k, "event": "reset", "how": "NMT reset node at boot"})
        else:
            self.master.boot(waiter, boot_timeout_s)
        self.master.configure(waiter)
        self.pending_faults = self._drive_health(waiter)
        for p in self.pending_faults:
            self.events.append({"cycle": self.k, "event": "drive-fault-at-configure", **p})
        self._started = False
        self.phase = Phase.CONFIGURED

    def _drive_health(self, waiter: Waiter) -> list[dict[str, Any]]:
        """Drives found faulted or with an active error (blocking, over SDO, before NMT start)."""
        m = self.master
        read_states = getattr(m, "read_drive_states", None)
        if read_states is None:  # a master without SDO (test doubles): nothing to check
            return []
        from hilgate.fieldbus.cia402 import decode_state

        S = self._State402
        read_states(waiter)
        out: list[dict[str, Any]] = []
        for i, ax in enumerate(m.axes):
            statusword = int(m.statusword[i])
            state = decode_state(statusword)
            if state in (S.FAULT, S.FAULT_REACTION_ACTIVE) or statusword & 0x0080:
                emcy = m.last_emcy[i] if hasattr(m, "last_emcy") else None
                out.append({"node": ax.node_id, "axis": ax.name, "state": state.name, "statusword": statusword,
                            "error_code": None if emcy is None else int(emcy.error_code)})
        return out

    def reset_reasons(self) -> list[str]:
        """Why `arm()` needs an explicit reset now (empty: it does not)."""
        S = self._State402
        reasons = [f"node {p['node']} ({p['axis']}) found in {p['state']} (statusword 0x{p['statusword']:04X}"
                   + ("" if p["error_code"] is None else f", EMCY 0x{p['error_code']:04X}")
                   + ("; warning: an active error" if p["statusword"] & 0x0080 else "") + ") at configuration"
                   for p in self.pending_faults]
        reasons += [f"fault at cycle {f.cycle} ({f.source}{'' if f.node is None else f', node {f.node}'}): "
                    f"{f.cause}" for f in self._unacknowledged[:5]]
        if len(self._unacknowledged) > 5:
            reasons.append(f"... and {len(self._unacknowledged) - 5} more faults")
        axes = getattr(self.master, "axes", None)
        for i, s in enumerate(self.master.state):
            if s in (S.FAULT, S.FAULT_REACTION_ACTIVE) and self.phase is not Phase.CONFIGURED:
                node = axes[i].node_id if axes is not None else i + 1
                reasons.append(f"node {node} is in {s.name}")
        return reasons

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
            self.events.append({"cycle": self.k, "event": "arm-refused", "reasons": reasons})
            raise LifecycleError("arm() refused: an explicit reset is required (arm(reset_faults=True), "
                                 "hilgate run --reset-faults): " + "; ".join(reasons))
        if reasons:
            self.counters["resets"] += 1
            self.events.append({"cycle": self.k, "event": "reset", "how": "explicit fault reset at arm",
                                "reasons": reasons})
        self.pending_faults = []
        self._unacknowledged = []
        if self.phase is Phase.DONE:  # re-enable: a new motion from the measured pose
            self.k_motion = -1
            self.motion_started_k = None
            self.stop_started_k = None
            self.stopped_k = None
            self.quick_stopped_k = None
            self._loss_events.clear()
            self._loss_counts[:] = 0
            self.stats.consecutive_overruns = 0
        # plan what the task needs at enable now, outside the cycle (a ramp takes tens of ms to sample)
        prepare = getattr(self.task, "prepare", None)
        if callable(prepare):
            st = prepare(self.master.position_rad)
            if not st.ok:
                self.events.append({"cycle": self.k, "event": "prepare", "detail": st.reason})
        self._set_phase(Phase.ENABLING)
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
            bad = [m.axes[i].node_id if hasattr(m, "axes") else i + 1
                   for i in range(self.n_axes) if not math.isfinite(float(torque[i]))]
            self.fault(now_s, "torque", f"non-finite torque command for node(s) {bad}: every axis sent 0")
            torque = self._zero
        self.torque_command = torque
        t2 = time.perf_counter_ns()
        m.send_rpdos(now_s)
        t3 = time.perf_counter_ns()
        self._check_send_errors(now_s)
        # statistics
        s = self.stats
        i = s.n
        if i < s.capacity:
            # the gateway's own work: SYNC + collect..send (in lockstep the peer runs in between)
            s.compute_ns[i] = self._t_sync_ns + (t3 - t0)
            s.lateness_ns[i] = lateness_ns
            s.period_ns[i] = self._t_begin - self._last_begin_ns if self._last_begin_ns else self.period_ns
            s.split("frames")[i] = (t1 - t0) + (t3 - t2) + self._t_sync_ns
            s.split("task")[i] = tk1 - tk0
            for name, ns in self.task.timings_ns.items():
                s.split(name)[i] = ns if phase is Phase.RUNNING else 0
            s.n = i + 1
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
        th0 = time.perf_counter_ns()
        for h in self.hooks:
            hook_split = getattr(h, "split_name", None)  # a hook timed on its own (split_us[name])
            if hook_split is None or i >= s.capacity:
                h.on_cycle(self.k, now_s, self)
            else:
                t_h = time.perf_counter_ns()
                h.on_cycle(self.k, now_s, self)
                s.split(hook_split)[i] = time.perf_counter_ns() - t_h
        if self.hooks and i < s.capacity:
            s.split("hooks")[i] = time.perf_counter_ns() - th0
        self.k += 1

    # -- phases ------------------------------------------------------------------------------------------
    def _set_phase(self, phase: Phase) -> None:
        self.phase = phase
        self._phase_k = self.k
        self.events.append({"cycle": self.k, "event": "phase", "phase": phase.value})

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
            self._set_phase(Phase.RUNNING)
        elif self.k - self._phase_k > self.enable_cycles:
            late = [f"{i + 1}:{s.name}" for i, s in enumerate(states) if s is not self._State402.OPERATION_ENABLED]
            self.fault(now_s, "enable", f"axes not in OPERATION_ENABLED after {self.enable_cycles} cycles: "
                       + ", ".join(late))

    def _begin_stop(self, now_s: float, *, normal: bool, cause: str = "end of motion") -> None:
        self.stop_started_k = self.k
        self._set_phase(Phase.STOPPING)
        self.master.request_state(self._State402.QUICK_STOP_ACTIVE)
        if not normal:
            self.events.append({"cycle": self.k, "time_s": now_s, "event": "reaction", "reaction": "quick stop",
                                "cause": cause})

    def _step_stopping(self, now_s: float) -> None:
        S = self._State402
        states = self.master.state
        if self.quick_stopped_k is None and all(s in (S.QUICK_STOP_ACTIVE, S.SWITCH_ON_DISABLED, S.FAULT,
                                                          S.NOT_READY_TO_SWITCH_ON) for s in states):
            self.quick_stopped_k = self.k
            self.events.append({"cycle": self.k, "time_s": now_s, "event": "quick-stopped",
                                "states": [s.name for s in states]})
        done = all(s in (S.SWITCH_ON_DISABLED, S.FAULT, S.NOT_READY_TO_SWITCH_ON, S.READY_TO_SWITCH_ON)
                   for s in states)
        if done or self.k - self._phase_k > self.stop_cycles:
            if not done:
                left = [f"{i + 1}:{s.name}" for i, s in enumerate(states)]
                self.events.append({"cycle": self.k, "event": "stop-timeout", "states": left})
            self.stopped_k = self.k
            self._set_phase(Phase.DONE)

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
            self.events.append({"cycle": self.k, "time_s": now_s, "event": kind, "node": ev.node_id,
                                "detail": text})
            if is_fault and self.phase in (Phase.RUNNING, Phase.ENABLING, Phase.STOPPING):
                self.fault(now_s, kind, text, node=ev.node_id, code=code)
        if self.phase in (Phase.RUNNING, Phase.ENABLING):
            age = m.tpdo_age_cycles
            worst = int(age.argmax())
            if age[worst] > 0:  # an axis without a fresh TPDO this cycle
                missed = age > 0
                self.counters["tpdo_missed"] += int(np.count_nonzero(missed))
                self._loss_events.append((self.k, missed))
                self._loss_counts += missed
            if age[worst] >= self.missing_tpdo_cycles:
                ax = m.axes[worst]
                self.fault(now_s, "tpdo", f"no TPDO from node {ax.node_id} ({ax.name}) for "
                           f"{int(age[worst])} cycles (limit {self.missing_tpdo_cycles})", node=ax.node_id)
            q = self._loss_events
            if q:
                horizon = self.k - self.tpdo_loss_window_cycles
                while q and q[0][0] <= horizon:
                    self._loss_counts -= q.popleft()[1]
                lossy = int(self._loss_counts.argmax())
                n_lost = int(self._loss_counts[lossy])
                if n_lost > self.tpdo_loss_max and self.phase in (Phase.RUNNING, Phase.ENABLING):
                    ax = m.axes[lossy]
                    self.fault(now_s, "tpdo-loss", f"{n_lost} cycles without a TPDO from node {ax.node_id} "
                               f"({ax.name}) in the last {self.tpdo_loss_window_cycles} cycles (tolerance "
                               f"{self.tpdo_loss_max})", node=ax.node_id)
            if self.phase is Phase.RUNNING and self.position_limits_rad is not None:
                self._check_limits(now_s)
            if self.phase is Phase.RUNNING:
                S = self._State402
                for i, s in enumerate(m.state):
                    if s is not S.OPERATION_ENABLED:
                        ax = m.axes[i]
                        self.fault(now_s, "drive", f"node {ax.node_id} ({ax.name}) left OPERATION_ENABLED: "
                                   f"{s.name}", node=ax.node_id)
                        break

    def _check_limits(self, now_s: float) -> None:
        """Quick stop before a limit: the stopping point x + v t_r + v|v| / 2a outside the limits.
        (Plain floats: for nine axes a Python loop costs a fraction of numpy's per-call overhead.)"""
        m = self.master
        velocity = m.velocity_rad_s.tolist()
        position = m.position_rad.tolist()
        t_r = self.limit_reaction_s
        k = 0.5 / self.limit_deceleration_rad_s2
        los, his = self._lim_lo, self._lim_hi
        for i, v in enumerate(velocity):
            stop = position[i] + v * (t_r + (v if v > 0.0 else -v) * k)
            if stop > his[i] or stop < los[i]:
                break
        else:
            return  # (NaN compares false: an axis without a position yet is not judged here)
        v = velocity[i]
        lo, hi = los[i], his[i]
        ax = m.axes[i]
        self.fault(now_s, "limits", f"node {ax.node_id} ({ax.name}) at {math.degrees(position[i]):.2f} "
                   f"deg, {math.degrees(v):.1f} deg/s cannot stop inside its limits "
                   f"[{math.degrees(lo):.1f}, {math.degrees(hi):.1f}] deg (reaction "
                   f"{self.limit_reaction_s * 1000:.0f} ms, braking {self.limit_deceleration_rad_s2:g} rad/s^2)",
                   node=ax.node_id)

    def _check_send_errors(self, now_s: float) -> None:
        n = self.master.counters.get("send_errors", 0)
        if n != self._send_errors_seen:
            self._send_errors_seen = n
            if self.phase in (Phase.RUNNING, Phase.ENABLING):
                self.fault(now_s, "transport", f"CAN send failed in this cycle ({n} send errors so far): "
                           "bus-off or send buffer full")


def classify_event(ev: Any) -> tuple[str, str, bool, int | None]:
    """(kind, text, is_fault, error code) of a fieldbus event (hilgate.fieldbus.events)."""
    from hilgate.fieldbus import events as fe
    from hilgate.fieldbus.codec import NmtState

    axis = getattr(ev, "axis", "") or f"node {ev.node_id}"
    if isinstance(ev, fe.EmcyEvent):
        if ev.is_reset:
            return "emcy", f"node {ev.node_id}: EMCY error reset", False, 0
        return ("emcy", f"node {ev.node_id}: EMCY 0x{ev.error_code:04X} {ev.name} (error register "
                f"0x{ev.error_register:02X}, manufacturer {ev.manufacturer.hex()})", True, ev.error_code)
    if isinstance(ev, fe.HeartbeatTimeoutEvent):
        return ("heartbeat", f"{axis} (node {ev.node_id}): no heartbeat for {ev.now_s - ev.last_seen_s:.3f} s "
                f"(timeout {ev.timeout_s:.3f} s)", True, None)
    if isinstance(ev, fe.BootUpEvent):
        return ("boot-up", f"{axis} (node {ev.node_id}) booted" + ("" if ev.expected else " unexpectedly (reset)"),
                not ev.expected, None)
    if isinstance(ev, fe.NmtStateEvent):
        return ("nmt", f"{axis} (node {ev.node_id}) reports NMT state {ev.state.name}",
                ev.state is not NmtState.OPERATIONAL, None)
    if isinstance(ev, fe.StateChangeEvent):
        return ("state", f"{axis} (node {ev.node_id}): {ev.old.name} -> {ev.new.name} "
                f"(statusword 0x{ev.statusword:04X})", False, None)
    if isinstance(ev, fe.HeartbeatResumedEvent):
        return "heartbeat-resumed", f"{axis} (node {ev.node_id}): heartbeat resumed", False, None
    return type(ev).__name__, repr(ev), False, None


def realtime_setup(*, priority: int, cpu_affinity: Sequence[int], lock_memory: bool) -> list[str]:
    """Ask for SCHED_FIFO, CPU affinity and mlockall where permitted; returns warnings for what was refused."""
    warnings: list[str] = []
    if cpu_affinity:
        try:
            os.sched_setaffinity(0, set(cpu_affinity))
        except (OSError, ValueError) as err:
            warnings.append(f"CPU affinity {list(cpu_affinity)} refused: {err}")
    if priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except (OSError, AttributeError) as err:
            warnings.append(f"SCHED_FIFO priority {priority} refused ({err}); running with normal scheduling")
    if lock_memory:
        try:
            import ctypes

            libc = ctypes.CDLL("libc.so.6", use_errno=True)
            if libc.mlockall(3) != 0:  # MCL_CURRENT | MCL_FUTURE
                warnings.append(f"mlockall refused: {os.strerror(ctypes.get_errno())}")
        except OSError as err:
            warnings.append(f"mlockall unavailable: {err}")
    return warnings


@dataclass
class LoopResult:
    cycles: int
    wall_s: float
    sim_s: float


def run_cycles(ex: Executive, *, clock: str, peer: Peer | None, start_s: float, max_cycles: int,
               gc_off: bool = True, on_progress: Callable[[int], None] | None = None,
               post_cycle: Callable[[int, float], bool] | None = None,
               lateness_s: Callable[[int], float] | None = None) -> LoopResult:
    """Drive the executive until it is DONE or `max_cycles` pass.

    lockstep: simulated time k·T, the peer (if any) polled after SYNC and after the RPDOs, no sleeping.
    `lateness_s(k)` (lockstep only, fault injection: the CPU taken away) makes cycle k start that much
    late in simulated time (never before the previous cycle's start plus T/4); the executive counts the
    lateness and the overruns exactly as in realtime, and the drives see the late SYNC.
    realtime: absolute monotonic deadlines on the grid k·T from the start; lateness and overruns are measured;
    after a stall longer than a period the missed periods are skipped, not made up (see the loop).
    `post_cycle(k, now_s)` runs after each cycle (e.g. the plant's fault check); returning False stops.
    """
    T = ex.period_s
    T_ns = ex.period_ns
    was_gc = gc.isenabled()
    if gc_off:
        gc.collect()
        gc.disable()
    wall0 = time.perf_counter()
    k = 0
    try:
        if clock == "lockstep":
            last = -math.inf
            while k < max_cycles and ex.phase is not Phase.DONE:
                now = start_s + k * T
                late_ns = 0
                if lateness_s is not None:
                    due = now
                    now = max(due + max(0.0, lateness_s(k)), last + 0.25 * T)
                    late_ns = round((now - due) * 1e9)
                    last = now
                ex.begin_cycle(now)
                if peer is not None:
                    peer.poll(now)
                ex.finish_cycle(now, lateness_ns=late_ns)
                if peer is not None:
                    peer.poll(now)
                if post_cycle is not None and not post_cycle(k, now):
                    k += 1
                    break
                k += 1
                if on_progress is not None and k % 200 == 0:
                    on_progress(k)
        elif clock == "realtime":
            t0 = time.monotonic_ns()
            grid = 0  # the deadline of the next cycle is t0 + grid T (grid = k unless periods were skipped)
            behind_ns = 0  # how far the first missed deadline lies before that one
            while k < max_cycles and ex.phase is not Phase.DONE:
                deadline = t0 + grid * T_ns
                while True:
                    now_ns = time.monotonic_ns()
                    if now_ns >= deadline:
                        break
                    remaining = deadline - now_ns
                    if remaining > 200_000:
                        time.sleep((remaining - 150_000) / 1e9)
                lateness = now_ns - deadline + behind_ns
                now = start_s + (now_ns - t0) / 1e9
                ex.begin_cycle(now)
                if peer is not None:
                    peer.poll(now)
                ex.finish_cycle(now, lateness_ns=lateness)
                if peer is not None:
                    peer.poll(now)
                if post_cycle is not None and not post_cycle(k, now):
                    k += 1
                    break
                k += 1
                if on_progress is not None and k % 200 == 0:
                    on_progress(k)
                # A deadline missed by more than a whole period (the process was stalled) is not made up by
                # cycles back to back (a burst of SYNCs, every one of them an overrun): the next cycle starts
                # at once, on the period grid, and counts as one overrun of its lateness from the first
                # missed deadline; the periods left out are counted in stats.skipped_periods.
                grid += 1
                current = (time.monotonic_ns() - t0) // T_ns  # the period the clock is in now
                if current > grid:
                    skipped = current - grid
                    ex.stats.skipped_periods += skipped
                    behind_ns = skipped * T_ns
                    grid = current
                else:
                    behind_ns = 0
        else:
            raise LifecycleError(f"unknown clock '{clock}' (lockstep or realtime)")
    finally:
        if gc_off and was_gc:
            gc.enable()
    wall = time.perf_counter() - wall0
    return LoopResult(cycles=k, wall_s=wall, sim_s=k * T)


__all__ = ["Executive", "Fault", "HilgateTimeoutError", "LockstepWaiter", "MotionTask", "Phase",
           "RealtimeWaiter", "TaskStatus", "Waiter", "realtime_setup", "run_cycles"]
