"""The compiled per-step work of the plants (plant.kernels) against its oracle (tests/oracles/plant_step.py):
the Stribeck friction limits (to 1e-12, and bit for bit the former numpy formula, `StribeckFriction.limit`,
as update() writes them into the model) and the checks after a period (the snapshot, and which check trips
first, on finite, non-finite, moved-warning and open-constraint cases)."""

from __future__ import annotations

import math

import mujoco
import numpy as np

from plant.friction import StribeckFriction
from plant.kernels import STEP_CONSTRAINT, STEP_NONFINITE, STEP_OK, STEP_WARNING, step_checks
from tests.oracles import plant_step as oracle


def _model(nv: int) -> tuple[mujoco.MjModel, mujoco.MjData]:
    joints = "".join('<body><joint type="hinge" axis="0 0 1" frictionloss="0.1"/><geom size="0.1"/></body>'
                     for _ in range(nv))
    m = mujoco.MjModel.from_xml_string(f"<mujoco><worldbody>{joints}</worldbody></mujoco>")
    return m, mujoco.MjData(m)


def test_the_friction_update_is_the_oracle_and_bit_for_bit_the_former_formula() -> None:
    rng = np.random.default_rng(3)
    m, d = _model(12)
    dofs = [0, 2, 3, 7, 8, 11]
    fc = rng.uniform(0.01, 0.2, len(dofs))
    f = StribeckFriction(m, d, dofs, coulomb=fc.tolist(), breakaway=(fc * rng.uniform(1.0, 2.0, len(dofs))).tolist(),
                         stribeck_velocity=rng.uniform(0.005, 0.05, len(dofs)).tolist())
    f.set_brake(2, 0.3)
    untouched = [v for v in range(12) if v not in dofs]
    for scale in (0.0, 1e-4, 1e-2, 0.03, 0.3, 10.0):
        for _ in range(300):
            d.qvel[:] = rng.normal(scale=scale, size=12)
            f.update()
            got = m.dof_frictionloss[dofs]
            assert np.array_equal(got, f.limit(d.qvel[dofs]))  # the former numpy operations, same bits
            want = oracle.stribeck_limits(d.qvel[dofs].tolist(), f._base.tolist(), f._extra.tolist(),
                                          f._neg_inv_v2.tolist())
            assert np.allclose(got, want, rtol=1e-12, atol=0.0)
            assert np.all(m.dof_frictionloss[untouched] == 0.1)


def test_step_checks_are_the_oracle() -> None:
    rng = np.random.default_rng(4)
    nq, nv, ne = 7, 6, 4
    results = set()
    for case in range(400):
        qpos, qvel = rng.normal(size=nq), rng.normal(size=nv)
        if case % 7 == 1:
            (qpos if case % 2 else qvel)[rng.integers(0, 6)] = rng.choice([math.nan, math.inf, -math.inf, 1e200])
        warnings0 = rng.integers(0, 3, 8).astype(np.int32)
        warnings = warnings0.copy()
        if case % 5 == 2:
            warnings[rng.integers(0, 8)] += 1
        efc = rng.normal(scale=rng.choice([1e-6, 1e-4, 1e-3]), size=ne + 5)
        if case % 11 == 3:
            efc[rng.integers(0, ne)] = math.nan
        prefilter2 = 1e-7
        snap = np.full(nq + nv, -1.0)
        got = step_checks(qpos, qvel, snap, warnings, warnings0, efc, ne, prefilter2)
        want, want_snap = oracle.step_checks(qpos.tolist(), qvel.tolist(), warnings.tolist(), warnings0.tolist(),
                                             efc.tolist(), ne, prefilter2)
        assert got == want
        assert np.array_equal(snap, want_snap, equal_nan=True)
        results.add(got)
    assert results == {STEP_OK, STEP_NONFINITE, STEP_WARNING, STEP_CONSTRAINT}  # every branch was taken


def test_step_checks_take_mujocos_warning_counters_as_they_are() -> None:
    m, d = _model(3)
    mujoco.mj_step(m, d)
    counts = d.warning.number  # a strided view into MuJoCo's warning structs
    before = counts.copy()
    snap = np.zeros(m.nq + m.nv)
    assert step_checks(d.qpos, d.qvel, snap, counts, before, np.zeros(1), 0, 1.0) == STEP_OK
    d.warning[int(mujoco.mjtWarning.mjWARN_BADQACC)].number += 1
    assert step_checks(d.qpos, d.qvel, snap, counts, before, np.zeros(1), 0, 1.0) == STEP_WARNING
