"""G2 clothoid benchmark: rrjax.control.clothoid.g2 batched (jit(vmap)) in float64 and float32,
side by side with the C++ peers' per-fit time in the same run.

    python benchmarks/clothoid.py [--batch 16384] [--quick]

Prints us/fit and fits/s for rrjax (float64, float32), Clothoids.G2solve3arc and
pyclothoids.SolveG2 (one Python call per fit, as users call them). On the CPU, rrjax also
with XLA's defaults (reductions handed to YNNPACK; rrjax/_xla.py sets them off).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
p.add_argument("--batch", type=int, default=16384)
p.add_argument("--quick", action="store_true")
ARGS = p.parse_args()

import rrjax  # noqa: E402
rrjax.use_fast_cpu_reductions()  # the rrjax command's XLA setting (rrjax/_xla.py)
import jax  # noqa: E402
from _timing import timeit  # noqa: E402
import jax.numpy as jnp  # noqa: E402

jax.config.update("jax_enable_x64", True)
from rrjax.control.clothoid import g2  # noqa: E402


def cases(n, seed=0):
    rng = np.random.default_rng(seed)
    ld, bearing = rng.uniform(0.5, 3.0, n), rng.uniform(-0.8, 0.8, n)
    return np.stack([np.zeros(n), np.zeros(n), rng.uniform(-0.3, 0.3, n), rng.uniform(-2, 2, n),
                     ld * np.cos(bearing), ld * np.sin(bearing), rng.uniform(-1.2, 1.2, n),
                     rng.uniform(-2, 2, n)], axis=1)




def main():
    b = ARGS.batch
    a = cases(b)
    reps = 2 if ARGS.quick else 5
    print(f"machine: {os.cpu_count()} cores, jax {jax.__version__}, backend {jax.default_backend()}")
    print(f"{'implementation':<56}{'us/fit':>10}{'fits/s':>12}{'vs Clothoids':>14}")
    rows = []
    try:
        import Clothoids
        g = Clothoids.G2solve3arc()
        sub = a[: min(b, 5000)]
        t = timeit(lambda: [g.build(*map(float, x), 0.0, 0.0) for x in sub], 1) / len(sub)
        rows.append(("Clothoids.G2solve3arc (C++)", t))
    except ImportError:
        pass
    try:
        import pyclothoids
        sub = a[: min(b, 3000)]
        t = timeit(lambda: [pyclothoids.SolveG2(*map(float, x)) for x in sub], 1) / len(sub)
        rows.append(("pyclothoids.SolveG2 (C++)", t))
    except ImportError:
        pass
    variants = [("", {})]
    if jax.default_backend() == "cpu":
        variants.append((", XLA defaults", rrjax.XLA_DEFAULTS))
    for dtype in (jnp.float64, jnp.float32):
        for label, options in variants:
            fn = jax.jit(jax.vmap(lambda x: g2(*x).lengths), compiler_options=options)
            x = jnp.asarray(a, dtype)
            t0 = time.perf_counter()
            fn(x).block_until_ready()
            comp = time.perf_counter() - t0
            t = timeit(lambda: fn(x).block_until_ready(), reps) / b
            rows.append((f"rrjax g2 {jnp.dtype(dtype).name} batch {b}{label} "
                         f"(compile {comp:.1f}s)", t))
    print(f"rrjax XLA setup: {rrjax.XLA_SETUP}")
    ref = rows[0][1] if rows and rows[0][0].startswith("Clothoids") else None
    for name, t in rows:
        ratio = f"{ref / t:.2f}x" if ref else "-"
        print(f"{name:<56}{t * 1e6:>10.3f}{1 / t:>12.3g}{ratio:>14}")


if __name__ == "__main__":
    main()
