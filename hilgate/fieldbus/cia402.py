"""Fieldbus layer, CiA-402 power drive state machine (CiA 402-2 6.2): tables, pure functions; nothing waits.

`decode_state(statusword)` applies the statusword masks of the spec; `controlword_for(current, target)`
returns the controlword of the next transition on the way from `current` to `target`, one transition
at a time (the transition numbers of the spec's figure are in the comments). `Axis402` is the per-axis
handler the master runs once per cycle: it remembers the wanted state, turns a fault reset into the
required rising edge of controlword bit 7, and produces exactly one controlword per cycle.

State machine (CiA 402-2 figure 6):
    0  Start -> Not ready to switch on            (automatic)
    1  Not ready to switch on -> Switch on disabled (automatic, self test done)
    2  Switch on disabled -> Ready to switch on   Shutdown        0x0006
    3  Ready to switch on -> Switched on          Switch on       0x0007
    4  Switched on -> Operation enabled           Enable operation 0x000F
    5  Operation enabled -> Switched on           Disable operation 0x0007
    6  Switched on -> Ready to switch on          Shutdown        0x0006
    7  Ready to switch on -> Switch on disabled   Disable voltage 0x0000 / Quick stop 0x0002
    8  Operation enabled -> Ready to switch on    Shutdown        0x0006
    9  Operation enabled -> Switch on disabled    Disable voltage 0x0000
    10 Switched on -> Switch on disabled          Disable voltage 0x0000 / Quick stop 0x0002
    11 Operation enabled -> Quick stop active     Quick stop      0x0002
    12 Quick stop active -> Switch on disabled    Disable voltage 0x0000 (or automatic, 0x605A = 1..4)
    13 any -> Fault reaction active               (fault detected)
    14 Fault reaction active -> Fault             (automatic)
    15 Fault -> Switch on disabled                Fault reset: 0 -> 1 edge of bit 7 (0x0080)
    16 Quick stop active -> Operation enabled     Enable operation 0x000F (0x605A = 5..8)
"""

from __future__ import annotations

import enum
from collections.abc import Sequence

__all__ = [
    "Axis402",
    "CONTROLWORD_DISABLE_OPERATION",
    "CONTROLWORD_DISABLE_VOLTAGE",
    "CONTROLWORD_ENABLE_OPERATION",
    "CONTROLWORD_FAULT_RESET",
    "CONTROLWORD_QUICK_STOP",
    "CONTROLWORD_SHUTDOWN",
    "CONTROLWORD_SWITCH_ON",
    "REQUESTABLE_STATES",
    "State402",
    "controlword_for",
    "decode_state",
    "next_controlwords",
]


class State402(enum.Enum):
    NOT_READY_TO_SWITCH_ON = "not ready to switch on"
    SWITCH_ON_DISABLED = "switch on disabled"
    READY_TO_SWITCH_ON = "ready to switch on"
    SWITCHED_ON = "switched on"
    OPERATION_ENABLED = "operation enabled"
    QUICK_STOP_ACTIVE = "quick stop active"
    FAULT_REACTION_ACTIVE = "fault reaction active"
    FAULT = "fault"
    UNKNOWN = "unknown"  # no statusword yet, or a pattern the spec does not define

    # Members are singletons: identity hashing (C level) instead of Enum's hash of the name, which is a
    # Python call on every dict/set lookup in the hot path.
    __hash__ = object.__hash__


# Statusword bits 0..3 (ready to switch on, switched on, operation enabled, fault), 5 (quick stop),
# 6 (switch on disabled). (mask, value, state), CiA 402-2 table 30; checked in this order.
_STATUS_PATTERNS: tuple[tuple[int, int, State402], ...] = (
    (0x004F, 0x0000, State402.NOT_READY_TO_SWITCH_ON),  # xxxx xxxx x0xx 0000
    (0x004F, 0x0040, State402.SWITCH_ON_DISABLED),  # xxxx xxxx x1xx 0000
    (0x006F, 0x0021, State402.READY_TO_SWITCH_ON),  # xxxx xxxx x01x 0001
    (0x006F, 0x0023, State402.SWITCHED_ON),  # xxxx xxxx x01x 0011
    (0x006F, 0x0027, State402.OPERATION_ENABLED),  # xxxx xxxx x01x 0111
    (0x006F, 0x0007, State402.QUICK_STOP_ACTIVE),  # xxxx xxxx x00x 0111
    (0x004F, 0x000F, State402.FAULT_REACTION_ACTIVE),  # xxxx xxxx x0xx 1111
    (0x004F, 0x0008, State402.FAULT),  # xxxx xxxx x0xx 1000
)

# Table over the 7 bits that matter (0..3, 5, 6 and the unused-for-state bit 4 excluded): statusword
# & 0x6F -> state, so decode_state is one dict lookup in the hot path.
_STATE_TABLE: dict[int, State402] = {}
for _key in range(0x80):
    if _key & 0x10:
        continue
    for _mask, _value, _state in _STATUS_PATTERNS:
        if _key & _mask == _value:
            _STATE_TABLE[_key] = _state
            break

STATUSWORD_WARNING = 0x0080  # bit 7
STATUSWORD_VOLTAGE_ENABLED = 0x0010  # bit 4
STATUSWORD_REMOTE = 0x0200  # bit 9
STATUSWORD_TARGET_REACHED = 0x0400  # bit 10
STATUSWORD_INTERNAL_LIMIT = 0x0800  # bit 11


def decode_state(statusword: int) -> State402:
    """The CiA-402 state a statusword reports (UNKNOWN for patterns the spec does not define)."""
    return _STATE_TABLE.get(statusword & 0x6F, State402.UNKNOWN)


# Controlword commands (CiA 402-2 table 28): bits 0 switch on, 1 enable voltage, 2 quick stop (active
# low), 3 enable operation, 7 fault reset.
CONTROLWORD_SHUTDOWN = 0x0006  # 0xxx x110: transitions 2, 6, 8
CONTROLWORD_SWITCH_ON = 0x0007  # 0xxx 0111: transition 3
CONTROLWORD_DISABLE_OPERATION = 0x0007  # 0xxx 0111: transition 5
CONTROLWORD_ENABLE_OPERATION = 0x000F  # 0xxx 1111: transitions 4, 16
CONTROLWORD_DISABLE_VOLTAGE = 0x0000  # 0xxx xx0x: transitions 7, 9, 10, 12
CONTROLWORD_QUICK_STOP = 0x0002  # 0xxx x01x: transitions 7, 10, 11
CONTROLWORD_FAULT_RESET = 0x0080  # 0 -> 1 edge of bit 7: transition 15

# The states a master may ask for. FAULT / FAULT_REACTION_ACTIVE / NOT_READY only happen to a drive.
REQUESTABLE_STATES = frozenset(
    {
        State402.SWITCH_ON_DISABLED,
        State402.READY_TO_SWITCH_ON,
        State402.SWITCHED_ON,
        State402.OPERATION_ENABLED,
        State402.QUICK_STOP_ACTIVE,
    }
)

S = State402
# (current, target) -> controlword of the next transition. Targets are REQUESTABLE_STATES.
_NEXT: dict[tuple[State402, State402], int] = {
    # Switch on disabled
    (S.SWITCH_ON_DISABLED, S.SWITCH_ON_DISABLED): CONTROLWORD_DISABLE_VOLTAGE,  # stay
    (S.SWITCH_ON_DISABLED, S.READY_TO_SWITCH_ON): CONTROLWORD_SHUTDOWN,  # 2
    (S.SWITCH_ON_DISABLED, S.SWITCHED_ON): CONTROLWORD_SHUTDOWN,  # 2
    (S.SWITCH_ON_DISABLED, S.OPERATION_ENABLED): CONTROLWORD_SHUTDOWN,  # 2
    (S.SWITCH_ON_DISABLED, S.QUICK_STOP_ACTIVE): CONTROLWORD_QUICK_STOP,  # stay (not moving: nothing to stop)
    # Ready to switch on
    (S.READY_TO_SWITCH_ON, S.SWITCH_ON_DISABLED): CONTROLWORD_DISABLE_VOLTAGE,  # 7
    (S.READY_TO_SWITCH_ON, S.READY_TO_SWITCH_ON): CONTROLWORD_SHUTDOWN,  # stay
    (S.READY_TO_SWITCH_ON, S.SWITCHED_ON): CONTROLWORD_SWITCH_ON,  # 3
    (S.READY_TO_SWITCH_ON, S.OPERATION_ENABLED): CONTROLWORD_SWITCH_ON,  # 3 (then 4: one step per cycle)
    (S.READY_TO_SWITCH_ON, S.QUICK_STOP_ACTIVE): CONTROLWORD_QUICK_STOP,  # 7
    # Switched on
    (S.SWITCHED_ON, S.SWITCH_ON_DISABLED): CONTROLWORD_DISABLE_VOLTAGE,  # 10
    (S.SWITCHED_ON, S.READY_TO_SWITCH_ON): CONTROLWORD_SHUTDOWN,  # 6
    (S.SWITCHED_ON, S.SWITCHED_ON): CONTROLWORD_SWITCH_ON,  # stay
    (S.SWITCHED_ON, S.OPERATION_ENABLED): CONTROLWORD_ENABLE_OPERATION,  # 4
    (S.SWITCHED_ON, S.QUICK_STOP_ACTIVE): CONTROLWORD_QUICK_STOP,  # 10
    # Operation enabled
    (S.OPERATION_ENABLED, S.SWITCH_ON_DISABLED): CONTROLWORD_DISABLE_VOLTAGE,  # 9
    (S.OPERATION_ENABLED, S.READY_TO_SWITCH_ON): CONTROLWORD_SHUTDOWN,  # 8
    (S.OPERATION_ENABLED, S.SWITCHED_ON): CONTROLWORD_DISABLE_OPERATION,  # 5
    (S.OPERATION_ENABLED, S.OPERATION_ENABLED): CONTROLWORD_ENABLE_OPERATION,  # stay
    (S.OPERATION_ENABLED, S.QUICK_STOP_ACTIVE): CONTROLWORD_QUICK_STOP,  # 11
    # Quick stop active
    (S.QUICK_STOP_ACTIVE, S.SWITCH_ON_DISABLED): CONTROLWORD_DISABLE_VOLTAGE,  # 12
    (S.QUICK_STOP_ACTIVE, S.READY_TO_SWITCH_ON): CONTROLWORD_DISABLE_VOLTAGE,  # 12, then 2
    (S.QUICK_STOP_ACTIVE, S.SWITCHED_ON): CONTROLWORD_DISABLE_VOLTAGE,  # 12, then 2, 3
    (
        S.QUICK_STOP_ACTIVE,
        S.OPERATION_ENABLED,
    ): CONTROLWORD_ENABLE_OPERATION,  # 16 (0x605A 5..8; else 12 auto)
    (S.QUICK_STOP_ACTIVE, S.QUICK_STOP_ACTIVE): CONTROLWORD_QUICK_STOP,  # stay
    # Fault: a reset (15) unless the master wants a quick stop, which leaves the fault standing.
    (S.FAULT, S.SWITCH_ON_DISABLED): CONTROLWORD_FAULT_RESET,  # 15
    (S.FAULT, S.READY_TO_SWITCH_ON): CONTROLWORD_FAULT_RESET,  # 15, then 2
    (S.FAULT, S.SWITCHED_ON): CONTROLWORD_FAULT_RESET,  # 15, then 2, 3
    (S.FAULT, S.OPERATION_ENABLED): CONTROLWORD_FAULT_RESET,  # 15, then 2, 3, 4
    (S.FAULT, S.QUICK_STOP_ACTIVE): CONTROLWORD_QUICK_STOP,  # stay in fault
}
for _target in REQUESTABLE_STATES:
    # Automatic transitions in progress (1, 14) or an undefined statusword: nothing to command; keep the
    # power stage off, and keep bit 2 low (quick stop) if that is what is wanted.
    _hold = CONTROLWORD_QUICK_STOP if _target is S.QUICK_STOP_ACTIVE else CONTROLWORD_DISABLE_VOLTAGE
    _NEXT[(S.NOT_READY_TO_SWITCH_ON, _target)] = _hold  # waiting for 1
    _NEXT[(S.FAULT_REACTION_ACTIVE, _target)] = _hold  # waiting for 14
    _NEXT[(S.UNKNOWN, _target)] = _hold


def controlword_for(current: State402, target: State402) -> int:
    """The controlword of the next transition from `current` towards `target` (one transition per call).

    In FAULT this is 0x0080 (fault reset): the caller must send a controlword with bit 7 clear first,
    since the drive acts on the rising edge (`Axis402` does). Raises ValueError if `target` is not
    one of REQUESTABLE_STATES.
    """
    if target not in REQUESTABLE_STATES:
        raise ValueError(
            f"{target} cannot be requested; requestable: {sorted(s.name for s in REQUESTABLE_STATES)}"
        )
    return _NEXT[(current, target)]


_FAULTED = frozenset({State402.FAULT, State402.FAULT_REACTION_ACTIVE})
# What a latched axis sends, whatever state it sees: quick stop (0x0002) only ever moves a drive down
# (7, 10, 11) or keeps it where it is (switch on disabled, quick stop active, fault with bit 7 low),
# never cuts a quick-stop ramp short (as 0x0000 would, transition 12) and does not depend on the state
# it sees, which lags the drive by a cycle (holding "the state seen" would oscillate).
_HOLD = CONTROLWORD_QUICK_STOP


class Axis402:
    """Per-axis CiA-402 handler, non-blocking.

    Inputs: `request(target)` (any time), `update(statusword)` (each cycle, from the TPDO).
    Outputs: `next_controlword()` (each cycle, exactly once, for the RPDO), `state`, `wanted`,
    `reached`, `latched`, `cycles_since_request`.

    A fault reset is sent as controlword 0x0000 then 0x0080 on consecutive cycles; bit 7 is held for
    `fault_reset_hold_cycles` cycles, then the edge is repeated while the drive stays in FAULT.
    Drive-initiated changes latch: a fault that happens while running, or the drive leaving
    OPERATION_ENABLED by itself while that is wanted (its reaction to a lost heartbeat or SYNC, a
    quick stop input...), sets `latched`; the axis then sends quick stop (0x0002: never up, never
    a ramp cut short) until the next `request()`, which acknowledges it. A drive found in
    FAULT when the master first hears from it is reset by the standing request. Never raises inside
    the cycle (`request` raises ValueError for a target that cannot be requested).
    """

    __slots__ = (
        "wanted",
        "state",
        "statusword",
        "last_controlword",
        "cycles_since_request",
        "fault_reset_hold_cycles",
        "latched",
        "_reset_phase",
        "_steady",
    )

    def __init__(self, *, fault_reset_hold_cycles: int = 4) -> None:
        self.wanted: State402 = State402.SWITCH_ON_DISABLED
        self.state: State402 = State402.UNKNOWN
        self.statusword: int = 0
        self.last_controlword: int = CONTROLWORD_DISABLE_VOLTAGE
        self.cycles_since_request: int = 0
        self.fault_reset_hold_cycles = fault_reset_hold_cycles
        self.latched = False
        self._reset_phase = 0  # 0: send bit 7 low next; 1..hold: bit 7 high
        # the controlword of every cycle until `request` or a change of state (None: work it out): set when
        # it has no fault-reset bit, whose edge and hold change from cycle to cycle
        self._steady: int | None = None

    def request(self, target: State402) -> None:
        """Ask for `target` (one of REQUESTABLE_STATES), acknowledging a latch. Raises ValueError for
        any other target."""
        if target not in REQUESTABLE_STATES:
            raise ValueError(f"{target} cannot be requested")
        if target is not self.wanted:
            self.cycles_since_request = 0
        self.wanted = target
        self.latched = False
        self._steady = None

    def update(self, statusword: int) -> State402:
        """Take a new statusword; returns the decoded state."""
        self.statusword = statusword
        old = self.state
        new = self.state = _STATE_TABLE.get(statusword & 0x6F, State402.UNKNOWN)
        if new is not old:
            self._steady = None
            if new in _FAULTED and old not in _FAULTED and old is not State402.UNKNOWN:
                self.latched = True  # a new fault: no automatic reset
            elif old is State402.OPERATION_ENABLED and self.wanted is State402.OPERATION_ENABLED:
                self.latched = True  # the drive left operation by itself: no automatic re-enable
        return new

    @property
    def reached(self) -> bool:
        return self.state is self.wanted

    def next_controlword(self) -> int:
        """The controlword for this cycle (call once per cycle)."""
        return next_controlwords((self,))[0]


def next_controlwords(axes: Sequence[Axis402]) -> list[int]:
    """`[ax.next_controlword() for ax in axes]`, in one loop (the master's per-cycle call for all axes;
    the single implementation of the per-cycle controlword logic)."""
    out: list[int] = []
    append = out.append
    for ax in axes:
        ax.cycles_since_request += 1
        cw = ax._steady
        if cw is not None:  # nothing changed since a cycle without a fault reset: the same controlword
            append(cw)
            continue
        if ax.latched:
            cw = _HOLD
        else:
            cw = _NEXT[(ax.state, ax.wanted)]
        if cw & CONTROLWORD_FAULT_RESET:
            if ax._reset_phase == 0:
                cw = CONTROLWORD_DISABLE_VOLTAGE  # bit 7 low first: the drive resets on the rising edge
                ax._reset_phase = 1
            else:
                ax._reset_phase += 1
                if ax._reset_phase > ax.fault_reset_hold_cycles:
                    ax._reset_phase = 0  # still in fault after the hold: make a new edge
        else:
            ax._reset_phase = 0
            ax._steady = cw
        ax.last_controlword = cw
        append(cw)
    return out
