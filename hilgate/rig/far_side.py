"""Rig layer, the far side of the bus (simulation only): the one constructor of the emulated devices and the
plant, for every machine and every use (`hilgate sim`, `hilgate drives`, the fault campaign).

`build_far_side(rig, buses)` builds the machine's MuJoCo plant at the start of the rig's test trajectory,
one emulated Elmo drive per [[axis]] (its motor is the plant's axis i), one CiA-406-like encoder node per
[[encoder]] (reading what the machine says it measures), all on one `DriveEmulator`, which advances the plant
by one period on each complete set of SYNCs (`PlantStepper`). Nothing of the plant reaches the gateway but
CAN frames; the truth the plant can tell (`truth`, sampled when the devices sample) is for the record of a
simulation only. The gateway side never imports this module.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np

from drives.drive import DriveParameters
from drives.eds import build_drive
from drives.emulator import DriveEmulator
from drives.encoder import build_encoder
from hilgate.config import Rig
from hilgate.configio import from_table
from hilgate.errors import ConfigError
from hilgate.machines.base import FarSide
from hilgate.machines.registry import KINDS
from hilgate.records import FieldSpec, make_dtype

_FAR_SIDES: dict[str, FarSide] = {}


def far_side_of(kind: str) -> FarSide:
    """The far half of the machine of a rig kind, its modules (and its plant's) imported at the first call:
    a run of one machine imports nothing of the other's. ConfigError for an unknown kind."""
    if kind not in _FAR_SIDES:
        if kind == "hybrid":
            from hilgate.machines.hybrid.far_side import FAR_SIDE as hybrid

            _FAR_SIDES[kind] = hybrid
        elif kind == "delta-gough":
            from hilgate.machines.delta_gough.far_side import FAR_SIDE as delta_gough

            _FAR_SIDES[kind] = delta_gough
        else:
            raise ConfigError(f"no far side (plant) for machine kind {kind!r} (known: {', '.join(KINDS)})")
    return _FAR_SIDES[kind]


class PlantStepper:
    """The emulator's `on_cycle`: samples the plant's truth (the state the devices just sampled), then
    advances the plant by one period; a plant fault is latched (`fault_reason`) and the plant stops.
    Outputs: `steps`, `ns` (time in the plant), `status` (of the last step), `truth` (one row of the truth
    columns)."""

    def __init__(self, plant: Any, far: FarSide) -> None:
        self.plant = plant
        self.far = far
        self.steps = 0
        self.ns = 0
        self.status: Any = None
        self.fault_reason: str | None = None
        self.fault_reported = False
        fields = list(far.truth_fields())
        self.truth_fields: list[FieldSpec] = fields
        self._truth_row = np.zeros(1, dtype=make_dtype(fields)) if fields else None
        # views of the one row (0-d for a scalar column), written in place by the machine's sample_truth
        self.truth: dict[str, np.ndarray] = {n: self._truth_row[n][0, ...] for n, _d, _s in fields} \
            if self._truth_row is not None else {}
        if self._truth_row is not None:
            far.sample_truth(plant, self.truth)

    def on_cycle(self) -> None:
        if self.fault_reason is not None:
            return
        if self._truth_row is not None:
            self.far.sample_truth(self.plant, self.truth)
        t0 = time.perf_counter_ns()
        st = self.plant.advance()
        self.ns += time.perf_counter_ns() - t0
        self.steps += 1
        self.status = st
        if not st.ok:
            self.fault_reason = st.reason or "plant fault"

    def fill_truth(self, cols: dict[str, np.ndarray], i: int) -> None:
        """Record hook: the truth columns of row i."""
        for name, value in self.truth.items():
            cols[name][i] = value


@dataclass
class FarSideParts:
    """The far side of one rig: `plant`, `emulator` (its `poll(now_s)` runs every device), `drives`,
    `encoders` (rig order), `stepper`."""

    rig: Rig
    plant: Any
    emulator: DriveEmulator
    stepper: PlantStepper
    drives: list[Any] = field(default_factory=list)
    encoders: list[Any] = field(default_factory=list)

    def record_extra(self) -> tuple[Sequence[FieldSpec], Any]:
        """(fields, fill) of the truth columns for the gateway's record (evaluation only)."""
        return self.stepper.truth_fields, self.stepper.fill_truth


def drive_parameters(rig: Rig) -> DriveParameters:
    """The rig's [emulated_drive] as DriveParameters (typed here when the loader was not given the schema)."""
    if isinstance(rig.emulated_drive, DriveParameters):
        return rig.emulated_drive
    return from_table(DriveParameters, rig.emulated_drive or {}, source=str(rig.path), key="emulated_drive")


def build_far_side(rig: Rig, buses: Mapping[str, can.BusABC], *, free_run_period_s: float | None = None,
                   plant: Any = None) -> FarSideParts:
    """Plant, emulated drives and encoders of a loaded rig on the far ends of its buses (one per [[bus]]).
    `free_run_period_s`: the devices' time runs on without SYNC (a silent gateway); `plant`: use this plant
    instead of building one (tests). Raises ConfigError (a bad EDS, a plant that cannot be assembled)."""
    far = far_side_of(rig.rig.kind)
    T = rig.executive.period_s
    plant = plant if plant is not None else far.build_plant(rig, period_s=T)
    stepper = PlantStepper(plant, far)
    eds = rig.resolve(rig.rig.eds)
    by_bus: dict[str, list[Any]] = {name: [] for name in buses}
    drives: list[Any] = []
    peak = far.peak_torque_nm(rig)
    for i, a in enumerate(rig.axes):
        drv = build_drive(a.node_id, plant.axis_load(i), buses[a.bus].send, eds_path=eds, fd=rig.bus(a.bus).fd,
                          counts_per_turn=rig.drive_defaults.counts_per_turn, peak_torque_nm=peak,
                          params=drive_parameters(rig))
        by_bus[a.bus].append(drv)
        drives.append(drv)
    encoders: list[Any] = []
    for i, e in enumerate(rig.encoders):
        node = build_encoder(e.node_id, far.encoder_reading(plant, i), buses[e.bus].send, fd=rig.bus(e.bus).fd)
        by_bus[e.bus].append(node)
        encoders.append(node)
    emulator = DriveEmulator(buses=dict(buses), drives=by_bus, on_cycle=stepper.on_cycle,
                             free_run_period_s=free_run_period_s)
    return FarSideParts(rig=rig, plant=plant, emulator=emulator, stepper=stepper, drives=drives, encoders=encoders)
