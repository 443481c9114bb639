"""Fieldbus layer, the CiA-402 servo-drive profile of the master: what the master does for each axis.

`ServoAxes` owns, for the axes (the first nodes of the master), the SDO configuration of a drive
(0x1005/0x1006/0x1016/0x1017, 0x60C2 where the drive has it, mode 10 = cyclic synchronous torque checked through
0x6061, 0x6072, 0x6076 read back, 0x605A/0x605E/0x6007), the outputs decoded from the TPDOs in SI units
(`position_rad`, `velocity_rad_s`, `torque_actual_nm`, `statusword`, `state`), the CiA-402 state handling
(`Axis402` per axis, `request_state`), and the RPDOs (controlword + target torque in per mille of 0x6076, clipped to
0x6072, forced to 0 for an axis that is not OPERATION ENABLED). It works on the master's process image
and sends through the batch interface it is given; it never reads a clock and never raises in the hot
path (`set_torque_nm`, `update`, `send_rpdos`: a failed send is counted in `send_errors`).

Hot path, as measured (tests/bench/bench_pdo.py, nine axes): per-axis work runs on plain Python lists (a
numpy call or a numpy scalar access costs more than the arithmetic for nine values); the default RPDO
mapping (controlword + target torque, one buffer of the image) is packed by one struct call for every axis
and its frames made from slices of that buffer, one batch per bus, without per-frame bytecode; any other
mapping goes through the general writers.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Iterator, Sequence
from operator import getitem, mul
from typing import Any, cast

import can
import numpy as np

from hilgate.canframe import Frame
from hilgate.compiled import compile_all, f64
from hilgate.errors import ConfigurationCheckError, SdoAbortedError
from hilgate.fieldbus.axis_spec import AxisSpec
from hilgate.fieldbus.cia402 import REQUESTABLE_STATES, Axis402, State402, next_controlwords
from hilgate.fieldbus.codec import SYNC_COB_ID, DataType
from hilgate.fieldbus.events import StateChangeEvent
from hilgate.fieldbus.kernels import torque_permille as _torque_permille
from hilgate.fieldbus.pdo import ProcessImage, configure_pdos, write_checked
from hilgate.fieldbus.sdo import SdoClient
from hilgate.fieldbus.waiter import Waiter

MODE_CYCLIC_SYNCHRONOUS_TORQUE = 10  # 0x6060 value (CiA 402-2 table 35)
_NO_OBJECT = (0x0602_0000, 0x0609_0011)  # SDO aborts: object / sub-index does not exist


def interpolation_time(period_us: int) -> tuple[int, int]:
    """The interpolation time period 0x60C2 of a cycle of `period_us` µs (> 0): (sub 1 value 1..255, sub 2 index
    -6..0) with value x 10^index s equal to the period, the largest index that is exact (1 ms: (1, -3); 500 µs:
    (5, -4)); a period that no pair gives exactly gets the nearest one of the finest index that fits."""
    if period_us <= 0:
        raise ValueError(f"period (={period_us} us) must be > 0")
    for index in range(0, -7, -1):
        scale = 10 ** (6 + index)  # µs per unit at this index
        if period_us % scale == 0 and 1 <= period_us // scale <= 255:
            return period_us // scale, index
    for index in range(-6, 1):
        value = round(period_us / 10 ** (6 + index))
        if 1 <= value <= 255:
            return value, index
    return 255, 0  # longer than 255 s: the longest the object holds


_TWO_PI = 2.0 * math.pi

# hot-path plans (precompiled at construction)
_SendMany = Callable[[Sequence[can.Message]], None]
# pack_into, buffer, offset, axis, lo, hi
_PairWriter = tuple[Callable[..., None], bytearray, int, int, int, int]
_CwWriter = tuple[Callable[..., None], bytearray, int, int]  # pack_into, buffer, offset, axis
# pack of the whole RPDO buffer (its bytes copied in) or else pack_into of it, the buffer, its values (controlword,
# torque of each axis)
_FastRpdo = tuple[Callable[..., bytes] | None, Callable[..., None] | None, bytearray, list[int]]
# CPython 3.11 puts every freed tuple of exactly 20 items on a free list (up to 2000) that it never takes one back
# from: a call with 20 positional arguments in every cycle takes fresh memory for its first 2000 cycles, a page
# fault every 20 cycles or so, inside the cycle. The one-call packing never makes a tuple of that size: pack(*values)
# (2n items), or pack_into(buffer, 0, *values) (2n + 2) when 2n is 20.
_UNREUSED_TUPLE_SIZE = 20
# per bus: send_many, and per RPDO its COB-ID, image buffer, slice of it, FD flag
_RpdoBus = tuple[_SendMany, list[int], list[bytearray], list[slice], list[bool]]


class ServoAxes:
    """The CiA-402 axes of a master: node indices 0..n-1 of its process image.

    Inputs: `set_torque_nm(torques)` (N.m per axis), `request_state(target)`; `update(now_s)` after a
    TPDO was stored (gathers the outputs, decodes changed statuswords). Outputs (one element per axis,
    SI units): `position_rad`, `velocity_rad_s`, `torque_actual_nm` (NaN until received / when not
    mapped), `statusword`, `state`, `torque_permille`, `torque_invalid`, `torque_clipped`; StateChange
    events through `event`. `send_rpdos()` sends the frames of one cycle, one batch per bus.
    A drive-initiated change (a fault while running, or the drive leaving OPERATION ENABLED by itself:
    its heartbeat/SYNC-loss reaction...) latches the axis (`latched[a]`): it is sent quick stop (0x0002)
    until `request_state` is called again, which acknowledges it (from FAULT, the new request makes the
    fault reset).
    """

    def __init__(self, axes: Sequence[AxisSpec], image: ProcessImage, send_many: dict[str, _SendMany], *,
                 counters: dict[str, int], event: Callable[[Any], None], fault_reset_hold_cycles: int = 4) -> None:
        self.axes = tuple(axes)
        n = self.n = len(self.axes)
        self.counters = counters
        self._event = event
        # the TPDO values in SI units: rows of one array, decoded in one call per TPDO layout (`update`)
        self._si = np.full((3, n), np.nan)
        self.position_rad, self.velocity_rad_s, self.torque_actual_nm = self._si
        self.statusword = np.zeros(n, dtype=np.int64)
        self.state: list[State402] = [State402.UNKNOWN] * n
        self.torque_permille = np.zeros(n, dtype=np.int64)  # last value set, before enable gating
        self.torque_invalid = np.zeros(n, dtype=bool)  # NaN/inf in the last set_torque_nm -> sent 0
        self.torque_clipped = np.zeros(n, dtype=bool)  # clipped to 0x6072 in the last set_torque_nm
        self.axis402 = [Axis402(fault_reset_hold_cycles=fault_reset_hold_cycles) for _ in range(n)]
        self.image = image
        scale_rad = np.array([_TWO_PI / a.counts_per_turn for a in self.axes])
        scale_nm = np.array([a.rated_torque_mnm * 1e-6 for a in self.axes])  # per mille of mN.m -> N.m
        # statusword, position, velocity, torque: one compiled decoding per TPDO layout
        self._gather = image.make_gathers([(0x6064, 0), (0x606C, 0), (0x6077, 0)], self._si,
                                          np.stack([scale_rad, scale_rad, scale_nm]), int_keys=[(0x6041, 0)],
                                          out_int=self.statusword.reshape(1, -1))
        # the constants of the compiled torque conversion (hilgate.fieldbus.kernels.torque_permille)
        self._permille_per_nm = np.array([1e6 / a.rated_torque_mnm for a in self.axes])
        self._max_permille = np.array([float(a.max_torque_permille) for a in self.axes])
        compile_all(("hilgate.fieldbus.kernels",))  # before any cycle
        self._enabled: list[bool] = [False] * n  # True where OPERATION_ENABLED
        self._prev_statusword: list[int] = [-1] * n
        self._rpdo_writers = self._compile_rpdo_writers()
        # per bus: its send_many, and per RPDO its COB-ID, image buffer, slice of it and FD flag (CAN FD frames
        # are sent with bit rate switching)
        by_bus: dict[str, tuple[list[int], list[bytearray], list[slice], list[bool]]] = {}
        for i, slot in enumerate(image.rpdo_slots):
            buffer, start, end = image.rx_span(i)
            cobs, buffers, slices, fds = by_bus.setdefault(slot.bus, ([], [], [], []))
            cobs.append(slot.cob_id)
            buffers.append(buffer)
            slices.append(slice(start, end))
            fds.append(slot.fd)
        self._rpdo_plan: list[_RpdoBus] = [(send_many[name], *plan) for name, plan in by_bus.items()]
        self._rpdo_fast = self._compile_rpdo_fast_plan()

    # -- configuration stage (blocking, raises) --------------------------------------------------------
    def configure_axis(self, sdo: SdoClient, axis: AxisSpec, waiter: Waiter, *, period_s: float,
                       master_node_id: int, master_consumer_ms: int, sdo_timeout_s: float) -> None:
        """Per drive, over SDO, each value read back: 0x1005 (SYNC COB-ID 0x80), 0x1006 (period, us), the
        interpolation time period 0x60C2:2 then :1 (the period again, `interpolation_time`; skipped for a
        drive without the object: the first write aborted with 0x06020000 or 0x06090011), 0x1016:1 (the
        master's heartbeat), 0x1017 (producer heartbeat), 0x6060 = 10 and 0x6061 checked, 0x6072, 0x6076
        read and checked against rated_torque_mnm, 0x605A / 0x605E / 0x6007, extra_sdo, then the PDO maps
        (with each RPDO's event timer when `rpdo_timeout_ms` is set). Raises ConfigurationCheckError,
        SdoAbortedError, HilgateTimeoutError."""
        write_checked(sdo, waiter, 0x1005, 0, SYNC_COB_ID)  # SYNC consumer, not producer (bit 30 = 0)
        period_us = round(period_s * 1e6)
        write_checked(sdo, waiter, 0x1006, 0, period_us)
        value, index = interpolation_time(period_us)
        try:  # the index first: with the value still 0 the drive does not take a half-written period
            write_checked(sdo, waiter, 0x60C2, 2, index, DataType.INTEGER8)
        except SdoAbortedError as err:
            if err.code not in _NO_OBJECT:
                raise
        else:
            write_checked(sdo, waiter, 0x60C2, 1, value, DataType.UNSIGNED8)
        write_checked(sdo, waiter, 0x1016, 1, (master_node_id << 16) | master_consumer_ms)
        write_checked(sdo, waiter, 0x1017, 0, axis.heartbeat_producer_ms)
        write_checked(sdo, waiter, 0x6060, 0, MODE_CYCLIC_SYNCHRONOUS_TORQUE)
        deadline = waiter.now() + 10 * sdo_timeout_s
        while True:
            shown = sdo.read(0x6061, 0, waiter)
            if shown == MODE_CYCLIC_SYNCHRONOUS_TORQUE:
                break
            if waiter.now() >= deadline:
                raise ConfigurationCheckError(
                    f"node {axis.node_id} object 0x6061:00: modes of operation display is {shown!r}, "
                    f"expected {MODE_CYCLIC_SYNCHRONOUS_TORQUE} (cyclic synchronous torque)"
                )
            waiter.wait(period_s)
        write_checked(sdo, waiter, 0x6072, 0, axis.max_torque_permille)
        rated = sdo.read(0x6076, 0, waiter)
        if rated != axis.rated_torque_mnm:
            raise ConfigurationCheckError(
                f"node {axis.node_id} object 0x6076:00: motor rated torque is {rated!r} mN.m, "
                f"the configuration expects {axis.rated_torque_mnm} mN.m"
            )
        write_checked(sdo, waiter, 0x605A, 0, axis.quick_stop_option)
        write_checked(sdo, waiter, 0x605E, 0, axis.fault_reaction_option)
        write_checked(sdo, waiter, 0x6007, 0, axis.abort_connection_option)
        for index, subindex, size, value in axis.extra_sdo:
            dt = {1: DataType.UNSIGNED8, 2: DataType.UNSIGNED16, 4: DataType.UNSIGNED32}[size]
            if value < 0:
                dt = {1: DataType.INTEGER8, 2: DataType.INTEGER16, 4: DataType.INTEGER32}[size]
            write_checked(sdo, waiter, index, subindex, value, dt)
        configure_pdos(sdo, waiter, rpdos=axis.rpdos, tpdos=axis.tpdos, rpdo_event_timer_ms=axis.rpdo_timeout_ms)

    def read_state(self, i: int, sdo: SdoClient, waiter: Waiter) -> None:
        """Axis i's statusword (0x6041), position (0x6064) and velocity (0x606C) over SDO, stored as a TPDO
        would store them (raises like the SDO client)."""
        word = int(sdo.read(0x6041, 0, waiter, DataType.UNSIGNED16))
        counts = int(sdo.read(0x6064, 0, waiter, DataType.INTEGER32))
        speed = int(sdo.read(0x606C, 0, waiter, DataType.INTEGER32))
        scale = _TWO_PI / self.axes[i].counts_per_turn
        self.statusword[i] = word
        self.position_rad[i] = counts * scale
        self.velocity_rad_s[i] = speed * scale
        self.on_statusword(i, word, waiter.now())

    # -- hot path (never raises) -------------------------------------------------------------------------
    def update(self, now_s: float) -> None:
        """The outputs from the process image (after a TPDO was stored); CiA-402 states where the
        statusword changed."""
        self._gather()
        words = self.statusword.tolist()
        prev = self._prev_statusword
        if words != prev:
            for a in range(self.n):
                word = words[a]
                if word != prev[a]:
                    prev[a] = word
                    self.on_statusword(a, word, now_s)

    def on_statusword(self, a: int, word: int, now_s: float) -> None:
        ax = self.axis402[a]
        old = ax.state
        new = ax.update(word)
        if new is not old:
            self.state[a] = new
            self._enabled[a] = new is State402.OPERATION_ENABLED
            self.counters["state_changes"] += 1
            axis = self.axes[a]
            self._event(StateChangeEvent(now_s, axis.node_id, axis.name, old, new, word))

    def set_torque_nm(self, torques: Any) -> bool:
        """Target torques (N.m, one per axis) for the next RPDOs, as per mille of 0x6076, clipped to
        0x6072. NaN/inf -> 0 and `torque_invalid` set. Returns False if any was invalid or the shape is
        wrong (then nothing changes)."""
        try:
            t = f64(torques)
        except (TypeError, ValueError):
            self.counters["torque_invalid"] += self.n
            return False
        if t.shape != (self.n,):
            self.counters["torque_invalid"] += self.n
            return False
        n_invalid, n_clipped = _torque_permille(t, self._permille_per_nm, self._max_permille, self.torque_permille,
                                                self.torque_invalid, self.torque_clipped)
        if n_invalid:
            self.counters["torque_invalid"] += n_invalid
        if n_clipped:
            self.counters["torque_clipped"] += n_clipped
        return n_invalid == 0

    def request_state(self, target: State402, axes: Sequence[int] | None = None) -> bool:
        """Ask every axis (or the given axis indices) for a CiA-402 state: OPERATION_ENABLED (enable),
        QUICK_STOP_ACTIVE, SWITCHED_ON, READY_TO_SWITCH_ON, SWITCH_ON_DISABLED (disable). Acknowledges
        a latched axis; from FAULT any target but QUICK_STOP_ACTIVE makes a fault reset (rising edge of
        bit 7). Returns False (and counts `bad_requests`) for any other target."""
        if target not in REQUESTABLE_STATES:
            self.counters["bad_requests"] += 1
            return False
        for a in range(self.n) if axes is None else axes:
            self.axis402[a].request(target)
        return True

    _DONE = frozenset({State402.SWITCH_ON_DISABLED, State402.FAULT, State402.NOT_READY_TO_SWITCH_ON})

    def stopped(self, standstill_rad_s: float) -> bool:
        """Every axis quick-stopped and at standstill (|v| <= standstill_rad_s), disabled, or in fault."""
        for a, s in enumerate(self.state):
            if s in self._DONE:
                continue
            if s is not State402.QUICK_STOP_ACTIVE:
                return False
            v = self.velocity_rad_s[a]
            if not (math.isnan(v) or abs(v) <= standstill_rad_s):
                return False
        return True

    def disabled(self) -> bool:
        """Every axis in switch on disabled (or not ready, or in fault)."""
        return all(s in self._DONE for s in self.state)

    @property
    def latched(self) -> list[bool]:
        """Per axis: a drive-initiated state change is waiting for a `request_state` acknowledgement."""
        return [ax.latched for ax in self.axis402]

    def send_rpdos(self) -> tuple[bool, int]:
        """Encode controlword (one per axis from its Axis402) and target torque and send every RPDO, one
        batch per bus; a failed batch is counted in `send_errors` for every frame of it (a bus of this project
        sends all or nothing; another may have sent the first few), never raised. Returns (every frame sent,
        frames sent)."""
        cws = next_controlwords(self.axis402)
        torques = self.torque_permille.tolist()
        enabled = self._enabled
        fast = self._rpdo_fast
        packed = False
        if fast is not None:  # every RPDO is controlword + torque of one axis, in one buffer: one pack call
            pack, pack_into, buffer, values = fast
            values[0::2] = cws
            values[1::2] = map(mul, torques, enabled)  # 0 where not OPERATION ENABLED
            try:
                if pack is not None:
                    buffer[:] = pack(*values)  # (the same length: the buffer is not resized)
                elif pack_into is not None:
                    pack_into(buffer, 0, *values)
                packed = True
            except struct.error:  # a torque outside its field (set around set_torque_nm): clipped below
                pass
        if not packed:  # any mapping: write each field into the image, clipped to its range
            pairs, cw_only, torque_only = self._rpdo_writers
            for pack_into, buffer, offset, a, lo, hi in pairs:
                t = torques[a] if enabled[a] else 0
                pack_into(buffer, offset, cws[a], hi if t > hi else lo if t < lo else t)
            for pack_into, buffer, offset, a in cw_only:
                pack_into(buffer, offset, cws[a])
            for pack_into, buffer, offset, a, lo, hi in torque_only:
                t = torques[a] if enabled[a] else 0
                pack_into(buffer, offset, hi if t > hi else lo if t < lo else t)
        ok = True
        sent = 0
        for send_many, cobs, buffers, slices, fds in self._rpdo_plan:  # every RPDO's bytes, one batch per bus
            frames: list[can.Message] = list(map(Frame, cobs, cast(Iterator[bytearray], map(getitem, buffers, slices)),
                                                 fds, fds))
            try:
                send_many(frames)
            except (can.CanError, OSError):
                self.counters["send_errors"] += len(frames)
                ok = False
                continue
            sent += len(frames)
        return ok, sent

    # -- plans --------------------------------------------------------------------------------------------
    def _compile_rpdo_fast_plan(self) -> _FastRpdo | None:
        """The one-call packing of `send_rpdos` when the RPDO image is one buffer of controlword + target
        torque pairs, one per axis in axis order, back to back (the default mapping), and every torque set
        through `set_torque_nm` (within +-0x6072) fits its field: (pack, pack_into, the buffer, the list of its
        values: controlword then torque per axis), of which one of pack (the buffer's bytes) and pack_into is
        None (`_UNREUSED_TUPLE_SIZE`). None for any other mapping (then the field writers run)."""
        pairs, cw_only, torque_only = self._rpdo_writers
        if cw_only or torque_only or not pairs:
            return None
        buffer = pairs[0][1]
        # (byte offset, axis, the pair's struct format, torque range) in buffer order
        by_offset = sorted((offset, a, cast(Any, pack_into).__self__.format, lo, hi)
                           for pack_into, _, offset, a, lo, hi in pairs)
        size = struct.calcsize(by_offset[0][2])
        if (any(p[1] is not buffer for p in pairs) or len(buffer) != size * len(pairs)
                or [x[0] for x in by_offset] != list(range(0, len(buffer), size))):
            return None
        formats = {x[2] for x in by_offset}
        if len(formats) != 1:
            return None
        for _, a, _, lo, hi in by_offset:
            if not lo <= -self.axes[a].max_torque_permille <= self.axes[a].max_torque_permille <= hi:
                return None
        if [x[1] for x in by_offset] != list(range(self.n)):
            return None
        pair_fmt = formats.pop().lstrip("<")
        packer = struct.Struct("<" + pair_fmt * self.n)
        values = [0] * (2 * self.n)
        if len(values) == _UNREUSED_TUPLE_SIZE:  # pack(*values) would make the 20-item tuple
            return None, packer.pack_into, buffer, values
        return packer.pack, None, buffer, values

    def _compile_rpdo_writers(self) -> tuple[list[_PairWriter], list[_CwWriter], list[_PairWriter]]:
        """How each axis's controlword (0x6040) and target torque (0x6071) get into the RPDO image:
        `struct.pack_into` at their offsets; one call for both when the torque follows the controlword
        (the default mapping). Torques are clipped to their field's [lo, hi]."""
        torque_at: dict[int, list[tuple[int, bytearray, int, str, int, int]]] = {}
        for loc in self.image.rx_field_locations((0x6071, 0)):
            torque_at.setdefault(loc[0], []).append(loc)
        pairs: list[_PairWriter] = []
        cw_only: list[_CwWriter] = []
        torque_only: list[_PairWriter] = []
        for a, buffer, offset, fmt, _, _ in self.image.rx_field_locations((0x6040, 0)):
            follows = [
                t for t in torque_at.get(a, []) if t[1] is buffer and t[2] == offset + struct.calcsize(fmt)
            ]
            if follows:
                t = follows[0]
                torque_at[a].remove(t)
                pairs.append((struct.Struct(fmt + t[3][1:]).pack_into, buffer, offset, a, t[4], t[5]))
            else:
                cw_only.append((struct.Struct(fmt).pack_into, buffer, offset, a))
        for locs in torque_at.values():
            for a, buffer, offset, fmt, lo, hi in locs:
                torque_only.append((struct.Struct(fmt).pack_into, buffer, offset, a, lo, hi))
        return pairs, cw_only, torque_only
