"""Per-module compute time of one stack step on this machine, as the paper's box plot: each
module jit-compiled for one car and called individually (wall time per call, after warm-up),
plus the whole fused tick."""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from rrjax.control.tracking import cl_horizon, lookahead_point, pp_horizon
from rrjax.fbga_jax.planner import solve_profile
from rrjax.msnn.model import predict
from rrjax.stack import init_state, tick


def _samples(fn, args, n):
    jax.block_until_ready(fn(*args))
    out = np.empty(n)
    for i in range(n):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        out[i] = (time.perf_counter() - t) * 1e3
    return out


def module_times(ref, p, cfg, n: int = 300) -> dict:
    """``{module: (n,) milliseconds}`` for PP, CL, FBGA on PP's and CL's horizons, MS-NN, and
    the whole tick (float32, one car)."""
    line = ref.line
    s_grid = jnp.linspace(0.0, cfg.horizon_m, cfg.horizon_nodes, dtype=line.s.dtype)
    s0 = jnp.asarray(3.0, line.s.dtype)
    pt = line.evaluate(s0)
    x = pt.x - 0.05 * jnp.sin(pt.psi)
    y = pt.y + 0.05 * jnp.cos(pt.psi)
    psi = pt.psi + 0.03
    v = ref.speed(s0)

    @jax.jit
    def pp(x, y, psi, v):
        tgt = lookahead_point(line, s0, p.lookahead(v))
        return pp_horizon(line, x, y, psi, tgt, s_grid).kappa

    @jax.jit
    def cl(x, y, psi, v):
        tgt = lookahead_point(line, s0, p.lookahead(v))
        return cl_horizon(line, x, y, psi, pt.kappa, tgt, s_grid).kappa

    steps = 8 if cfg.fbga_newton_steps is None else cfg.fbga_newton_steps
    fb = jax.jit(lambda k, v: solve_profile(s_grid, k, v, p.ggv.v_max, p.ggv, "exact", steps).v)
    w = cfg.msnn.w + 1
    win = [jnp.full((w,), a, line.s.dtype) for a in (0.5, 3.0, 4.5, 0.2)]
    nn = jax.jit(lambda r, vv, ay, ax: predict(p.msnn, cfg.msnn, r, vv, ay, ax))
    st = init_state(ref, p, cfg, jax.random.PRNGKey(0), 3.0)
    tk = jax.jit(lambda s: tick(ref, p, cfg, s)[0].plant.q)
    k_pp = pp(x, y, psi, v)
    k_cl = cl(x, y, psi, v)
    return {
        "PP": _samples(pp, (x, y, psi, v), n),
        "CL": _samples(cl, (x, y, psi, v), n),
        "FBGA (PP)": _samples(fb, (k_pp, v), n),
        "FBGA (CL)": _samples(fb, (k_cl, v), n),
        "MS-NN": _samples(nn, win, n),
        "whole tick": _samples(tk, (st,), n),
    }


def summarise(times: dict) -> dict:
    return {k: {"median_ms": float(np.median(v)), "mean_ms": float(np.mean(v)),
                "p95_ms": float(np.percentile(v, 95)), "max_ms": float(np.max(v))}
            for k, v in times.items()}


def plot_times(times: dict, path, paper_ms: dict | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(times)
    fig, ax = plt.subplots(figsize=(7, 3.4))
    ax.boxplot([times[k] for k in names], showfliers=True)
    ax.set_xticks(range(1, len(names) + 1), names, fontsize=8)
    if paper_ms:
        for i, k in enumerate(names, start=1):
            if k in paper_ms:
                ax.plot(i, paper_ms[k], "r*", ms=9, label="paper (Jetson Orin Nano), mean"
                        if i == 1 else None)
    ax.set_yscale("log")
    ax.set_ylabel("wall time per call [ms]")
    ax.axhline(1000 / 150, color="0.5", ls="--", lw=1, label="150 Hz budget (6.7 ms)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
