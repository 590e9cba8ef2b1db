"""MS-NN training benchmark: epoch time and the 6000-epoch fit at the paper's data size
(~18 s training, ~6 s validation at Ts = 0.05 s), rrjax (jit-compiled epoch loop, optax)
side by side with nnodely 1.5.4 (PyTorch, one thread) in the same run, and the full
6-configuration AIC grid including compilation.

    python benchmarks/msnn.py [--nnodely-epochs 300]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
p.add_argument("--nnodely-epochs", type=int, default=300,
               help="epochs timed in nnodely (its 6000-epoch time is extrapolated)")
ARGS = p.parse_args()

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import rrjax  # noqa: E402
rrjax.use_fast_cpu_reductions()  # the rrjax command's XLA setting (rrjax/_xla.py)
import jax  # noqa: E402

from rrjax.msnn import MSNNConfig, make_windows  # noqa: E402
from rrjax.train.msnn_fit import FitConfig, fit  # noqa: E402
from rrjax.train.msnn_grid import PAPER_GRID  # noqa: E402
from rrjax.msnn.synthetic import synthetic_log  # noqa: E402   (a known steering law)

log = synthetic_log(np.random.default_rng(1), T=24.0, noise=0.004)
trn, val = log.slice_time(0, 18), log.slice_time(18, 24)
w = 9
cfg = MSNNConfig("extended", 1, w)
tw, vw = make_windows(trn, w), make_windows(val, w)
print(f"data: {tw.size} training and {vw.size} validation windows (w = {w}), "
      f"jax {jax.__version__} on {jax.devices()[0].platform}")

rows = []
from _timing import timeit  # noqa: E402

# rrjax: paper recipe without early stopping, 6000 epochs, median of 3 after compile
for mode in ("rrjax", "nnodely"):
    recipe = FitConfig(epochs=6000, patience=None, warm_start=False, chunk=6000, mode=mode)
    t_rr = timeit(lambda: fit(cfg, tw, vw, recipe=recipe, progress=False), 3)
    rows.append((f"rrjax ({mode} mode)", t_rr / 6000 * 1e3, t_rr))

try:
    import torch

    torch.set_num_threads(1)
    from rrjax.msnn import nnodely as nnodely_ref

    m = nnodely_ref.build("extended", 1, w, 0.33, np.zeros(6), np.full((1, w + 1), 0.1), [2.5])
    sig = lambda lg: {"rho": lg.resample(0.05).r / np.maximum(lg.resample(0.05).v, 0.5),
                      "v": lg.resample(0.05).v, "ay": lg.resample(0.05).ay,
                      "ax": lg.resample(0.05).ax, "delta": lg.resample(0.05).steer_cmd}
    m.loadData("train", {k: v.astype(np.float32) for k, v in sig(trn).items()})
    m.loadData("val", {k: v.astype(np.float32) for k, v in sig(val).items()})
    t = time.perf_counter()
    m.trainModel(train_dataset="train", validation_dataset="val", lr=1e-4, train_batch_size=200,
                 val_batch_size=vw.size, num_of_epochs=ARGS.nnodely_epochs, optimizer="Adam")
    t_nn = (time.perf_counter() - t) / ARGS.nnodely_epochs
    rows.append(("nnodely 1.5.4 (torch, 1 thread)", t_nn * 1e3, t_nn * 6000))
except ImportError as e:
    print(f"nnodely not installed ({e}); peer row skipped")
    t_nn = None

print("\n| trainer | ms / epoch | 6000-epoch fit [s] | vs nnodely |")
print("|---|---:|---:|---:|")
for name, ms, tot in rows:
    ratio = f"{t_nn * 1e3 / ms:.1f}x faster" if t_nn else "-"
    if name.startswith("nnodely"):
        ratio = "1.0x"
    print(f"| {name} | {ms:.4f} | {tot:.2f} | {ratio} |")

# the AIC grid, including compile (fresh shapes for every configuration), default recipe
jax.clear_caches()
from rrjax.train import msnn_fit  # noqa: E402

msnn_fit._CHUNKS.clear()
t = time.perf_counter()
for n, ww in PAPER_GRID:
    c = MSNNConfig("extended", n, ww)
    fit(c, make_windows(trn, ww, reserve=14), make_windows(val, ww, reserve=14), progress=False)
t_grid = time.perf_counter() - t
print(f"\nAIC grid (6 configurations, default recipe: LM warm start + Adam with early stopping, "
      f"compile included): {t_grid:.2f} s")
