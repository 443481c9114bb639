"""The memory a cycle fills is written when it is made: no page fault inside a cycle for it (Linux)."""

from __future__ import annotations

import mmap
import resource
import sys

import numpy as np
import pytest

from hilgate.cycle import CycleStats, prefaulted_zeros

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="per-thread fault counts: Linux")

N = 1 << 17  # 1 MiB of int64: below the size numpy asks transparent huge pages for


def _faults_writing(arr: np.ndarray) -> int:
    before = resource.getrusage(resource.RUSAGE_THREAD).ru_minflt
    arr[:] = 1
    return resource.getrusage(resource.RUSAGE_THREAD).ru_minflt - before


def test_prefaulted_zeros_takes_no_page_fault_when_written() -> None:
    # fresh anonymous memory (as np.zeros may get from the allocator): the kernel maps its pages at their first
    # write, and the measure sees them
    fresh = mmap.mmap(-1, N * 8)
    assert _faults_writing(np.frombuffer(fresh, dtype=np.int64)) > N * 8 // 4096 // 2
    arr = prefaulted_zeros(N, np.int64)
    assert not arr.any() and arr.dtype == np.int64 and arr.shape == (N,)
    assert _faults_writing(arr) < 4


def test_prefaulted_zeros_of_a_structured_dtype() -> None:
    dtype = np.dtype([("cycle", "i8"), ("theta", "f8", (9,)), ("word", "u2", (9,))])
    arr = prefaulted_zeros(1000, dtype)
    assert arr.dtype == dtype and arr.shape == (1000,) and not arr.view(np.uint8).any()


def test_cycle_stats_arrays_and_splits_are_prefaulted() -> None:
    stats = CycleStats(N)
    stats.split("frames")
    for arr in (stats.compute_ns, stats.period_ns, stats.lateness_ns, stats.split_ns["frames"]):
        assert _faults_writing(arr) < 4
