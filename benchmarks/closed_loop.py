"""Closed-loop benchmark: car-steps/s of the whole 150 Hz stack (PP, FBGA replanning, MS-NN
steering, plant) batched over randomised cars, batch 1 ... 4096, float32; plus the
paper-faithful every-tick replanning against replanning every k ticks, and a single car's
3-lap rollout time after compile.

    python benchmarks/closed_loop.py [--batches 1,64,1024,4096] [--ticks 300] [--replan 1,3]
        [--controller pp] [--steering msnn] [--velocity fbga]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
p.add_argument("--batches", default="1,64,1024,4096")
p.add_argument("--ticks", type=int, default=300, help="ticks per timed rollout")
p.add_argument("--replan", default="1,3", help="replan every k ticks (1 = paper)")
p.add_argument("--controller", default="pp")
p.add_argument("--steering", default="msnn")
p.add_argument("--velocity", default="fbga")
p.add_argument("--nodes", type=int, default=41, help="FBGA horizon nodes")
p.add_argument("--reps", type=int, default=3)
p.add_argument("--unroll", type=int, default=None,
               help="FBGA's unroll factor (StackConfig.fbga_unroll; default: the device's)")
p.add_argument("--tick-unroll", dest="tick_unroll", type=int, default=1,
               help="re-planning periods per scan iteration (StackConfig.tick_unroll)")
p.add_argument("--no-one-car", dest="one_car", action="store_false",
               help="skip the single-car run at the end")
ARGS = p.parse_args()

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import rrjax  # noqa: E402
rrjax.use_fast_cpu_reductions()  # the rrjax command's XLA setting (rrjax/_xla.py)
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from _timing import timeit, track_b_nominal  # noqa: E402

jax.config.update("jax_enable_x64", True)       # the raceline is solved in float64 ...
from rrjax.dynamics.randomize import sample_plants  # noqa: E402
from rrjax.msnn import MSNN  # noqa: E402
from rrjax.scenario import Stack, build  # noqa: E402
from rrjax.stack import cast_floats, rollout  # noqa: E402

STACK = Stack(ARGS.controller, ARGS.steering, ARGS.velocity)
MS = MSNN.init() if ARGS.steering == "msnn" else None     # weights do not change the cost
env, ref64 = track_b_nominal(STACK, MS)


def scenario(**config):
    """The benchmark's stack on the stored Track B reference (float32 loop)."""
    return build("B", STACK, env, msnn=MS, laps=3, ref=ref64, horizon_nodes=ARGS.nodes,
                 fbga_unroll=ARGS.unroll, tick_unroll=ARGS.tick_unroll, **config)


sc3 = scenario()
ref, s0, vp = sc3.ref, sc3.s0, sc3.vehicle
dev = jax.devices()[0]
print(f"jax {jax.__version__} on {dev.platform} ({dev.device_kind}); Track B, nominal "
      f"raceline, {ARGS.controller.upper()} + {ARGS.steering} + {ARGS.velocity}, "
      f"{ARGS.nodes}-node horizon, float32")

rows = []
for k in [int(x) for x in ARGS.replan.split(",")]:
    sc = scenario(replan_every=k)
    cfg = sc.config
    for b in [int(x) for x in ARGS.batches.split(",")]:
        cars = sample_plants(vp, jax.random.PRNGKey(0), b)
        base = sc.params
        P = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (b,) + jnp.shape(a)), base)
        P = P.replace(vehicle=cast_floats(cars, jnp.float32))
        keys = jax.random.split(jax.random.PRNGKey(1), b)
        f = jax.jit(jax.vmap(lambda p, kk: rollout(ref, p, cfg, kk, ARGS.ticks, s0)[0].progress))
        t0 = time.perf_counter()
        jax.block_until_ready(f(P, keys))
        compile_s = time.perf_counter() - t0
        t = timeit(lambda: jax.block_until_ready(f(P, keys)), ARGS.reps)
        rows.append((k, b, b * ARGS.ticks / t, t, compile_s))
        print(f"  replan every {k}, batch {b}: {b * ARGS.ticks / t:.3g} car-steps/s", flush=True)

print("\n| replan every | batch | car-steps/s | s per rollout | compile [s] |")
print("|---:|---:|---:|---:|---:|")
for k, b, r, t, c in rows:
    print(f"| {k} | {b} | {r:.3g} | {t:.4f} | {c:.1f} |")

# one car, 3 laps, after compile
if not ARGS.one_car:
    sys.exit(0)
cfg = sc3.config
n = sc3.n_ticks(margin=1.0)
p1 = sc3.params
f1 = jax.jit(lambda p, kk: rollout(ref, p, cfg, kk, n, s0)[0].progress)
t = timeit(lambda: jax.block_until_ready(f1(p1, jax.random.PRNGKey(0))), ARGS.reps)
print(f"\nsingle car, 3 laps ({n} ticks, {n / 150:.1f} s simulated): {t:.3f} s after compile "
      f"({n / t:.3g} car-steps/s, {n / 150 / t:.0f}x real time)")
