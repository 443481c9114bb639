"""Report layer, shared by every machine: the chatter of the torque commands while the reference is still.

Works on a run record after the run (`hilgate.records.load_run`); nothing here runs inside the cycle.

Definitions (the figures of summary.json's `chatter_at_rest`):

* A row is **still** when the executive is RUNNING and the machine's reference (the desired trajectory it
  samples, e.g. the hybrid robot's `theta_d`, the delta-gough tool path `p_tool_d`) is exactly equal, every
  component, to the previous row's: the sampled desired velocity is zero. Still rows form **intervals**
  (maximal runs of consecutive still rows): the holds of the test trajectory, the wait before it, the hold
  after it.
* **Slope reversals per second** of a torque command: within each interval, the first differences of the
  command that are not exactly zero; a reversal is a sign change between two consecutive ones (a flat top
  between a rise and a fall counts once). Their number over every interval, divided by the still time
  (still rows x the period). A period-2 oscillation reverses on every cycle: 1/T (2000/s at 2 kHz).
* **Torque standard deviation**: the root mean square of the command about each interval's own mean, over
  every still row, so that the static load changing from one hold to the next (gravity at another pose) is
  not counted as chatter. It holds the slow settling after a move as well as the chatter.
* **Period-2 amplitude**: the root mean square of the command's second differences u[k+1] - 2 u[k] + u[k-1]
  within the intervals, divided by 4: the amplitude of a period-2 oscillation A (-1)^k exactly, about zero for
  a slow settling; each step of the command (an encoder count flipping) adds to it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from hilgate.executive import Phase

RUNNING_CODE = list(Phase).index(Phase.RUNNING)  # the record's `phase` column holds Phase indices


def _by_row(a: np.ndarray) -> np.ndarray:
    """A column as (rows, values per row), also with no row (`reshape(0, -1)` cannot tell the width)."""
    return a.reshape(a.shape[0], int(np.prod(a.shape[1:], dtype=np.int64)))


def still_rows(rec: Any, reference: Sequence[str]) -> np.ndarray:
    """Boolean mask of the still rows: RUNNING, and every `reference` column equal to the previous row's."""
    phase = np.asarray(rec["phase"])
    same = np.ones(phase.shape[0], dtype=bool)
    same[:1] = False
    for name in reference:
        flat = _by_row(np.asarray(rec[name]))
        same[1:] &= np.all(flat[1:] == flat[:-1], axis=1)
    return same & (phase == RUNNING_CODE)


def intervals(mask: np.ndarray) -> np.ndarray:
    """(start, stop) row index pairs of the maximal runs of True in `mask` (stop exclusive), shape (n, 2)."""
    edges = np.flatnonzero(np.diff(np.concatenate(([0], mask.astype(np.int8), [0]))))
    return edges.reshape(-1, 2)


def slope_reversals(u: np.ndarray) -> np.ndarray:
    """Per column of `u` (rows, columns): sign changes between consecutive nonzero first differences."""
    d = np.sign(np.diff(u, axis=0))
    out = np.zeros(u.shape[1], dtype=np.int64)
    for j in range(u.shape[1]):
        s = d[:, j][d[:, j] != 0.0]
        out[j] = int(np.count_nonzero(s[1:] != s[:-1]))
    return out


def chatter_at_rest(rec: Any, *, reference: Sequence[str], period_s: float, torque: str = "torque_cmd",
                    names: Sequence[str] | None = None) -> dict[str, Any]:
    """The chatter of the torque commands (column `torque`, one per motor) over the still rows of `rec`.

    Returns {"still_cycles", "still_intervals", "still_s", "reference", "motors", "slope_reversals_per_s",
    "torque_std_nm", "torque_period2_amplitude_nm"} (per motor lists). With no still row the per-motor
    figures are None.
    """
    u_all = _by_row(np.asarray(rec[torque], dtype=float))
    n_motors = u_all.shape[1]
    runs = intervals(still_rows(rec, reference))
    n_still = int(sum(b - a for a, b in runs))
    out: dict[str, Any] = {
        "reference": list(reference), "still_cycles": n_still, "still_intervals": int(len(runs)),
        "still_s": n_still * period_s,
        "motors": list(names) if names is not None else [f"axis {i + 1}" for i in range(n_motors)],
    }
    if n_still == 0:
        out.update({"slope_reversals_per_s": None, "torque_std_nm": None, "torque_period2_amplitude_nm": None})
        return out
    reversals = np.zeros(n_motors, dtype=np.int64)
    sum2 = np.zeros(n_motors)
    dd2 = np.zeros(n_motors)
    n_dd = 0
    for a, b in runs:
        seg = u_all[a:b]
        reversals += slope_reversals(seg)
        sum2 += np.sum(np.square(seg - seg.mean(axis=0)), axis=0)
        if b - a >= 3:
            dd2 += np.sum(np.square(seg[2:] - 2.0 * seg[1:-1] + seg[:-2]), axis=0)
            n_dd += b - a - 2
    out.update({
        "slope_reversals_per_s": (reversals / (n_still * period_s)).tolist(),
        "torque_std_nm": np.sqrt(sum2 / n_still).tolist(),
        "torque_period2_amplitude_nm": (np.sqrt(dd2 / max(n_dd, 1)) / 4.0).tolist(),
    })
    return out


def chatter_line(figures: dict[str, Any] | None) -> str:
    """One line of a results table: the range over the motors of both figures of `chatter_at_rest`."""
    if not figures or not figures.get("slope_reversals_per_s"):
        return "chatter at rest: no still reference in this run"
    rev = figures["slope_reversals_per_s"]
    std = figures["torque_std_nm"]
    p2 = figures["torque_period2_amplitude_nm"]
    return (f"chatter at rest ({figures['still_cycles']} still cycles): torque slope reversals "
            f"{min(rev):.0f}-{max(rev):.0f} /s, std {1000 * min(std):.1f}-{1000 * max(std):.1f} mN m, "
            f"period-2 amplitude {1000 * min(p2):.2f}-{1000 * max(p2):.2f} mN m")
