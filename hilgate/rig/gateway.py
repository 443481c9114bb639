"""Rig layer, the gateway side: the one constructor of a master, a motion task and an executive, for every
machine and every use (`hilgate sim`, `hilgate run`, the fault campaign).

`build_gateway(rig, buses, ...)` takes a loaded rig (`hilgate.rig.load.load_rig`) and its opened buses and
returns the parts: the CiA-301 master of every node of the rig (the [[axis]] drives and the [[encoder]]
nodes), the machine's motion task reading it, the executive with the rig's timeouts and the machine's
guards, and the hooks (run record, telemetry). It imports no simulation code: the far side of the bus is
whatever answers on the buses.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np

from hilgate.config import PDO_OBJECTS, Rig
from hilgate.executive import Executive, Hooks
from hilgate.fieldbus.axis_spec import AxisSpec, PdoEntry
from hilgate.fieldbus.encoders import EncoderSpec
from hilgate.fieldbus.master import Master
from hilgate.machines.base import Machine, MachineTask
from hilgate.recorder import RunRecorder
from hilgate.records import FieldSpec, FrameLog
from hilgate.rig.load import machine_of

HookFactory = Callable[[Rig, "RunRecorder | None", Any], "Hooks | None"]


def axis_specs(rig: Rig) -> list[AxisSpec]:
    """The master's AxisSpec of every [[axis]] of the rig file."""

    def entries(maps: tuple[tuple[str, ...], ...]) -> tuple[tuple[PdoEntry, ...], ...]:
        return tuple(tuple(PdoEntry(*PDO_OBJECTS[n]) for n in m) for m in maps)

    d = rig.drive_defaults
    return [AxisSpec(name=a.name, node_id=a.node_id, bus=a.bus, rpdos=entries(rig.pdo.rpdo),
                     tpdos=entries(rig.pdo.tpdo), rated_torque_mnm=rig.axis_value(a, "rated_torque_mnm"),
                     max_torque_permille=rig.axis_value(a, "max_torque_permille"),
                     counts_per_turn=d.counts_per_turn, heartbeat_producer_ms=d.heartbeat_producer_ms,
                     heartbeat_timeout_ms=d.heartbeat_timeout_ms, quick_stop_option=d.quick_stop_option,
                     fault_reaction_option=d.fault_reaction_option,
                     abort_connection_option=d.abort_connection_option, rpdo_timeout_ms=d.rpdo_timeout_ms)
            for a in rig.axes]


def encoder_specs(rig: Rig) -> list[EncoderSpec]:
    """The master's EncoderSpec of every [[encoder]] of the rig file (heartbeat times as the drives')."""
    d = rig.drive_defaults
    return [EncoderSpec(name=e.name, node_id=e.node_id, bus=e.bus, resolution_um=e.resolution_um,
                        heartbeat_producer_ms=d.heartbeat_producer_ms, heartbeat_timeout_ms=d.heartbeat_timeout_ms)
            for e in rig.encoders]


def build_master(rig: Rig, buses: Mapping[str, can.BusABC]) -> Master:
    """The CiA-301 master of every node of the rig on the given buses (one per [[bus]], by name)."""
    return Master(buses=buses, axes=axis_specs(rig), encoders=encoder_specs(rig), period_s=rig.executive.period_s,
                  master_heartbeat_ms=rig.master.heartbeat_ms, master_node_id=rig.master.node_id,
                  master_heartbeat_consumer_ms=rig.drive_defaults.drive_watches_master_ms,
                  fd_buses={b.name for b in rig.buses if b.fd}, sdo_timeout_s=rig.executive.sdo_timeout_s)


def build_executive(rig: Rig, machine: Machine, task: MachineTask, master: Master,
                    hooks: Sequence[Hooks]) -> Executive:
    """The executive of a rig: its timeouts and tolerances, the machine's limits and guards."""
    ex_cfg = rig.executive
    T = ex_cfg.period_s
    opts = machine.executive_options(rig, task)
    return Executive(master=master, task=task, period_s=T, n_axes=len(rig.axes),
                     missing_tpdo_cycles=ex_cfg.missing_tpdo_cycles,
                     max_consecutive_overruns=ex_cfg.max_consecutive_overruns,
                     enable_timeout_s=ex_cfg.enable_timeout_s, stop_timeout_s=ex_cfg.stop_timeout_s, hooks=hooks,
                     capacity=task.n_cycles + int((ex_cfg.enable_timeout_s + ex_cfg.stop_timeout_s) / T) + 100
                     + opts.extra_cycles,
                     tpdo_loss_window_cycles=ex_cfg.tpdo_loss_window_cycles, tpdo_loss_max=ex_cfg.tpdo_loss_max,
                     position_limits_rad=opts.position_limits_rad, limit_reaction_s=ex_cfg.limit_reaction_s,
                     limit_deceleration_rad_s2=ex_cfg.limit_deceleration_rad_s2,
                     limit_lookahead_s=opts.limit_lookahead_s, guards=opts.guards)


@dataclass
class Gateway:
    """The gateway of one rig, assembled: nothing has been sent yet (`executive.configure` is the first
    traffic). `recorder` and `telemetry` are None when not asked for."""

    rig: Rig
    machine: Machine
    master: Master
    task: MachineTask
    executive: Executive
    recorder: RunRecorder | None = None
    telemetry: Any = None
    hooks: list[Hooks] = field(default_factory=list)
    closers: list[Any] = field(default_factory=list)  # hooks made by hook factories, closed with the gateway

    def close(self, *, interrupted_by: str | None = None) -> None:
        """Close the record (marked closed; complete unless `interrupted_by` a signal), the telemetry and the
        factories' hooks; safe to call twice."""
        if self.recorder is not None:
            self.recorder.close(self.executive, interrupted_by=interrupted_by)
        if self.telemetry is not None:
            self.telemetry.close()
        for hook in self.closers:
            close = getattr(hook, "close", None)
            if callable(close):
                close()


def build_gateway(rig: Rig, buses: Mapping[str, can.BusABC], *, out_dir: Path | None = None,
                  header: dict[str, Any] | None = None, frame_log: FrameLog | None = None,
                  record_extra: tuple[Sequence[FieldSpec], Callable[[dict[str, np.ndarray], int], None]] | None = None,
                  hooks_after: Sequence[Hooks] = (), hook_factories: Sequence[HookFactory] = ()) -> Gateway:
    """Master, task, executive and hooks of a loaded rig on its opened buses (nothing is sent).

    `out_dir`: write the run record (record.json/.bin, events.jsonl) there, with `header` added to the
    machine's; `frame_log` is drained by the recorder; `record_extra` (fields, fill) adds columns (e.g. the
    plant's truth in a simulation). Telemetry publishes when the rig's [telemetry] is enabled: the samples
    are the record's rows when there is a record, the executive's fields otherwise. `hook_factories` make
    more hooks once the record exists (e.g. a live view reading its rows: `factory(rig, recorder, task)`,
    None for no hook); `hooks_after` run last (e.g. systemd notification). Raises ConfigError /
    KinematicsError (a task that cannot be built).
    """
    machine = machine_of(rig)
    master = build_master(rig, buses)
    task = machine.build_task(rig, master)
    hooks: list[Hooks] = []
    recorder = None
    if out_dir is not None:
        head = {**machine.record_header(rig, task), "axis_names": [a.name for a in rig.axes],
                "rate_hz": rig.executive.rate_hz, "config_digest": rig.digest(), **(header or {})}
        fields, fill = record_extra if record_extra is not None else ((), None)
        # in realtime the idle work runs in the slack before a deadline: small drains, one every cycle
        recorder = RunRecorder(out_dir, task, master, frame_log=frame_log, header=head, extra_fields=fields,
                               extra_fill=fill,
                               frame_log_drain_cycles=1 if rig.executive.clock == "realtime" else None)
        hooks.append(recorder)
    telemetry = None
    if rig.telemetry.enabled:  # the telemetry stack (Zenoh sessions, codecs) is imported only then
        from hilgate.telemetry import executive_fields, publisher_from_rig

        # the layout's "meta": the machine, and its platform only where it has platforms (the record's header)
        meta = {"rate_hz": rig.executive.rate_hz, "kind": rig.rig.kind,
                **({"platform": rig.rig.platform} if machine.platforms else {})}
        if recorder is not None:  # the samples are the record's rows
            telemetry = publisher_from_rig(rig, recorder.writer.fields, record=recorder.writer, meta=meta)
        else:
            telemetry = publisher_from_rig(rig, executive_fields(len(rig.axes)), meta=meta)
        if telemetry is not None:
            hooks.append(telemetry)
    extra_hooks = [h for h in (factory(rig, recorder, task) for factory in hook_factories) if h is not None]
    hooks.extend(extra_hooks)
    hooks.extend(hooks_after)
    executive = build_executive(rig, machine, task, master, hooks)
    if telemetry is not None:
        telemetry.attach(executive)
    return Gateway(rig=rig, machine=machine, master=master, task=task, executive=executive, recorder=recorder,
                   telemetry=telemetry, hooks=hooks, closers=extra_hooks)
