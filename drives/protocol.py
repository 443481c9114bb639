"""Drive side, CiA-301 constants: COB-IDs, NMT, SDO command specifiers, abort codes, EMCY codes. No logic
(beyond looking a code up in its table).

Written from CiA-301 (CANopen application layer) and CiA-402 (drives and motion control profile), not from
`hilgate.fieldbus`: the gateway's master and this emulated drive must not share a misreading of the spec.
"""

from __future__ import annotations

from collections.abc import Callable
from enum import IntEnum

# The data of a received frame as the drives get it: bytes, or the bytearray of the received can.Message
# itself (not copied: a sender does not modify a message after sending it). Handlers only read it.
FrameData = bytes | bytearray
# What a node does with a frame on one of its COB-IDs: handler(data, now_s)
Handler = Callable[[FrameData, float], None]

# -- COB-IDs of the pre-defined connection set (CiA-301 7.3.5) -------------------------------------------
COB_NMT = 0x000
COB_SYNC_DEFAULT = 0x080
COB_EMCY_BASE = 0x080  # + node id
COB_TIME = 0x100
COB_TPDO_BASE = (0x180, 0x280, 0x380, 0x480)  # + node id
COB_RPDO_BASE = (0x200, 0x300, 0x400, 0x500)  # + node id
COB_SDO_TX_BASE = 0x580  # server -> client, + node id
COB_SDO_RX_BASE = 0x600  # client -> server, + node id
COB_HEARTBEAT_BASE = 0x700  # + node id (NMT error control)

# COB-ID object bits (0x1005, 0x1014, 0x1400.1, 0x1800.1)
COB_ID_INVALID = 0x8000_0000  # bit 31: PDO / EMCY does not exist (not valid)
COB_ID_NO_RTR = 0x4000_0000  # bit 30 of a TPDO COB-ID: no RTR allowed; of 0x1005: this node generates SYNC
COB_ID_SYNC_GENERATE = 0x4000_0000
COB_ID_EXTENDED = 0x2000_0000  # bit 29: 29-bit CAN-ID (not supported by this drive)
COB_ID_MASK_11BIT = 0x7FF
COB_ID_29BIT_PART = 0x1FFF_F800  # bits 11-28: part of a 29-bit CAN-ID only, 0 in an 11-bit one

# restricted CAN-IDs that a PDO or the EMCY may not use (CiA-301 7.3.5, table 43)
_RESERVED_COB_IDS = (
    (0x000, 0x07F), (0x101, 0x180), (0x581, 0x5FF), (0x601, 0x67F), (0x6E0, 0x6FF), (0x701, 0x77F),
    (0x780, 0x7FF),
)


def reserved_cob_id(cob_id: int) -> bool:
    """Whether an 11-bit CAN-ID is one of the restricted ones."""
    return any(lo <= cob_id <= hi for lo, hi in _RESERVED_COB_IDS)


class NmtState(IntEnum):
    """NMT slave states, valued as the state byte of the heartbeat message (CiA-301 7.2.8.3.2.1)."""

    INITIALISING = 0x00  # the boot-up message carries this value
    STOPPED = 0x04
    OPERATIONAL = 0x05
    PRE_OPERATIONAL = 0x7F


class NmtCommand(IntEnum):
    """NMT node control command specifiers (CiA-301 7.2.8.3.1)."""

    START_REMOTE_NODE = 0x01
    STOP_REMOTE_NODE = 0x02
    ENTER_PRE_OPERATIONAL = 0x80
    RESET_NODE = 0x81
    RESET_COMMUNICATION = 0x82


# -- SDO (CiA-301 7.2.4.3): command specifier in bits 5-7 of byte 0 --------------------------------------
CCS_DOWNLOAD_SEGMENT = 0
CCS_INITIATE_DOWNLOAD = 1
CCS_INITIATE_UPLOAD = 2
CCS_UPLOAD_SEGMENT = 3
CS_ABORT = 4
CCS_BLOCK_UPLOAD = 5
CCS_BLOCK_DOWNLOAD = 6

SCS_UPLOAD_SEGMENT = 0
SCS_DOWNLOAD_SEGMENT = 1
SCS_INITIATE_UPLOAD = 2
SCS_INITIATE_DOWNLOAD = 3


class SdoAbortCode(IntEnum):
    """SDO abort codes (CiA-301 table 22)."""

    TOGGLE_BIT_NOT_ALTERNATED = 0x0503_0000
    PROTOCOL_TIMED_OUT = 0x0504_0000
    COMMAND_SPECIFIER_UNKNOWN = 0x0504_0001
    OUT_OF_MEMORY = 0x0504_0005
    UNSUPPORTED_ACCESS = 0x0601_0000
    READ_OF_WRITE_ONLY = 0x0601_0001
    WRITE_OF_READ_ONLY = 0x0601_0002
    OBJECT_DOES_NOT_EXIST = 0x0602_0000
    OBJECT_CANNOT_BE_MAPPED = 0x0604_0041
    PDO_LENGTH_EXCEEDED = 0x0604_0042
    GENERAL_PARAMETER_INCOMPATIBILITY = 0x0604_0043
    LENGTH_DOES_NOT_MATCH = 0x0607_0010
    LENGTH_TOO_HIGH = 0x0607_0012
    LENGTH_TOO_LOW = 0x0607_0013
    SUBINDEX_DOES_NOT_EXIST = 0x0609_0011
    INVALID_VALUE = 0x0609_0030
    VALUE_TOO_HIGH = 0x0609_0031
    VALUE_TOO_LOW = 0x0609_0032
    GENERAL_ERROR = 0x0800_0000
    CANNOT_TRANSFER = 0x0800_0020
    CANNOT_TRANSFER_LOCAL_CONTROL = 0x0800_0021
    CANNOT_TRANSFER_DEVICE_STATE = 0x0800_0022


SDO_ABORT_TEXT: dict[int, str] = {
    SdoAbortCode.TOGGLE_BIT_NOT_ALTERNATED: "Toggle bit not alternated",
    SdoAbortCode.PROTOCOL_TIMED_OUT: "SDO protocol timed out",
    SdoAbortCode.COMMAND_SPECIFIER_UNKNOWN: "Client/server command specifier not valid or unknown",
    SdoAbortCode.OUT_OF_MEMORY: "Out of memory",
    SdoAbortCode.UNSUPPORTED_ACCESS: "Unsupported access to an object",
    SdoAbortCode.READ_OF_WRITE_ONLY: "Attempt to read a write only object",
    SdoAbortCode.WRITE_OF_READ_ONLY: "Attempt to write a read only object",
    SdoAbortCode.OBJECT_DOES_NOT_EXIST: "Object does not exist in the object dictionary",
    SdoAbortCode.OBJECT_CANNOT_BE_MAPPED: "Object cannot be mapped to the PDO",
    SdoAbortCode.PDO_LENGTH_EXCEEDED: (
        "The number and length of the objects to be mapped would exceed PDO length"
    ),
    SdoAbortCode.GENERAL_PARAMETER_INCOMPATIBILITY: "General parameter incompatibility reason",
    SdoAbortCode.LENGTH_DOES_NOT_MATCH: (
        "Data type does not match, length of service parameter does not match"
    ),
    SdoAbortCode.LENGTH_TOO_HIGH: "Data type does not match, length of service parameter too high",
    SdoAbortCode.LENGTH_TOO_LOW: "Data type does not match, length of service parameter too low",
    SdoAbortCode.SUBINDEX_DOES_NOT_EXIST: "Sub-index does not exist",
    SdoAbortCode.INVALID_VALUE: "Invalid value for parameter (download only)",
    SdoAbortCode.VALUE_TOO_HIGH: "Value of parameter written too high (download only)",
    SdoAbortCode.VALUE_TOO_LOW: "Value of parameter written too low (download only)",
    SdoAbortCode.GENERAL_ERROR: "General error",
    SdoAbortCode.CANNOT_TRANSFER: "Data cannot be transferred or stored to the application",
    SdoAbortCode.CANNOT_TRANSFER_LOCAL_CONTROL: (
        "Data cannot be transferred or stored because of local control"
    ),
    SdoAbortCode.CANNOT_TRANSFER_DEVICE_STATE: (
        "Data cannot be transferred or stored because of the present device state"
    ),
}


# -- EMCY error codes (CiA-301 table 21, CiA-402 annex) that this drive emits ------------------------------
class EmcyCode(IntEnum):
    """Emergency error codes emitted by the emulated drive."""

    NO_ERROR = 0x0000  # error reset or no error
    GENERIC = 0x1000
    CURRENT = 0x2000
    VOLTAGE = 0x3000
    TEMPERATURE = 0x4000
    SENSOR = 0x7300  # position sensor: the load returned a non-finite state
    COMMUNICATION = 0x8100  # generic communication error; used for loss of SYNC (CiA-301 has no own code)
    HEARTBEAT = 0x8130  # life guard error or heartbeat error
    PROTOCOL = 0x8200
    PDO_LENGTH = 0x8210  # PDO not processed due to length error
    PDO_LENGTH_EXCEEDED = 0x8220  # PDO length exceeded (processed: the mapped bytes are used)
    SYNC_LENGTH = 0x8240  # unexpected SYNC data length
    RPDO_TIMEOUT = 0x8250  # an RPDO's event timer (deadline monitoring) elapsed without a reception
    DEVICE_SPECIFIC = 0xFF00


# Error register 0x1001 bits (CiA-301 7.5.2.2)
ERROR_REGISTER_GENERIC = 0x01
ERROR_REGISTER_CURRENT = 0x02
ERROR_REGISTER_VOLTAGE = 0x04
ERROR_REGISTER_TEMPERATURE = 0x08
ERROR_REGISTER_COMMUNICATION = 0x10
ERROR_REGISTER_DEVICE_PROFILE = 0x20
ERROR_REGISTER_MANUFACTURER = 0x80


def error_register_bits(error_code: int) -> int:
    """Bits of 0x1001 that an active error code sets: generic always, plus its class (first hex digit)."""
    klass = (error_code >> 12) & 0xF
    extra = {
        0x2: ERROR_REGISTER_CURRENT,
        0x3: ERROR_REGISTER_VOLTAGE,
        0x4: ERROR_REGISTER_TEMPERATURE,
        0x8: ERROR_REGISTER_COMMUNICATION,
        0xF: ERROR_REGISTER_MANUFACTURER,
    }.get(klass, 0)
    return ERROR_REGISTER_GENERIC | extra
