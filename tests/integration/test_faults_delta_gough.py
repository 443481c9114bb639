"""The fault campaign on the delta-gough machine tool (config/delta-gough.toml): every scenario that applies to
the machine runs through the same harness as the hybrid robot's and passes. The rig's own devices take the
faults: the middle node of the master's list is an encoder (the missing-TPDO rule covers the encoder nodes),
the SDO timeout hits an encoder's configuration, the forward kinematics that stops converging is the measuring
hexapod's. The workspace push (the hybrid's redundant parameters) does not apply.
"""

from __future__ import annotations

import pytest

from hilgate.campaign import faults
from hilgate.campaign.target import Target
from hilgate.paths import CONFIG_DIR

DELTA_GOUGH_CONFIG = CONFIG_DIR / "delta-gough.toml"

pytestmark = pytest.mark.timeout(600)


@pytest.fixture(scope="module")
def doc(tmp_path_factory: pytest.TempPathFactory) -> dict:
    return faults.run_campaign(tmp_path_factory.mktemp("faults-delta-gough"), config=DELTA_GOUGH_CONFIG)


def test_every_applicable_row_runs_and_passes(doc: dict) -> None:
    names = [r["scenario"] for r in doc["rows"]]
    assert names == [s.name for s in faults.scenarios() if s.name != "workspace_push"]
    failed = {r["scenario"]: r["failed"] for r in doc["rows"] if not r["pass"]}
    assert failed == {}
    assert doc["machine"] == "delta-gough" and doc["passed"] == len(doc["rows"]) == 35


def test_the_faults_hit_the_rig_s_own_devices(doc: dict) -> None:
    target = Target.of(DELTA_GOUGH_CONFIG)
    rows = {r["scenario"]: r for r in doc["rows"]}
    silent = rows["drive_silent"]
    assert target.silent_node == 12 and not target.is_axis(12)  # leg 2's encoder
    assert silent["detail"]["fault"]["node"] == 12 and silent["measured_cycles"] == silent["bound_cycles"] == 3
    timeout = rows["sdo_timeout"]["detail"]["message"]
    assert "node 11" in timeout and "0x6005:01" in timeout  # leg 1's encoder, its measuring step
    assert rows["bus_off"]["fault"].startswith("bus-off on bus drives")
    assert rows["drive_fault_8611"]["detail"]["fault"]["node"] == target.fault_node == 2
    assert "hexapod" in rows["fk_failure"]["detail"]["fault"]["cause"] and rows["fk_failure"]["measured_cycles"] == 3


def test_the_harmless_rows_compare_with_the_clean_run_and_its_own_traffic(doc: dict) -> None:
    rows = {r["scenario"]: r for r in doc["rows"]}
    # the master's heartbeat on the encoders' bus, which no encoder consumes, is counted by the far side
    # without any injection: the rows count what the injection added on top of it
    for name in ("bad_frames", "fuzz"):
        d = rows[name]["detail"]
        assert d["drive_side_counted_without_injection"] > 0
        assert d["tracking"]["differing_cycles"] == 0 and d["tracking"]["figures_identical"]
    assert rows["fuzz"]["detail"]["drive_side_unexpected"] == rows["fuzz"]["detail"]["frames"] == 1_000_000
