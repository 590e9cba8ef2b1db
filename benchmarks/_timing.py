"""Shared timing helper of the benchmark scripts (run as ``python benchmarks/NAME.py``)."""

import time


def timeit(fn, reps):
    """Mean wall time of ``fn()`` over ``reps`` calls, after one warm-up call."""
    fn()
    t = time.perf_counter()
    for _ in range(reps):
        fn()
    return (time.perf_counter() - t) / reps
