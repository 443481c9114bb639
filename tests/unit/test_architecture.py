"""The shape of the code: no import cycle among the project's modules (imports inside functions and under
TYPE_CHECKING count), no module over 800 lines, no class over 400 lines, the gateway side (`hilgate run`)
imports no simulation code, and a rig of one machine nothing of the other's. Each test reads the source (ast)
or a fresh interpreter's sys.modules and fails on any new violation, naming it.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("hilgate", "drives", "plant")
MAX_MODULE_LINES = 800
MAX_CLASS_LINES = 400


def _fresh_interpreter(code: str) -> subprocess.CompletedProcess[str]:
    """Run `code` in a new interpreter in the repository (what it imports is its own), raising if it fails."""
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


def _imports(name: str, path: Path, known: set[str]) -> set[str]:
    """The project modules `name` imports, anywhere in its source (a package counts as its __init__)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    is_package = path.name == "__init__.py"
    out: set[str] = set()

    def add(target: str) -> None:
        while target and target not in known:
            target = target.rpartition(".")[0]
        if target and target != name:
            out.add(target)

    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                add(alias.name)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name if is_package else name.rpartition(".")[0]
                for _ in range(node.level - 1):
                    base = base.rpartition(".")[0]
                mod = f"{base}.{node.module}" if node.module else base
            else:
                mod = node.module or ""
            for alias in node.names:
                full = f"{mod}.{alias.name}"
                add(full if full in known else mod)
    return out


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_no_import_cycle_among_the_project_modules() -> None:
    modules = _modules()
    known = set(modules)
    graph = {name: _imports(name, path, known) for name, path in modules.items()}
    assert _cycles(graph) == []


def test_a_cycle_is_found_when_there_is_one() -> None:
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_no_module_over_800_lines_and_no_class_over_400() -> None:
    too_long = []
    for name, path in _modules().items():
        source = path.read_text()
        lines = source.count("\n")
        if lines > MAX_MODULE_LINES:
            too_long.append(f"module {name}: {lines} lines")
        for node in ast.walk(ast.parse(source)):
            if isinstance(node, ast.ClassDef) and node.end_lineno is not None:
                n = node.end_lineno - node.lineno + 1
                if n > MAX_CLASS_LINES:
                    too_long.append(f"class {name}.{node.name}: {n} lines")
    assert too_long == []


@pytest.mark.parametrize("config", ["vcan-pa1.toml", "delta-gough.toml"])
def test_hilgate_run_imports_no_simulation_code(config: str) -> None:
    """`hilgate run` (through the command line's module and its parser) builds and starts the gateway of a rig
    (here against in-process buses where nothing answers: it gives up at boot, exit 1) without loading the
    emulated drives, the plants or MuJoCo: checked in a fresh interpreter through sys.modules."""
    code = ("import sys\n"
            "from hilgate import cli, service\n"
            "cli.build_parser()  # every command's options, as `hilgate run` builds them\n"
            "from hilgate.transport import LoopbackBus\n"
            "def opener(interface, channel, *, fd, **kw):\n"
            "    return LoopbackBus('arch-' + channel, fd=fd)\n"
            f"code = service.run_gateway('config/{config}', clock='lockstep', bus_opener=opener,\n"
            "                           overrides={'executive': {'boot_timeout_s': 0.02},\n"
            "                                      'bus': {'interface': 'unix'}},\n"
            "                           install_signals=False)\n"
            "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('drives', 'plant', 'mujoco')\n"
            "             or m in ('hilgate.rig.far_side', 'hilgate.rig.sim', 'hilgate.emulation'))\n"
            "print(code, ','.join(bad))\n")
    out = _fresh_interpreter(code)
    assert out.stdout.split() == ["1"], out.stdout + out.stderr


@pytest.mark.parametrize(("config", "other"), [("hybrid-pa1.toml", ("hilgate.machines.delta_gough", "plant.delta")),
                                               ("delta-gough.toml", ("hilgate.machines.hybrid", "plant.hybrid"))])
def test_a_rig_of_one_machine_imports_nothing_of_the_other(config: str, other: tuple[str, ...]) -> None:
    """Loading a rig, its machine plug-in and its far side (plant) imports no module of the other machine:
    the registries import a machine when a rig of its kind asks for it (fresh interpreter, sys.modules)."""
    code = ("import sys\n"
            "from hilgate.rig.far_side import far_side_of\n"
            "from hilgate.rig.load import load_rig\n"
            "from hilgate.machines.registry import KINDS, machine\n"
            f"rig = load_rig('config/{config}')\n"
            "assert machine(rig.rig.kind).kind == rig.rig.kind and rig.rig.kind in KINDS\n"
            "far_side_of(rig.rig.kind)\n"
            f"print(sorted(m for m in sys.modules if m.startswith({other!r})))\n")
    out = _fresh_interpreter(code)
    assert out.stdout.split() == ["[]"], out.stdout + out.stderr


def test_every_machine_kind_is_known_to_both_registries_and_an_unknown_one_is_named() -> None:
    from hilgate.errors import ConfigError
    from hilgate.machines.registry import KINDS, machine
    from hilgate.rig.far_side import far_side_of

    for kind in KINDS:
        assert machine(kind).kind == kind
        assert far_side_of(kind) is not None
    with pytest.raises(ConfigError, match=r"'lathe'.*hybrid, delta-gough"):
        machine("lathe")
    with pytest.raises(ConfigError, match=r"'lathe'"):
        far_side_of("lathe")


def test_the_command_lines_parser_imports_only_what_every_command_needs() -> None:
    """Building the parser (every command's options) imports no simulation, kernels, telemetry stack or
    Foxglove encoders: those are imported by the commands (and hooks) that use them (fresh interpreter)."""
    code = ("import sys\n"
            "from hilgate import cli\n"
            "cli.build_parser()\n"
            "heavy = ('drives', 'plant', 'mujoco', 'numba', 'pinocchio', 'zenoh', 'matplotlib', 'hilgate.telemetry',\n"
            "         'hilgate.viz_messages', 'hilgate.scene', 'hilgate.rig.sim', 'hilgate.compiled')\n"
            "print(sorted(m for m in sys.modules if m.startswith(heavy)))\n")
    out = _fresh_interpreter(code)
    assert out.stdout.split() == ["[]"], out.stdout + out.stderr
