"""`hilgate sim` with the drives' SYNC bank (the default) and without it (`emulated_drive.sync_bank = false`, the
per-node path): the same frames on the bus byte for byte and the same record row for row (but the wall-clock
timings), with the bench effects of the shipped configuration on."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from hilgate.cli import main


def _record(out: Path) -> tuple[dict[str, object], np.ndarray]:
    meta = json.loads((out / "record.json").read_text())
    dtype = np.dtype([(name, kind, tuple(shape)) for name, kind, shape in meta["fields"]])
    return meta, np.fromfile(out / "record.bin", dtype=dtype)


def test_a_sim_run_is_the_same_with_the_bank_and_without_it(tmp_path: Path) -> None:
    runs = {}
    for name, extra in (("bank", []), ("per_node", ["--set", "emulated_drive.sync_bank=false"])):
        out = tmp_path / name
        assert main(["sim", "--duration", "0.3", "--out", str(out), "--no-plots", "--quiet", *extra]) == 0
        runs[name] = out
    bank, per_node = runs["bank"], runs["per_node"]
    frames = (bank / "frames.log").read_bytes()
    assert frames and frames == (per_node / "frames.log").read_bytes()
    meta, rows = _record(bank)
    _, other = _record(per_node)
    assert len(rows) > 500 and len(rows) == len(other)
    names = rows.dtype.names or ()
    timings = [name for name in names if name.endswith("_ns")]  # wall-clock times of the cycle
    assert timings
    for name in names:
        if name not in timings:
            assert np.array_equal(rows[name], other[name], equal_nan=rows[name].dtype.kind == "f"), name
