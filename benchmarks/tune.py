"""Tuning benchmark: wall time per gradient step and per tuning run, side by side with the
grid search and random search of the same family (same held-out plants), and the quality
each reaches (held-out lap time, crash rate).

    python benchmarks/tune.py [--full] [--out /tmp/rrjax_tune_bench]
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rrjax.train.tune import TuneSettings, tune  # noqa: E402

p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
p.add_argument("--full", action="store_true", help="the full settings instead of --quick's")
p.add_argument("--out", default="/tmp/rrjax_tune_bench")
a = p.parse_args()
shutil.rmtree(a.out, ignore_errors=True)
d = tune(a.out, TuneSettings.make(not a.full), progress=False)
t = d["tuning"]
fmt = lambda r: (f"{r['lap_time_s']:.3f}" if r["lap_time_s"] is not None else "-",
                 f"{r['crash_rate']:.2f}")
print(f"gradient mode {d['gradient_mode']}, {len(d['parameters'])} parameters, "
      f"{d['settings']['batch']} plants x {d['settings']['horizon_s']} s per step")
print("\n| method | rollouts | wall [s] | held-out lap time [s] | held-out crash rate |")
print("|---|---:|---:|---:|---:|")
print(f"| gradient tuning ({d['settings']['steps']} steps, {t['wall_per_step_s']:.2f} s/step) | "
      f"{t['rollouts']} | {t['wall_s']:.1f} | {' | '.join(fmt(d['held_out']))} |")
g = d["grid_best"]
print(f"| grid ({g['configurations']} configurations, best) | "
      f"{g['configurations'] * d['settings']['batch']} | {g['wall_s']:.1f} | {' | '.join(fmt(g))} |")
r = d["random_best"]
print(f"| random search (best) | {r['rollouts']} | {r['wall_s']:.1f} | {' | '.join(fmt(r))} |")
print(f"| initial (paper look-ahead, nominal envelope) | - | - | "
      f"{' | '.join(fmt(d['initial_held_out']))} |")
print(f"\nfinal parameters: {d['final']}")
