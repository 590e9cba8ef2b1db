"""One closed-loop run of a built scenario, as ``rrjax simulate`` does it, and its outputs."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import jax
import numpy as np

from rrjax.stack import (CRASH_REASONS, LAP_METRICS, StackConfig, lap_metrics, rollout,
                         straight_start, ticks_for)


@dataclasses.dataclass
class SimResult:
    laps: list            # one dict per lap (LAP_METRICS + crashed; lap_time_s None if not done)
    log: dict             # numpy arrays of the TickLog (every tick)
    ref: object           # the Reference followed
    config: StackConfig
    crashed: bool
    crash_time_s: float | None
    crash_reason: str | None = None     # off_track or non_finite (CRASH_REASONS)


def lap_rows(metrics: dict, n_laps: int) -> list[dict]:
    """Per-lap dicts from :func:`~rrjax.stack.lap_metrics` of one run (no batch axis)."""
    m = {k: np.asarray(v) for k, v in metrics.items()}
    rows = []
    for i in range(n_laps):
        row = {"lap": i + 1}
        for k in LAP_METRICS:
            row[k] = float(m[k][i])
        if not bool(m["completed"][i]):
            row["lap_time_s"] = None
        row["crashed"] = bool(m["crashed"][i])
        rows.append(row)
    return rows


# Where one car's rollout runs (``rrjax simulate --device``): "auto" takes the CPU whenever
# the default backend is an accelerator. One car is a chain of small dependent kernels,
# which a GPU launches one by one: measured with PP + MS-NN + every-tick FBGA on Track B,
# 1.5e3 car-steps/s on an H200 against 3.9e4 on a 2-core CPU (benchmarks/RESULTS.md,
# issue 42). "default" keeps JAX's default device; "cpu" always the CPU.
DEVICES = ("auto", "cpu", "default")


def one_car_device(choice: str = "auto"):
    """The device for a one-car rollout (see :data:`DEVICES`), or None for JAX's default."""
    if choice not in DEVICES:
        raise ValueError(f"device must be one of {', '.join(DEVICES)}, got {choice!r}")
    if choice == "default" or (choice == "auto" and jax.default_backend() == "cpu"):
        return None
    return jax.devices("cpu")[0]


def run_scenario(sc, seed: int = 0, n_ticks: int | None = None, s0=None,
                 device: str = "auto") -> SimResult:
    """:func:`run` on a :class:`~rrjax.scenario.Scenario` (its reference, params, config)."""
    return run(sc.ref, sc.params, sc.config, seed, n_ticks, s0, device)


def run(ref, p, cfg, seed: int = 0, n_ticks: int | None = None, s0=None,
        device: str = "auto") -> SimResult:
    """Run from a flying start on the raceline at ``s0`` (default: its straightest point),
    on the device :func:`one_car_device` picks for ``device``."""
    n = ticks_for(ref, cfg) if n_ticks is None else n_ticks
    s0 = straight_start(ref) if s0 is None else s0
    dev = one_car_device(device)
    key = jax.random.PRNGKey(seed)
    if dev is not None:
        ref, p, key = jax.device_put((ref, p, key), dev)
    final, log = _rollout_jit(ref, p, cfg, key, n, s0)
    laps = lap_rows(lap_metrics(final, cfg), cfg.n_laps)
    log = {k: np.asarray(v) for k, v in log._asdict().items()} if log is not None else {}
    crashed = bool(final.crashed)
    return SimResult(laps, log, ref, cfg, crashed,
                     float(final.crash_time) if crashed else None,
                     CRASH_REASONS[int(final.crash_reason)] if crashed else None)


_rollout_jit = jax.jit(rollout, static_argnums=(2, 4))


def write_run(out, result: SimResult, meta: dict) -> dict:
    """``metrics.json`` (``laps``: one object per lap) and ``trajectory.png``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    doc = {**meta, "crashed": result.crashed, "crash_time_s": result.crash_time_s,
           "crash_reason": result.crash_reason,
           "raceline_lap_time_s": float(result.ref.lap_time), "laps": result.laps}
    (out / "metrics.json").write_text(json.dumps(doc, indent=2))
    plot_trajectory(out / "trajectory.png", result.ref, [(result.log, meta.get("label", ""))])
    return doc


def plot_trajectory(path, ref, runs, title: str = "") -> None:
    """Track bounds, raceline, and each run's path coloured by speed (crash marked)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    fig, ax = plt.subplots(figsize=(7, 5))
    line = ref.line
    (lx, ly), (rx, ry) = line.bounds()
    for bx, by in ((lx, ly), (rx, ry)):
        bx, by = np.asarray(bx, float), np.asarray(by, float)
        ax.plot(np.r_[bx, bx[:1]], np.r_[by, by[:1]], "k-", lw=1)
    ax.plot(np.asarray(line.x, float), np.asarray(line.y, float), "--", color="0.6", lw=0.8,
            label="raceline")
    vmax = max(float(np.nanmax(r[0]["v"])) if len(r[0].get("v", [])) else 1.0 for r in runs)
    lc = lc_first = None
    for k, (log, label) in enumerate(runs):
        if not len(log.get("x", [])):
            continue
        x, y, v = (np.asarray(log[c], float) for c in ("x", "y", "v"))
        pts = np.stack([x, y], axis=1)[:, None, :]
        segs = np.concatenate([pts[:-1], pts[1:]], axis=1)
        lc = LineCollection(segs, cmap="viridis" if k == 0 else "autumn",
                            norm=plt.Normalize(0, vmax), lw=2.0 if k == 0 else 1.2,
                            alpha=1.0 if k == 0 else 0.7)
        lc.set_array(v[:-1])
        ax.add_collection(lc)
        if k == 0:
            lc_first = lc
        crashed = np.asarray(log.get("crashed", np.zeros(1)), bool)
        if crashed.any():
            i = int(np.argmax(crashed))
            ax.plot(x[i], y[i], "rx", ms=10, mew=2, label="crash")
        ax.plot([], [], color=plt.get_cmap("viridis" if k == 0 else "autumn")(0.7),
                label=label or f"run {k + 1}")
    if lc_first is not None:            # the colour bar is the first (main) run's
        fig.colorbar(lc_first, ax=ax, label="speed [m/s]")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title or ref.line.name)
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
