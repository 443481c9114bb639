"""The compiled core is ready before the loop: after `Executive.arm()` no kernel compiles (numba's compile
events and the registry's signature count stay put) through whole runs of every machine, law and platform;
`hilgate run`'s gateway (`build_gateway`, before any bus traffic) has every kernel its cycle calls compiled and
refuses to compile more; the start-up reports what it compiled."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
from numba.core import event as numba_event

from hilgate import compiled
from hilgate.rig.gateway import build_gateway
from hilgate.rig.load import load_rig
from hilgate.rig.sim import SimOptions, build_sim
from hilgate.transport import LoopbackBus
from tests.conftest import CONFIG

pytestmark = pytest.mark.timeout(600)


class CompileEvents(numba_event.Listener):
    """Counts numba's compile events (a compilation of any function, kernel or helper)."""

    def __init__(self) -> None:
        self.n = 0

    def on_start(self, event: numba_event.Event) -> None:
        self.n += 1

    def on_end(self, event: numba_event.Event) -> None:
        pass


RUNS = [("hybrid-pa1.toml", "ct-cartesian"), ("hybrid-pa2.toml", "ct-static"), ("hybrid-pa3.toml", "pid"),
        ("hybrid-pa3.toml", "ct"), ("delta-gough.toml", "joint"), ("delta-gough.toml", "measured")]


@pytest.mark.parametrize(("config", "controller"), RUNS)
def test_no_kernel_compiles_after_arm(tmp_path: Path, config: str, controller: str) -> None:
    sim = build_sim(SimOptions(config=CONFIG / config, controller=controller, duration_s=0.4, out_dir=tmp_path,
                               progress=False, plots=False))
    events = CompileEvents()
    try:
        sim.configure()
        sim.arm()
        before = compiled.compilations()
        with numba_event.install_listener("numba:compile", events):
            sim.run()
            sim.shutdown()
    finally:
        sim.close()
    assert sim.ex.k > 500 and not sim.ex.faults
    assert events.n == 0
    assert compiled.compilations() == before


@pytest.mark.parametrize("config", ["vcan-pa1.toml", "delta-gough.toml"])
def test_the_gateway_of_hilgate_run_has_its_kernels_compiled_before_any_traffic(config: str) -> None:
    rig = load_rig(CONFIG / config)
    buses = {b.name: LoopbackBus(f"compiled-{config}-{b.name}", fd=b.fd) for b in rig.buses}
    try:
        gw = build_gateway(rig, buses)
        task_modules = sys.modules[type(gw.task).__module__].KERNEL_MODULES
        wanted = {*task_modules, "hilgate.fieldbus.kernels"}
        if gw.executive.limit_guard is not None or gw.executive.guards:  # the limit guards' own kernels
            wanted.add("hilgate.guard_kernels")
        kernels = [k for k in compiled.REGISTRY if k.name.rpartition(".")[0] in wanted]
        assert {k.name.rpartition(".")[0] for k in kernels} == wanted
        for k in kernels:
            assert len(k.dispatcher.signatures) >= len(k.signatures), k.name
            assert compiled.is_frozen(k.dispatcher), k.name  # a call matching no signature raises, never compiles
        report = gw.task.compile_report.as_dict()  # type: ignore[attr-defined]
        assert report["kernels"] == len([k for k in kernels if k.name.rpartition(".")[0] in task_modules])
    finally:
        for b in buses.values():
            b.shutdown()
