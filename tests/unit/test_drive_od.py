"""Drives: the EDS (config/elmo-cst.eds) parses with canopen and the object dictionary runtime follows it."""

from __future__ import annotations

import canopen
import pytest

from drives import DEFAULT_EDS_PATH, DriveParameters, EmulatedDrive, InertiaLoad, load_template, parse_eds
from drives.od import (
    INTEGER16,
    UNSIGNED8,
    UNSIGNED32,
    VISIBLE_STRING,
    ObjectDictionary,
    OdEntry,
    decode_value,
    encode_value,
)
from drives.protocol import SdoAbortCode
from drives.templates import ENCODER_EDS_PATH
from hilgate.configio import from_table
from hilgate.errors import ConfigError


@pytest.fixture(scope="module")
def canopen_od() -> canopen.ObjectDictionary:
    return canopen.objectdictionary.import_od(str(DEFAULT_EDS_PATH), node_id=5)


def test_eds_parses_with_canopen_and_has_the_identity_of_an_elmo_cia402_servo_drive(canopen_od):
    od = canopen_od
    assert od[0x1000].default == 0x00020192  # profile 402, servo drive
    assert od[0x1018][1].default == 0x0000009A  # Elmo Motion Control vendor id
    assert od[0x1018][0].default == 4
    assert od.device_information.vendor_number == 0x9A
    name = od[0x1008].default
    assert isinstance(name, str) and len(name) > 4  # segmented upload is exercised
    assert od[0x6502].default & (1 << 9)  # cyclic synchronous torque supported
    assert od[0x6076].default == 500
    assert od[0x1003][0].access_type == "rw" and len(od[0x1003].subindices) == 9


def test_eds_default_pdo_mapping_is_the_contracts(canopen_od):
    od = canopen_od
    assert od[0x1400][1].default == 0x205  # $NODEID + 0x200 resolved for node 5
    assert od[0x1800][1].default == 0x4000_0185  # bit 30: no RTR allowed
    assert od[0x1801][1].default == 0x4000_0285
    assert od[0x1401][1].default & 0x8000_0000  # RPDO2 not valid
    assert [od[0x1600][i].default for i in (0, 1, 2)] == [2, 0x60400010, 0x60710010]
    assert [od[0x1A00][i].default for i in (0, 1, 2)] == [2, 0x60410010, 0x60640020]
    assert [od[0x1A01][i].default for i in (0, 1, 2)] == [2, 0x606C0020, 0x60770010]
    for index in (0x1400, 0x1800, 0x1801):
        assert od[index][2].default == 1  # synchronous, every SYNC
    for index in (0x6040, 0x6041, 0x6064, 0x606C, 0x6071, 0x6077):
        assert od[index].pdo_mappable


def test_every_object_the_contract_names_is_in_the_eds(canopen_od):
    required = [
        0x1000, 0x1001, 0x1003, 0x1005, 0x1006, 0x1007, 0x1008, 0x1014, 0x1016, 0x1017, 0x1018,
        0x1400, 0x1401, 0x1600, 0x1601, 0x1800, 0x1801, 0x1A00, 0x1A01, 0x6007, 0x603F, 0x6040, 0x6041,
        0x605A, 0x605B, 0x605C, 0x605E, 0x6060, 0x6061, 0x6064, 0x606C, 0x6071, 0x6072, 0x6076, 0x6077,
        0x6087, 0x60C2, 0x6502,
    ]
    missing = [hex(i) for i in required if i not in canopen_od]
    assert missing == []


def test_template_is_parsed_once_and_node_relative_defaults_resolve_per_copy():
    template = load_template()
    assert load_template() is template
    a, b = template.copy_for(3), template.copy_for(7)
    assert a.get(0x1400, 1) == 0x203 and b.get(0x1400, 1) == 0x207
    assert a.get(0x1014, 0) == 0x83
    a.set(0x6072, 0, 1000)
    assert b.get(0x6072, 0) == 3000 and template.get(0x6072, 0) == 3000


def test_runtime_takes_types_access_ranges_and_mappable_flags_from_the_eds():
    od = load_template().copy_for(1)
    cw = od.entry(0x6040, 0)
    assert (cw.data_type, cw.writable, cw.readable, cw.pdo_mappable) == (0x06, True, True, True)
    assert not od.entry(0x6041, 0).writable
    assert od.entry(0x1008, 0).data_type == VISIBLE_STRING and od.entry(0x1008, 0).access == "const"
    assert od.entry(0x605A, 0).minimum == 0 and od.entry(0x605A, 0).maximum == 8
    assert not od.entry(0x6076, 0).pdo_mappable
    assert od.dummy_types == frozenset({2, 3, 4, 5, 6, 7})


def test_download_checks_existence_access_length_and_range():
    od = load_template().copy_for(1)
    assert od.download(0x2000, 0, b"\x00", 0.0) == SdoAbortCode.OBJECT_DOES_NOT_EXIST
    assert od.download(0x1018, 9, b"\x00", 0.0) == SdoAbortCode.SUBINDEX_DOES_NOT_EXIST
    assert od.download(0x6041, 0, b"\x00\x00", 0.0) == SdoAbortCode.WRITE_OF_READ_ONLY
    assert od.download(0x1000, 0, b"\x00" * 4, 0.0) == SdoAbortCode.WRITE_OF_READ_ONLY
    assert od.download(0x605A, 0, b"\x02", 0.0) == SdoAbortCode.LENGTH_TOO_LOW
    assert od.download(0x605A, 0, b"\x02\x00\x00", 0.0) == SdoAbortCode.LENGTH_TOO_HIGH
    assert od.download(0x605A, 0, (9).to_bytes(2, "little"), 0.0) == SdoAbortCode.VALUE_TOO_HIGH
    assert od.download(0x605A, 0, (-1).to_bytes(2, "little", signed=True), 0.0) == SdoAbortCode.VALUE_TOO_LOW
    assert od.download(0x6076, 0, (0).to_bytes(4, "little"), 0.0) == SdoAbortCode.VALUE_TOO_LOW
    assert od.download(0x605A, 0, (6).to_bytes(2, "little"), 0.0) == 0
    assert od.get(0x605A, 0) == 6
    assert od.upload(0x605A, 0) == b"\x06\x00"


def test_write_only_entry_cannot_be_read():
    entries = {(0x2000, 0): OdEntry(0x2000, 0, "secret", UNSIGNED8, "wo", False, None, None, 0, 0)}
    od = ObjectDictionary(entries)
    assert od.upload(0x2000, 0) == SdoAbortCode.READ_OF_WRITE_ONLY
    assert od.download(0x2000, 0, b"\x05", 0.0) == 0


def test_writer_hook_can_refuse_and_then_the_value_is_not_stored():
    od = load_template().copy_for(1)
    e = od.entry(0x6087, 0)
    e.writer = lambda value, now_s: SdoAbortCode.INVALID_VALUE if value > 100 else 0
    assert od.download(0x6087, 0, (500).to_bytes(4, "little"), 0.0) == SdoAbortCode.INVALID_VALUE
    assert od.get(0x6087, 0) == 10000
    assert od.download(0x6087, 0, (50).to_bytes(4, "little"), 0.0) == 0
    assert od.get(0x6087, 0) == 50


@pytest.mark.parametrize(
    ("data_type", "value", "raw"),
    [(INTEGER16, -2, b"\xfe\xff"), (UNSIGNED32, 0x12345678, b"\x78\x56\x34\x12"),
     (0x10, -1, b"\xff\xff\xff")],
)
def test_codec_round_trip(data_type, value, raw):
    assert encode_value(data_type, value) == raw
    assert decode_value(data_type, raw) == value


def test_codec_refuses_a_value_that_does_not_fit():
    with pytest.raises(ValueError):
        encode_value(INTEGER16, 40000)


def test_parse_errors_name_the_file(tmp_path):
    with pytest.raises(ConfigError, match="no such EDS"):
        parse_eds(tmp_path / "missing.eds")
    bad = tmp_path / "bad.eds"
    bad.write_text("[DeviceInfo]\nVendorName=x\n\n[1000]\nParameterName=x\nObjectType=0x7\n")  # no DataType
    with pytest.raises(ConfigError, match="bad.eds"):
        parse_eds(bad)


def test_drive_accepts_a_canopen_dictionary_or_a_path_as_well_as_a_template(canopen_od):
    sent: list[object] = []
    fresh = canopen.objectdictionary.import_od(str(DEFAULT_EDS_PATH))
    for od in (load_template(), fresh, DEFAULT_EDS_PATH):
        d = EmulatedDrive(9, od, InertiaLoad(0.01), sent.append)
        assert d.od.get(0x1800, 1) == 0x4000_0189
    with pytest.raises(ConfigError, match="node_id"):
        EmulatedDrive(128, load_template(), InertiaLoad(0.01), sent.append)


def test_drive_parameters_load_strictly_from_a_config_table():
    p = from_table(DriveParameters, {"sync_timeout_periods": 4.0, "sdo_timeout_s": 0.5}, source="rig.toml",
                   key="drives")
    assert p.sync_timeout_periods == 4.0 and p.braking_damping_nms == 0.5
    with pytest.raises(ConfigError, match="sync_timeout_periods"):
        from_table(DriveParameters, {"sync_timeout_periods": 0.5}, source="rig.toml", key="drives")
    with pytest.raises(ConfigError, match="unknown key"):
        from_table(DriveParameters, {"sync_timeout": 3}, source="rig.toml", key="drives")


EDS_FILES = [DEFAULT_EDS_PATH, ENCODER_EDS_PATH]


@pytest.mark.parametrize("path", EDS_FILES, ids=lambda p: p.name)
def test_the_eds_files_keep_to_cia306_syntax_and_parse_with_canopen(path):
    """The file starts with [FileInfo] (objdictgen takes a file for an EDS only then), every line is a [section]
    header or one key=value inside a section (eds-utils splits on every '='), the comments are the CiA-306
    [Comments] section whose lines start with neither a number nor 0x (objdictgen reads such a value as a
    number), and canopen's parser takes the file (a second parser than the drives' own use of it)."""
    lines = path.read_text().splitlines()
    assert lines[0] == "[FileInfo]", f"{path.name}:1: {lines[0]!r}"
    section = None
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        assert not line.startswith(";"), f"{path.name}:{number}: a ';' comment (use [Comments]): {line!r}"
        if line.startswith("["):
            assert line.endswith("]"), f"{path.name}:{number}: {line!r}"
            section = line
            continue
        assert section is not None and line.count("=") == 1, f"{path.name}:{number}: {line!r}"
        if section == "[Comments]" and line.startswith("Line") and not line.startswith("Lines="):
            text = line.partition("=")[2].strip()
            assert text and not text[0].isdigit() and not text.startswith(("0x", "-")), f"{path.name}:{number}"
    od = canopen.objectdictionary.import_od(str(path), node_id=5)
    assert 0x1000 in od and 0x1018 in od and 0x1800 in od and 0x1A00 in od
    tpdo1 = od[0x1800]
    assert isinstance(tpdo1, canopen.objectdictionary.ODRecord)
    assert int(tpdo1[1].default or 0) & 0x4000_0000  # no RTR on TPDO1 (see the PDO engine)


@pytest.mark.parametrize("path", EDS_FILES, ids=lambda p: p.name)
def test_the_eds_files_pass_the_eds_utils_validator(path):
    # eds-utils is in the test extra: a missing package fails here rather than skipping the check
    from eds_utils.core.file_io.read_eds import read_eds

    eds, errors = read_eds(str(path))
    # eds-utils reads "[ManufacturerObjects] SupportedObjects=0" (none, as CiA-306 writes it) as a missing section
    assert [e for e in errors if e != "AUTO-FIXED: Section [ManufacturerObjects] was missing"] == []
    assert 0x1000 in eds.indexes and 0x1A00 in eds.indexes


@pytest.mark.parametrize("path", EDS_FILES, ids=lambda p: p.name)
def test_the_eds_files_load_in_objdictgen_with_every_object_canopen_finds(path):
    # objdictgen (CanFestival's object dictionary tool, `odg list`) is in the test extra: no skip
    import objdictgen

    node = objdictgen.LoadFile(str(path))
    od = canopen.objectdictionary.import_od(str(path), node_id=5)
    assert sorted(node.GetIndexes()) == sorted(i for i in od if i >= 0x1000)  # (not the data types)
    device_type = od[0x1000]
    assert isinstance(device_type, canopen.objectdictionary.ODVariable)
    assert node.GetEntry(0x1000) == device_type.default
    assert int(node.GetEntry(0x1800, 1)) & 0x4000_0000  # type: ignore[arg-type]  # TPDO1 advertises no RTR in this tool too
