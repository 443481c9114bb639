"""Machines layer, the registry: the gateway half of every machine plug-in, by the rig file's `[rig] kind`.

A machine's modules are imported when a rig of its kind is loaded, not before: a run of one machine does not
pay for importing (and, without cached bytecode, compiling) the other's. The far halves (plants) are
registered separately, in `hilgate.rig.far_side`, so that the gateway never imports simulation code.
"""

from __future__ import annotations

from hilgate.errors import ConfigError
from hilgate.machines.base import Machine

KINDS: tuple[str, ...] = ("hybrid", "delta-gough")  # every machine kind there is, in the order they are listed
_LOADED: dict[str, Machine] = {}


def _import(kind: str) -> Machine:
    if kind == "hybrid":
        from hilgate.machines.hybrid.machine import MACHINE as hybrid

        return hybrid
    if kind == "delta-gough":
        from hilgate.machines.delta_gough.machine import MACHINE as delta_gough

        return delta_gough
    raise ConfigError(f"unknown machine kind {kind!r} (known: {', '.join(KINDS)})")


def machine(kind: str) -> Machine:
    """The plug-in of a rig kind (its modules imported at the first call); ConfigError naming the kinds there
    are."""
    m = _LOADED.get(kind)
    if m is None:
        m = _LOADED[kind] = _import(kind)
    return m
