"""Train-and-score helpers for the MS-NN: one configuration, and the paper's AIC grid."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from rrjax.msnn.logs import make_windows
from rrjax.msnn.metrics import report
from rrjax.msnn.io import save
from rrjax.msnn.model import MSNN, MSNNConfig
from rrjax.train.msnn_fit import FitConfig, evaluate, fit

PAPER_GRID = tuple((n, w) for n in (3, 2, 1) for w in (14, 9))


def train_one(config: MSNNConfig, train_logs, val_logs, recipe: FitConfig = FitConfig(),
              out_dir=None, checkpoint=True, progress=True, plots=True,
              reserve: int = 0, target: str = "commanded") -> tuple[dict, MSNN]:
    """Fit one MS-NN on logs and score it. Returns ``(metrics, msnn)``: the metrics dict (as
    ``metrics.json``) and the fitted :class:`~rrjax.msnn.MSNN`.

    ``reserve``: see :func:`~rrjax.msnn.make_windows` (same targets for every window length).
    """
    tw = make_windows(train_logs, config.w, config.ts, reserve=reserve, target=target)
    vw = make_windows(val_logs, config.w, config.ts, reserve=reserve, target=target)
    ck = None
    if out_dir is not None and checkpoint:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        ck = Path(out_dir) / "checkpoint.npz"
    res = fit(config, tw, vw, recipe=recipe, checkpoint=ck, progress=progress)
    pt, pv = evaluate(res.params, config, tw), evaluate(res.params, config, vw)
    metrics = {
        "model": config.kind, "n": config.n, "w": config.w, "ts": config.ts,
        "n_params": config.n_params, "target": target,
        "train": report(tw.target, pt, config.n_params),
        "val": report(vw.target, pv, config.n_params),
        "epochs_run": res.epochs_run, "best_epoch": res.best_epoch + 1,
        "stopped_early": bool(res.stopped_early), "fit_wall_s": res.wall_s,
        "recipe": {"lr": recipe.lr, "batch_size": recipe.batch_size, "epochs": recipe.epochs,
                   "patience": recipe.patience, "mode": recipe.mode,
                   "warm_start": recipe.warm_start},
    }
    if out_dir is not None:
        out = Path(out_dir)
        save(MSNN(res.params, config), out)
        (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
        np.savez(out / "history.npz", train=res.train_loss, val=res.val_loss)
        if plots:
            from rrjax.msnn.plot import plot_steering, plot_taps

            plot_taps([res.params], [config.kind], config.ts, out / "fir_taps.png")
            plot_steering({"training": (tw.target, {config.kind: pt}),
                           "validation": (vw.target, {config.kind: pv})},
                          config.ts, out / "steering.png")
    return metrics, MSNN(res.params, config)


CONVERGED_SHARE = 0.99   # converged: the best epoch is not in the last 1 % of the budget


def converged(metrics: dict) -> bool:
    """Whether a fit of :func:`train_one` converged: early stopping fired, or its best
    validation epoch lies before the last 1 % of the epoch budget."""
    budget = metrics.get("recipe", {}).get("epochs")
    best = metrics.get("best_epoch")
    if budget is None or best is None:
        return False
    return bool(metrics.get("stopped_early")) or best <= CONVERGED_SHARE * budget


def aic_grid(train_logs, val_logs, kind: str = "extended", grid=PAPER_GRID,
             recipe: FitConfig = FitConfig(), out_dir=None, progress=True, ts: float = 0.05,
             wheelbase: float = 0.33, target: str = "commanded") -> list[dict]:
    """Fit every ``(n, w)`` of ``grid`` and rank by validation AIC (lowest first); ``target``
    as in :func:`rrjax.msnn.make_windows`.

    Every configuration is trained and scored on the same target samples (windows end
    ``max w`` samples before each log's end), so the AICs compare like with like.
    Writes ``aic_grid.json`` and ``aic_grid.md`` (and each fit under ``n{n}_w{w}/``) to
    ``out_dir``; finished configurations found there are not refitted.
    """
    rows = []
    for i, (n, w) in enumerate(grid):
        cfg = MSNNConfig(kind, n, w, ts, wheelbase)
        sub = Path(out_dir) / f"n{n}_w{w}" if out_dir is not None else None
        done = sub / "metrics.json" if sub is not None else None
        if done is not None and done.exists():
            m = json.loads(done.read_text())
        else:
            if progress:
                print(f"[{i + 1}/{len(grid)}] {kind} n={n} w={w}", flush=True)
            m, _ = train_one(cfg, train_logs, val_logs, recipe, sub, progress=progress,
                             plots=False, reserve=max(w_ for _, w_ in grid), target=target)
        rows.append({"n": n, "w": w, "n_params": m["n_params"], "val_aic": m["val"]["aic"],
                     "val_rmse": m["val"]["rmse"], "train_rmse": m["train"]["rmse"],
                     "epochs_run": m["epochs_run"], "best_epoch": m.get("best_epoch"),
                     "budget": m.get("recipe", {}).get("epochs"),
                     "converged": converged(m)})
    rows.sort(key=lambda r: r["val_aic"])
    for rank, r in enumerate(rows, start=1):
        r["rank"] = rank
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        (out / "aic_grid.json").write_text(json.dumps(rows, indent=2))
        lines = ["| rank | n | w | params | val AIC | val RMSE [rad] | train RMSE [rad] |",
                 "|---:|---:|---:|---:|---:|---:|---:|"]
        lines += [f"| {r['rank']} | {r['n']} | {r['w']} | {r['n_params']} | {r['val_aic']:.1f} "
                  f"| {r['val_rmse']:.4f} | {r['train_rmse']:.4f} |" for r in rows]
        (out / "aic_grid.md").write_text("\n".join(lines) + "\n")
    return rows
