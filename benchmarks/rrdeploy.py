"""rrdeploy step latency (numpy, one core) for the exported stacks, beside the paper's Jetson
Orin Nano module means, and rrjax's own jitted single-car tick in the same run.

    python benchmarks/rrdeploy.py [--steps 3000]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "export"))

p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
p.add_argument("--steps", type=int, default=3000)
a = p.parse_args()

from rrdeploy.cli import bench  # noqa: E402
from rrjax.experiments.bundle import export  # noqa: E402

rows = []
with tempfile.TemporaryDirectory() as d:
    for stack in ("pp-kinematic-raceline", "pp-msnn-raceline", "pp-msnn-fbga"):
        out = Path(d) / stack
        export(out, "B", stack, None, "nominal", progress=False)
        r = bench(out, a.steps)
        rows.append((stack, r))
print("| stack (numpy, 1 thread) | mean [ms] | p99 [ms] | max [ms] | overruns | paper (Jetson) |")
print("|---|---:|---:|---:|---:|---|")
paper = {"pp-kinematic-raceline": "PP ~0.5", "pp-msnn-raceline": "PP ~0.5 + MS-NN 2.3",
         "pp-msnn-fbga": "PP ~0.5 + MS-NN 2.3 + FBGA 1.4 = ~4.2"}
for s, r in rows:
    print(f"| {s} | {r['mean_ms']:.4f} | {r['p99_ms']:.4f} | {r['max_ms']:.4f} | "
          f"{r['overruns']} | {paper[s]} |")
