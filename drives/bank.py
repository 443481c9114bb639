"""Drive side, the SYNC bank: the synchronous step of every emulated drive of one bus in one loop.

A SYNC on a bus of N drives costs, on the per-node path, N SYNC consumers (`drives.sync`), N PDO engines'
`on_sync` closures (`drives.pdo_engine`), N frame sends through each node's `send` swapped to the batch and
2N calls of the numerics (`drives.axis`, `drives.axis_effects`). The bank does, for each drive in the plain
cyclic configuration, the same steps with the layers folded into a loop: the watch of its SYNC (counted,
deadline moved on), the sample of its inputs, its TPDOs built straight into the bus's batch, the RPDO latched
since the last SYNC applied, its outputs. The numeric state of the axes (`EffectsServoAxis`, the shipped
default) is held in the bank's array, one row per axis with its inputs and outputs (each axis's `rows` are views
of it: the state is in one place, whichever path steps it), and the numerics of the bus are two kernel calls that
take that one array (`drives.axis_kernels.sample_bank` for every sample, `follow_bank` for every cyclic
synchronous torque step) around a Python loop over the drives (the SYNC watch, the TPDOs, the RPDO, a drive's
other outputs). A drive whose load is a plant's motor (`plant.core.MotorAxis.bank_link`; the first such load's
plant) is linked: the sample kernel reads its angle and velocity from the plant's state arrays and the output
kernel stores its torque in the plant's torque array, as the load's `read` and `apply_torque` do (a torque the
plant would refuse still goes through `apply_torque`, which makes it the plant's fault); any other load is called
by the loop. Per
drive the order of the per-node path holds (sample, TPDOs, RPDO, outputs); between drives it does not need to:
a drive's load is read at the SYNC and stepped only when the cycle completes, and nothing of one drive is read
by another. The bank keeps no state but those arrays: counters, SYNC watch and process values stay in the
drives, so that a node the bank skips is exactly where the per-node path left it, and the other way round.

The bank takes a bus whose drives all have bench axes (the ideal axis of `IDEAL_DRIVE` keeps the per-node
path: its numerics are a few lines of Python). Plain, checked for each drive at every SYNC (so that no change
elsewhere can leave the bank stale): an
`EmulatedDrive` whose `send` is still the bus's, NMT OPERATIONAL, its SYNC of the length it takes and no
SYNC length error nor lost SYNC being signalled, its TPDOs planned for every SYNC (transmission type 1, not
silent: `PdoEngine.every_sync`), at most the lone synchronous RPDO latched. A drive that is not plain at a
SYNC (pre-operational or stopped, a SYNC of the wrong length, SYNC lost or coming back, a counted TPDO, a
silent node, several latched RPDOs, a `send` replaced by a test) takes its per-node handler for that SYNC,
inside the same batch, so that the frames of the bus go out in the same order and in one `send_many` either
way. State changes, faults, quick stops, SDO writes and EMCYs act through the drive's own objects in both
paths (a drive's `_inputs` / `_outputs` are looked up at each SYNC, as its SYNC consumer does).

`DriveParameters.sync_bank` False on every drive of a bus turns the bank off for it (the per-node path
only): the switch of the equivalence tests. The bank is used only where the emulator batches a bus's frames
(`send_many`); it raises nothing out of a SYNC (a failing drive is reported as the emulator's fan-out does).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import Any

import can
import numpy as np

from drives import axis_kernels as K
from drives.axis_effects import EffectsServoAxis, bank_rows, new_bank
from drives.axis_kernels import (
    IN_ANGLE,
    IN_FOLLOW,
    IN_READ_OK,
    IN_TARGET,
    IN_VELOCITY,
    OUT_LIMITED,
    OUT_POSITION,
    OUT_SPEED,
    OUT_STATUS,
    OUT_STORED,
    OUT_TORQUE,
    OUT_TORQUE_ACTUAL,
)
from drives.drive import EmulatedDrive
from drives.protocol import FrameData, Handler, NmtState

_OPERATIONAL = NmtState.OPERATIONAL

# (handler, drive, its own `send` on the bus, its SYNC consumer, its PDO engine, whether its load is linked (read by
# the sample kernel), its axis, the axis's CST output step, the offsets of its inputs and outputs in the bank's
# flat view)
Member = tuple[Handler, Any, Callable[[can.Message], None], Any, Any, bool, Any, Any, int, int]
_NO_STATE = np.zeros(0)
Failed = Callable[[Any, Exception, str], None]


class _Marks:
    """(drive, len(batch) after its step) of the last SYNC, for a failed batch (`emulator.send_batch`), read from
    the bank's list of ends only then."""

    __slots__ = ("_drives", "_ends")

    def __init__(self, drives: tuple[Any, ...], ends: list[int]) -> None:
        self._drives = drives
        self._ends = ends

    def __iter__(self) -> Iterator[tuple[Any, int]]:
        return zip(self._drives, self._ends, strict=True)


def bankable(targets: Sequence[tuple[Handler, Any]]) -> bool:
    """Whether the SYNC of these nodes can be banked: every one an `EmulatedDrive` with a bench axis and
    `sync_bank` on."""
    return bool(targets) and all(isinstance(d, EmulatedDrive) and d.params.sync_bank
                                 and isinstance(d.axis, EffectsServoAxis) for _, d in targets)


class SyncBank:
    """The SYNC of the `EmulatedDrive`s of one bus (`bankable` targets, in bus order).

    `run(data, now_s, batch, failed, what)`: one SYNC, the frames appended to `batch` with `marks` (iterated: (node,
    len(batch) after it), for a failed batch), a drive's exception reported through `failed(node,
    error, what)` (its step ends there, as on the per-node path). Called only while every drive's `send` is its
    own (the emulator checks). Building a bank moves the axes' state into its arrays."""

    __slots__ = ("plan", "_bank", "_flat", "_source", "_torques", "_watch", "_steps", "_held", "_plain", "_follows",
                 "_ends", "marks")

    def __init__(self, targets: Sequence[tuple[Handler, EmulatedDrive]]) -> None:
        n = len(targets)
        self._bank, self._flat = new_bank(n)
        self._source: Any = None  # the loads' owner whose arrays the kernels read and write (`_link`)
        self._torques = _NO_STATE
        linked = [self._link(i, d) for i, (_, d) in enumerate(targets)]
        w = K.BANK_SIZE
        self.plan: tuple[Member, ...] = tuple(
            (handler, d, d.send, d.sync, d.pdo, linked[i], d.axis, d.axis.follow_target_sync, i * w + K.B_IN,
             i * w + K.B_OUT) for i, (handler, d) in enumerate(targets))
        # what each loop of `run` takes of a member (fewer items to unpack per drive)
        self._watch = tuple((d, sync, pdo, linked, axis, j) for _, d, _, sync, pdo, linked, axis, _, j, _ in self.plan)
        self._steps = tuple((handler, d, own_send, pdo, axis, follow, j, k)
                            for handler, d, own_send, _, pdo, _, axis, follow, j, k in self.plan)
        self._held: list[Any] = [None] * n  # the `rows` each axis was given (`_hold`)
        self._plain = [False] * n
        self._ends = [0] * n  # len(batch) after each drive's step at the last SYNC
        self.marks = _Marks(tuple(m[1] for m in self.plan), self._ends)
        self._follows: list[tuple[Any, Any, int]] = []  # (drive, axis, outputs offset) of this SYNC's CST steps
        self._hold()

    def _link(self, i: int, d: EmulatedDrive) -> bool:
        """Link row i to its drive's load when the load offers it (`bank_link`: a plant's motor, whose state the
        sample kernel reads and whose torque the output kernel stores, in the arrays of the first such load's
        plant) and the axis reads and drives exactly that load; else the bank calls the load."""
        load = d.load
        bank_link = getattr(load, "bank_link", None)
        axis = d.axis
        if bank_link is None or axis.load_read != load.read or axis.load_apply != load.apply_torque:
            return False
        source, qadr, vadr, scale, home, motor, limit = bank_link()
        if self._source is None:
            self._source = source
            self._torques = source.motor_torques
        elif source is not self._source:
            return False
        row = self._bank[i, K.B_LINK:K.B_NOISE]
        row[[K.L_GATHER, K.L_QADR, K.L_VADR, K.L_SCALE, K.L_HOME, K.L_SINK, K.L_MOTOR, K.L_LIMIT]] = (
            1.0, qadr, vadr, scale, home, 1.0, motor, limit)
        return True

    def handler(self, per_node: Handler, starts_cycle: Callable[[FrameData, float], bool],
                send_batch: Callable[[list[can.Message], Iterable[tuple[Any, int]]], None], failed: Failed,
                what: str) -> Handler:
        """The bus's SYNC handler (the emulator's fan-out): `run` while every drive's `send` is its own, else
        `per_node` (the emulator's batched per-node fan-out) for that SYNC. `starts_cycle(data, now_s)` counts a
        SYNC (False: one of a length no node takes, which its nodes had), `send_batch(batch, marks)` sends the
        frames of the bus."""
        run = self.run
        marks = self.marks
        sends = tuple((m[1], m[2]) for m in self.plan)  # (drive, its own send)

        def fan_out_bank(data: FrameData, now_s: float) -> None:
            for d, own_send in sends:
                if d.send is not own_send:
                    per_node(data, now_s)
                    return
            if not starts_cycle(data, now_s):
                return
            batch: list[can.Message] = []
            run(data, now_s, batch, failed, what)
            if batch:
                send_batch(batch, marks)

        return fan_out_bank

    def _hold(self) -> None:
        """Every axis's state into its row of the bank's arrays (at the start, and again if another bank of the
        same drives took them since: the emulator builds one per route table)."""
        for i, m in enumerate(self.plan):
            rows = self._held[i] = bank_rows(self._bank, i)
            m[6].move_rows(rows)

    def run(self, data: FrameData, now_s: float, batch: list[can.Message], failed: Failed, what: str) -> None:
        """The samples of the bus in one kernel call, the drives' SYNC steps, the CST output steps in one kernel
        call. (The kernels' inputs and outputs are written and read through a flat memoryview of the bank's
        array: a Python float in and out, without a numpy scalar.)"""
        bank = self._bank
        flat = self._flat
        plan = self.plan
        held = self._held
        for i, m in enumerate(plan):
            if m[6].rows is not held[i]:
                self._hold()
                break
        n = len(data)
        plain = self._plain
        # the SYNC watch and the load of every plain drive (a drive that is not plain is sampled by its own path;
        # a linked load is read by the kernel): (SyncConsumer.on_sync of an operational node whose SYNC is well
        # formed and watched)
        for i, (d, sync, pdo, linked, axis, j) in enumerate(self._watch):
            if not (d.nmt_state is _OPERATIONAL and n == sync.length and not sync.length_error and not sync.lost
                    and pdo.every_sync is not None and not pdo.latched):
                plain[i] = False
                flat[j + IN_READ_OK] = 0.0
                continue
            plain[i] = True
            d.now_s = now_s
            sync.watch(now_s)
            if linked:
                flat[j + IN_READ_OK] = 1.0
                continue
            try:
                flat[j + IN_ANGLE], flat[j + IN_VELOCITY] = axis.load_read()
                flat[j + IN_READ_OK] = 1.0
            except Exception:  # a failing load (the sample fails, as `sample` reports it)
                flat[j + IN_READ_OK] = 0.0
        source = self._source
        qpos, qvel = source.motor_state() if source is not None else (_NO_STATE, _NO_STATE)
        if K.sample_bank(bank, float(now_s), qpos, qvel):
            for m in plan:
                m[6].refill_blocks()
        collect = batch.append
        ends = self._ends
        follows = self._follows
        for i, (handler, d, own_send, pdo, axis, follow, j, k) in enumerate(self._steps):
            d.send = collect  # (what the node sends besides its TPDOs in this step - an EMCY - joins the batch)
            try:
                if not plain[i]:
                    handler(data, now_s)  # the per-node path
                else:
                    if not axis.finish_sample(flat[k + OUT_STATUS], flat[k + OUT_POSITION], flat[k + OUT_SPEED]):
                        d._input_failed()
                    pdo.on_sync()  # its TPDOs (into the batch: `send` is `collect`), then the latched RPDO
                    if d._outputs == follow:  # cyclic synchronous torque: in the kernel call below
                        flat[j + IN_TARGET] = axis.target_torque
                        flat[j + IN_FOLLOW] = 1.0
                        follows.append((d, axis, k))
                    else:
                        d._outputs()
            except Exception as err:  # a bug in a drive must not stop the others
                failed(d, err, what)
            finally:
                d.send = own_send
            ends[i] = len(batch)
        if not follows:
            return
        K.follow_bank(bank, self._torques)  # (IN_FOLLOW cleared)
        for d, axis, k in follows:
            try:
                axis.finish_follow(flat[k + OUT_TORQUE], flat[k + OUT_TORQUE_ACTUAL], flat[k + OUT_LIMITED],
                                   flat[k + OUT_STORED])
            except Exception as err:
                failed(d, err, what)
        follows.clear()
