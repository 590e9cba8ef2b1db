"""The closed loop's batch split over several CPU devices (issue 22): XLA's CPU backend runs
one device's kernels on a shared thread pool, splitting each elementwise kernel across the
cores; at batch ~1e3 a tick is ~2000 small kernels (FBGA's scans), and that split costs
more than it gives. Here the same batch runs on one device (XLA's default) and split over
``--devices`` host devices (``jax_num_cpu_devices``; the batch axis sharded), alternating in
the same process, with a check that both give the same numbers.

    python benchmarks/cpu_shards.py [--devices 2] [--batches 256,1024,4096] [--ticks 150]

The stack is closed_loop.py's: Track B, nominal raceline, PP + every-tick FBGA (41 nodes) +
MS-NN + the paper preset plant, float32, domain-randomised cars.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
p.add_argument("--devices", type=int, default=os.cpu_count() or 2,
               help="host devices to split the batch over (default: the cores)")
p.add_argument("--batches", default="256,1024,4096")
p.add_argument("--ticks", type=int, default=150, help="ticks per timed rollout")
p.add_argument("--reps", type=int, default=5, help="timed rollouts per variant, alternating")
ARGS = p.parse_args()

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import rrjax  # noqa: E402
rrjax.use_fast_cpu_reductions()  # the rrjax command's XLA setting (rrjax/_xla.py)
import jax  # noqa: E402

jax.config.update("jax_num_cpu_devices", ARGS.devices)   # before the backend starts
jax.config.update("jax_enable_x64", True)                 # the raceline is solved in float64
import jax.numpy as jnp  # noqa: E402
from jax.sharding import Mesh, NamedSharding, PartitionSpec  # noqa: E402

from rrjax.dynamics.randomize import sample_plants  # noqa: E402
from rrjax.msnn import MSNN  # noqa: E402
from _timing import track_b_nominal  # noqa: E402
from rrjax.scenario import Stack, build  # noqa: E402
from rrjax.stack import cast_floats, rollout  # noqa: E402

devs = jax.devices("cpu")
if len(devs) != ARGS.devices:
    sys.exit(f"cpu_shards: asked for {ARGS.devices} CPU devices, jax has {len(devs)} (set "
             "before jax starts: run this script on its own)")
STACK = Stack("pp", "msnn", "fbga")
MS = MSNN.init()
env, ref64 = track_b_nominal(STACK, MS)
sc = build("B", STACK, env, msnn=MS, laps=3, ref=ref64, horizon_nodes=41)
ref, s0, cfg = sc.ref, sc.s0, sc.config
mesh = Mesh(np.array(devs), ("cars",))
shard = NamedSharding(mesh, PartitionSpec("cars"))
print(f"jax {jax.__version__}, {len(devs)} CPU devices, {os.cpu_count()} cores; Track B, "
      f"PP + MS-NN + FBGA (41 nodes, every tick), float32, {ARGS.ticks} ticks per rollout")

fn = jax.vmap(lambda q, k: rollout(ref, q, cfg, k, ARGS.ticks, s0)[0].progress)
rows = []
for b in [int(x) for x in ARGS.batches.split(",")]:
    if b % len(devs):
        sys.exit(f"cpu_shards: batch {b} does not split over {len(devs)} devices")
    cars = sample_plants(sc.vehicle, jax.random.PRNGKey(0), b)
    P = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (b,) + jnp.shape(a)), sc.params)
    P = P.replace(vehicle=cast_floats(cars, jnp.float32))
    keys = jax.random.split(jax.random.PRNGKey(1), b)
    one = jax.jit(fn)
    split = jax.jit(fn, in_shardings=(shard, shard), out_shardings=shard)
    Ps, ks = jax.device_put(P, shard), jax.device_put(keys, shard)
    a = np.asarray(one(P, keys))
    c = np.asarray(split(Ps, ks))
    same = np.array_equal(a, c)
    worst = float(np.max(np.abs(a - c)))
    times = {"one": [], "split": []}
    for _ in range(ARGS.reps):                  # alternating, after the compiles above
        for name, f, args in (("one", one, (P, keys)), ("split", split, (Ps, ks))):
            t = time.perf_counter()
            jax.block_until_ready(f(*args))
            times[name].append(time.perf_counter() - t)
    t1, t2 = (float(np.median(times[k])) for k in ("one", "split"))
    rows.append((b, b * ARGS.ticks / t1, b * ARGS.ticks / t2, t1 / t2, same, worst))
    print(f"  batch {b}: one device {b * ARGS.ticks / t1:.3g}, split "
          f"{b * ARGS.ticks / t2:.3g} car-steps/s", flush=True)

print(f"\n| batch | one device [car-steps/s] | split over {len(devs)} [car-steps/s] | "
      "split / one | same progress |")
print("|---:|---:|---:|---:|---|")
for b, r1, r2, ratio, same, worst in rows:
    print(f"| {b} | {r1:.3g} | {r2:.3g} | {ratio:.2f}x | "
          f"{'bit for bit' if same else f'max diff {worst:.2e} m'} |")
