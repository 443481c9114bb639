"""Campaign layer, communication faults: a node that stops answering, the gateway killed (SIGKILL), frozen
(SIGSTOP/SIGCONT) or restarted after a crash, its RPDOs stopped while its SYNC goes on, and a bus that fails
(bus-off, ENOBUFS). Scenarios as
data for `hilgate.campaign.harness`; the gateway's death is emulated in lockstep by a silent gateway
(`Idle`), the drives and the plant running on.
"""

from __future__ import annotations

import errno
import math
import os
from dataclasses import dataclass
from typing import Any

from hilgate.campaign.injections import AtCycle, device, inject_cycle
from hilgate.campaign.probe import ENABLED, fault_cycles, faults_recorded, jump_bound_deg, restart_jump
from hilgate.campaign.scenario import Injection, Outcome, RigSpec, Scenario, Trial
from hilgate.campaign.steps import (
    OBSERVE_CYCLES,
    Arm,
    Build,
    Configure,
    Idle,
    RestartGateway,
    Run,
    Snapshot,
    StopAfter,
    StopPast,
    faulted,
    heartbeat_consumer_cycles,
    quick_stopped_or_faulted,
    running,
    standard,
    sync_timeout_cycles,
)
from hilgate.campaign.taps import FrameRecorder
from hilgate.errors import LifecycleError, TransportError
from hilgate.rig.sim import SimRig


# -- a node stops answering -------------------------------------------------------------------------------
def _silence(trial: Trial, now_s: float) -> None:
    device(trial.sim, trial.target.silent_node).set_silent(True)


def _measure_silent(t: Trial) -> Outcome:
    sim, probe, node = t.sim, t.probe(), t.target.silent_node
    c_inject = probe.cycle_of(t.inject_cycle)
    tp = fault_cycles(sim, sources=("tpdo",))
    detected = tp[0][0] - c_inject if tp else None
    stopped = probe.first_cycle(probe.all_stopped, after=c_inject)
    first = sim.ex.faults[0] if sim.ex.faults else None
    summary = t.summary or {}
    return Outcome(
        measured=detected,
        checks={"first fault is the missing TPDO of the node": first is not None and first.source == "tpdo"
                and first.node == node and f"node {node}" in first.cause,
                "every drive left OPERATION ENABLED (drive side)": stopped is not None,
                "no drive enabled again": not any(ENABLED in s for s in probe.drive_state[probe.index(stopped):])
                if stopped is not None else False,
                "fault and reaction recorded (events.jsonl)": faults_recorded(sim)},
        detail={"inject_cycle": c_inject, "detected_after_cycles": detected,
                "all_drives_stopped_after_cycles": None if stopped is None else stopped - c_inject,
                "fault": None if first is None else first.as_dict(), "faults": summary.get("faults", [])[:3]})


def silent_node() -> Scenario:
    """A node (a drive, or an encoder) stops answering mid-motion: it still listens and sends nothing (a
    dead transmitter). The missing-TPDO rule names it within `missing_tpdo_cycles`; every axis stops."""
    return Scenario(
        name="drive_silent", family="communication",
        fault=lambda t: f"a {'drive' if t.target.is_axis(t.target.silent_node) else 'node'} stops answering "
                        f"mid-motion (node {t.target.silent_node} silent)",
        reaction="missing TxPDO detected, the node named; every axis quick-stopped",
        measure=_measure_silent, bound=lambda t: t.target.rig.executive.missing_tpdo_cycles,
        steps=standard(StopAfter(quick_stopped_or_faulted)), injections=(AtCycle(_silence),))


# -- the gateway killed, frozen -----------------------------------------------------------------------------
def _drive_states(t: Trial) -> list[str]:
    return [d.state.name for d in t.sim.drives]


def _measure_killed(t: Trial) -> Outcome:
    sim = t.sim
    seen = t.state["silence"]
    before = t.state["before"]
    option = int(sim.drives[0].od.get(0x6007, 0))
    qs = {d.node_id: any(n == 11 for n, _ in d.transition_history) for d in sim.drives}
    reaction = seen["reaction"]
    hb = seen["heartbeat_loss"]
    return Outcome(
        measured=max(reaction.values()) if len(reaction) == len(sim.drives) else None,
        checks={"every drive was enabled when the gateway died": all(s == ENABLED for s in before),
                "0x6007 = 3: every drive went through quick stop (transition 11)": option == 3 and all(qs.values()),
                "every drive signalled the SYNC loss (0x8100)": len(seen["sync_loss"]) == len(sim.drives),
                "every drive detected the heartbeat loss within 0x1016": len(hb) == len(sim.drives)
                and max(hb.values()) <= heartbeat_consumer_cycles(sim) + 1},
        detail={"reaction_cycles_by_node": reaction, "sync_loss_emcy_cycles": seen["sync_loss"],
                "heartbeat_loss_cycles": hb, "heartbeat_consumer_cycles": heartbeat_consumer_cycles(sim),
                "abort_connection_option": option})


def gateway_killed(*, idle_cycles: int = 200) -> Scenario:
    """SIGKILL of the gateway mid-motion, in lockstep: the gateway falls silent for good while the drives
    and the plant run on (free-running plant). Every drive must apply 0x6007 within its SYNC timeout."""
    return Scenario(
        name="gateway_killed", family="communication",
        fault="the gateway is killed (SIGKILL, emulated in lockstep: silent gateway)",
        reaction="every drive detects the loss of SYNC and applies 0x6007 (quick stop) within its SYNC timeout; "
                 "the loss of the master's heartbeat follows at the 0x1016 consumer time",
        measure=_measure_killed, bound=lambda t: sync_timeout_cycles(t.sim),
        steps=(Build(), Configure(), Arm(), Run(stop=StopPast(inject_cycle)), Snapshot("before", _drive_states),
               Idle(idle_cycles)),
        rig=RigSpec(free_run=True), finish="close")


def _measure_frozen(t: Trial) -> Outcome:
    sim, probe = t.sim, t.probe()
    resume = t.state["resume"]
    after = [f for c, f in fault_cycles(sim) if c >= resume]
    detected = t.cycle(after[0].time_s) - resume if after else None
    i0 = probe.index(resume) if probe.has(resume) else len(probe.cycles)
    reacted = t.state["silence"]["reaction"]
    return Outcome(
        measured=max(reacted.values()) if len(reacted) == len(sim.drives) else None,
        checks={"fault recorded in the first cycle after resuming": detected == 0,
                "no drive re-enabled after resuming": not any(ENABLED in st for st in probe.drive_state[i0:]),
                "the fault names a node (EMCY or state change)": bool(after) and after[0].node is not None,
                "fault and reaction recorded (events.jsonl)": faults_recorded(sim)},
        detail={"drive_reaction_cycles": reacted, "resume_cycle": resume, "detected_after_resume_cycles": detected,
                "faults": (t.summary or {}).get("faults", [])[:4]})


def gateway_frozen(*, frozen_cycles: int = 40) -> Scenario:
    """SIGSTOP then SIGCONT of the gateway mid-motion (lockstep: silent, then the same executive resumes)."""
    return Scenario(
        name="gateway_frozen", family="communication",
        fault=f"the gateway is frozen (SIGSTOP for {frozen_cycles} cycles, then SIGCONT; lockstep emulation)",
        reaction="every drive applies 0x6007 within its SYNC timeout; on resuming the gateway records the fault "
                 "in its first cycle and does not re-enable",
        measure=_measure_frozen, bound=lambda t: sync_timeout_cycles(t.sim),
        steps=(Build(), Configure(), Arm(), Run(stop=StopPast(inject_cycle)), Idle(frozen_cycles),
               Snapshot("resume", lambda t: t.cycle(t.sim.now_s)), Run(label="resumed", stop=StopAfter(faulted))),
        rig=RigSpec(free_run=True))


# -- the gateway's commands stop while its SYNC goes on -----------------------------------------------------
RPDO_TIMEOUT_MS = 10  # the drives' RPDO event timer in this scenario (drive_defaults.rpdo_timeout_ms)


def _stop_rpdos(trial: Trial, now_s: float) -> None:
    trial.state["last_rpdo_cycle"] = trial.cycle(now_s)  # the RPDOs of this cycle went out, none after
    trial.sim.master.send_rpdos = lambda now: True  # type: ignore[method-assign,assignment]


def _rpdo_timeout_cycles(t: Trial) -> int:
    return round(RPDO_TIMEOUT_MS * 1e-3 / t.target.period_s)


def _measure_rpdo_loss(t: Trial) -> Outcome:
    sim, probe = t.sim, t.probe()
    last = t.state["last_rpdo_cycle"]
    timeouts = {f.node: c - last for c, f in fault_cycles(sim, sources=("emcy",)) if f.code == 0x8250}
    every_drive = sorted(timeouts) == sorted(d.node_id for d in sim.drives)
    quick_stopped = all(any(n == 11 for n, _ in d.transition_history) for d in sim.drives)
    stopped = probe.first_cycle(probe.all_stopped, after=last)
    return Outcome(
        measured=max(timeouts.values()) if every_drive else None,
        checks={"every drive signalled the RPDO timeout (EMCY 0x8250)": every_drive,
                "none before its event timer ran out": min(timeouts.values(), default=-1) >= _rpdo_timeout_cycles(t),
                "0x6007 = 3: every drive went through quick stop (transition 11)": quick_stopped,
                "every drive left OPERATION ENABLED": stopped is not None,
                "fault and reaction recorded (events.jsonl)": faults_recorded(sim)},
        detail={"timeout_cycles_by_node": timeouts, "rpdo_timeout_ms": RPDO_TIMEOUT_MS,
                "timer_cycles": _rpdo_timeout_cycles(t), "all_stopped_cycle": stopped,
                "faults": (t.summary or {}).get("faults", [])[:3]})


def rpdo_loss() -> Scenario:
    """The gateway's RPDOs stop mid-motion while its SYNC and heartbeat go on (a controller stuck behind a
    SYNC that another part still produces). The drives watch their RPDOs (event timer 0x1400 sub-index 5,
    `drive_defaults.rpdo_timeout_ms`): each one signals EMCY 0x8250 when its timer runs out and applies 0x6007."""
    return Scenario(
        name="rpdo_loss", family="communication",
        fault=f"the gateway's RPDOs stop, its SYNC and heartbeat go on (drives' RPDO event timer {RPDO_TIMEOUT_MS} ms)",
        reaction="every drive signals the RPDO timeout (EMCY 0x8250) when its event timer runs out and applies "
                 "0x6007 (quick stop); the gateway records the EMCYs",
        measure=_measure_rpdo_loss, bound=_rpdo_timeout_cycles,
        steps=standard(StopAfter(quick_stopped_or_faulted)), injections=(AtCycle(_stop_rpdos),),
        rig=RigSpec(overrides={"drive_defaults": {"rpdo_timeout_ms": RPDO_TIMEOUT_MS, "abort_connection_option": 3}}))


# -- restart after a crash -----------------------------------------------------------------------------------
_WHAT_DRIVES_DO = {1: "FAULT (0x6007 = 1)", 3: "quick stop, an active communication error (0x6007 = 3)"}


def _measure_restart(t: Trial) -> Outcome:
    sim = t.sim
    refused = str(t.raised.get("arm without reset", ""))
    pending = t.state["pending"]
    jump = restart_jump(sim, t.probe("reset"), t.target.profile.first_reference_rad)
    first = t.target.axis_nodes[0]
    return Outcome(
        measured=t.probe("restart").enabled_cycles(),
        checks={"the drives found faulted at configuration": len(pending) == len(sim.drives),
                "arm() refused, naming the nodes": bool(refused) and f"node {first} " in refused
                and "reset" in refused,
                "after the explicit reset every axis enabled and the motion started": jump.get("running", False),
                "no jump: first reference = measured pose (to the task's start tolerance and one count)":
                    jump.get("jump_deg", math.inf) <= jump_bound_deg(sim)},
        detail={"drive_states_before_restart": t.state["states_before"], "refusal": refused[:300],
                "pending_faults": pending[:3], **jump, "pending_after_reset": t.state["pending_after_reset"]})


def gateway_restart(abort_connection_option: int = 3, *, idle_cycles: int = 130) -> Scenario:
    """The gateway is killed mid-motion and restarted against the same drives: the new gateway must not
    enable them without an explicit reset; after the reset the reference restarts from the measured pose."""
    return Scenario(
        name=f"gateway_restart_{abort_connection_option}", family="communication",
        fault=f"restart after a gateway crash (drives left in {_WHAT_DRIVES_DO.get(abort_connection_option, '?')})",
        reaction="the restarted gateway refuses to enable without an explicit reset and names the drives; "
                 "after the reset the reference restarts from the measured pose without a jump",
        measure=_measure_restart, bound=0,
        steps=(Build(), Configure(), Arm(), Run(stop=StopPast(inject_cycle)), Idle(idle_cycles),
               Snapshot("states_before", _drive_states),
               # the restarted gateway, without an explicit reset: configure, then arm must refuse
               RestartGateway("restart"), Configure(label="configure after restart"),
               Snapshot("pending", lambda t: list(t.sim.ex.pending_faults)),
               Arm(label="arm without reset", expect=(LifecycleError,), then="continue"),
               Run(label="cycles without reset", probe="restart", max_cycles=20),  # SYNC, RPDOs; nothing enables
               # the explicit reset: a restart with reset_faults (NMT reset node), then arm
               RestartGateway("reset", label="restart with reset"),
               Configure(label="configure with reset", reset_faults=True),
               Snapshot("pending_after_reset", lambda t: list(t.sim.ex.pending_faults)),
               Arm(label="arm after reset"), Run(label="after reset", probe="reset", stop=StopAfter(running, 20))),
        rig=RigSpec(free_run=True, overrides={"drive_defaults": {"abort_connection_option": abort_connection_option}}),
        finish="close")


# -- the bus fails ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BusError(Injection):
    """The gateway's endpoint on the target's fault bus fails every send (bus-off) for `cycles` cycles, or
    once (ENOBUFS: the send buffer full for one cycle), from after the injection cycle on; a listening
    endpoint records what the gateway sends on that bus. The run ends OBSERVE_CYCLES after the recovery."""

    kind: str

    @property
    def cycles(self) -> int:
        return 1 if self.kind == "ENOBUFS" else 20

    def install(self, trial: Trial) -> None:
        sim = trial.sim
        bus_name = trial.target.fault_bus
        rec = FrameRecorder(sim.channels[bus_name])
        state: dict[str, Any] = {"recorder": rec}
        trial.state["bus"] = state
        kind, cycles = self.kind, self.cycles

        def hook(s: SimRig, k: int, now_s: float) -> bool:
            rec.drain()
            c = trial.cycle(now_s)
            if "start" not in state and s.ex.k - 1 >= trial.inject_cycle:
                err = TransportError(errno.ENOBUFS, os.strerror(errno.ENOBUFS)) if kind == "ENOBUFS" \
                    else TransportError(f"{bus_name}: bus-off (error counter above 255)")
                s.gw_buses[bus_name].error = err
                state["start"] = c + 1  # the next cycle's sends fail
                state["errors0"] = s.master.counters["send_errors"]
            elif "start" in state and "end" not in state and c >= state["start"] + cycles - 1:
                s.gw_buses[bus_name].error = None
                state["end"] = c + 1  # recovered: sends work again from the next cycle
                state["seen_before_recovery"] = len(rec.seen)
            return not ("end" in state and c >= state["end"] + OBSERVE_CYCLES)

        trial.hooks.append(hook)

    def after_finish(self, trial: Trial) -> None:
        trial.state["bus"]["recorder"].close()  # after the shutdown: its frames are checked too


def _measure_bus_error(t: Trial) -> Outcome:
    sim, probe, state = t.sim, t.probe(), t.state["bus"]
    rec = state["recorder"]
    start, end = state["start"], state["end"]
    tf = fault_cycles(sim, sources=("transport",))
    detected = tf[0][0] - start if tf else None
    stopped = probe.first_cycle(probe.all_stopped, after=start - 1)
    after = rec.seen[state["seen_before_recovery"]:]
    t_end = end * sim.period_s - 1e-9
    rpdo_cobs = {0x200 + n: n for n in t.target.axes_on(t.target.fault_bus)}
    gateway_ids = (0x080, 0x000, t.target.master_heartbeat_cob_id)
    gw_after = [m for m in after if m.arbitration_id in rpdo_cobs or m.arbitration_id in gateway_ids]
    rpdos = [m for m in gw_after if m.arbitration_id in rpdo_cobs]
    stale_frames = [m for m in gw_after if m.timestamp < t_end]
    bad_rpdo = [m for m in rpdos if int.from_bytes(bytes(m.data[2:4]), "little", signed=True) != 0
                or (int.from_bytes(bytes(m.data[0:2]), "little") & 0x000F) == 0x000F]
    return Outcome(
        measured=detected,
        checks={"transport fault recorded": bool(tf),
                "every drive stopped (other buses: quick stop; this bus: its SYNC-loss reaction)": stopped is not None,
                "frames sent after recovery": len(rpdos) > 0,
                "no stale frame after recovery (every frame stamped after the recovery)": not stale_frames,
                "every RPDO after recovery: zero torque, no enable-operation command": not bad_rpdo,
                "fault and reaction recorded (events.jsonl)": faults_recorded(sim)},
        detail={"error_from_cycle": start, "recovered_at_cycle": end, "detected_after_cycles": detected,
                "all_stopped_after_cycles": None if stopped is None else stopped - start,
                "rpdos_after_recovery": len(rpdos), "bad_rpdos": len(bad_rpdo),
                "send_errors": sim.master.counters["send_errors"] - state["errors0"],
                "fault": tf[0][1].as_dict() if tf else None, "faults": (t.summary or {}).get("faults", [])[:2]})


def bus_error(kind: str = "bus-off") -> Scenario:
    """The gateway's bus goes bus-off (sends fail for 20 cycles) or its send buffer is full (ENOBUFS for one
    cycle), mid-motion; then it recovers."""
    injection = BusError(kind)
    what = "bus-off" if kind == "bus-off" else "send buffer full (ENOBUFS)"
    return Scenario(
        name="bus_off" if kind == "bus-off" else "enobufs", family="communication",
        fault=lambda t: f"{what} on bus {t.target.fault_bus} for {injection.cycles} cycle(s) mid-motion",
        reaction="detected within one cycle; quick stop; no stale frame sent after recovery",
        measure=_measure_bus_error, bound=1, steps=standard(), injections=(injection,))
