"""Shared helpers of the benchmark scripts (run as ``python benchmarks/NAME.py``): the timing,
and the closed-loop benchmarks' stored Track B reference."""

import time
from pathlib import Path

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


STORED_REF = Path(__file__).resolve().parent / "data" / "ref_B_nominal.npz"


def track_b_nominal(stack, msnn):
    """``(envelope, float64 reference)`` of Track B's nominal raceline for ``stack``: solved
    and stored in :data:`STORED_REF` where CasADi is installed, else read from there (the GPU
    machine, carrying ``benchmarks/data``)."""
    from rrjax.scenario import build, resolve_envelope
    from rrjax.stack.reference import load_reference, save_reference

    env = resolve_envelope("nominal")
    try:
        ref64 = build("B", stack, env, msnn=msnn).ref64
        STORED_REF.parent.mkdir(exist_ok=True)
        save_reference(ref64, STORED_REF)
    except (ImportError, RuntimeError) as e:     # no CasADi (MissingCasadi): the stored one
        if "CasADi" not in str(e):
            raise
        ref64 = load_reference(STORED_REF)
    return env, ref64
