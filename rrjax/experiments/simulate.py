"""One closed-loop run on a built-in track, as ``rrjax simulate`` does it, and its outputs."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from rrjax.control import LookaheadSchedule
from rrjax.dynamics import preset as vehicle_preset
from rrjax.stack import StackConfig, lap_metrics, make_params, rollout, ticks_for
from rrjax.stack.loop import cast_floats, newton_steps_for, straight_start

LAP_KEYS = ("lap_time_s", "mean_dev_cm", "max_dev_cm", "rms_steer_rate", "max_v", "max_ax",
            "max_ay", "mean_v_err", "rms_v_err", "max_v_err", "crashed")


@dataclasses.dataclass
class SimResult:
    laps: list            # one dict per lap (LAP_KEYS; lap_time_s None when not completed)
    log: dict             # numpy arrays of the TickLog (every tick)
    ref: object           # the Reference followed
    config: StackConfig
    crashed: bool
    crash_time_s: float | None


def lap_rows(metrics: dict, n_laps: int) -> list[dict]:
    """Per-lap dicts from :func:`~rrjax.stack.lap_metrics` of one run (no batch axis)."""
    m = {k: np.asarray(v) for k, v in metrics.items()}
    rows = []
    for i in range(n_laps):
        row = {"lap": i + 1}
        for k in LAP_KEYS:
            val = m[k][i]
            if k == "crashed":
                row[k] = bool(val)
            elif k == "lap_time_s":
                row[k] = None if not bool(m["completed"][i]) else float(val)
            else:
                row[k] = float(val)
        rows.append(row)
    return rows


def stack_setup(track, controller: str, steering: str, velocity: str, ggv,
                laps: int, preset: str = "paper", msnn=None, dtype=jnp.float32, log_every=1,
                plant: str | None = None, v_max: float | None = None, **cfg_kw):
    """``(ref, params, config)`` of a run. ``track``: a Track or any track spec (``A``, ``B``,
    a CSV, JSON or map.yaml); ``ggv``: an envelope name, file or GGV, capped at the car's top
    speed (``v_max``, default the preset's); the reference is solved once per value
    (:func:`rrjax.scenario.reference`, the path curvature limited by the car's steering);
    ``plant`` overrides the preset's vehicle model (e.g. ``"mjx"``)."""
    from rrjax.scenario import reference, resolve_envelope

    env = resolve_envelope(ggv, v_max=v_max, preset=preset)
    vp, vc = vehicle_preset(preset)
    ref = reference(track, env, vehicle=vp).astype(dtype)
    if plant is not None:
        vc = dataclasses.replace(vc, model=plant)
    msnn_cfg = msnn[1] if msnn is not None else StackConfig().msnn
    cfg_kw.setdefault("fbga_newton_steps", newton_steps_for(env))
    cfg = StackConfig(controller=controller, steering=steering, velocity=velocity, vehicle=vc,
                      n_laps=laps, log_every=log_every, msnn=msnn_cfg, **cfg_kw)
    la = LookaheadSchedule.cl_paper() if controller == "cl" else LookaheadSchedule.pp_paper()
    p = make_params(vp, env, la, msnn[0] if msnn is not None else None, cfg)
    return ref, cast_floats(p, dtype), cfg


def run(ref, p, cfg, seed: int = 0, n_ticks: int | None = None, s0=None) -> SimResult:
    """Run from a flying start on the raceline at ``s0`` (default: its straightest point)."""
    n = ticks_for(ref, cfg) if n_ticks is None else n_ticks
    s0 = straight_start(ref) if s0 is None else s0
    final, log = _rollout_jit(ref, p, cfg, jax.random.PRNGKey(seed), n, s0)
    laps = lap_rows(lap_metrics(final, cfg), cfg.n_laps)
    log = {k: np.asarray(v) for k, v in log._asdict().items()} if log is not None else {}
    crashed = bool(final.crashed)
    return SimResult(laps, log, ref, cfg, crashed,
                     float(final.crash_time) if crashed else None)


_rollout_jit = jax.jit(rollout, static_argnums=(2, 4))


def write_run(out, result: SimResult, meta: dict) -> dict:
    """``metrics.json`` (``laps``: one object per lap) and ``trajectory.png``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    doc = {**meta, "crashed": result.crashed, "crash_time_s": result.crash_time_s,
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
