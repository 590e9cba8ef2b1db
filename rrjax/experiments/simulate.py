"""One closed-loop run of a built scenario, as ``rrjax simulate`` does it (the run itself:
:mod:`rrjax.stack.drive`), and its outputs: ``metrics.json`` and the trajectory plot."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from rrjax.stack.drive import (DEVICES, SimResult, lap_rows, one_car_device, run,  # noqa: F401
                               run_scenario)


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
