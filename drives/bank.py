"""Drive side, the SYNC bank: the synchronous step of every emulated drive of one bus in one loop.

A SYNC on a bus of N drives costs, on the per-node path, N SYNC consumers (`drives.sync`), N PDO engines'
`on_sync` closures (`drives.pdo_engine`), N frame sends through each node's `send` swapped to the batch, on
top of the numerics (`drives.axis`, `drives.axis_effects`). The bank does, for each drive in the plain cyclic
configuration, the same steps in the same order with the layers folded into one loop: the watch of its SYNC
(counted, deadline moved on), the sample of its inputs, its TPDOs built straight into the bus's batch, the
RPDO latched since the last SYNC applied, its outputs. It keeps no state of its own: everything stays in the
drives (their counters, their SYNC watch, their axis), so that a node the bank skips is exactly where the
per-node path left it, and the other way round.

Plain, checked for each drive at every SYNC (so that no change elsewhere can leave the bank stale): an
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

from collections.abc import Callable, Sequence
from typing import Any

import can

from drives.drive import EmulatedDrive
from drives.protocol import FrameData, Handler, NmtState
from drives.slave import SlaveNode, new_tx_message

_OPERATIONAL = NmtState.OPERATIONAL

# (handler, drive, its own `send` on the bus, its SYNC consumer, its PDO engine, its counters, the PDOs' owner)
Member = tuple[Handler, Any, Callable[[can.Message], None], Any, Any, Any, Any]


def bankable(targets: Sequence[tuple[Handler, Any]]) -> bool:
    """Whether the SYNC of these nodes can be banked: every one an `EmulatedDrive` with `sync_bank` on."""
    return bool(targets) and all(isinstance(d, EmulatedDrive) and d.params.sync_bank for _, d in targets)


def members(targets: Sequence[tuple[Handler, SlaveNode]]) -> tuple[Member, ...]:
    """What the bank's loop reads of each node, looked up once (the objects, never their changing values)."""
    return tuple((handler, d, d.send, d.sync, d.pdo, d.counters, d.axis) for handler, d in targets)


def run(plan: tuple[Member, ...], data: FrameData, now_s: float, collect: Callable[[can.Message], None],
        batch: list[can.Message], marks: list[tuple[Any, int]],
        failed: Callable[[Any, Exception, str], None], what: str) -> None:
    """One SYNC for the nodes of `plan`, their frames appended to `batch` (through `collect`, its append) with
    `marks` (node, len(batch) after it). Every node's `send` is still its own (the caller checked)."""
    n = len(data)
    for handler, d, own_send, sync, pdo, counters, owner in plan:
        every_sync = pdo.every_sync
        d.send = collect  # (what the node sends besides its TPDOs in this step - an EMCY - joins the batch)
        try:
            if (d.nmt_state is not _OPERATIONAL or n != sync.length or sync.length_error or sync.lost
                    or every_sync is None or pdo.latched):
                handler(data, now_s)  # not plain now: the per-node path
            else:
                # SyncConsumer.on_sync of an operational node whose SYNC is well formed and watched
                d.now_s = now_s
                counters.sync_rx += 1
                deadline_s = now_s + sync.timeout_s
                if deadline_s < sync.deadline_s:
                    d.schedule.poke = True
                sync.deadline_s = deadline_s
                if not d._inputs():
                    d._input_failed()
                # PdoEngine.on_sync with its TPDOs planned for every SYNC
                fd = d.fd
                for cob_id, pack, values, sample in every_sync:
                    counters.tpdo_tx += 1
                    collect(new_tx_message(cob_id, pack(*values(owner)) if pack is not None else sample(), fd))
                pending = pdo.pending
                if pending is not None:
                    pdo.pending = None
                    lone = pdo.lone
                    if lone is not None:
                        lone.apply(pending)
                d._outputs()
        except Exception as err:  # a bug in a drive must not stop the others
            failed(d, err, what)
        finally:
            d.send = own_send
        marks.append((d, len(batch)))
