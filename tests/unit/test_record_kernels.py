"""The compiled record-row fill (RunRecorder.pack_row, the task's record_packer) against the field-by-field fill
(fill_row / fill_record) on the live state of a simulated run: the same bytes, starting from the same row
contents (fields a cycle does not write keep what the row held)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hilgate.record_kernels import BUS_FIELDS, BUS_KINDS, pack_bus, row_plan
from hilgate.rig.sim import SimOptions, build_sim

ROOT = Path(__file__).resolve().parents[2]


def _both(rec: Any, ex: Any, rng: np.random.Generator) -> tuple[bytes, bytes]:
    """Row bytes of pack_row and of fill_row, each written over the same random prior contents."""
    dtype = rec.writer.dtype
    prior = rng.integers(0, 256, dtype.itemsize, dtype=np.uint8)
    packed = prior.reshape(1, -1).copy()
    rec.pack_row(packed, 0, ex)
    ref = np.frombuffer(prior.tobytes(), dtype=dtype).copy()
    rec.fill_row({n: ref[n] for n in dtype.names}, 0, ex)
    return packed.tobytes(), ref.tobytes()


def test_pack_row_writes_the_bytes_fill_row_writes(tmp_path: Path) -> None:
    sim = build_sim(SimOptions(config=ROOT / "config" / "hybrid-pa1.toml", duration_s=0.05, out_dir=tmp_path,
                               progress=False, plots=False, frame_log=False))
    rng = np.random.default_rng(7)
    checked: list[str] = []
    try:
        sim.configure()
        rec, ex, task = sim.recorder, sim.ex, sim.task
        assert rec is not None
        a, b = _both(rec, ex, rng)  # before any cycle: the task has no reference sample yet (k_ref -1)
        assert task.k_ref < 0 and a == b
        checked.append("before")

        def hook(s: Any, k: int, now_s: float) -> bool:
            a, b = _both(rec, ex, rng)
            assert a == b, f"cycle {k}"
            if task.pose_est is not None and "no pose" not in checked:  # a cycle whose FK failed
                pose, task.pose_est = task.pose_est, None
                a, b = _both(rec, ex, rng)
                task.pose_est = pose
                assert a == b
                checked.append("no pose")
            checked.append(str(ex.phase.value))
            return True

        sim.post_cycle_hooks.append(hook)
        sim.arm()
        sim.run(max_cycles=60)
        assert rec.fast_fill and rec.fast_fill_fallbacks == 0  # every cycle's row went through the kernels
    finally:
        sim.close()
    assert "no pose" in checked and len(checked) > 50


def test_a_source_of_another_dtype_falls_back_to_the_field_by_field_fill(tmp_path: Path) -> None:
    sim = build_sim(SimOptions(config=ROOT / "config" / "hybrid-pa1.toml", duration_s=0.02, out_dir=tmp_path,
                               progress=False, plots=False, frame_log=False))
    try:
        sim.configure()
        rec, ex = sim.recorder, sim.ex
        assert rec is not None
        ex.torque_command = np.zeros(9, dtype=np.float32)  # no kernel signature takes float32
        w = rec.writer
        i = w.i
        rec.on_cycle(ex.k, ex.last_now_s, ex)
        assert not rec.fast_fill and rec.fast_fill_fallbacks == 1
        assert int(w.rows["cycle"][i]) == ex.k and np.array_equal(w.rows["torque_cmd"][i], np.zeros(9))
    finally:
        sim.close()


def test_row_plan_names_a_missing_or_mistyped_field() -> None:
    dtype = np.dtype([("cycle", "i8"), ("time_s", "f4")])
    with pytest.raises(ValueError, match="'time_s' is <f4"):
        row_plan(dtype, ("cycle", "time_s"), ("i8", "f8"))
    with pytest.raises(ValueError, match="no field 'phase'"):
        row_plan(np.dtype([("cycle", "i8"), ("time_s", "f8")]), BUS_FIELDS, BUS_KINDS)


def test_pack_bus_takes_strided_read_only_sources_and_a_uint16_statusword() -> None:
    """The any-layout read-only signatures: the same bytes as numpy's field-by-field assignment."""
    dtype = np.dtype([(n, k, (9,)) if n in ("theta", "dtheta", "torque_cmd", "torque_actual", "statusword") else (n, k)
                      for n, k in zip(BUS_FIELDS, BUS_KINDS, strict=True)])
    rng = np.random.default_rng(3)
    wide = rng.normal(size=(4, 18))
    theta, dtheta, tcmd, tact = (wide[j, ::2] for j in range(4))  # strided views
    theta.flags.writeable = False
    sw = rng.integers(0, 1 << 16, 9).astype(np.uint16)
    rows = np.zeros(2, dtype)
    packed = rows.view(np.uint8).reshape(2, dtype.itemsize)
    pack_bus(packed, 1, row_plan(dtype, BUS_FIELDS, BUS_KINDS), -3, 0.125, 200, 7, 123456789, theta, dtheta, tcmd,
             tact, sw)
    ref = np.zeros(2, dtype)
    for name, value in zip(BUS_FIELDS, (-3, 0.125, 200, 7, theta, dtheta, tcmd, tact, sw, 123456789), strict=True):
        ref[name][1] = value
    assert packed.tobytes() == ref.tobytes()
