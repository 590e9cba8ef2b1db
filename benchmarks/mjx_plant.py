"""The MuJoCo MJX multibody car against the single-track Magic-Formula car: car-steps/s (one
150 Hz tick: actuators, speed loop, chassis, sensors) at several batch sizes, float32, same
run and device; plus the compile time of each.

    python benchmarks/mjx_plant.py [--batches 1,16,256] [--steps 150]

The MJX car does ``MJXCar.substeps`` (4) MuJoCo steps per tick (600 Hz) with 4 contacts;
the single-track car 2 RK4 sub-steps.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
p.add_argument("--batches", default="1,16,256")
p.add_argument("--steps", type=int, default=150, help="ticks per timed rollout")
p.add_argument("--reps", type=int, default=3)
a = p.parse_args()

import rrjax  # noqa: E402
rrjax.use_fast_cpu_reductions()  # the rrjax command's XLA setting (rrjax/_xla.py)
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from _timing import timeit  # noqa: E402

from rrjax.dynamics import plant, preset  # noqa: E402

vp, vc = preset("paper")
dev = jax.devices()[0]
print(f"device: {dev.platform} ({dev.device_kind}), jax {jax.__version__}, float32, "
      f"{a.steps} ticks per rollout\n")
print("| plant | batch | car-steps/s | s per rollout | compile [s] | MJX / single track |")
print("|---|---:|---:|---:|---:|---:|")
for n in [int(x) for x in a.batches.split(",")]:
    rates = {}
    for model in ("mf", "mjx"):
        cfg = dataclasses.replace(vc, model=model)
        v0 = jnp.linspace(1.0, 3.0, n, dtype=jnp.float32)
        st = jax.vmap(lambda v: plant.init(vp, jnp.stack([0.0 * v, 0.0 * v, 0.0 * v, v]),
                                           cfg))(v0)
        steer = jnp.broadcast_to(0.1 * jnp.sin(jnp.arange(a.steps) * 0.02), (n, a.steps))
        cmd = plant.Command(steer.astype(jnp.float32), jnp.full((n, a.steps), 3.0, jnp.float32))
        run = jax.jit(jax.vmap(lambda s, c: plant.rollout(vp, s, c, cfg)[1]))
        t = time.perf_counter()
        jax.block_until_ready(run(st, cmd))
        compile_s = time.perf_counter() - t
        wall = timeit(lambda: jax.block_until_ready(run(st, cmd)), a.reps)
        rates[model] = n * a.steps / wall
        ratio = "" if model == "mf" else f"{rates['mjx'] / rates['mf']:.3g}"
        name = "single track (mf)" if model == "mf" else "MJX multibody"
        print(f"| {name} | {n} | {rates[model]:.3g} | {wall:.3f} | {compile_s:.1f} | {ratio} |",
              flush=True)
