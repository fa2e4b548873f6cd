"""Timing helper shared by the benchmark scripts (run from the repository root as
``python -m tests.bench.bench_x``)."""

from __future__ import annotations

import statistics
import time


def per_call_us(fn, repeat: int, number: int) -> float:
    """Median over `repeat` batches of `number` calls, microseconds per call."""
    fn()  # warm up
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter_ns()
        for _ in range(number):
            fn()
        times.append((time.perf_counter_ns() - t0) / number / 1e3)
    return statistics.median(times)
