"""Campaign layer, the fault campaign (`hilgate faults`): the table of scenarios in order, and `run_campaign`,
which runs every scenario that applies to the rig's machine through the one harness and writes faults.json and
faults.md. The scenarios run in groups that share no reference run (a scenario with those it shares a reference
with), independent of each other: the groups go to hilgate.campaign.parallel (local cores by default, a Dask
cluster with `scheduler`), and the table is the same whatever the number of workers. The faults go into the
emulated devices, the in-process buses, the plant, the executive or the configuration
(`hilgate.campaign.scenarios`); every reaction is measured in cycles of simulated time (lockstep), so every bound
is deterministic, and checked drive-side where a row asks what a drive does.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from hilgate.campaign.harness import Harness
from hilgate.campaign.parallel import Report, RunSpec, default_workers, run_specs
from hilgate.campaign.rows import Row, markdown
from hilgate.campaign.scenario import Scenario
from hilgate.campaign.scenarios.communication import (
    bus_error,
    gateway_frozen,
    gateway_killed,
    gateway_restart,
    rpdo_loss,
    silent_node,
)
from hilgate.campaign.scenarios.configuration import N_INVALID_CASES, invalid_config, sdo_failure
from hilgate.campaign.scenarios.drive import CODES, drive_fault, reenable
from hilgate.campaign.scenarios.frames import bad_frames, frame_disorder, frame_loss, fuzz
from hilgate.campaign.scenarios.motion import fk_failure, nan_torque, plant_fault, workspace_push
from hilgate.campaign.scenarios.records import record_after_sigkill
from hilgate.campaign.scenarios.telemetry import fault_events, zenoh_peer
from hilgate.campaign.scenarios.timing import overruns
from hilgate.campaign.target import DEFAULT_CONFIG, Target

FUZZ_FRAMES = 1_000_000


def scenarios(*, fuzz_frames: int = FUZZ_FRAMES) -> list[Scenario]:
    """Every scenario of the campaign, in the order of its table (whatever the machine; see `applicable`)."""
    return [
        silent_node(), gateway_killed(), gateway_frozen(), gateway_restart(3), gateway_restart(1), rpdo_loss(),
        *(drive_fault(code) for code in CODES),
        frame_loss(0.01), frame_loss(0.10), frame_disorder(), bad_frames(),
        sdo_failure(abort=True), sdo_failure(abort=False), bus_error("bus-off"), bus_error("ENOBUFS"),
        overruns(), zenoh_peer(slow=False), zenoh_peer(slow=True),
        *(invalid_config(i) for i in range(N_INVALID_CASES)),
        workspace_push(), fk_failure(), nan_torque(), plant_fault("nan"), plant_fault("diverge"), reenable(),
        fault_events(), record_after_sigkill(), fuzz(total_frames=fuzz_frames),
    ]


def applicable(target: Target, *, fuzz_frames: int = FUZZ_FRAMES) -> list[Scenario]:
    """The campaign's scenarios that apply to the target's machine, in table order."""
    return [s for s in scenarios(fuzz_frames=fuzz_frames) if s.applies_to(target)]


def groups(scenarios: Sequence[Scenario]) -> list[list[str]]:
    """The scenarios' names in groups that share no reference run, in table order (a group in the order of its
    first scenario, its scenarios in table order): each group runs on one harness, its references once."""
    out: list[tuple[set[str], list[str]]] = []
    for s in scenarios:
        refs = {r.name for r in s.references}
        joined = [g for g in out if refs & g[0]]
        if not joined:
            out.append((refs, [s.name]))
            continue
        first = joined[0]
        first[0].update(refs)
        first[1].append(s.name)
        for g in joined[1:]:  # a scenario whose references tie two groups together merges them
            first[0].update(g[0])
            first[1].extend(g[1])
            out.remove(g)
    order = {s.name: i for i, s in enumerate(scenarios)}
    return [sorted(names, key=order.__getitem__) for _refs, names in out]


def run_group(*, config: str, work: str, names: list[str], fuzz_frames: int,
              overrides: dict[str, dict[str, Any]] | None = None) -> list[dict[str, Any]]:
    """The rows of the named scenarios, run in table order on one harness (what a worker runs)."""
    target = Target.of(config, overrides=overrides)
    harness = Harness(target, work)
    by_name = {s.name: s for s in applicable(target, fuzz_frames=fuzz_frames)}
    rows = []
    for name in names:
        t = time.perf_counter()
        d = harness.row(by_name[name]).as_dict()
        d["wall_s"] = round(time.perf_counter() - t, 2)
        rows.append(d)
    return rows


def run_campaign(out_dir: str | Path, *, config: str | Path = DEFAULT_CONFIG, only: Sequence[str] | None = None,
                 fuzz_frames: int = FUZZ_FRAMES, progress: Callable[[str, dict[str, Any]], None] | None = None,
                 overrides: dict[str, dict[str, Any]] | None = None, workers: int | None = None,
                 scheduler: str | None = None, report: Report | None = None) -> dict[str, Any]:
    """Run the fault campaign on the rig file `config`; write out_dir/faults.json and out_dir/faults.md; return
    the JSON document.

    `{"rows": [{"fault", "reaction", "measured_cycles", "bound_cycles", "pass", "relation", "scenario",
    "checks", "failed", "detail", "wall_s"}, ...], "passed", "failed", "wall_s", "config", "machine",
    "cycle_s", "groups", "parallel"}`. Every scenario that applies to the machine runs (`only`: those named, see
    `scenarios()`); a scenario that raises becomes a failed row with the error, and so does every scenario of a
    group whose worker died twice. `overrides`: rig-file overrides of every scenario's rig (`--set`; a
    scenario's own come on top). The groups (`groups`) run on `workers` local processes (default: the cores; 1:
    one after the other in this process) or on the Dask cluster at `scheduler` (its workers must import hilgate
    and see out_dir); `report` hears a worker's death. `progress(name, row)` is called for each row in table
    order once its group is done. Every run writes its own directory under out_dir/runs. Raises ConfigError for
    a bad rig file; never raises for a failing row.
    """
    out = Path(out_dir)
    target = Target.of(config, overrides=overrides)
    chosen = [s for s in applicable(target, fuzz_frames=fuzz_frames) if only is None or s.name in only]
    (out / "runs").mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    specs = [RunSpec(f"faults-{names[0]}", run_group, {"config": str(target.config), "work": str(out / "runs"),
                                                        "names": names, "fuzz_frames": fuzz_frames,
                                                        "overrides": overrides})
             for names in groups(chosen)]
    by_name: dict[str, dict[str, Any]] = {}
    for spec, outcome in zip(specs, run_specs(specs, workers=workers, scheduler=scheduler, report=report),
                             strict=True):
        if outcome.ok:
            by_name.update((d["scenario"], d) for d in outcome.result)
            continue
        for name in spec.kwargs["names"]:
            by_name[name] = Row(fault=name, reaction="(the scenario's run failed)", measured_cycles=None,
                                bound_cycles=None, checks={"scenario ran": False},
                                detail={"error": outcome.error}, scenario=name).as_dict()
    rows = [by_name[s.name] for s in chosen]
    if progress is not None:
        for s, d in zip(chosen, rows, strict=True):
            progress(s.name, d)
    doc = {"rows": rows, "passed": sum(r["pass"] for r in rows), "failed": sum(not r["pass"] for r in rows),
           "wall_s": round(time.perf_counter() - t0, 1), "config": str(target.config), "machine": target.kind,
           "cycle_s": target.period_s, "groups": len(specs),
           "parallel": {"workers": default_workers() if workers is None else workers, "scheduler": scheduler}}
    out.mkdir(parents=True, exist_ok=True)
    (out / "faults.json").write_text(json.dumps(doc, indent=1, default=str))
    (out / "faults.md").write_text(markdown(doc))
    return doc
