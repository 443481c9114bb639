"""CiA-402 state machine: statusword decoding against the spec's bit patterns, every controlword_for
transition, the fault-reset rising edge, walks through a spec drive model from every state, and the
master's batch call `next_controlwords` against one `next_controlword` per axis."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hilgate.fieldbus.cia402 import (
    REQUESTABLE_STATES,
    Axis402,
    State402,
    controlword_for,
    decode_state,
    next_controlwords,
)

S = State402

# CiA 402-2 table 30, as printed (x = don't care), bit 15 first.
SPEC_PATTERNS = {
    S.NOT_READY_TO_SWITCH_ON: "xxxx xxxx x0xx 0000",
    S.SWITCH_ON_DISABLED: "xxxx xxxx x1xx 0000",
    S.READY_TO_SWITCH_ON: "xxxx xxxx x01x 0001",
    S.SWITCHED_ON: "xxxx xxxx x01x 0011",
    S.OPERATION_ENABLED: "xxxx xxxx x01x 0111",
    S.QUICK_STOP_ACTIVE: "xxxx xxxx x00x 0111",
    S.FAULT_REACTION_ACTIVE: "xxxx xxxx x0xx 1111",
    S.FAULT: "xxxx xxxx x0xx 1000",
}


def _matches(word: int, pattern: str) -> bool:
    bits = pattern.replace(" ", "")
    return all(ch == "x" or (word >> i & 1) == int(ch) for i, ch in enumerate(reversed(bits)))


def test_decode_state_every_statusword() -> None:
    for word in range(1 << 16):
        matching = [s for s, p in SPEC_PATTERNS.items() if _matches(word, p)]
        assert len(matching) <= 1, (hex(word), matching)  # the spec's patterns are disjoint
        want = matching[0] if matching else S.UNKNOWN
        assert decode_state(word) is want, hex(word)


@pytest.mark.parametrize(
    ("word", "state"),
    [
        (0x0250, S.SWITCH_ON_DISABLED),
        (0x0231, S.READY_TO_SWITCH_ON),
        (0x0233, S.SWITCHED_ON),
        (0x0237, S.OPERATION_ENABLED),
        (0x1637, S.OPERATION_ENABLED),
        (0x0217, S.QUICK_STOP_ACTIVE),
        (0x021F, S.FAULT_REACTION_ACTIVE),
        (0x0218, S.FAULT),
        (0x0000, S.NOT_READY_TO_SWITCH_ON),
        (0x0001, S.UNKNOWN),
    ],
)
def test_decode_state_typical_elmo_words(word: int, state: State402) -> None:
    assert decode_state(word) is state


# Every (current, target) pair with the controlword and the transition it triggers (CiA 402-2 fig. 6).
EXPECTED: dict[tuple[State402, State402], int] = {
    (S.SWITCH_ON_DISABLED, S.SWITCH_ON_DISABLED): 0x0000,  # stay
    (S.SWITCH_ON_DISABLED, S.READY_TO_SWITCH_ON): 0x0006,  # 2 shutdown
    (S.SWITCH_ON_DISABLED, S.SWITCHED_ON): 0x0006,  # 2
    (S.SWITCH_ON_DISABLED, S.OPERATION_ENABLED): 0x0006,  # 2
    (S.SWITCH_ON_DISABLED, S.QUICK_STOP_ACTIVE): 0x0002,  # stay, quick stop asserted
    (S.READY_TO_SWITCH_ON, S.SWITCH_ON_DISABLED): 0x0000,  # 7 disable voltage
    (S.READY_TO_SWITCH_ON, S.READY_TO_SWITCH_ON): 0x0006,  # stay
    (S.READY_TO_SWITCH_ON, S.SWITCHED_ON): 0x0007,  # 3 switch on
    (S.READY_TO_SWITCH_ON, S.OPERATION_ENABLED): 0x0007,  # 3
    (S.READY_TO_SWITCH_ON, S.QUICK_STOP_ACTIVE): 0x0002,  # 7 quick stop
    (S.SWITCHED_ON, S.SWITCH_ON_DISABLED): 0x0000,  # 10 disable voltage
    (S.SWITCHED_ON, S.READY_TO_SWITCH_ON): 0x0006,  # 6 shutdown
    (S.SWITCHED_ON, S.SWITCHED_ON): 0x0007,  # stay
    (S.SWITCHED_ON, S.OPERATION_ENABLED): 0x000F,  # 4 enable operation
    (S.SWITCHED_ON, S.QUICK_STOP_ACTIVE): 0x0002,  # 10 quick stop
    (S.OPERATION_ENABLED, S.SWITCH_ON_DISABLED): 0x0000,  # 9 disable voltage
    (S.OPERATION_ENABLED, S.READY_TO_SWITCH_ON): 0x0006,  # 8 shutdown
    (S.OPERATION_ENABLED, S.SWITCHED_ON): 0x0007,  # 5 disable operation
    (S.OPERATION_ENABLED, S.OPERATION_ENABLED): 0x000F,  # stay
    (S.OPERATION_ENABLED, S.QUICK_STOP_ACTIVE): 0x0002,  # 11 quick stop
    (S.QUICK_STOP_ACTIVE, S.SWITCH_ON_DISABLED): 0x0000,  # 12 disable voltage
    (S.QUICK_STOP_ACTIVE, S.READY_TO_SWITCH_ON): 0x0000,  # 12
    (S.QUICK_STOP_ACTIVE, S.SWITCHED_ON): 0x0000,  # 12
    (S.QUICK_STOP_ACTIVE, S.OPERATION_ENABLED): 0x000F,  # 16 enable operation
    (S.QUICK_STOP_ACTIVE, S.QUICK_STOP_ACTIVE): 0x0002,  # stay
    (S.FAULT, S.SWITCH_ON_DISABLED): 0x0080,  # 15 fault reset
    (S.FAULT, S.READY_TO_SWITCH_ON): 0x0080,  # 15
    (S.FAULT, S.SWITCHED_ON): 0x0080,  # 15
    (S.FAULT, S.OPERATION_ENABLED): 0x0080,  # 15
    (S.FAULT, S.QUICK_STOP_ACTIVE): 0x0002,  # no reset: stay in fault
}
for _t in REQUESTABLE_STATES:
    for _waiting in (S.NOT_READY_TO_SWITCH_ON, S.FAULT_REACTION_ACTIVE, S.UNKNOWN):  # 1 / 14 automatic
        EXPECTED[(_waiting, _t)] = 0x0002 if _t is S.QUICK_STOP_ACTIVE else 0x0000


CASES = sorted(EXPECTED.items(), key=lambda kv: (kv[0][0].name, kv[0][1].name))


@pytest.mark.parametrize(("pair", "controlword"), CASES)
def test_controlword_for_every_transition(pair: tuple[State402, State402], controlword: int) -> None:
    assert controlword_for(*pair) == controlword


def test_every_pair_is_covered() -> None:
    assert len(EXPECTED) == len(State402) * len(REQUESTABLE_STATES)


def test_quick_stop_is_transition_11() -> None:
    assert controlword_for(S.OPERATION_ENABLED, S.QUICK_STOP_ACTIVE) == 0x0002


@pytest.mark.parametrize("target", [S.FAULT, S.FAULT_REACTION_ACTIVE, S.NOT_READY_TO_SWITCH_ON, S.UNKNOWN])
def test_unrequestable_targets(target: State402) -> None:
    with pytest.raises(ValueError):
        controlword_for(S.SWITCH_ON_DISABLED, target)
    with pytest.raises(ValueError):
        Axis402().request(target)


def test_fault_reset_is_a_rising_edge() -> None:
    ax = Axis402(fault_reset_hold_cycles=3)
    ax.update(0x0037)
    ax.request(S.OPERATION_ENABLED)
    assert ax.next_controlword() == 0x000F
    ax.update(0x0008)  # fault while running: latched
    assert {ax.next_controlword() for _ in range(5)} == {0x0002}
    ax.request(S.OPERATION_ENABLED)  # explicit request after the fault: reset
    got = [ax.next_controlword() for _ in range(9)]
    # 0 then 0x80 on consecutive cycles; bit 7 held 3 cycles, then a new edge while still in fault
    assert got == [0x00, 0x80, 0x80, 0x80, 0x00, 0x80, 0x80, 0x80, 0x00]
    ax.update(0x0040)  # fault reset accepted: switch on disabled
    assert ax.next_controlword() == 0x0006
    ax.update(0x0021)
    assert ax.next_controlword() == 0x0007
    ax.update(0x0033)
    assert ax.next_controlword() == 0x000F
    ax.update(0x0037)
    assert ax.reached


def test_fault_found_at_start_is_reset_by_the_standing_request() -> None:
    ax = Axis402()
    ax.request(S.OPERATION_ENABLED)
    ax.update(0x0008)  # first statusword heard: already in fault
    assert [ax.next_controlword() for _ in range(2)] == [0x00, 0x80]


def test_fault_with_quick_stop_wanted_does_not_reset() -> None:
    ax = Axis402()
    ax.request(S.QUICK_STOP_ACTIVE)
    ax.update(0x0008)
    assert {ax.next_controlword() for _ in range(10)} == {0x0002}


def test_cycles_since_request() -> None:
    ax = Axis402()
    ax.update(0x0040)
    ax.request(S.OPERATION_ENABLED)
    for _ in range(3):
        ax.next_controlword()
    assert ax.cycles_since_request == 3
    ax.request(S.OPERATION_ENABLED)  # same target: keeps counting
    assert ax.cycles_since_request == 3
    ax.request(S.SWITCH_ON_DISABLED)
    assert ax.cycles_since_request == 0


_WORDS = [0x0000, 0x0040, 0x0021, 0x0023, 0x0027, 0x0007, 0x000F, 0x0008, 0x0037, 0x0033, 0x0031, 0x0017]
_TARGETS = sorted(REQUESTABLE_STATES, key=lambda s: s.name)


@given(
    st.lists(
        st.tuples(
            st.integers(0, 2),
            st.sampled_from(["request", "update", "cycle"]),
            st.integers(0, len(_WORDS) - 1),
        ),
        max_size=200,
    )
)
def test_next_controlwords_is_next_controlword_per_axis(ops: list[tuple[int, str, int]]) -> None:
    one = [Axis402(fault_reset_hold_cycles=2) for _ in range(3)]
    batch = [Axis402(fault_reset_hold_cycles=2) for _ in range(3)]
    for a, op, k in ops:
        if op == "request":
            one[a].request(_TARGETS[k % len(_TARGETS)])
            batch[a].request(_TARGETS[k % len(_TARGETS)])
        elif op == "update":
            one[a].update(_WORDS[k])
            batch[a].update(_WORDS[k])
        else:
            assert next_controlwords(batch) == [ax.next_controlword() for ax in one]
        for x, y in zip(one, batch, strict=True):
            assert [getattr(x, f) for f in Axis402.__slots__] == [getattr(y, f) for f in Axis402.__slots__]


@given(
    st.lists(
        st.tuples(
            st.sampled_from(["request", "update", "cycle"]),
            st.integers(0, len(_WORDS) - 1),
        ),
        max_size=300,
    )
)
def test_the_steady_controlword_is_the_one_worked_out_afresh(ops: list[tuple[str, int]]) -> None:
    """An axis repeats its last controlword while nothing changed (`_steady`); an axis that forgets it before
    every cycle works each one out in full: both send the same controlwords and end in the same state."""
    cached, fresh = Axis402(fault_reset_hold_cycles=3), Axis402(fault_reset_hold_cycles=3)
    for op, k in ops:
        for ax in (cached, fresh):
            if op == "request":
                ax.request(_TARGETS[k % len(_TARGETS)])
            elif op == "update":
                ax.update(_WORDS[k])
        if op == "cycle":
            fresh._steady = None
            assert cached.next_controlword() == fresh.next_controlword()
        fields = [f for f in Axis402.__slots__ if f != "_steady"]
        assert [getattr(cached, f) for f in fields] == [getattr(fresh, f) for f in fields]


def test_the_steady_controlword_is_kept_until_a_request_or_a_new_state() -> None:
    ax = Axis402()
    ax.request(S.OPERATION_ENABLED)
    ax.update(0x0037)
    assert ax._steady is None and ax.next_controlword() == 0x000F and ax._steady == 0x000F
    ax.update(0x0037)  # the same state: kept
    assert ax._steady == 0x000F and ax.next_controlword() == 0x000F
    ax.update(0x0008)  # a fault: worked out again (latched: quick stop)
    assert ax._steady is None and ax.next_controlword() == 0x0002 and ax._steady == 0x0002
    ax.request(S.OPERATION_ENABLED)  # the fault reset: bit 7 changes from cycle to cycle, nothing kept
    assert [ax.next_controlword() for _ in range(2)] == [0x0000, 0x0080] and ax._steady is None


# ---------------------------------------------------------------- walks through a spec drive model
class SpecDrive:
    """CiA 402-2 device control as a table of commands (table 28 bit patterns), independent of the code
    under test. Quick stop option 6 (stay in quick stop active) or 2 (-> switch on disabled when stopped)."""

    def __init__(self, state: State402, quick_stop_option: int) -> None:
        self.state = state
        self.quick_stop_option = quick_stop_option
        self.previous = 0

    @staticmethod
    def command(cw: int) -> str:
        bits = f"{cw & 0x0F:04b}"  # bits 3..0: enable operation, quick stop, enable voltage, switch on
        eo, qs, ev, so = tuple(bits)
        if ev == "0":
            return "disable voltage"
        if qs == "0":
            return "quick stop"
        if so == "0":
            return "shutdown"
        return "enable operation" if eo == "1" else "switch on"

    def step(self, cw: int) -> None:
        s, cmd = self.state, self.command(cw)
        rising = bool(cw & 0x80) and not self.previous & 0x80
        self.previous = cw
        table = {
            (S.SWITCH_ON_DISABLED, "shutdown"): S.READY_TO_SWITCH_ON,  # 2
            (S.READY_TO_SWITCH_ON, "switch on"): S.SWITCHED_ON,  # 3
            (S.READY_TO_SWITCH_ON, "enable operation"): S.SWITCHED_ON,  # 3 (+4 on some drives)
            (S.SWITCHED_ON, "enable operation"): S.OPERATION_ENABLED,  # 4
            (S.OPERATION_ENABLED, "switch on"): S.SWITCHED_ON,  # 5
            (S.SWITCHED_ON, "shutdown"): S.READY_TO_SWITCH_ON,  # 6
            (S.READY_TO_SWITCH_ON, "disable voltage"): S.SWITCH_ON_DISABLED,  # 7
            (S.READY_TO_SWITCH_ON, "quick stop"): S.SWITCH_ON_DISABLED,  # 7
            (S.OPERATION_ENABLED, "shutdown"): S.READY_TO_SWITCH_ON,  # 8
            (S.OPERATION_ENABLED, "disable voltage"): S.SWITCH_ON_DISABLED,  # 9
            (S.SWITCHED_ON, "disable voltage"): S.SWITCH_ON_DISABLED,  # 10
            (S.SWITCHED_ON, "quick stop"): S.SWITCH_ON_DISABLED,  # 10
            (S.OPERATION_ENABLED, "quick stop"): S.QUICK_STOP_ACTIVE,  # 11
            (S.QUICK_STOP_ACTIVE, "disable voltage"): S.SWITCH_ON_DISABLED,  # 12
        }
        if s is S.FAULT:
            if rising:
                self.state = S.SWITCH_ON_DISABLED  # 15
        elif s is S.FAULT_REACTION_ACTIVE:
            self.state = S.FAULT  # 14
        elif s is S.NOT_READY_TO_SWITCH_ON:
            self.state = S.SWITCH_ON_DISABLED  # 1
        elif s is S.QUICK_STOP_ACTIVE and cmd == "enable operation" and self.quick_stop_option >= 5:
            self.state = S.OPERATION_ENABLED  # 16
        elif s is S.QUICK_STOP_ACTIVE and self.quick_stop_option < 5 and cmd != "disable voltage":
            self.state = S.SWITCH_ON_DISABLED  # 12, automatic when stopped
        else:
            self.state = table.get((s, cmd), s)

    @property
    def statusword(self) -> int:
        return {
            S.NOT_READY_TO_SWITCH_ON: 0x00,
            S.SWITCH_ON_DISABLED: 0x40,
            S.READY_TO_SWITCH_ON: 0x21,
            S.SWITCHED_ON: 0x23,
            S.OPERATION_ENABLED: 0x27,
            S.QUICK_STOP_ACTIVE: 0x07,
            S.FAULT_REACTION_ACTIVE: 0x0F,
            S.FAULT: 0x08,
        }[self.state]


START_STATES = [s for s in State402 if s is not S.UNKNOWN]


@given(
    st.sampled_from(START_STATES),
    st.sampled_from(sorted(REQUESTABLE_STATES, key=str)),
    st.sampled_from([2, 6]),
    st.integers(0, 3),
)
def test_walk_reaches_target(start: State402, target: State402, option: int, lag: int) -> None:
    """From any state, one controlword per cycle reaches any requestable target (a quick stop
    target is only reachable from operation enabled; elsewhere the drive stays disabled)."""
    drive = SpecDrive(start, option)
    ax = Axis402()
    ax.request(target)
    pipeline = [drive.statusword] * (lag + 1)  # statusword seen by the master lags the drive
    want = target
    if target is S.QUICK_STOP_ACTIVE:
        if start in (S.OPERATION_ENABLED, S.QUICK_STOP_ACTIVE):
            want = S.QUICK_STOP_ACTIVE if option >= 5 else S.SWITCH_ON_DISABLED
        elif start in (S.FAULT, S.FAULT_REACTION_ACTIVE):
            want = S.FAULT  # a quick stop does not reset a fault
        else:
            want = S.SWITCH_ON_DISABLED
    for _ in range(40 * (lag + 1)):
        ax.update(pipeline.pop(0))
        drive.step(ax.next_controlword())
        pipeline.append(drive.statusword)
    assert drive.state is want


@pytest.mark.parametrize(
    ("dropped_to", "hold"),
    [(0x0040, 0x0002), (0x0007, 0x0002), (0x0021, 0x0002), (0x0008, 0x0002), (0x000F, 0x0002)],
)
def test_drive_initiated_drop_from_operation_latches(dropped_to: int, hold: int) -> None:
    """Heartbeat/SYNC loss reactions, quick stop inputs, faults: the axis must not re-enable by itself."""
    ax = Axis402()
    ax.request(S.OPERATION_ENABLED)
    ax.update(0x0037)
    assert ax.next_controlword() == 0x000F and not ax.latched
    ax.update(dropped_to)
    assert ax.latched
    assert {ax.next_controlword() for _ in range(10)} == {hold}
    ax.request(S.OPERATION_ENABLED)  # acknowledged
    assert not ax.latched
    state = decode_state(dropped_to)
    # back on the way up; from FAULT the reset edge starts with bit 7 low
    want = 0x0000 if state is S.FAULT else controlword_for(state, S.OPERATION_ENABLED)
    assert ax.next_controlword() == want


def test_requested_changes_do_not_latch() -> None:
    ax = Axis402()
    ax.request(S.OPERATION_ENABLED)
    ax.update(0x0037)
    ax.request(S.QUICK_STOP_ACTIVE)
    ax.update(0x0007)
    ax.update(0x0040)  # quick stop option 2: on to switch on disabled
    assert not ax.latched
    ax.request(S.OPERATION_ENABLED)
    assert ax.next_controlword() == 0x0006
