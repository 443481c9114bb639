"""The frame log of a lockstep sim is drained every FRAME_LOG_DRAIN_CYCLES cycles (RunRecorder.on_idle) and at the
end: the file is the one a drain after every cycle writes, and no frame is left out. In realtime (the idle work in
the slack before a deadline) it is drained every cycle."""

from __future__ import annotations

from pathlib import Path

import pytest

from hilgate import recorder
from hilgate.rig.sim import SimOptions, build_sim

ROOT = Path(__file__).resolve().parents[2]


def _run(out: Path, taken: list[int] | None = None) -> tuple[bytes, int, int]:
    """A short default sim with its frame log; (the log's bytes, frames taken, frames written). `taken`: the
    frames the log had taken after each cycle's idle work."""
    sim = build_sim(SimOptions(config=ROOT / "config" / "hybrid-pa1.toml", duration_s=0.03, out_dir=out,
                               progress=False, plots=False, frame_log=True))
    log = sim.frame_log
    assert log is not None
    try:
        sim.configure()
        sim.arm()
        if taken is not None:
            def note(s: object, k: int, now_s: float) -> bool:
                taken.append(log.frames)
                return True

            sim.post_cycle_hooks.append(note)
        sim.run()
        sim.shutdown()
    finally:
        sim.close()
    return (out / "frames.log").read_bytes(), log.frames, log.frames_written


def test_drains_every_few_cycles_write_the_file_of_a_drain_every_cycle(tmp_path: Path,
                                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    assert recorder.FRAME_LOG_DRAIN_CYCLES > 1
    taken: list[int] = []
    batched, frames, written = _run(tmp_path / "batched", taken)
    monkeypatch.setattr(recorder, "FRAME_LOG_DRAIN_CYCLES", 1)
    every, frames_1, written_1 = _run(tmp_path / "every")
    assert batched == every and len(batched.splitlines()) == written == frames == written_1 == frames_1
    # the frames taken change only at every FRAME_LOG_DRAIN_CYCLES-th idle call (post_cycle runs before it: the
    # count seen after cycle k is that of the idle work after cycle k - 1)
    n = recorder.FRAME_LOG_DRAIN_CYCLES
    changed = [k for k in range(1, len(taken)) if taken[k] != taken[k - 1]]
    assert len(taken) > 3 * n and changed
    assert all(k % n == 0 for k in changed), changed


@pytest.mark.parametrize(("clock", "expected"), [("lockstep", recorder.FRAME_LOG_DRAIN_CYCLES), ("realtime", 1)])
def test_the_clock_sets_how_often_the_log_is_drained(tmp_path: Path, clock: str, expected: int) -> None:
    sim = build_sim(SimOptions(config=ROOT / "config" / "hybrid-pa1.toml", clock=clock, duration_s=0.03,
                               out_dir=tmp_path, progress=False, plots=False, frame_log=True))
    try:
        assert sim.recorder is not None and sim.recorder.frame_log_drain_cycles == expected
    finally:
        sim.close()
