"""Drives: interoperability with a third-party master, the `canopen` package (SDO client and CiA-402 profile).

The drive runs in a background thread (tests/integration/canopen_support.py); every wait is bounded, no
assertion is on wall-clock durations. The CiA-301 / CiA-402 conformance checks are in test_canopen_conformance.
"""

from __future__ import annotations

from collections.abc import Iterator

import canopen
import pytest
from canopen.profiles.p402 import BaseNode402

from drives import DEFAULT_EDS_PATH, DriveState
from tests.integration.canopen_support import (
    NODE,
    SYNC_PERIOD_S,
    Peer,
    open_peer,
    patient,
    reset_and_wait_for_bootup,
    wait_until,
)

pytestmark = pytest.mark.timeout(60)


@pytest.fixture
def peer() -> Iterator[Peer]:
    with open_peer() as p:
        yield p


def test_canopen_sdo_client_reads_and_writes_objects(peer):
    node = patient(canopen.RemoteNode(NODE, str(DEFAULT_EDS_PATH)))
    peer.network.add_node(node)
    reset_and_wait_for_bootup(node)
    assert node.sdo[0x1000].raw == 0x00020192
    assert node.sdo[0x1018][1].raw == 0x9A
    assert node.sdo[0x1008].raw == "Elmo CST servo drive (hilgate emulation)"  # segmented upload
    node.sdo[0x1017].raw = 100
    assert node.sdo[0x1017].raw == 100
    node.sdo[0x6060].raw = 10
    assert node.sdo[0x6061].raw == 10
    node.sdo.download(0x1016, 1, (0x7F << 16 | 250).to_bytes(4, "little"), force_segment=True)
    assert node.sdo[0x1016][1].raw == 0x007F00FA
    node.sdo[0x6072].raw = 1234
    assert peer.drive.od.get(0x6072, 0) == 1234
    with pytest.raises(canopen.SdoAbortedError) as aborted:
        node.sdo[0x6041].raw = 5
    assert aborted.value.code == 0x06010002
    with pytest.raises(canopen.SdoAbortedError) as aborted:
        node.sdo.upload(0x2000, 0)
    assert aborted.value.code == 0x06020000
    with pytest.raises(canopen.SdoAbortedError) as aborted:
        node.sdo[0x605A].raw = 9
    assert aborted.value.code == 0x06090031
    with pytest.raises(canopen.SdoAbortedError) as aborted:
        node.sdo.open(0x1008, 0, "rb", block_transfer=True).close()
    assert aborted.value.code == 0x05040001  # block transfer is not supported
    assert node.sdo[0x1000].raw == 0x00020192  # and the server is fine afterwards


def test_canopen_pdo_configuration_and_the_402_profile_reach_operation_enabled(peer):
    node = patient(BaseNode402(NODE, str(DEFAULT_EDS_PATH)))
    peer.network.add_node(node)
    reset_and_wait_for_bootup(node)
    # canopen's p402 sends a controlword at once only through an asynchronous RPDO
    node.rpdo.read()
    node.rpdo[1].trans_type = 255
    node.rpdo[1].save()
    node.tpdo.read()
    node.tpdo[1].add_variable(0x6061)  # modes of operation display: 2+4+1 bytes
    node.tpdo[1].save()
    assert peer.drive.od.get(0x1A00, 0) == 3
    node.setup_402_state_machine(read_pdos=True)
    peer.network.sync.start(SYNC_PERIOD_S)
    node.nmt.state = "OPERATIONAL"
    assert wait_until(lambda: peer.drive.nmt_state.name == "OPERATIONAL")
    node.op_mode = "CYCLIC SYNCHRONOUS TORQUE"
    assert peer.drive.mode_display == 10
    assert node.op_mode == "CYCLIC SYNCHRONOUS TORQUE"

    node.state = "OPERATION ENABLED"
    assert node.state == "OPERATION ENABLED"
    assert peer.drive.state is DriveState.OPERATION_ENABLED

    node.rpdo[1]["Target torque"].raw = 200  # 200 per mille of 500 mN.m
    node.rpdo[1].transmit()
    assert wait_until(lambda: abs(peer.drive.torque_nm - 0.1) < 1e-12)
    assert wait_until(lambda: peer.load.velocity_rad_s > 0.1)  # the load turns
    assert node.tpdo[1].wait_for_reception(1.0) is not None
    assert wait_until(lambda: node.tpdo_values.get(0x6064, 0) > 0)
    assert wait_until(lambda: node.tpdo_values.get(0x6077) == 200)

    node.state = "SWITCH ON DISABLED"
    assert peer.drive.state is DriveState.SWITCH_ON_DISABLED
    assert peer.drive.torque_nm == 0.0


def test_canopen_402_fault_reset_after_an_injected_fault(peer):
    node = patient(BaseNode402(NODE, str(DEFAULT_EDS_PATH)))
    peer.network.add_node(node)
    reset_and_wait_for_bootup(node)
    node.rpdo.read()
    node.rpdo[1].trans_type = 255
    node.rpdo[1].save()
    node.setup_402_state_machine(read_pdos=True)
    peer.network.sync.start(SYNC_PERIOD_S)
    node.nmt.state = "OPERATIONAL"
    node.state = "OPERATION ENABLED"
    emcys: list[int] = []
    node.emcy.add_callback(lambda err: emcys.append(err.code))
    peer.locked(lambda: peer.drive.inject_fault(0x2310))
    assert wait_until(lambda: node.state == "FAULT")
    assert wait_until(lambda: 0x2310 in emcys)
    assert node.sdo[0x603F].raw == 0x2310
    node.reset_from_fault()
    assert node.state == "OPERATION ENABLED"
    assert wait_until(lambda: 0x0000 in emcys)


def test_canopen_rpdo_event_timer_is_deadline_monitoring(peer):
    """RPDO1's event timer written by canopen's PDO configuration: once RPDOs stop for that long, the drive
    signals EMCY 0x8250 (RPDO timeout) and reacts per 0x6007 (1: fault); the next RPDO clears the error."""
    node = patient(BaseNode402(NODE, str(DEFAULT_EDS_PATH)))
    peer.network.add_node(node)
    reset_and_wait_for_bootup(node)
    node.rpdo.read()
    node.rpdo[1].trans_type = 255
    node.rpdo[1].event_timer = 100  # ms
    node.rpdo[1].save()
    assert peer.drive.od.get(0x1400, 5) == 100
    node.sdo[0x6007].raw = 1
    node.setup_402_state_machine(read_pdos=True)
    peer.network.sync.start(SYNC_PERIOD_S)
    node.nmt.state = "OPERATIONAL"
    emcys: list[int] = []
    node.emcy.add_callback(lambda err: emcys.append(err.code))
    node.state = "OPERATION ENABLED"  # (canopen sends each controlword in the asynchronous RPDO)
    assert peer.drive.state is DriveState.OPERATION_ENABLED
    assert wait_until(lambda: 0x8250 in emcys)  # no RPDO after the last controlword
    assert wait_until(lambda: node.state == "FAULT")  # (canopen's view: the statusword of its TPDO)
    assert peer.drive.state is DriveState.FAULT
    assert node.sdo[0x603F].raw == 0x8250
    node.reset_from_fault()  # the controlwords are RPDOs again: the timeout is over
    assert wait_until(lambda: 0x0000 in emcys)
