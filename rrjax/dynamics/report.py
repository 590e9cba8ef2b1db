"""Plant identification report: what a given virtual car can do (``rrjax plant report``).

Quasi-steady manoeuvres, run as one batch each:

* constant steering angles (8 of them, 0.05 to 0.4 rad) with the speed command ramped slowly
  from 0.5 m/s to the top speed over 25 s: the lateral acceleration grows as ``v^2 / R`` until
  the tyres saturate; ``max_ay_mps2`` is the largest 0.2 s-averaged lateral acceleration;
* full acceleration from rest and full braking from top speed on a straight:
  ``max_ax_mps2``, ``min_ax_mps2`` (0.2 s averages) and the speed-dependent traction limit;
* a steering step of 0.1 rad at 2 m/s: ``steer_step_t63_s``, the time from the command to
  63 % of the steady yaw rate (dead time + lag + chassis response).

Writes ``plant_report.json``, ``ggv.csv`` (TUM format: per speed bin the traction limit and
the largest lateral acceleration reached) and ``gg.png`` (the executed g-g samples).
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from rrjax.dynamics.plant import Command, init, rollout
from rrjax.dynamics.vehicle import VehicleConfig, VehicleParams


def _smooth(a, n):
    k = np.ones(n) / n
    return np.apply_along_axis(lambda r: np.convolve(r, k, mode="valid"), -1, a)


def plant_report(params: VehicleParams, config: VehicleConfig, out=None, progress=print) -> dict:
    dt = config.dt
    v_top = float(params.v_max)
    win = max(1, int(round(0.2 / dt)))
    run = jax.jit(lambda st, cmd: rollout(params, st, cmd, config)[1:])
    run_b = jax.jit(jax.vmap(lambda st, cmd: rollout(params, st, cmd, config)[1:]))

    # Circles at increasing speed.
    progress("plant report: constant-steer speed ramps")
    steers = np.linspace(0.05, float(params.delta_max), 8)
    T = int(25.0 / dt)
    ramp = np.linspace(0.5, v_top, T)
    st0 = jax.vmap(lambda _: init(params, jnp.array([0.0, 0.0, 0.0, 0.5]), config))(jnp.arange(8))
    cmd = Command(jnp.asarray(np.repeat(steers[:, None], T, 1)), jnp.asarray(np.tile(ramp, (8, 1))))
    qs, _, imus = (np.asarray(a) for a in run_b(st0, cmd))
    ay = _smooth(np.abs(imus[..., 1]), win)
    v_c = _smooth(np.hypot(qs[..., 3], qs[..., 4]), win)
    max_ay = float(ay.max())

    # Straight-line acceleration and braking.
    progress("plant report: straight-line acceleration and braking")
    T2 = int(8.0 / dt)
    qa, _, ia = (np.asarray(a) for a in run(init(params, jnp.zeros(3), config),
                                             Command(jnp.zeros(T2), jnp.full(T2, v_top + 1.0))))
    qb, _, ib = (np.asarray(a) for a in run(init(params, jnp.array([0.0, 0.0, 0.0, v_top]), config),
                                             Command(jnp.zeros(T2), jnp.zeros(T2))))
    ax_acc = _smooth(ia[:, 0], win)
    ax_brk = _smooth(ib[:, 0], win)
    max_ax, min_ax = float(ax_acc.max()), float(ax_brk.min())

    # Steering step at 2 m/s.
    progress("plant report: steering step")
    T3, t0 = int(3.0 / dt), int(1.0 / dt)
    steer = np.where(np.arange(T3) >= t0, 0.1, 0.0)
    qs3, _, _ = (np.asarray(a) for a in run(init(params, jnp.array([0.0, 0.0, 0.0, 2.0]), config),
                                             Command(jnp.asarray(steer), jnp.full(T3, 2.0))))
    r = qs3[:, 5]
    r_ss = r[-int(0.5 / dt):].mean()
    after = np.flatnonzero(r[t0:] >= 0.63 * r_ss)
    t63 = float((after[0] + 1) * dt) if after.size else float("nan")

    # g-g-v table: traction limit from the acceleration run, lateral from the ramps.
    v_acc = _smooth(np.hypot(qa[:, 3], qa[:, 4]), win)
    bins = np.arange(0.0, v_top + 1e-9, 0.5)
    ax_tab, ay_tab = [], []
    for v in bins:
        near = np.abs(v_acc - v) < 0.25
        ax_tab.append(float(ax_acc[near].max()) if near.any() else max_ax)
        near_c = np.abs(v_c - v) < 0.25
        ay_tab.append(float(ay[near_c].max()) if near_c.any() else max_ay)
    ay_tab = np.maximum.accumulate(np.asarray(ay_tab)[::-1])[::-1]  # best reachable at <= v
    report = {"max_ay_mps2": max_ay, "max_ax_mps2": max_ax, "min_ax_mps2": min_ax,
              "steer_step_t63_s": t63, "top_speed_mps": float(v_acc.max()),
              "steady_yaw_rate_step_radps": float(r_ss)}
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "plant_report.json").write_text(json.dumps(report, indent=2))
        from rrjax.track.io import GGVTable, write_ggv_csv
        write_ggv_csv(out / "ggv.csv", GGVTable(bins, np.maximum(np.asarray(ax_tab), 1e-3),
                                                 np.maximum(ay_tab, 1e-3)))
        _gg_plot(out / "gg.png", imus, ia, ib)
        progress(f"wrote {out}/plant_report.json, ggv.csv, gg.png")
    return report


def _gg_plot(path, imus, ia, ib):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 5))
    ax.plot(imus[..., 1].ravel()[::5], imus[..., 0].ravel()[::5], ".", ms=1, label="steer ramps")
    ax.plot(ia[:, 1], ia[:, 0], ".", ms=1, label="acceleration")
    ax.plot(ib[:, 1], ib[:, 0], ".", ms=1, label="braking")
    ax.set_xlabel("ay [m/s^2]")
    ax.set_ylabel("ax [m/s^2]")
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
