"""Gateway: hilgate's master against a third-party slave, a `canopen.LocalNode` with the project's EDS: boot,
the whole SDO configuration of a CiA-402 axis (SYNC, heartbeats, mode, torque settings, option codes, the PDO
maps by the CiA-301 procedure) and NMT start, then the SDO client alone on segmented and aborted transfers.

The slave answers in canopen's listener thread, so the master waits in real time (RealtimeWaiter); every wait
is bounded and no assertion is on wall-clock durations.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator

import can
import canopen
import pytest

from drives.templates import DEFAULT_EDS_PATH
from hilgate.errors import SdoAbortedError
from hilgate.fieldbus.axis_spec import DEFAULT_RPDOS, DEFAULT_TPDOS_CLASSIC, AxisSpec
from hilgate.fieldbus.codec import DataType
from hilgate.fieldbus.master import Lifecycle, Master
from hilgate.fieldbus.sdo import SdoClient
from hilgate.fieldbus.waiter import RealtimeWaiter
from tests.integration.canopen_support import NODE, local_slave, new_channel, wait_until

pytestmark = pytest.mark.timeout(60)

PERIOD_S = 0.002
AXIS = AxisSpec(name="axis", node_id=NODE, bus="bus", rpdos=DEFAULT_RPDOS, tpdos=DEFAULT_TPDOS_CLASSIC,
                rated_torque_mnm=500, max_torque_permille=2500, counts_per_turn=16384, heartbeat_producer_ms=20,
                heartbeat_timeout_ms=60, quick_stop_option=6, fault_reaction_option=1, abort_connection_option=3)


@pytest.fixture
def network_and_bus() -> Iterator[tuple[canopen.Network, can.BusABC]]:
    channel = new_channel("master-canopen")
    network = canopen.Network()
    network.NOTIFIER_CYCLE = 0.05
    network.connect(interface="virtual", channel=channel, receive_own_messages=False)
    bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    try:
        yield network, bus
    finally:
        network.disconnect()
        bus.shutdown()


def u32(data: bytes) -> int:
    return int(struct.unpack("<I", data)[0])


def test_the_master_boots_and_configures_a_canopen_slave(network_and_bus):
    network, bus = network_and_bus
    slave, writes = local_slave(network)
    master = Master(buses={"bus": bus}, axes=[AXIS], period_s=PERIOD_S, master_heartbeat_ms=10, sdo_timeout_s=0.5)
    waiter = RealtimeWaiter()
    master.boot(waiter, 2.0)
    master.configure(waiter)
    assert master.lifecycle is Lifecycle.CONFIGURED

    def stored(index: int, sub: int = 0) -> bytes:
        return slave.data_store[index][sub]

    assert u32(stored(0x1005)) == 0x80  # SYNC consumer of 0x080, not producer
    assert u32(stored(0x1006)) == 2000  # us
    # the interpolation time period, the cycle again: 2 x 10^-3 s, the index written before the value
    assert (stored(0x60C2, 1), stored(0x60C2, 2)) == (b"\x02", struct.pack("<b", -3))
    assert [(i, s) for i, s, _ in writes if i == 0x60C2] == [(0x60C2, 2), (0x60C2, 1)]
    assert u32(stored(0x1016, 1)) == 0x7F << 16 | 30  # the master's heartbeat, 3 x 10 ms
    assert stored(0x1017) == struct.pack("<H", 20)
    assert stored(0x6060) == b"\x0a" and stored(0x6061) == b"\x0a"  # cyclic synchronous torque
    assert stored(0x6072) == struct.pack("<H", 2500)
    assert [stored(i) for i in (0x605A, 0x605E, 0x6007)] == [struct.pack("<h", v) for v in (6, 1, 3)]
    # the maps: RPDO1 controlword + target torque; TPDO1 statusword + position, TPDO2 velocity + torque actual
    for comm, mapping, cob_id, entries in ((0x1400, 0x1600, 0x205, [0x6040_0010, 0x6071_0010]),
                                           (0x1800, 0x1A00, 0x185, [0x6041_0010, 0x6064_0020]),
                                           (0x1801, 0x1A01, 0x285, [0x606C_0020, 0x6077_0010])):
        assert u32(stored(comm, 1)) == 0x4000_0000 | cob_id  # valid (bit 31 clear), no RTR (bit 30 set)
        assert stored(comm, 2) == b"\x01"  # synchronous, every SYNC
        assert stored(mapping, 0) == bytes((len(entries),))
        assert [u32(stored(mapping, s)) for s in range(1, len(entries) + 1)] == entries
        # in the CiA-301 order: destroy the PDO, count 0, entries, count, create the PDO
        log = [(i, s, d) for i, s, d in writes if i in (comm, mapping)]
        steps = [(i, s) for i, s, _ in log]
        destroyed = next(k for k, (i, s, d) in enumerate(log) if (i, s) == (comm, 1) and u32(d) & 0x8000_0000)
        zero = steps.index((mapping, 0), destroyed)
        assert log[zero][2] == b"\x00"
        assert steps[zero + 1:zero + 1 + len(entries)] == [(mapping, s) for s in range(1, len(entries) + 1)]
        assert steps[-2:] == [(mapping, 0), (comm, 1)] and not u32(log[-1][2]) & 0x8000_0000
    assert u32(slave.get_data(0x1401, 1)) & 0x8000_0000  # the unused RPDO2 stays destroyed
    master.start()
    assert wait_until(lambda: slave.nmt.state == "OPERATIONAL")


def test_a_slave_without_0x60c2_is_configured_without_it(network_and_bus, tmp_path):
    """0x60C2 is written only where the drive has it: an abort 'object does not exist' on its first write skips
    it, and the configuration goes on."""
    network, bus = network_and_bus
    text = DEFAULT_EDS_PATH.read_text()
    sections = text.split("\n[")
    kept = [s for s in sections if not s.startswith("60C2")]
    eds = tmp_path / "no-60c2.eds"
    eds.write_text("\n[".join(kept).replace("36=0x60C2\n37=0x6502", "36=0x6502").replace(
        "SupportedObjects=37", "SupportedObjects=36"))
    slave, writes = local_slave(network, eds_path=eds)
    assert 0x60C2 not in slave.object_dictionary
    master = Master(buses={"bus": bus}, axes=[AXIS], period_s=PERIOD_S, master_heartbeat_ms=10, sdo_timeout_s=0.5)
    waiter = RealtimeWaiter()
    master.boot(waiter, 2.0)
    master.configure(waiter)
    assert master.lifecycle is Lifecycle.CONFIGURED
    assert not [w for w in writes if w[0] == 0x60C2]
    assert slave.data_store[0x6060][0] == b"\x0a"  # what comes after it was written


def test_the_sdo_client_on_segmented_and_aborted_transfers_of_a_canopen_server(network_and_bus):
    network, bus = network_and_bus
    local_slave(network)
    client = SdoClient(bus, NODE, timeout_s=0.5)
    waiter = RealtimeWaiter()
    assert client.upload(0x1008, 0, waiter) == b"Elmo CST servo drive (hilgate emulation)"  # segmented
    assert client.read(0x1018, 1, waiter, DataType.UNSIGNED32) == 0x9A
    with pytest.raises(SdoAbortedError) as absent:
        client.read(0x1402, 1, waiter, DataType.UNSIGNED32)  # a PDO the slave does not have
    assert absent.value.code == 0x0602_0000 and absent.value.by_peer
    with pytest.raises(SdoAbortedError) as const:
        client.download(0x100A, 0, b"a new software version", waiter)  # segmented; refused at its end
    assert const.value.code == 0x0601_0002 and const.value.by_peer
    assert client.read(0x1017, 0, waiter, DataType.UNSIGNED16) == 0  # and the server goes on
