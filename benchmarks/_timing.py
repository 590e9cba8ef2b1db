"""Shared timing helper of the benchmark scripts (run as ``python benchmarks/NAME.py``)."""

import time

import numpy as np


def timeit(fn, reps):
    """Median wall time of ``fn()`` over ``reps`` individually timed calls, after one warm-up
    call (the median is robust to the scheduler noise of a small shared machine)."""
    fn()
    times = []
    for _ in range(max(1, reps)):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times))
