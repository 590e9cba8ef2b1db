"""One car as `rrjax simulate` runs it (`rrjax.experiments.simulate.run`: 3 laps of Track B's
nominal raceline, every tick logged), on JAX's default device and where `--device auto`
puts it, side by side: wall after compile and car-steps/s.

    python benchmarks/one_car.py [--controller pp] [--steering msnn] [--velocity fbga]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
p.add_argument("--controller", default="pp")
p.add_argument("--steering", default="msnn")
p.add_argument("--velocity", default="fbga")
p.add_argument("--reps", type=int, default=3)
p.add_argument("--as-cli", dest="as_cli", action="store_true",
               help="as the rrjax simulate command runs it: this process's JAX on the CPU "
                    "alone (rrjax.stack.drive.cpu_only_process)")
ARGS = p.parse_args()

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import rrjax  # noqa: E402
rrjax.use_fast_cpu_reductions()
import jax  # noqa: E402

from _timing import timeit, track_b_nominal  # noqa: E402

jax.config.update("jax_enable_x64", True)       # the raceline is solved in float64 ...
if ARGS.as_cli:
    from rrjax.stack.drive import cpu_only_process  # noqa: E402
    print(f"CPU-only process (as rrjax simulate): {cpu_only_process()}")
from rrjax.experiments.simulate import one_car_device, run  # noqa: E402
from rrjax.msnn import MSNN  # noqa: E402
from rrjax.scenario import Stack, build  # noqa: E402

STACK = Stack(ARGS.controller, ARGS.steering, ARGS.velocity)
MS = MSNN.init() if ARGS.steering == "msnn" else None
env, ref64 = track_b_nominal(STACK, MS)
sc = build("B", STACK, env, msnn=MS, laps=3, ref=ref64, log_every=1)   # ... the loop float32
n = sc.n_ticks(margin=1.0)
print(f"jax {jax.__version__}; default device {jax.devices()[0]}; Track B nominal, "
      f"{STACK}, 3 laps = {n} ticks, every tick logged")
rows = []
for choice in ("default", "auto"):
    dev = one_car_device(choice) or jax.devices()[0]
    t0 = time.perf_counter()
    run(sc.ref, sc.params, sc.config, 0, n, device=choice)
    first = time.perf_counter() - t0
    t = timeit(lambda: run(sc.ref, sc.params, sc.config, 0, n, device=choice), ARGS.reps)
    rows.append((choice, f"{dev.platform} ({dev.device_kind})", first, t, n / t))
print("\n| --device | runs on | first call (compile) [s] | wall [s] | car-steps/s | vs default |")
print("|---|---|---:|---:|---:|---:|")
for choice, where, first, t, r in rows:
    print(f"| {choice} | {where} | {first:.1f} | {t:.3f} | {r:.3g} | {r / rows[0][4]:.2f}x |")
