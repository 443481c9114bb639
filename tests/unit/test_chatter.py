"""The chatter figures of a run (hilgate.machines.chatter) on records made up row by row: what counts as still,
a slope reversal, the standard deviation about each hold's mean and the period-2 amplitude."""

from __future__ import annotations

import numpy as np
import pytest

from hilgate.machines.chatter import RUNNING_CODE, chatter_at_rest, chatter_line, intervals, slope_reversals, still_rows

T = 5e-4


def record(reference: np.ndarray, torque: np.ndarray, phase: np.ndarray | None = None) -> dict[str, np.ndarray]:
    n = reference.shape[0]
    return {"ref": reference, "torque_cmd": torque,
            "phase": np.full(n, RUNNING_CODE, dtype=np.uint8) if phase is None else phase}


def hold_move_hold(n_hold: int = 200, n_move: int = 50) -> np.ndarray:
    """A two-component reference: still, a ramp, still again."""
    ramp = np.linspace(0.0, 1.0, n_move + 2)[1:-1]
    x = np.concatenate([np.zeros(n_hold), ramp, np.ones(n_hold)])
    return np.stack([x, -x], axis=1)


def test_still_rows_are_running_rows_whose_reference_equals_the_previous_one() -> None:
    ref = hold_move_hold(5, 3)
    phase = np.full(ref.shape[0], RUNNING_CODE, dtype=np.uint8)
    phase[:2] = RUNNING_CODE + 1  # not running yet
    mask = still_rows(record(ref, np.zeros((ref.shape[0], 1)), phase), ("ref",))
    # rows 0, 1 not running; row 5 still equals row 4 (the ramp starts at row 5 with 0.25: it moved)
    assert mask.tolist() == [False, False, True, True, True, False, False, False, False, True, True, True, True]
    assert intervals(mask).tolist() == [[2, 5], [9, 13]]


def test_a_period_2_oscillation_reverses_on_every_cycle_and_its_amplitude_is_its_std() -> None:
    ref = hold_move_hold()
    k = np.arange(ref.shape[0])
    amplitude = 0.01
    torque = (0.3 + amplitude * (-1.0) ** k)[:, None] * np.array([1.0, 2.0])
    c = chatter_at_rest(record(ref, torque), reference=("ref",), period_s=T, names=("a", "b"))
    # each hold's first row differs from the row before it: 199 still rows each
    assert c["still_cycles"] == 2 * 199 and c["still_intervals"] == 2
    # within a hold of n rows: n - 2 reversals (none across the move)
    expected = 2 * (199 - 2) / (398 * T)
    assert c["slope_reversals_per_s"] == pytest.approx([expected, expected])
    assert c["torque_std_nm"] == pytest.approx([amplitude, 2 * amplitude], rel=1e-3)
    assert c["torque_period2_amplitude_nm"] == pytest.approx([amplitude, 2 * amplitude])
    assert c["motors"] == ["a", "b"]


def test_a_different_static_load_in_each_hold_and_a_slow_settling_are_not_a_period_2_chatter() -> None:
    ref = hold_move_hold()
    n = ref.shape[0]
    torque = np.where(np.arange(n) < 200, 0.1, 0.5)[:, None].astype(float)  # another pose, another load
    torque[250:, 0] += 0.05 * np.exp(-np.arange(n - 250) / 40.0)  # and a decay after the move
    c = chatter_at_rest(record(ref, torque), reference=("ref",), period_s=T)
    assert c["slope_reversals_per_s"] == [0.0]
    assert 0.0 < c["torque_std_nm"][0] < 0.02  # the decay only: the 0.4 N m between the holds is not in it
    assert c["torque_period2_amplitude_nm"][0] < 0.02 * c["torque_std_nm"][0]


def test_flat_stretches_do_not_bridge_or_split_a_reversal() -> None:
    u = np.array([0.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.5, 0.5, 0.5])[:, None]
    assert slope_reversals(u).tolist() == [2]  # a flat top, then a flat bottom


def test_a_run_without_a_still_reference_has_no_figures() -> None:
    n = 20
    ref = np.arange(n, dtype=float)[:, None]
    c = chatter_at_rest(record(ref, np.zeros((n, 3))), reference=("ref",), period_s=T)
    assert c["still_cycles"] == 0 and c["slope_reversals_per_s"] is None
    assert chatter_line(c) == "chatter at rest: no still reference in this run"


def test_the_results_line_gives_the_range_over_the_motors() -> None:
    c = {"still_cycles": 10, "slope_reversals_per_s": [900.0, 1100.0], "torque_std_nm": [0.019, 0.064],
         "torque_period2_amplitude_nm": [0.001, 0.002]}
    assert chatter_line(c) == ("chatter at rest (10 still cycles): torque slope reversals 900-1100 /s, std "
                               "19.0-64.0 mN m, period-2 amplitude 1.00-2.00 mN m")


def test_a_record_without_rows_has_no_still_row_and_no_figure() -> None:
    empty = record(np.zeros((0, 2)), np.zeros((0, 3)), np.zeros(0, dtype=np.uint8))
    assert still_rows(empty, ("ref",)).tolist() == []
    c = chatter_at_rest(empty, reference=("ref",), period_s=T)
    assert c["still_cycles"] == 0 and c["motors"] == ["axis 1", "axis 2", "axis 3"]
    assert c["slope_reversals_per_s"] is None and c["torque_std_nm"] is None
    assert chatter_line(c) == "chatter at rest: no still reference in this run"
    one = record(np.zeros(1), np.zeros(1))  # one row of scalar columns
    assert still_rows(one, ("ref",)).tolist() == [False]
