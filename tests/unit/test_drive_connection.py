"""Drives: loss of SYNC and of the master's heartbeat, and the 0x6007 reactions, in simulated time.

SYNC timeout = DriveParameters.sync_timeout_periods (3) x 0x1006; the master's heartbeat is consumed through
0x1016 (node id in bits 16-23, time in ms). Every time below is a whole number of 0.5 ms cycles.
"""

from __future__ import annotations

import struct
from typing import Any

import pytest

from drives import IDEAL_DRIVE, DriveParameters, DriveState, NmtState
from drives.testing import DriveRig, rpdo1

ENABLE = 0x0F
MASTER = 0x7F
# the reactions' tests see exact torques: the ideal drive (with the bench effects: test_drive_effects.py)
IDEAL = DriveParameters(**IDEAL_DRIVE)


def emcy(code: int, register: int) -> bytes:
    return struct.pack("<HB5x", code, register)


def enabled_rig(option: int, *, torque: int = 400, free_run: bool = False) -> DriveRig:
    """A drive in OPERATION ENABLED (CST), SYNC monitored (0x1006 = 500 us), abort connection `option`."""
    rig = DriveRig(inertia_kgm2=0.001, free_run=free_run, params=IDEAL)
    rig.poll()
    for index, sub, value, size in ((0x1006, 0, 500, 4), (0x6007, 0, option, 2), (0x6060, 0, 10, 1),
                                    (0x605A, 0, 2, 2), (0x605E, 0, 2, 2)):
        response = rig.sdo_write(1, index, sub, value, size)
        assert response is not None and response[0] == 0x60, (hex(index), response)
    rig.nmt(0x01)
    for cw in (0x06, 0x07, ENABLE, ENABLE, ENABLE):
        rig.cycle({0x201: rpdo1(cw, torque)})
    assert rig.drives[1].state is DriveState.OPERATION_ENABLED
    assert rig.drives[1].torque_nm == pytest.approx(torque * 0.0005)
    rig.received()
    return rig


# the state each 0x6007 option leaves an enabled drive in, once `without_ramps` (no braking ramp to wait for)
REACTIONS = [(0, DriveState.OPERATION_ENABLED), (1, DriveState.FAULT), (2, DriveState.SWITCH_ON_DISABLED),
             (3, DriveState.QUICK_STOP_ACTIVE)]


def without_ramps(rig: DriveRig) -> Any:
    """Drive 1 of the rig with its fault reaction torque off (straight to FAULT) and its quick stop staying in
    QUICK STOP ACTIVE."""
    d = rig.drives[1]
    d.od.set(0x605E, 0, 0)
    d.od.set(0x605A, 0, 6)
    return d


def emcy_codes(frames: list[tuple[int, bytes]]) -> list[int]:
    return [struct.unpack_from("<H", d)[0] for c, d in frames if c == 0x81]


def silent_cycles(rig: DriveRig, n: int) -> list[tuple[int, bytes]]:
    frames: list[tuple[int, bytes]] = []
    for _ in range(n):
        frames += rig.cycle(sync=False)
    return frames


def test_sync_loss_is_detected_after_three_missing_syncs_exactly():
    rig = enabled_rig(option=0)
    try:
        assert silent_cycles(rig, 2) == []  # SYNCs k+1, k+2 missing: not yet
        frames = silent_cycles(rig, 1)  # the third missing SYNC
        assert frames == [(0x81, emcy(0x8100, 0x11))]  # generic + communication
        d = rig.drives[1]
        assert d.state is DriveState.OPERATION_ENABLED  # option 0: no reaction
        assert d.torque_nm == pytest.approx(0.2)
        assert silent_cycles(rig, 20) == []  # one EMCY per loss
        frames = rig.cycle({0x201: rpdo1(ENABLE, 400)})
        assert (0x81, emcy(0x0000, 0x00)) in frames  # SYNC back: error reset
        assert d.od.get(0x1001, 0) == 0
        assert d.od.get(0x1003, 1) == 0x8100
    finally:
        rig.close()


def test_sync_loss_with_option_1_faults_through_the_fault_reaction():
    rig = enabled_rig(option=1, free_run=True)
    try:
        d = rig.drives[1]
        rig.loads[1].velocity_rad_s = 8.0
        silent_cycles(rig, 3)
        assert d.state is DriveState.FAULT_REACTION_ACTIVE
        assert d.od.get(0x603F, 0) == 0x8100
        assert d.torque_nm < 0.0  # braking with 0x605E = 2
        silent_cycles(rig, 400)  # the plant runs on without SYNC (free run): the brake completes
        assert d.state is DriveState.FAULT
        assert abs(rig.loads[1].velocity_rad_s) <= 0.05
        assert d.torque_nm == 0.0
        assert rig.emulator.counters.free_run_cycles > 0
    finally:
        rig.close()


def test_sync_loss_with_option_2_disables_voltage():
    rig = enabled_rig(option=2)
    try:
        silent_cycles(rig, 3)
        d = rig.drives[1]
        assert d.state is DriveState.SWITCH_ON_DISABLED
        assert [t for t, _ in d.transition_history][-1] == 9
        assert d.torque_nm == 0.0
        rig.cycle({0x201: rpdo1(ENABLE, 400)})
        rig.cycle({0x201: rpdo1(ENABLE, 400)})
        assert d.state is DriveState.SWITCH_ON_DISABLED  # the master must enable again from the start
    finally:
        rig.close()


def test_sync_loss_with_option_3_quick_stops():
    rig = enabled_rig(option=3, free_run=True)
    try:
        d = rig.drives[1]
        rig.loads[1].velocity_rad_s = -6.0
        silent_cycles(rig, 3)
        assert d.state is DriveState.QUICK_STOP_ACTIVE
        assert d.torque_nm > 0.0
        silent_cycles(rig, 400)
        assert d.state is DriveState.SWITCH_ON_DISABLED  # 0x605A = 2: then switch on disabled
        assert [t for t, _ in d.transition_history][-2:] == [11, 12]
    finally:
        rig.close()


def test_without_0x1006_there_is_no_sync_monitoring():
    rig = enabled_rig(option=1)
    try:
        rig.sdo_write(1, 0x1006, 0, 0, 4)
        assert silent_cycles(rig, 100) == []
        assert rig.drives[1].state is DriveState.OPERATION_ENABLED
    finally:
        rig.close()


def test_sync_timeout_follows_0x1006_and_the_named_factor():
    rig = enabled_rig(option=0)
    try:
        rig.sdo_write(1, 0x1006, 0, 2000, 4)  # 2 ms: timeout 6 ms = 12 cycles
        rig.cycle()
        rig.received()
        assert silent_cycles(rig, 11) == []
        assert [c for c, _ in silent_cycles(rig, 1)] == [0x81]
    finally:
        rig.close()


def consume_master_heartbeat(rig: DriveRig, time_ms: int) -> None:
    response = rig.sdo_write(1, 0x1016, 1, (MASTER << 16) | time_ms, 4)
    assert response is not None and response[0] == 0x60


def test_heartbeat_monitoring_starts_with_the_first_heartbeat():
    rig = enabled_rig(option=1)
    try:
        consume_master_heartbeat(rig, 10)
        for _ in range(100):
            rig.cycle({0x201: rpdo1(ENABLE, 400)})
        assert rig.drives[1].state is DriveState.OPERATION_ENABLED  # never heard the master: not monitored
    finally:
        rig.close()


@pytest.mark.parametrize(("option", "state"), REACTIONS)
def test_heartbeat_loss_reaction_per_0x6007(option, state):
    rig = enabled_rig(option=option)
    try:
        d = without_ramps(rig)
        consume_master_heartbeat(rig, 10)
        heartbeat_at = rig.now_s
        rig.send(0x700 + MASTER, b"\x05")
        rig.cycle({0x201: rpdo1(ENABLE, 400)})
        rig.received()
        frames = []
        while rig.now_s < heartbeat_at + 0.0099:  # SYNC and RPDOs continue, the heartbeat stops
            frames += rig.cycle({0x201: rpdo1(ENABLE, 400)})
        assert not [f for f in frames if f[0] == 0x81]
        frames = rig.cycle({0x201: rpdo1(ENABLE, 400)})  # 10 ms after the last heartbeat
        assert (0x81, emcy(0x8130, 0x11)) in frames
        assert d.state is state
        if option == 1:
            assert d.od.get(0x603F, 0) == 0x8130
    finally:
        rig.close()


def test_heartbeat_back_clears_the_error():
    rig = enabled_rig(option=0)
    try:
        consume_master_heartbeat(rig, 5)
        rig.exchange(0x700 + MASTER, b"\x05")
        frames = silent_cycles(rig, 12)  # SYNC lost too after 1.5 ms; heartbeat after 5 ms
        assert emcy_codes(frames) == [0x8100, 0x8130]
        assert rig.drives[1].od.get(0x1001, 0) == 0x11
        frames = rig.exchange(0x700 + MASTER, b"\x05")
        assert (0x81, emcy(0x0000, 0x11)) in frames  # heartbeat error gone, SYNC error still active
        frames = rig.cycle()
        assert (0x81, emcy(0x0000, 0x00)) in frames
    finally:
        rig.close()


def test_heartbeats_of_unmonitored_nodes_are_ignored():
    rig = enabled_rig(option=1)
    try:
        consume_master_heartbeat(rig, 10)
        rig.exchange(0x700 + 0x22, b"\x05")
        assert rig.emulator.counters.ignored == 1
        for _ in range(60):
            rig.cycle({0x201: rpdo1(ENABLE, 400)})
        assert rig.drives[1].state is DriveState.OPERATION_ENABLED
    finally:
        rig.close()


def test_two_consumer_entries_for_one_node_are_refused():
    rig = enabled_rig(option=0)
    try:
        consume_master_heartbeat(rig, 10)
        response = rig.sdo_write(1, 0x1016, 2, (MASTER << 16) | 20, 4)
        assert response == bytes.fromhex("80 16 10 02 43 00 04 06")  # general parameter incompatibility
    finally:
        rig.close()


@pytest.mark.parametrize("node", [0, 128, 255])
def test_a_consumer_entry_without_a_node_is_stored_and_not_used(node: int):
    """CiA 301 0x1016: an entry whose node-ID is 0 or above 127 is not used (it is no error, and not a second
    entry of another node); the master's own entry keeps watching."""
    rig = enabled_rig(option=1)
    try:
        consume_master_heartbeat(rig, 10)
        response = rig.sdo_write(1, 0x1016, 2, (node << 16) | 20, 4)
        assert response == bytes.fromhex("60 16 10 02 00 00 00 00")
        assert rig.drives[1].od.get(0x1016, 2) == (node << 16) | 20
        heartbeat_at = rig.now_s
        rig.send(0x700 + MASTER, b"\x05")
        frames = []
        while rig.now_s < heartbeat_at + 0.0105:  # the master's entry (10 ms) still watches
            frames += rig.cycle({0x201: rpdo1(ENABLE, 0)})
        assert (0x81, emcy(0x8130, 0x11)) in frames  # heartbeat lost: EMCY, then the 0x6007 reaction
        response = rig.sdo_write(1, 0x1016, 2, 0x0100_0000 | (MASTER << 16) | 20, 4)
        assert response == bytes.fromhex("80 16 10 02 30 00 09 06")  # reserved bits 24-31 set: refused
    finally:
        rig.close()


@pytest.mark.parametrize(("command", "nmt"), [(0x02, NmtState.STOPPED), (0x82, NmtState.PRE_OPERATIONAL)])
def test_nmt_stop_or_reset_communication_in_operation_enabled_applies_0x6007(command, nmt):
    rig = enabled_rig(option=2)
    try:
        rig.nmt(command, 1)
        d = rig.drives[1]
        assert d.nmt_state is nmt
        assert d.state is DriveState.SWITCH_ON_DISABLED
        assert d.torque_nm == 0.0
    finally:
        rig.close()


def test_no_reaction_outside_operation_enabled():
    with DriveRig(params=IDEAL) as rig:
        rig.sdo_write(1, 0x1006, 0, 500, 4)
        rig.sdo_write(1, 0x6007, 0, 1, 2)
        rig.nmt(0x01)
        rig.cycle({0x201: rpdo1(0x06, 0)})
        rig.cycle()
        assert rig.drives[1].state is DriveState.READY_TO_SWITCH_ON
        frames = silent_cycles(rig, 4)
        assert (0x81, emcy(0x8100, 0x11)) in frames  # the loss is reported...
        assert rig.drives[1].state is DriveState.READY_TO_SWITCH_ON  # ...but nothing to stop


# -- RPDO deadline monitoring: the event timer of RPDO1 (0x1400 sub-index 5, ms) -------------------------------
def set_rpdo_timer(rig: DriveRig, time_ms: int) -> None:
    response = rig.sdo_write(1, 0x1400, 5, time_ms, 2)
    assert response is not None and response[0] == 0x60, response


def sync_only_cycles(rig: DriveRig, n: int) -> list[tuple[int, bytes]]:
    """SYNC goes on, no RPDO (the master's controller stalled)."""
    frames: list[tuple[int, bytes]] = []
    for _ in range(n):
        frames += rig.cycle()
    return frames


@pytest.mark.parametrize(("option", "state"), REACTIONS)
def test_rpdo_timeout_after_its_event_timer_reacts_per_0x6007(option, state):
    rig = enabled_rig(option=option)
    try:
        d = without_ramps(rig)
        set_rpdo_timer(rig, 5)
        assert emcy_codes(sync_only_cycles(rig, 20)) == []  # not armed: no RPDO since the timer was set
        rig.cycle({0x201: rpdo1(ENABLE, 400)})  # armed by this reception
        assert emcy_codes(sync_only_cycles(rig, 9)) == []  # 4.5 ms without an RPDO
        frames = rig.cycle()  # 5 ms
        assert (0x81, emcy(0x8250, 0x11)) in frames  # generic + communication
        assert d.state is state
        if option == 1:
            assert d.od.get(0x603F, 0) == 0x8250
        assert emcy_codes(sync_only_cycles(rig, 30)) == []  # signalled once
    finally:
        rig.close()


def test_rpdos_within_the_event_timer_never_time_out():
    rig = enabled_rig(option=1)
    try:
        set_rpdo_timer(rig, 1)  # two periods
        frames = []
        for k in range(200):
            frames += rig.cycle({0x201: rpdo1(ENABLE, 400)} if k % 2 == 0 else None)  # every other cycle: 1 ms gaps
        # a gap of the timer itself is a timeout (as the heartbeat consumer's): every other cycle is too rare
        assert emcy_codes(frames)[:1] == [0x8250]
    finally:
        rig.close()
    rig = enabled_rig(option=1)
    try:
        set_rpdo_timer(rig, 1)
        frames = []
        for _ in range(200):
            frames += rig.cycle({0x201: rpdo1(ENABLE, 400)})
        assert emcy_codes(frames) == []
        assert rig.drives[1].state is DriveState.OPERATION_ENABLED
    finally:
        rig.close()


def test_rpdo_back_clears_the_timeout_and_monitoring_goes_on():
    rig = enabled_rig(option=0)
    try:
        set_rpdo_timer(rig, 2)
        rig.cycle({0x201: rpdo1(ENABLE, 400)})
        assert emcy_codes(sync_only_cycles(rig, 4)) == [0x8250]
        d = rig.drives[1]
        assert d.od.get(0x1001, 0) == 0x11
        frames = rig.cycle({0x201: rpdo1(ENABLE, 400)})
        assert (0x81, emcy(0x0000, 0x00)) in frames  # RPDO back: error reset
        assert d.od.get(0x1001, 0) == 0
        assert d.od.get(0x1003, 1) == 0x8250
        assert emcy_codes(sync_only_cycles(rig, 3)) == []
        assert emcy_codes(sync_only_cycles(rig, 1)) == [0x8250]  # 2 ms after the last one: again
    finally:
        rig.close()


def test_rpdo_timer_zero_switches_monitoring_off_and_clears_its_error():
    rig = enabled_rig(option=0)
    try:
        set_rpdo_timer(rig, 2)
        rig.cycle({0x201: rpdo1(ENABLE, 400)})
        assert emcy_codes(sync_only_cycles(rig, 4)) == [0x8250]
        set_rpdo_timer(rig, 0)
        assert rig.drives[1].od.get(0x1001, 0) == 0
        rig.cycle({0x201: rpdo1(ENABLE, 400)})
        assert emcy_codes(sync_only_cycles(rig, 40)) == []
    finally:
        rig.close()


def test_an_nmt_state_change_disarms_rpdo_monitoring_until_the_next_reception():
    rig = enabled_rig(option=0)
    try:
        set_rpdo_timer(rig, 2)
        rig.cycle({0x201: rpdo1(ENABLE, 400)})
        rig.nmt(0x80, 1)  # pre-operational: no PDO
        rig.nmt(0x01, 1)
        assert emcy_codes(sync_only_cycles(rig, 20)) == []
        rig.cycle({0x201: rpdo1(ENABLE, 400)})
        assert emcy_codes(sync_only_cycles(rig, 4)) == [0x8250]
    finally:
        rig.close()
