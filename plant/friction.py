"""Plant layer, the dry friction every machine's plant shares: Coulomb friction with a Stribeck breakaway, on
MuJoCo's dry-friction constraint. It must not talk to a bus, read a clock or log; it never raises inside the cycle.

MuJoCo's `frictionloss` of a dof is a friction constraint: the joint sticks while the force it needs stays
below the limit and slides against the limit otherwise, so it models stiction, not only sliding friction.
Its limit is a constant. Real bearings, seals, screws and guides break away at a higher force than they
slide at (the Stribeck effect): the friction falls from the breakaway value f_s at rest to the Coulomb value
f_c within a few multiples of the Stribeck velocity v_s,

    f(v) = f_c + (f_s - f_c) exp(-(v / v_s)^2)

(the viscous part, b v, is MuJoCo's `damping`, integrated implicitly). `StribeckFriction.update()` writes
f(v) of each dof (plus its holding brake, when engaged) into the model's `dof_frictionloss` from the dof's
velocity, before every physics step: the constraint then holds a joint at rest up to f_s and lets it slide
against f(v). The velocity is the one at the start of the step, so the limit lags the motion by one step
(0.25-0.5 ms), short against the milliseconds a Stribeck transition lasts at these v_s.

Why not a Python force callback (`mujoco.set_mjcb_passive`): it is one callback for every model of the
process (both plants of a test run, every plant of a study), its explicit force of a velocity-dependent
friction chatters around v = 0 where the constraint sticks, and it runs in Python inside every step. The cost
of the update is measured by `tests/bench/bench_plant.py --effects default` against `--effects off`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from hilgate.compiled import compile_all
from plant.kernels import stribeck_limits, stribeck_speeds


class StribeckFriction:
    """The Stribeck dry friction of some dofs of a MuJoCo model (the others keep their constant friction).

    Inputs: the dofs (`dofs`, model dof indices), each one's Coulomb friction `coulomb` (N m or N),
    breakaway friction `breakaway` (>= coulomb) and Stribeck velocity `stribeck_velocity` (rad/s or m/s, > 0);
    `set_brake(k, force)`: an additional constant friction on dof k (index into `dofs`; a holding brake).
    Output: the model's `dof_frictionloss` of those dofs, written by `update()`.
    Cycle methods (never raise): `update()`, `set_brake()`.
    """

    __slots__ = ("_frictionloss", "_qvel", "dofs", "coulomb", "_base", "_extra", "_neg_inv_v2", "_work")

    def __init__(self, model: Any, data: Any, dofs: Sequence[int], *, coulomb: Sequence[float],
                 breakaway: Sequence[float], stribeck_velocity: Sequence[float]) -> None:
        n = len(dofs)
        fc = np.asarray(coulomb, dtype=float)
        fs = np.asarray(breakaway, dtype=float)
        vs = np.asarray(stribeck_velocity, dtype=float)
        if fc.shape != (n,) or fs.shape != (n,) or vs.shape != (n,):
            raise ValueError(f"Stribeck friction: {n} dofs need {n} values of each parameter")
        if np.any(fc < 0.0) or np.any(fs < fc) or np.any(vs <= 0.0):
            raise ValueError("Stribeck friction: needs coulomb >= 0, breakaway >= coulomb, stribeck_velocity > 0")
        # views of the model's and the data's own arrays (MuJoCo never reallocates them): no attribute lookup
        # through the bindings inside the cycle
        self._frictionloss = model.dof_frictionloss
        self._qvel = data.qvel
        self.dofs = np.asarray(dofs, dtype=np.int64)
        self.coulomb = fc
        self._base = fc.copy()  # Coulomb + brake
        self._extra = fs - fc
        self._neg_inv_v2 = -1.0 / (vs * vs)
        self._work = np.zeros(n)  # the Stribeck term of each dof, in place
        compile_all(("plant.kernels",))  # before any cycle

    def limit(self, velocity: np.ndarray) -> np.ndarray:
        """The friction limit f(v) + brake of each dof at the given velocities (evaluation, tests)."""
        v = np.asarray(velocity, dtype=float)
        return self._base + self._extra * np.exp(v * v * self._neg_inv_v2)

    def set_brake(self, k: int, force: float) -> None:
        """Cycle. A constant friction `force` added on dof k (0 = none) from the next update()."""
        self._base[k] = self.coulomb[k] + force

    def update(self) -> None:
        """Cycle. The friction limits of the dofs from their velocities now (before a physics step): the
        compiled halves of plant.kernels around numpy's exponential, bit for bit `limit` (about 2 us;
        tests/bench/bench_plant.py --effects)."""
        w = self._work
        stribeck_speeds(self._qvel, self.dofs, self._neg_inv_v2, w)
        np.exp(w, out=w)
        stribeck_limits(w, self.dofs, self._extra, self._base, self._frictionloss)
