"""Drives: CiA-301 / CiA-402 conformance of the emulated drive, checked as an external tester would, with a
third-party master: the `canopen` package's NMT master, SDO client, PDO configuration, EMCY consumer, EDS import
and CiA-402 statusword decoding, plus raw frames for the protocol errors canopen never makes.

The drive runs in a background thread (tests/integration/canopen_support.py); every wait is bounded and no
assertion is on wall-clock durations (the heartbeat period is measured by tests/bench/bench_canopen_peer.py).
"""

from __future__ import annotations

import functools
import struct
import time
from collections.abc import Iterator
from pathlib import Path

import can
import canopen
import canopen.objectdictionary as cod
import pytest
from canopen.profiles.p402 import State402

from drives import DEFAULT_EDS_PATH
from tests.integration.canopen_support import (
    NODE,
    SYNC_PERIOD_S,
    Peer,
    abort_code,
    open_peer,
    patient,
    reset_and_wait_for_bootup,
    sdo_abort_of,
    wait_until,
)

pytestmark = pytest.mark.timeout(60)

HEARTBEAT = 0x700 + NODE
EMCY = 0x080 + NODE
U8, U16, I16, U32 = (struct.Struct(f).pack for f in ("<B", "<H", "<h", "<I"))


@pytest.fixture
def peer() -> Iterator[Peer]:
    with open_peer() as p:
        yield p


@pytest.fixture
def node(peer: Peer) -> canopen.RemoteNode:
    node = patient(canopen.RemoteNode(NODE, str(DEFAULT_EDS_PATH)))
    peer.network.add_node(node)
    reset_and_wait_for_bootup(node)
    return node


def state_402(statusword: int) -> str | None:
    """The CiA-402 state of a statusword, decoded by canopen's own table."""
    for name, (mask, value) in State402.SW_MASK.items():
        if statusword & mask == value:
            return name
    return None


def heartbeat_state(peer: Peer, expected: int, timeout_s: float = 2.0) -> bool:
    """Whether a heartbeat with the NMT state byte `expected` comes within `timeout_s`."""
    end = time.monotonic() + timeout_s
    while (left := end - time.monotonic()) > 0:
        data = peer.recv_raw(HEARTBEAT, left)
        if data == bytes((expected,)):
            return True
    return False


# ======================================================================================================
# NMT
# ======================================================================================================
def test_nmt_commands_boot_up_and_the_heartbeat_state_byte(peer, node):
    node.sdo[0x1017].raw = 10  # heartbeat producer, ms
    for command, state_byte, drive_state in (("OPERATIONAL", 0x05, "OPERATIONAL"), ("STOPPED", 0x04, "STOPPED"),
                                             ("PRE-OPERATIONAL", 0x7F, "PRE_OPERATIONAL"),
                                             ("OPERATIONAL", 0x05, "OPERATIONAL"), ("STOPPED", 0x04, "STOPPED")):
        peer.flush_raw()
        node.nmt.state = command
        assert heartbeat_state(peer, state_byte), command
        assert peer.drive.nmt_state.name == drive_state
    node.sdo.RESPONSE_TIMEOUT = 0.3
    with pytest.raises(canopen.SdoCommunicationError):
        node.sdo[0x1000].raw  # no SDO in STOPPED  # noqa: B018
    node.sdo.RESPONSE_TIMEOUT = 2.0
    node.nmt.state = "PRE-OPERATIONAL"
    assert heartbeat_state(peer, 0x7F)
    node.sdo[0x6072].raw = 1000
    node.sdo[0x1017].raw = 10
    reset_and_wait_for_bootup(node, 0x82)  # reset communication: the communication area only
    assert peer.drive.nmt_state.name == "PRE_OPERATIONAL"
    assert node.sdo[0x1017].raw == 0 and node.sdo[0x6072].raw == 1000
    node.nmt.state = "STOPPED"
    assert wait_until(lambda: peer.drive.nmt_state.name == "STOPPED")
    reset_and_wait_for_bootup(node, 0x81)  # reset node, from STOPPED: every object
    assert node.sdo[0x6072].raw == 3000


def test_node_guarding_is_not_offered_and_a_remote_frame_gets_no_answer(peer, node):
    """The EDS has no guard time 0x100C / life time factor 0x100D: the drive does not claim node guarding."""
    assert sdo_abort_of(lambda: node.sdo.upload(0x100C, 0)) == 0x0602_0000
    assert sdo_abort_of(lambda: node.sdo.upload(0x100D, 0)) == 0x0602_0000
    peer.flush_raw()
    peer.raw.send(can.Message(arbitration_id=HEARTBEAT, is_remote_frame=True, dlc=1, is_extended_id=False))
    assert peer.recv_raw(HEARTBEAT, 0.3) is None
    assert node.sdo[0x1000].raw == 0x00020192


# ======================================================================================================
# SDO
# ======================================================================================================
ABORTS = [
    ("object does not exist", "up", 0x2000, 0, b"", 0x0602_0000),
    ("sub-index of a record does not exist", "up", 0x1018, 9, b"", 0x0609_0011),
    ("sub-index of a variable does not exist", "up", 0x1000, 1, b"", 0x0609_0011),
    ("write to a read-only object", "down", 0x1000, 0, U32(0), 0x0601_0002),
    ("write to a const string (segmented)", "down", 0x1008, 0, b"renamed drive", 0x0601_0002),
    ("length too high, expedited", "down", 0x6072, 0, b"\x01\x02\x03", 0x0607_0012),
    ("length too low, expedited", "down", 0x6072, 0, b"\x01", 0x0607_0013),
    ("length too high, segmented", "seg", 0x1006, 0, b"\x01\x02\x03\x04\x05", 0x0607_0012),
    ("length too low, segmented", "seg", 0x1006, 0, b"\x01\x02\x03", 0x0607_0013),
    ("value too high (0x605A above 8)", "down", 0x605A, 0, I16(9), 0x0609_0031),
    ("value too low (0x605A below 0)", "down", 0x605A, 0, I16(-1), 0x0609_0032),
    ("value too low (0x6076 = 0)", "down", 0x6076, 0, U32(0), 0x0609_0032),
    ("invalid value: a mode 0x6502 does not list", "down", 0x6060, 0, b"\x01", 0x0609_0030),
    ("invalid value: error history count 1", "down", 0x1003, 0, U8(1), 0x0609_0030),
    ("invalid value: error history count 9", "down", 0x1003, 0, U8(9), 0x0609_0030),
    ("invalid value: SYNC COB-ID with the generate bit", "down", 0x1005, 0, U32(0x4000_0080), 0x0609_0030),
    ("invalid value: SYNC COB-ID with bits 11-28", "down", 0x1005, 0, U32(0x0000_0880), 0x0609_0030),
]


@pytest.mark.parametrize(("what", "kind", "index", "sub", "data", "code"), ABORTS, ids=[a[0] for a in ABORTS])
def test_sdo_abort_codes_as_canopen_receives_them(node, what, kind, index, sub, data, code):
    if kind == "up":
        got = sdo_abort_of(lambda: node.sdo.upload(index, sub))
    else:
        got = sdo_abort_of(lambda: node.sdo.download(index, sub, data, force_segment=kind == "seg"))
    assert got == code, f"{what}: 0x{got or 0:08X}"
    assert node.sdo[0x1000].raw == 0x00020192  # the server goes on


def test_read_of_a_write_only_object_aborts(tmp_path: Path):
    """The drive takes the access types from the EDS: with 0x6071 declared write-only, an upload aborts."""
    eds = tmp_path / "elmo-wo.eds"
    text = DEFAULT_EDS_PATH.read_text()
    section = text.index("[6071]")
    end = text.index("\n[", section + 1)
    eds.write_text(text[:section] + text[section:end].replace("AccessType=rww", "AccessType=wo") + text[end:])
    with open_peer(eds_path=eds) as peer:
        node = patient(canopen.RemoteNode(NODE, str(eds)))
        peer.network.add_node(node)
        assert sdo_abort_of(lambda: node.sdo.upload(0x6071, 0)) == 0x0601_0001
        node.sdo.download(0x6071, 0, I16(5))
        assert peer.drive.target_torque == 5


def test_sdo_protocol_errors_from_raw_frames():
    with open_peer(sdo_timeout_s=0.2) as peer:
        # upload: initiate a segmented transfer, then a segment with the wrong toggle bit
        assert peer.sdo_raw(bytes.fromhex("40 08 10 00 00 00 00 00"))[0] == 0x41
        assert abort_code(peer.sdo_raw(bytes.fromhex("70 00 00 00 00 00 00 00"))) == 0x0503_0000
        # download: initiate (4 bytes indicated), then the last segment with toggle 1 instead of 0
        assert peer.sdo_raw(bytes.fromhex("21 06 10 00 04 00 00 00"))[0] == 0x60
        assert abort_code(peer.sdo_raw(bytes.fromhex("17 01 02 03 04 00 00 00"))) == 0x0503_0000
        # command specifier 7, and a segment outside any transfer
        assert abort_code(peer.sdo_raw(bytes.fromhex("E0 00 10 00 00 00 00 00"))) == 0x0504_0001
        assert abort_code(peer.sdo_raw(bytes.fromhex("60 00 00 00 00 00 00 00"))) == 0x0504_0001
        # an expedited download without size indicated takes the object's own size
        assert peer.sdo_raw(bytes.fromhex("22 72 60 00 10 00 99 99")) == bytes.fromhex("60 72 60 00 00 00 00 00")
        assert peer.locked(lambda: peer.drive.od.get(0x6072, 0)) == 16
        # the server times out a silent client: abort 0x05040000 naming the object
        assert peer.sdo_raw(bytes.fromhex("21 06 10 00 04 00 00 00"))[0] == 0x60
        timeout = peer.recv_raw(0x580 + NODE, 5.0)
        assert abort_code(timeout) == 0x0504_0000 and timeout is not None and timeout[1:4] == b"\x06\x10\x00"
        # and a segmented download completes: 4 bytes in one segment
        assert peer.sdo_raw(bytes.fromhex("21 06 10 00 04 00 00 00"))[0] == 0x60
        assert peer.sdo_raw(bytes.fromhex("07 E8 03 00 00 00 00 00")) == bytes.fromhex("20 00 00 00 00 00 00 00")
        assert peer.locked(lambda: peer.drive.od.get(0x1006, 0)) == 1000


# ======================================================================================================
# PDO configuration (CiA-301 objects 1400h-1A03h) and transmission types
# ======================================================================================================
def test_pdo_configuration_rules(peer, node):
    d = node.sdo.download
    abort = sdo_abort_of
    # a valid PDO: its mapping and its CAN-ID cannot change, its SYNC start value and inhibit time neither
    assert abort(lambda: d(0x1A00, 0, U8(0))) == 0x0800_0022
    assert abort(lambda: d(0x1A00, 1, U32(0x6041_0010))) == 0x0800_0022
    assert abort(lambda: d(0x1800, 1, U32(0x4000_0195))) == 0x0609_0030
    assert abort(lambda: d(0x1800, 3, U16(10))) == 0x0609_0030
    assert abort(lambda: d(0x1800, 6, U8(2))) == 0x0609_0030
    # destroy it (bit 31), then the mapping: count 0 first, entries, count
    d(0x1800, 1, U32(0xC000_0185))
    assert abort(lambda: d(0x1A00, 1, U32(0x6041_0010))) == 0x0800_0022  # sub-index 0 is not 0 yet
    d(0x1A00, 0, U8(0))
    assert abort(lambda: d(0x1A00, 1, U32(0x1000_0020))) == 0x0604_0041  # not PDO-mappable
    assert abort(lambda: d(0x1A00, 1, U32(0x2000_0020))) == 0x0604_0041  # does not exist
    assert abort(lambda: d(0x1A00, 1, U32(0x6041_0008))) == 0x0604_0041  # not its length
    for sub, value in ((1, 0x6064_0020), (2, 0x606C_0020), (3, 0x6041_0010)):
        d(0x1A00, sub, U32(value))
    assert abort(lambda: d(0x1A00, 0, U8(3))) == 0x0604_0042  # 80 bits in a classic CAN frame
    assert abort(lambda: d(0x1A00, 0, U8(9))) == 0x0609_0031  # the EDS has 8 entries
    # transmission types: 0..240 synchronous, 254/255 event-driven; 241..251 reserved, 252/253 need RTR
    for ttype, code in ((241, 0x0609_0030), (251, 0x0609_0030), (252, 0x0609_0030), (253, 0x0609_0030),
                        (0, None), (240, None), (254, None), (255, None), (1, None)):
        assert abort(d, 0x1800, 2, U8(ttype)) == code, ttype
    # SYNC start value: 0..240 while destroyed
    assert abort(lambda: d(0x1800, 6, U8(241))) == 0x0609_0030
    d(0x1800, 6, U8(240))
    d(0x1800, 6, U8(0))
    d(0x1800, 3, U16(10))  # inhibit time, while destroyed
    # create it on a restricted CAN-ID, or with bits 11-28 set (11-bit ids: they are 0): refused; on its own: done
    assert abort(lambda: d(0x1800, 1, U32(0x4000_0581))) == 0x0609_0030
    assert abort(lambda: d(0x1800, 1, U32(0x4001_0185))) == 0x0609_0030
    assert abort(lambda: d(0x1400, 1, U32(0x8000_0A05))) == 0x0609_0030
    d(0x1A00, 0, U8(2))
    d(0x1800, 1, U32(0x4000_0185))
    assert peer.locked(lambda: [peer.drive.od.get(0x1A00, s) for s in range(3)]) == [2, 0x6064_0020, 0x606C_0020]
    # RPDOs: no read-only object, dummy entries by the EDS [DummyUsage] (BOOLEAN 0x0001 is not usable)
    d(0x1401, 1, U32(0x8000_0305))
    d(0x1601, 0, U8(0))
    assert abort(lambda: d(0x1601, 1, U32(0x6041_0010))) == 0x0604_0041
    assert abort(lambda: d(0x1601, 1, U32(0x0001_0001))) == 0x0604_0041
    d(0x1601, 1, U32(0x6060_0008))
    d(0x1601, 2, U32(0x0005_0008))  # one dummy byte
    d(0x1601, 0, U8(2))
    d(0x1401, 2, U8(255))  # event-driven: applied at once
    d(0x1401, 1, U32(0x0000_0305))
    node.nmt.state = "OPERATIONAL"
    assert wait_until(lambda: peer.drive.nmt_state.name == "OPERATIONAL")
    peer.send_raw(0x305, bytes((10, 0xAA)))
    assert wait_until(lambda: peer.drive.mode_display == 10)
    assert node.sdo[0x6061].raw == 10


def test_pdo_transmission_types_with_canopens_pdo_api(peer, node):
    node.tpdo.read()
    node.rpdo.read()
    tpdo = node.tpdo[1]
    tpdo.clear()
    for index in (0x6041, 0x6077, 0x6061):
        tpdo.add_variable(index)
    tpdo.trans_type = 3  # every third SYNC
    tpdo.enabled = True
    tpdo.save()
    node.tpdo[2].enabled = False
    node.tpdo[2].save()
    assert peer.locked(lambda: [peer.drive.od.get(0x1A00, s) for s in range(4)]) == [
        3, 0x6041_0010, 0x6077_0010, 0x6061_0008]
    assert peer.locked(lambda: peer.drive.od.get(0x1800, 2)) == 3
    def synced(count: int) -> bool:
        return bool(peer.drive.counters.sync_rx >= count)

    frames: list[bytes] = []
    peer.network.subscribe(0x185, lambda can_id, data, ts: frames.append(bytes(data)))
    node.nmt.state = "OPERATIONAL"
    assert wait_until(lambda: peer.drive.nmt_state.name == "OPERATIONAL")
    for k in range(1, 13):
        peer.network.sync.transmit()
        assert wait_until(functools.partial(synced, k))
    assert wait_until(lambda: len(frames) == 4)  # SYNCs 3, 6, 9, 12
    assert peer.drive.counters.tpdo_tx == 4
    assert {struct.unpack("<Hhb", f) for f in frames} == {(0x0240, 0, 0)}  # (5 bytes: the mapping's length)
    # event-driven (254) with an event timer: sent without any SYNC, again and again
    node.nmt.state = "PRE-OPERATIONAL"
    tpdo.trans_type = 254
    tpdo.event_timer = 20
    tpdo.save()
    assert peer.locked(lambda: (peer.drive.od.get(0x1800, 2), peer.drive.od.get(0x1800, 5))) == (254, 20)
    node.nmt.state = "OPERATIONAL"
    sent = peer.drive.counters.tpdo_tx
    assert tpdo.wait_for_reception(2.0) is not None
    assert tpdo.wait_for_reception(2.0) is not None
    assert peer.drive.counters.tpdo_tx >= sent + 2 and peer.drive.counters.sync_rx == 12
    assert tpdo["Statusword"].raw == 0x0240


# ======================================================================================================
# EMCY, error register 0x1001, pre-defined error field 0x1003, COB-ID EMCY 0x1014
# ======================================================================================================
def test_emcy_layout_error_register_and_history(peer, node):
    received: list[tuple[int, int, bytes]] = []
    node.emcy.add_callback(lambda err: received.append((err.code, err.register, bytes(err.data))))
    raw: list[bytes] = []
    peer.network.subscribe(EMCY, lambda can_id, data, ts: raw.append(bytes(data)))
    peer.locked(lambda: peer.drive.inject_fault(0x2310))  # a current error
    assert wait_until(lambda: len(received) == 1)
    assert raw == [bytes.fromhex("10 23 03 00 00 00 00 00")]  # code LE, register, 5 manufacturer bytes
    assert received == [(0x2310, 0x03, bytes(5))]  # generic + current bits
    assert node.sdo[0x1001].raw == 0x03
    assert [node.sdo[0x1003][s].raw for s in range(3)] == [1, 0x2310, 0]
    assert node.sdo[0x603F].raw == 0x2310
    peer.locked(lambda: peer.drive.inject_fault(0x4310))  # while in fault: a second entry, newest first
    assert wait_until(lambda: len(received) == 2)
    assert received[1] == (0x4310, 0x0B, bytes(5))  # + temperature
    assert [node.sdo[0x1003][s].raw for s in range(3)] == [2, 0x4310, 0x2310]
    assert wait_until(lambda: state_402(node.sdo[0x6041].raw) == "FAULT")
    node.sdo[0x6040].raw = 0x0080  # fault reset: the errors are gone, EMCY 0x0000
    assert wait_until(lambda: len(received) == 3)
    assert received[2] == (0x0000, 0x00, bytes(5)) and node.sdo[0x1001].raw == 0
    assert node.sdo[0x1003][0].raw == 2  # the history stays until cleared
    node.sdo[0x1003][0].raw = 0
    assert [node.sdo[0x1003][s].raw for s in range(3)] == [0, 0, 0]


def test_emcy_cob_id_changes_only_while_the_emcy_is_off(peer, node):
    d = node.sdo.download
    assert sdo_abort_of(lambda: d(0x1014, 0, U32(0xA5))) == 0x0609_0030  # valid: the CAN-ID is fixed
    assert sdo_abort_of(lambda: d(0x1014, 0, U32(0x4000_0085))) == 0x0609_0030  # bit 30 is reserved
    d(0x1014, 0, U32(0x8000_0085))  # off
    assert sdo_abort_of(lambda: d(0x1014, 0, U32(0x581))) == 0x0609_0030  # a restricted CAN-ID
    d(0x1014, 0, U32(0x8000_00A5))
    d(0x1014, 0, U32(0x0000_00A5))  # on, moved
    assert node.sdo[0x1014].raw == 0xA5
    peer.flush_raw()
    peer.locked(lambda: peer.drive.inject_fault(0x5000))
    assert peer.recv_raw(0xA5) == bytes.fromhex("00 50 01 00 00 00 00 00")
    d(0x1014, 0, U32(0x8000_00A5))  # off: no EMCY
    peer.flush_raw()
    peer.locked(lambda: peer.drive.inject_fault(0x5001))
    assert peer.recv_raw(0xA5, 0.3) is None
    assert node.sdo[0x1003][1].raw == 0x5001  # still recorded


# ======================================================================================================
# CiA-402
# ======================================================================================================
def test_every_controlword_transition_of_the_402_state_machine(peer, node):
    """Transitions 2-16 commanded by SDO writes of 0x6040, each state read back from 0x6041 and decoded with
    canopen's CiA-402 table; the transition numbers the drive took are checked too."""

    def command(controlword: int, expected: str) -> None:
        node.sdo[0x6040].raw = controlword
        word = node.sdo[0x6041].raw
        assert state_402(word) == expected, f"controlword 0x{controlword:04X}: statusword 0x{word:04X}"
        assert word & 0x0200  # remote

    def transitions_since(mark: int) -> list[int]:
        return peer.locked(lambda: [n for n, _ in list(peer.drive.transition_history)[mark:]])

    def mark() -> int:
        return peer.locked(lambda: len(peer.drive.transition_history))

    assert state_402(node.sdo[0x6041].raw) == "SWITCH ON DISABLED"
    m = mark()
    for cw, state in ((0x06, "READY TO SWITCH ON"), (0x07, "SWITCHED ON"), (0x0F, "OPERATION ENABLED"),
                      (0x07, "SWITCHED ON"), (0x06, "READY TO SWITCH ON"), (0x0F, "OPERATION ENABLED"),
                      (0x06, "READY TO SWITCH ON"), (0x00, "SWITCH ON DISABLED"), (0x06, "READY TO SWITCH ON"),
                      (0x02, "SWITCH ON DISABLED"), (0x06, "READY TO SWITCH ON"), (0x07, "SWITCHED ON"),
                      (0x00, "SWITCH ON DISABLED"), (0x06, "READY TO SWITCH ON"), (0x07, "SWITCHED ON"),
                      (0x02, "SWITCH ON DISABLED"), (0x06, "READY TO SWITCH ON"), (0x0F, "OPERATION ENABLED"),
                      (0x00, "SWITCH ON DISABLED"),
                      (0x07, "SWITCH ON DISABLED"), (0x0F, "SWITCH ON DISABLED")):  # (no transition: ignored)
        command(cw, state)
    assert transitions_since(m) == [2, 3, 4, 5, 6, 3, 4, 8, 7, 2, 7, 2, 3, 10, 2, 3, 10, 2, 3, 4, 9]
    # quick stop option 6: stay in QUICK STOP ACTIVE (bit 5 low), then 16 back or 12 out
    node.sdo[0x605A].raw = 6
    command(0x06, "READY TO SWITCH ON")
    command(0x0F, "OPERATION ENABLED")
    m = mark()
    command(0x0B, "QUICK STOP ACTIVE")
    assert not node.sdo[0x6041].raw & 0x0020
    time.sleep(0.05)
    assert state_402(node.sdo[0x6041].raw) == "QUICK STOP ACTIVE"
    command(0x0F, "OPERATION ENABLED")
    command(0x02, "QUICK STOP ACTIVE")
    command(0x00, "SWITCH ON DISABLED")
    assert transitions_since(m) == [11, 16, 11, 12]
    # quick stop option 2: ramp, then SWITCH ON DISABLED by itself (12); option 0: at once
    for option in (2, 0):
        node.sdo[0x605A].raw = option
        command(0x06, "READY TO SWITCH ON")
        command(0x0F, "OPERATION ENABLED")
        m = mark()
        node.sdo[0x6040].raw = 0x0B
        assert wait_until(lambda: state_402(node.sdo[0x6041].raw) == "SWITCH ON DISABLED")
        assert transitions_since(m) == [11, 12]
    # fault (13, 14) and fault reset on the rising edge of bit 7 only (15)
    command(0x06, "READY TO SWITCH ON")
    command(0x8F, "OPERATION ENABLED")  # bit 7 outside FAULT: no command of its own
    m = mark()
    peer.locked(lambda: peer.drive.inject_fault(0x2310))
    assert wait_until(lambda: state_402(node.sdo[0x6041].raw) == "FAULT")
    command(0x8F, "FAULT")  # bit 7 was already high: no edge
    command(0x0F, "FAULT")
    command(0x8F, "SWITCH ON DISABLED")  # the edge
    assert transitions_since(m) == [13, 14, 15]
    command(0x8F, "SWITCH ON DISABLED")  # (a fault reset again: nothing; bits 0-3 of 0x8F are no command here)


def test_statusword_bits_modes_and_the_torque_objects(peer, node):
    assert node.sdo[0x6502].raw & (1 << 9)  # cyclic synchronous torque supported
    node.sdo[0x6060].raw = 10
    assert node.sdo[0x6061].raw == 10
    word = node.sdo[0x6041].raw
    assert word & 0x0040 and not word & 0x000F  # switch on disabled
    for cw in (0x06, 0x07, 0x0F):
        node.sdo[0x6040].raw = cw
    word = node.sdo[0x6041].raw
    # ready to switch on, switched on, operation enabled, voltage enabled, quick stop (high: not active),
    # remote, target reached (the target is applied unclipped), bit 12 (the drive follows the target)
    assert word == 0x1637 and state_402(word) == "OPERATION ENABLED"
    node.sdo[0x6071].raw = 200  # per mille of 0x6076 = 500 mN.m
    assert node.sdo[0x6077].raw == 200 and peer.drive.torque_nm == pytest.approx(0.1)
    node.sdo[0x6072].raw = 100  # max torque below the target: clipped, internal limit active (bit 11)
    word = node.sdo[0x6041].raw
    assert word & 0x0800 and not word & 0x0400 and node.sdo[0x6077].raw == 100
    # a SYNC carrying a counter byte (0x1019 is not in the EDS): not processed, EMCY 0x8240, warning (bit 7)
    emcys: list[int] = []
    node.emcy.add_callback(lambda err: emcys.append(err.code))
    peer.send_raw(0x080, b"\x01")
    assert wait_until(lambda: 0x8240 in emcys)
    assert node.sdo[0x6041].raw & 0x0080 and state_402(node.sdo[0x6041].raw) == "OPERATION ENABLED"
    peer.send_raw(0x080, b"")
    assert wait_until(lambda: 0x0000 in emcys)
    assert not node.sdo[0x6041].raw & 0x0080
    # the load turns under the torque (one plant step per SYNC): position and velocity actual follow
    node.nmt.state = "OPERATIONAL"
    peer.network.sync.start(SYNC_PERIOD_S)
    assert wait_until(lambda: node.sdo[0x6064].raw > 0 and node.sdo[0x606C].raw > 0)
    # halt (bit 8): the target is no longer followed (bit 12 low), braking to standstill (bit 10)
    node.sdo[0x6040].raw = 0x010F
    assert not node.sdo[0x6041].raw & 0x1000
    assert wait_until(lambda: node.sdo[0x6041].raw & 0x0400, timeout_s=5.0)
    peer.network.sync.stop()


# ======================================================================================================
# the EDS, as canopen imports it, against what the drive does
# ======================================================================================================
def _variables(od: canopen.ObjectDictionary) -> list[cod.ODVariable]:
    out: list[cod.ODVariable] = []
    for obj in od.values():
        if obj.index < 0x1000:
            continue  # data type definitions (dummy usage)
        out.extend([obj] if isinstance(obj, cod.ODVariable) else obj.subindices.values())
    return out


def test_every_eds_object_has_the_type_access_default_and_mapping_the_drive_implements(peer):
    od = canopen.import_od(str(DEFAULT_EDS_PATH), node_id=NODE)
    node = patient(canopen.RemoteNode(NODE, od))
    peer.network.add_node(node)
    reset_and_wait_for_bootup(node, 0x81)  # every object at its power-on value
    process_values = {0x6041, 0x6064, 0x606C, 0x6077}
    # objects whose write, even of their own value, depends on a state: a mapping or TPDO inhibit time while
    # the PDO exists (checked in test_pdo_configuration_rules)
    state_dependent = {(i, s) for i in (0x1600, 0x1601, 0x1A00, 0x1A01) for s in range(9)} | {
        (0x1800, 3), (0x1801, 3), (0x1800, 6), (0x1801, 6)}
    problems: list[str] = []
    variables = _variables(od)
    for v in variables:
        name = f"0x{v.index:04X}:{v.subindex:02X} {v.name}"
        data = node.sdo.upload(v.index, v.subindex)
        if v.data_type in cod.NUMBER_TYPES and 8 * len(data) != len(v):
            problems.append(f"{name}: {len(data)} bytes, the EDS type has {len(v)} bits")
        if v.index not in process_values and v.decode_raw(data) != v.default:
            problems.append(f"{name}: reads {v.decode_raw(data)!r}, EDS default {v.default!r}")
        code = sdo_abort_of(node.sdo.download, v.index, v.subindex, data)
        if v.writable and code is not None and (v.index, v.subindex) not in state_dependent:
            problems.append(f"{name}: {v.access_type}, writing its own value aborted 0x{code:08X}")
        if not v.writable and code != 0x0601_0002:
            problems.append(f"{name}: {v.access_type}, a write gave {code if code is None else hex(code)}")
    for obj in od.values():  # records and arrays: sub-index 0 is the highest sub-index (but for the error
        # history and the PDO mappings, where it counts the entries in use)
        counts = obj.index == 0x1003 or 0x1600 <= obj.index <= 0x17FF or 0x1A00 <= obj.index <= 0x1BFF
        record = isinstance(obj, (cod.ODRecord, cod.ODArray)) and obj.index >= 0x1000 and not counts
        if record and node.sdo[obj.index][0].raw != max(obj.subindices):
            problems.append(f"0x{obj.index:04X}: sub-index 0 is not its highest sub-index")
    # PDO mapping: every object with PDOMapping=1 maps into a TPDO when readable and into an RPDO when writable,
    # no other object maps
    node.sdo.download(0x1801, 1, U32(0xC000_0285))
    node.sdo.download(0x1401, 1, U32(0x8000_0305))
    for v in variables:
        if v.data_type not in cod.NUMBER_TYPES:
            continue
        for mapping, receive in ((0x1A01, False), (0x1601, True)):
            node.sdo.download(mapping, 0, U8(0))
            entry = v.index << 16 | v.subindex << 8 | len(v)
            code = sdo_abort_of(node.sdo.download, mapping, 1, U32(entry))
            expected = bool(v.pdo_mappable) and ("w" in v.access_type if receive else v.readable)
            if (code is None) != expected:
                problems.append(f"0x{v.index:04X}:{v.subindex:02X} into {'an RPDO' if receive else 'a TPDO'}: "
                                f"PDOMapping={int(v.pdo_mappable)}, {v.access_type}, got {code}")
    assert problems == []
    assert len(variables) > 100  # (the whole dictionary was walked)
