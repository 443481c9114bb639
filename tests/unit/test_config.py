"""Strict configuration: unknown keys, ranges, cross-section checks, all refused with file and key named."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from hilgate.errors import ConfigError
from hilgate.rig.load import load_rig

CONFIG = Path(__file__).resolve().parents[2] / "config"
PA1 = CONFIG / "hybrid-pa1.toml"


def _variant(tmp_path: Path, old: str, new: str, *, count: int = 1) -> Path:
    text = PA1.read_text()
    assert old in text, old
    text = text.replace(old, new, count)
    p = tmp_path / "rig.toml"
    # keep relative paths valid
    text = text.replace('robot = "robots/hybrid.toml"', f'robot = "{CONFIG / "robots/hybrid.toml"}"')
    text = text.replace('eds = "elmo-cst.eds"', f'eds = "{CONFIG / "elmo-cst.eds"}"')
    p.write_text(text)
    return p


def test_shipped_rig_loads() -> None:
    rig = load_rig(PA1)
    assert rig.executive.rate_hz == 2000
    assert len(rig.axes) == 9
    assert [a.node_id for a in rig.axes] == list(range(1, 10))
    assert {a.bus for a in rig.axes} == {"leg1", "leg2", "leg3"}


def test_unknown_key_names_file_and_key(tmp_path: Path) -> None:
    p = _variant(tmp_path, "missing_tpdo_cycles = 3", "missing_tpdo_cycles = 3\nmissing_tpdo_cycels = 4")
    with pytest.raises(ConfigError, match=r"rig\.toml.*\[executive\] unknown key 'missing_tpdo_cycels'"):
        load_rig(p)


def test_unknown_section(tmp_path: Path) -> None:
    p = _variant(tmp_path, "[master]", "[mastr]\nx = 1\n\n[master]")
    with pytest.raises(ConfigError, match="unknown section 'mastr'"):
        load_rig(p)


def test_out_of_range_names_value_and_range(tmp_path: Path) -> None:
    p = _variant(tmp_path, "rate_hz = 2000", "rate_hz = 20000")
    msg = "'executive.rate_hz' = 20000 Hz is out of range, allowed [50, 8000]"
    with pytest.raises(ConfigError, match=re.escape(msg)):
        load_rig(p)


def test_wrong_type(tmp_path: Path) -> None:
    p = _variant(tmp_path, "rate_hz = 2000", 'rate_hz = "fast"')
    with pytest.raises(ConfigError, match="'executive.rate_hz' = 'fast' must be a number"):
        load_rig(p)


def test_node_id_duplicate(tmp_path: Path) -> None:
    p = _variant(tmp_path, "node_id = 2\n", "node_id = 1\n")
    with pytest.raises(ConfigError, match="node_id 1 is used by 'motor 1-1' and 'motor 2-1'"):
        load_rig(p)


def test_node_id_out_of_range(tmp_path: Path) -> None:
    p = _variant(tmp_path, "node_id = 9\n", "node_id = 128\n")
    with pytest.raises(ConfigError, match=r"axis\[8\]\.node_id' = 128 is out of range, allowed \[1, 127\]"):
        load_rig(p)


def test_cob_id_collision_across_pdos(tmp_path: Path) -> None:
    # node 1's TPDO2 (0x281) would collide with node 0x81's ... choose a real collision: two TPDOs make
    # 0x280+n; an RPDO1 0x200+n of node n+0x80 cannot exist (ids <= 127), so use an axis on the master id.
    p = _variant(tmp_path, "node_id = 9\n", "node_id = 127\n")
    with pytest.raises(ConfigError, match="node_id 127 equals master.node_id"):
        load_rig(p)


def test_axis_on_unknown_bus(tmp_path: Path) -> None:
    p = _variant(tmp_path, 'bus = "leg3"', 'bus = "leg4"')
    with pytest.raises(ConfigError, match="axis 'motor 1-3' is on bus 'leg4', which is not defined"):
        load_rig(p)


def test_heartbeat_consumer_shorter_than_producer(tmp_path: Path) -> None:
    p = _variant(tmp_path, "drive_watches_master_ms = 60", "drive_watches_master_ms = 10")
    msg = r"drive_watches_master_ms \(=10\) must be longer than master.heartbeat_ms \(=20\)"
    with pytest.raises(ConfigError, match=msg):
        load_rig(p)
    p = _variant(tmp_path, "heartbeat_timeout_ms = 60", "heartbeat_timeout_ms = 20")
    with pytest.raises(ConfigError, match="heartbeat_timeout_ms"):
        load_rig(p)


def test_rpdo_timeout_must_be_off_or_longer_than_the_period(tmp_path: Path) -> None:
    for bad in (1, 70000):  # 1 ms against the 0.5 ms period is fine; 70000 is not a UNSIGNED16
        p = _variant(tmp_path, "abort_connection_option = 3", f"abort_connection_option = 3\nrpdo_timeout_ms = {bad}")
        if bad == 1:
            assert load_rig(p).drive_defaults.rpdo_timeout_ms == 1
        else:
            with pytest.raises(ConfigError, match="rpdo_timeout_ms"):
                load_rig(p)
    p = _variant(tmp_path, "rate_hz = 2000", "rate_hz = 500")
    p.write_text(p.read_text().replace("abort_connection_option = 3",
                                       "abort_connection_option = 3\nrpdo_timeout_ms = 2"))
    with pytest.raises(ConfigError, match=r"rpdo_timeout_ms \(=2\) must be 0 \(off\) or longer than the cycle period "
                       r"\(2 ms\)"):
        load_rig(p)
    assert load_rig(_variant(tmp_path, "rate_hz = 2000", "rate_hz = 2000")).drive_defaults.rpdo_timeout_ms == 0


def test_fd_pdo_on_classic_bus_refused(tmp_path: Path) -> None:
    p = _variant(tmp_path, "fd = true", "fd = false")
    with pytest.raises(ConfigError, match="bus 'leg1' is classic CAN but a PDO is longer than 8 bytes"):
        load_rig(p)


def test_pdo_must_map_required_objects(tmp_path: Path) -> None:
    p = _variant(tmp_path, 'rpdo = [["controlword", "target_torque"]]', 'rpdo = [["controlword"]]')
    with pytest.raises(ConfigError, match="rpdo must map 'target_torque'"):
        load_rig(p)


def test_one_classic_bus_is_refused_with_its_load() -> None:
    with pytest.raises(ConfigError, match=r"hybrid-one-bus\.toml.*can0.*\d+(\.\d+)? ?%"):
        load_rig(CONFIG / "examples" / "hybrid-one-bus.toml")


def test_overrides_are_checked_too() -> None:
    with pytest.raises(ConfigError, match="'executive.clock' = 'wallclock' is not one of lockstep, realtime"):
        load_rig(PA1, overrides={"executive": {"clock": "wallclock"}})


def test_digest_changes_with_content(tmp_path: Path) -> None:
    a = load_rig(PA1).digest()
    b = load_rig(_variant(tmp_path, "missing_tpdo_cycles = 3", "missing_tpdo_cycles = 4")).digest()
    assert a != b and len(a) == 16
