"""The fault campaign on the hybrid robot (config/hybrid-pa1.toml), one test per row of its table: each asserts
the reaction and its bound in cycles of simulated time (lockstep: deterministic), and the drive-side or
gateway-side facts behind it.

The scenarios live in `hilgate.campaign.scenarios` (also run by `hilgate faults`); these tests run them one by
one through the campaign's harness on a short trajectory (the robot moves from about cycle 210; faults are
injected at cycle 300, mid-motion). The nodes and buses are the rig's: the middle axis (node 5, bus leg2)
takes the single-drive faults.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from hilgate.campaign import faults
from hilgate.campaign.harness import Harness
from hilgate.campaign.rows import Row
from hilgate.campaign.scenarios import communication, configuration, drive, frames, motion, records, telemetry, timing
from hilgate.campaign.target import DEFAULT_CONFIG, Target
from hilgate.machines.hybrid.task import HybridMotionTask

pytestmark = pytest.mark.timeout(300)

TARGET = Target.of(DEFAULT_CONFIG)
# the task's tolerance for starting on the ramp it planned before enabling, and one encoder count
JUMP_BOUND_DEG = (math.degrees(HybridMotionTask.PREPARED_TOLERANCE_RAD)
                  + 360.0 / TARGET.rig.drive_defaults.counts_per_turn + 1e-9)


@pytest.fixture(scope="module")
def harness(tmp_path_factory: pytest.TempPathFactory) -> Harness:
    """One harness per module: its clean reference run is shared by the rows that compare with it."""
    return Harness(TARGET, tmp_path_factory.mktemp("faults"))


def _ok(row: Row) -> None:
    assert row.passed, (row.fault, row.failed_checks(), row.detail)


def test_the_rig_s_roles_are_the_middle_axis_and_its_bus() -> None:
    assert (TARGET.fault_node, TARGET.fault_bus, TARGET.silent_node, TARGET.events_node) == (5, "leg2", 5, 3)
    assert TARGET.sdo_abort == (4, 0x6072, 0) and TARGET.sdo_timeout == (7, 0x6060, 0)


# -- a drive stops answering mid-motion -----------------------------------------------------------------------
def test_a_silent_drive_is_detected_within_3_cycles_and_every_axis_stops(harness: Harness) -> None:
    row = harness.row(communication.silent_node())
    _ok(row)
    assert row.measured_cycles == 3 == row.bound_cycles  # the configured missing_tpdo_cycles
    assert row.detail["fault"]["source"] == "tpdo" and row.detail["fault"]["node"] == 5
    assert "node 5" in row.detail["fault"]["cause"]
    assert row.detail["all_drives_stopped_after_cycles"] <= 4  # the quick stop RPDO is applied at the next SYNC


# -- the gateway killed or frozen, and restarted ---------------------------------------------------------------
def test_killed_gateway_every_drive_applies_0x6007_within_its_sync_timeout(harness: Harness) -> None:
    row = harness.row(communication.gateway_killed())
    _ok(row)
    assert set(row.detail["reaction_cycles_by_node"]) == set(range(1, 10))
    assert max(row.detail["reaction_cycles_by_node"].values()) <= 3  # 3 x 0x1006
    # the heartbeat consumer (0x1016, 60 ms = 120 cycles) fires too, within its time
    assert max(row.detail["heartbeat_loss_cycles"].values()) <= row.detail["heartbeat_consumer_cycles"] + 1


def test_frozen_gateway_drives_react_and_the_resumed_gateway_does_not_re_enable(harness: Harness) -> None:
    row = harness.row(communication.gateway_frozen(frozen_cycles=40))
    _ok(row)
    assert row.detail["detected_after_resume_cycles"] == 0
    assert row.checks["no drive re-enabled after resuming"]


@pytest.mark.parametrize("option", [3, 1])
def test_restarted_gateway_refuses_to_enable_without_an_explicit_reset(harness: Harness, option: int) -> None:
    row = harness.row(communication.gateway_restart(option))
    _ok(row)
    assert row.measured_cycles == 0  # no drive enabled before the reset
    assert "explicit reset" in row.detail["refusal"]
    states = row.detail["drive_states_before_restart"]
    if option == 1:
        assert all(s == "FAULT" for s in states)
    assert row.detail["pending_after_reset"] == []
    assert row.detail["jump_deg"] <= JUMP_BOUND_DEG  # the ramp starts at the measured pose


def test_rpdos_stopped_with_sync_going_on_time_out_on_every_drive_at_its_event_timer(harness: Harness) -> None:
    row = harness.row(communication.rpdo_loss())
    _ok(row)
    timer = round(communication.RPDO_TIMEOUT_MS * 1e-3 / 0.0005)  # 10 ms at 2 kHz
    assert row.detail["timeout_cycles_by_node"] == dict.fromkeys(range(1, 10), timer)
    assert row.measured_cycles == row.bound_cycles == timer
    assert all(f["code"] == 0x8250 for f in row.detail["faults"])


# -- a drive reports a fault ---------------------------------------------------------------------------------
@pytest.mark.parametrize("code", [0x8611, 0x3310, 0x5441])
def test_a_drive_fault_is_decoded_recorded_and_the_others_stop_within_2_cycles(harness: Harness, code: int) -> None:
    row = harness.row(drive.drive_fault(code))
    _ok(row)
    assert row.measured_cycles is not None and row.measured_cycles <= 2
    assert row.detail["fault"]["code"] == code and row.detail["fault"]["node"] == 5
    assert row.detail["emcy_name"].lower() in row.detail["fault"]["cause"].lower()


# -- frames lost, delayed, reordered, duplicated -------------------------------------------------------------
def test_one_percent_loss_is_tolerated_and_counted_and_no_stale_command_is_applied(harness: Harness) -> None:
    row = harness.row(frames.frame_loss(0.01))
    _ok(row)
    d = row.detail
    assert d["expected_fault_cycle"] is None and not d["faults"]
    assert sum(d["dropped"].values()) > 50  # the loss really happened
    assert d["applied"]["stale"] == d["applied"]["doubled"] == d["applied"]["mismatch"] == 0
    assert d["applied"]["holds"] > 0  # lost RPDOs and SYNCs: the drives held their torque
    assert d["missed_tpdo_expected"] == d["missed_tpdo_counted"] == d["counter_deltas"]["ex_tpdo_missed"] > 0


def test_ten_percent_loss_is_beyond_the_tolerance_and_quick_stops_when_it_is_exceeded(harness: Harness) -> None:
    row = harness.row(frames.frame_loss(0.10))
    _ok(row)
    d = row.detail
    assert d["fault_cycle"] == d["expected_fault_cycle"] is not None
    assert d["faults"][0]["source"] in ("tpdo", "tpdo-loss")
    assert d["applied"]["stale"] == d["applied"]["mismatch"] == 0


def test_delayed_reordered_duplicated_frames_apply_no_stale_or_doubled_command(harness: Harness) -> None:
    row = harness.row(frames.frame_disorder())
    _ok(row)
    d = row.detail
    assert d["injected"]["delay"]["tpdo"] > 0 and d["injected"]["delay"]["rpdo"] > 0
    assert d["injected"]["duplicate"]["rpdo"] > 0 and d["injected"]["duplicate"]["sync"] > 0
    assert d["applied"]["stale"] == d["applied"]["doubled"] == d["applied"]["mismatch"] == 0
    assert d["late_tpdo_expected"] == d["late_tpdo_counted"] > 0


# -- malformed frames ----------------------------------------------------------------------------------------
def test_malformed_and_unknown_frames_are_counted_dropped_and_change_nothing(harness: Harness) -> None:
    row = harness.row(frames.bad_frames())
    _ok(row)
    d = row.detail
    assert d["frames"] > 10_000
    assert d["gateway_counted"] == d["frames"]
    assert d["drive_side_counted"] == d["drive_side_expected"]
    assert d["tracking"]["differing_cycles"] == 0 and d["tracking"]["figures_identical"]


# -- SDO abort or timeout during configuration ---------------------------------------------------------------
def test_an_sdo_abort_during_configuration_is_reported_and_nothing_enables(harness: Harness) -> None:
    row = harness.row(configuration.sdo_failure(abort=True))  # node 4, 0x6072, abort 0x06090030
    _ok(row)
    assert row.detail["error"] == "SdoAbortedError"
    assert "0x06090030" in row.detail["message"] and "0x6072" in row.detail["message"]
    assert "node 4" in row.detail["message"]


def test_an_sdo_timeout_during_configuration_is_reported_and_nothing_enables(harness: Harness) -> None:
    row = harness.row(configuration.sdo_failure(abort=False))  # node 7, 0x6060
    _ok(row)
    assert row.detail["error"] == "HilgateTimeoutError" and "0x6060" in row.detail["message"]


# -- bus-off, ENOBUFS ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["bus-off", "ENOBUFS"])
def test_bus_errors_are_detected_within_a_cycle_quick_stop_and_nothing_stale_follows(harness: Harness,
                                                                                      kind: str) -> None:
    row = harness.row(communication.bus_error(kind))
    _ok(row)
    assert row.measured_cycles is not None and row.measured_cycles <= 1
    assert row.detail["send_errors"] > 0
    assert row.detail["rpdos_after_recovery"] > 0 and row.detail["bad_rpdos"] == 0


# -- executive overruns --------------------------------------------------------------------------------------
def test_n_consecutive_overruns_quick_stop_and_n_minus_1_do_not(harness: Harness) -> None:
    row = harness.row(timing.overruns())
    _ok(row)
    assert row.measured_cycles == row.bound_cycles == 20
    assert row.detail["overruns_total"] >= 19 + 20
    assert row.detail["fault"]["source"] == "overrun"


# -- Zenoh peer down or slow ---------------------------------------------------------------------------------
@pytest.mark.parametrize("slow", [False, True])
def test_zenoh_peer_down_or_slow_leaves_control_unchanged_and_counts_drops(harness: Harness, slow: bool) -> None:
    row = harness.row(telemetry.zenoh_peer(slow=slow))
    _ok(row)
    t = row.detail["telemetry"]
    assert row.measured_cycles == 0
    if slow:
        assert t["samples_dropped"] > 0


# -- invalid configurations ----------------------------------------------------------------------------------
@pytest.mark.parametrize("case", range(configuration.N_INVALID_CASES))
def test_an_invalid_configuration_is_refused_before_any_bus_traffic_naming_the_field(harness: Harness,
                                                                                      case: int) -> None:
    row = harness.row(configuration.invalid_config(case))
    _ok(row)
    field = configuration.invalid_cases(TARGET)[case].field
    assert len(row.detail["errors"]) == 2 and all(field in e for e in row.detail["errors"])


# -- limits, kinematics, NaN -----------------------------------------------------------------------------------
def test_a_push_out_of_the_workspace_quick_stops_before_the_limit(harness: Harness) -> None:
    row = harness.row(motion.workspace_push())
    _ok(row)
    d = row.detail
    assert d["guarded_quick_stop_cycle"] < d["unguarded_crossing_cycle"]
    assert d["fault"]["source"] == "limits"
    # without the guards the gateway noticed only after the crossing, through the forward kinematics
    assert d["unguarded_first_fault"]["cycle"] > d["fault"]["cycle"]


def test_non_converging_forward_kinematics_quick_stops_and_no_nan_reaches_a_drive(harness: Harness) -> None:
    row = harness.row(motion.fk_failure())
    _ok(row)
    assert row.measured_cycles == 3  # fk_failures_max consecutive failures are tolerated
    assert row.detail["fault"]["source"] == "fk"


def test_a_nan_torque_never_reaches_a_drive(harness: Harness) -> None:
    row = harness.row(motion.nan_torque())
    _ok(row)
    assert row.measured_cycles == 0


@pytest.mark.parametrize("kind", ["nan", "diverge"])
def test_a_plant_nan_or_divergence_is_a_plant_fault_in_the_same_cycle(harness: Harness, kind: str) -> None:
    row = harness.row(motion.plant_fault(kind))
    _ok(row)
    assert row.measured_cycles == 0
    assert row.detail["fault"]["source"] == "plant"


# -- re-enabling, recording ----------------------------------------------------------------------------------
def test_re_enabling_needs_an_explicit_reset_and_restarts_from_the_measured_pose(harness: Harness) -> None:
    row = harness.row(drive.reenable())
    _ok(row)
    assert "explicit reset" in row.detail["refusal"] and "node 5" in row.detail["refusal"]
    assert row.detail["jump_deg"] <= JUMP_BOUND_DEG


def test_every_fault_and_reaction_is_recorded_in_the_run_record_and_as_a_zenoh_event(harness: Harness) -> None:
    row = harness.row(telemetry.fault_events())
    _ok(row)
    assert row.detail["zenoh_fault_events"] and row.detail["zenoh_reactions"]


def test_a_sigkill_loses_at_most_the_open_batch_and_the_reader_says_so(harness: Harness) -> None:
    row = harness.row(records.record_after_sigkill())
    _ok(row)
    assert row.measured_cycles is not None and row.bound_cycles is not None
    assert 0 <= row.measured_cycles < row.bound_cycles
    assert row.detail["rows_on_disk"] % row.detail["batch_rows"] == 0


# -- the campaign document -----------------------------------------------------------------------------------
def test_run_campaign_writes_the_json_table_and_its_markdown_copy(tmp_path: Path) -> None:
    doc = faults.run_campaign(tmp_path, only=["drive_fault_8611", "invalid_config_4", "sdo_timeout"])
    on_disk = json.loads((tmp_path / "faults.json").read_text())
    assert on_disk["rows"] == json.loads(json.dumps(doc["rows"], default=str))
    assert [r["scenario"] for r in doc["rows"]] == ["drive_fault_8611", "sdo_timeout", "invalid_config_4"]
    for r in doc["rows"]:
        assert {"fault", "reaction", "measured_cycles", "bound_cycles", "pass"} <= set(r)
        assert r["pass"] is True
    md = (tmp_path / "faults.md").read_text()
    table = [line for line in md.splitlines() if line[:3] in ("| 1", "| 2", "| 3")]
    assert len(table) == 3 and all(line.endswith("| pass |") for line in table)
    assert "following error" in md
