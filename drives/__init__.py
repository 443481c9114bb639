"""Drive side: emulated CANopen slaves - Elmo CiA-402 servo drives, CiA-406 encoders - written from the specs.

The far side of the bus, as a real rig's devices would be; it must not import `hilgate.fieldbus` (the
gateway's master: a misreading of the spec must not hide on both ends of the bus) nor any gateway layer above
the transport (`hilgate.compiled` is its compiled-core layer: the bench axis's kernels). Layers inside, imports
flowing down: constants and tables (protocol, cia402, schedule, load) -> pure runtime (od, pdo, sdo_server,
axis_kernels, axis, axis_effects) -> EDS templates (templates) -> the parts of the CiA-301 slave core (sync,
heartbeat, emcy, pdo_engine) -> the core (slave) -> device profiles on it (device_control and drive: the
CiA-402 servo drive; encoder: CiA-406) -> the SYNC bank of a bus's drives (bank) -> builders and the emulator
(eds, emulator) -> testing, bench.
"""

from drives.cia402 import Command, DriveState, state_of_statusword
from drives.drive import IDEAL_DRIVE, DriveCounters, DriveParameters, EmulatedDrive
from drives.eds import build_drive
from drives.emulator import DriveEmulator, EmulatorCounters
from drives.load import AxisLoad, InertiaLoad
from drives.od import ObjectDictionary, OdEntry
from drives.protocol import EmcyCode, NmtCommand, NmtState, SdoAbortCode
from drives.templates import DEFAULT_EDS_PATH, load_template, parse_eds

__all__ = [
    "DEFAULT_EDS_PATH",
    "IDEAL_DRIVE",
    "AxisLoad",
    "Command",
    "DriveCounters",
    "DriveEmulator",
    "DriveParameters",
    "DriveState",
    "EmcyCode",
    "EmulatedDrive",
    "EmulatorCounters",
    "InertiaLoad",
    "NmtCommand",
    "NmtState",
    "ObjectDictionary",
    "OdEntry",
    "SdoAbortCode",
    "build_drive",
    "load_template",
    "parse_eds",
    "state_of_statusword",
]
