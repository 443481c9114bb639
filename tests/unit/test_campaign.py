"""The fault campaign's shape, without running a rig: the scenario table (unique names, families, which
machines a scenario applies to), the machine-specific roles a target derives from each rig file, the harness's
handling of a scenario that raises, and the layering (no library module imports the campaign)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from hilgate.campaign import faults
from hilgate.campaign import target as target_module
from hilgate.campaign.harness import Harness
from hilgate.campaign.scenario import Outcome, Scenario, Step, Trial
from hilgate.campaign.target import DEFAULT_CONFIG, Target
from hilgate.errors import ConfigError
from hilgate.paths import CONFIG_DIR

ROOT = Path(__file__).resolve().parents[2]
HYBRID = Target.of(DEFAULT_CONFIG)
DELTA = Target.of(CONFIG_DIR / "delta-gough.toml")


def test_the_table_has_36_uniquely_named_scenarios_by_family() -> None:
    table = faults.scenarios()
    names = [s.name for s in table]
    assert len(names) == 36 == len(set(names))
    assert {s.family for s in table} == {"communication", "frames", "drive", "configuration", "timing", "motion",
                                         "telemetry", "records"}
    assert all(s.measure is not None for s in table)


def test_only_the_workspace_push_is_for_the_hybrid_alone() -> None:
    assert [s.name for s in faults.applicable(HYBRID)] == [s.name for s in faults.scenarios()]
    assert {s.name for s in faults.scenarios()} - {s.name for s in faults.applicable(DELTA)} == {"workspace_push"}


def test_the_roles_come_from_the_rig() -> None:
    assert (DELTA.fault_node, DELTA.fault_bus, DELTA.events_node) == (2, "drives", 3)
    assert DELTA.silent_node == 12 and not DELTA.is_axis(DELTA.silent_node)  # an encoder: leg 2
    assert DELTA.sdo_abort == (1, 0x6072, 0) and DELTA.sdo_timeout == (11, 0x6005, 1)
    assert DELTA.bus_of(DELTA.silent_node) == "metrology" and DELTA.nodes_on("drives") == (1, 2, 3)
    assert HYBRID.profile.push is not None and DELTA.profile.push is None


def test_a_machine_without_a_campaign_profile_is_refused_naming_its_kind(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delitem(target_module.PROFILES, "delta-gough")
    with pytest.raises(ConfigError, match="no fault-campaign profile for machine kind 'delta-gough'"):
        Target.of(CONFIG_DIR / "delta-gough.toml")


class _Boom(Step):
    label, expect, then = "boom", (), "stop"

    def __call__(self, trial: Trial) -> None:
        raise RuntimeError("a broken scenario")


class _Refused(Step):
    label, expect, then = "refused", (ValueError,), "continue"

    def __call__(self, trial: Trial) -> None:
        raise ValueError("refused, as declared")


def _scenario(*steps: Step) -> Scenario:
    return Scenario(name="probe", family="test", fault="f", reaction="r", bound=0, steps=steps, finish="none",
                    measure=lambda t: Outcome(measured=0, checks={"raised": "refused" in t.raised}))


def test_a_scenario_that_raises_is_a_failed_row_and_a_declared_raise_is_recorded(tmp_path: Path) -> None:
    harness = Harness(HYBRID, tmp_path)
    row = harness.row(_scenario(_Boom()))
    assert not row.passed and row.checks == {"scenario ran": False} and "a broken scenario" in row.detail["error"]
    row = harness.row(_scenario(_Refused()))
    assert row.passed and row.checks == {"raised": True}


def _imports(path: Path) -> set[str]:
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            out.add(node.module)
    return out


def test_no_library_module_imports_the_campaign() -> None:
    """Only the command line (inside its `faults` and `compare` commands) reaches into hilgate.campaign."""
    offenders = []
    for pkg in ("hilgate", "drives", "plant"):
        for path in (ROOT / pkg).rglob("*.py"):
            rel = path.relative_to(ROOT).as_posix()
            if rel.startswith("hilgate/campaign/") or rel == "hilgate/cli.py":
                continue
            if any(m == "hilgate.campaign" or m.startswith("hilgate.campaign.") for m in _imports(path)):
                offenders.append(rel)
    assert offenders == []
