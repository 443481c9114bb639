"""Test oracle, the plant's per-step work in plain Python (the former numpy operations of plant.friction's
update and of the hybrid plant's checks after a period), which the compiled kernels of plant.kernels are
checked against."""

from __future__ import annotations

import math


def stribeck_limits(velocities: list[float], base: list[float], extra: list[float], neg_inv_v2: list[float]
                    ) -> list[float]:
    """The friction limit of each dof: base + extra exp(v^2 neg_inv_v2) (base: Coulomb + brake)."""
    return [b + x * math.exp(v * v * n) for v, b, x, n in zip(velocities, base, extra, neg_inv_v2, strict=True)]


def step_checks(qpos: list[float], qvel: list[float], warnings: list[int], warnings0: list[int],
                efc_pos: list[float], ne: int, prefilter2: float) -> tuple[int, list[float]]:
    """(result, snapshot): 1 a non-finite state (sum of squares), else 2 a warning counter moved, else 3 the
    equality residuals' sum of squares not <= prefilter2, else 0; the snapshot is qpos then qvel."""
    snapshot = [*qpos, *qvel]
    if not math.isfinite(sum(x * x for x in snapshot)):
        return 1, snapshot
    if warnings != warnings0:
        return 2, snapshot
    if not sum(e * e for e in efc_pos[:ne]) <= prefilter2:
        return 3, snapshot
    return 0, snapshot
