"""rrdeploy step latency (numpy, one core) per module for the exported stacks, beside the
paper's Jetson Orin Nano module means; FBGA on the same horizons through the authors' C++
(``fbga_py``) in the same run.

    python benchmarks/rrdeploy.py [--steps 3000]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "export"))

p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
p.add_argument("--steps", type=int, default=3000)
p.add_argument("--fbga-horizons", type=int, default=300,
               help="horizons recorded from the FBGA stack and re-solved by fbga_py")
a = p.parse_args()

import numpy as np  # noqa: E402

import rrdeploy.controller as controller  # noqa: E402
from rrdeploy.fbga import Envelope  # noqa: E402
from rrdeploy.cli import bench  # noqa: E402
import rrjax  # noqa: E402
rrjax.use_fast_cpu_reductions()  # the rrjax command's XLA setting (rrjax/_xla.py)
from rrjax.deploy.bundle import export  # noqa: E402
from rrjax.scenario import offline_precision  # noqa: E402

offline_precision()          # the bundles' racelines are solved in float64

STACKS = ("pp-kinematic-raceline", "pp-msnn-raceline", "pp-msnn-fbga", "cl-kinematic-raceline",
          "cl-msnn-fbga")
PAPER = {"tracking (PP)": "~0.5 (PP)", "tracking (CL)": "~0.5 (CL)",
         "velocity (fbga)": "1.4 with PP, 2-4.5 with CL", "steering (msnn)": "2.3",
         "velocity (raceline)": "-", "steering (kinematic)": "-"}

recorded = []
_plan = controller.plan


def _recording_plan(env, s, kappa, v0, v_end):
    if len(recorded) < a.fbga_horizons:
        recorded.append((env, np.array(s), np.array(kappa), float(v0), float(v_end)))
    return _plan(env, s, kappa, v0, v_end)


rows = []
with tempfile.TemporaryDirectory() as d:
    for stack in STACKS:
        out = Path(d) / stack
        export(out, "B", stack, None, "nominal", progress=False)
        controller.plan = _recording_plan if stack == "pp-msnn-fbga" else _plan
        rows.append((stack, bench(out, a.steps)))
controller.plan = _plan

print(f"rrdeploy, numpy, one thread; {a.steps} steps around Track B's raceline per stack; "
      "150 Hz budget 6.67 ms; target: PP + FBGA + MS-NN whole step p99 <= 1 ms\n")
print("| stack | module | mean [ms] | p99 [ms] | max [ms] | paper Jetson mean [ms] |")
print("|---|---|---:|---:|---:|---|")
for s, r in rows:
    for name, m in r["modules"].items():
        extra = f" (overruns {r['overruns']}, skipped {r['skipped']})" if name == "whole step" \
            else ""
        print(f"| {s} | {name}{extra} | {m['mean_ms']:.4f} | {m['p99_ms']:.4f} | "
              f"{m['max_ms']:.4f} | {PAPER.get(name, '-')} |")

# FBGA alone on the recorded horizons: rrdeploy's numpy passes vs the authors' C++
try:
    import fbga_py
except ImportError:
    print("\nfbga_py not installed: the C++ comparison is skipped")
    sys.exit(0)
from rrjax.stack.envelopes import load_envelope  # noqa: E402

upper, lower, ay_min, ay_max = load_envelope("nominal").numpy_functions()
rng_ = fbga_py.GgRangeMaxMin()
rng_.min, rng_.max = ay_min, ay_max
fb = fbga_py.Fb2d(upper, lower, rng_)


def _times(fn):
    out = []
    for env, s, k, v0, v_end in recorded:
        t = time.perf_counter()
        fn(env, s, k, v0, v_end)
        out.append(time.perf_counter() - t)
    return 1e3 * np.asarray(out)


t_np = _times(_plan)
t_cpp = _times(lambda env, s, k, v0, v_end: fb.compute(list(s), list(k), v0, v_end))


def _cpp_speeds(s, k, v0, v_end):
    fb.compute(list(s), list(k), v0, v_end)
    return np.array([fb.evalV(x) for x in s])


err = max(float(np.max(np.abs(_plan(env, s, k, v0, v_end)[0] - _cpp_speeds(s, k, v0, v_end))))
          for env, s, k, v0, v_end in recorded)
print(f"\nFBGA alone on {len(recorded)} horizons recorded from pp-msnn-fbga "
      f"({len(recorded[0][1])} nodes, nominal envelope); max |v_rrdeploy - v_fbga_py| = "
      f"{err:.2e} m/s\n")
# the same horizons through a speed table (3 knots, 0 to the top speed, the same limits at
# each): the Newton path of speed-dependent envelopes, whose profile must be the constant's
env0 = recorded[0][0]
table = Envelope([0.0, 0.5 * env0.v_max, env0.v_max], [env0.axp] * 3, [env0.axm] * 3,
                 [env0.ay] * 3, [2.0, 2.0, 1.0, 1.0, 1.0, env0.v_max])
t_tab = _times(lambda env, s, k, v0, v_end: _plan(table, s, k, v0, v_end))
err_tab = max(float(np.max(np.abs(_plan(table, s, k, v0, v_end)[0] - _plan(env, s, k, v0,
                                                                           v_end)[0])))
              for env, s, k, v0, v_end in recorded)
print(f"the same horizons through a 3-knot speed table of the same limits (Newton roots): "
      f"max |v_table - v_constant| = {err_tab:.2e} m/s\n")
print("| FBGA | mean [ms] | p99 [ms] | max [ms] | mean vs fbga_py |")
print("|---|---:|---:|---:|---:|")
print(f"| rrdeploy numpy (closed-form roots) | {t_np.mean():.4f} | "
      f"{np.percentile(t_np, 99):.4f} | {t_np.max():.4f} | {t_cpp.mean() / t_np.mean():.2f}x |")
print(f"| rrdeploy numpy, 3-knot speed table (Newton roots) | {t_tab.mean():.4f} | "
      f"{np.percentile(t_tab, 99):.4f} | {t_tab.max():.4f} | {t_cpp.mean() / t_tab.mean():.2f}x |")
print(f"| fbga_py (C++ core, Python g-g-v callbacks) | {t_cpp.mean():.4f} | "
      f"{np.percentile(t_cpp, 99):.4f} | {t_cpp.max():.4f} | 1 |")
