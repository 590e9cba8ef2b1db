"""What ``rrjax identify`` writes: ``identified.json``, the ``preset.json`` every command takes
as ``--preset``, ``fit.json`` and the figures (predicted vs measured motion, residuals over the
prediction horizon, the identified handling diagram over the data)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from rrjax.dynamics.identify import predict_windows
from rrjax.dynamics.vehicle import VehicleConfig, VehicleParams


def preset_document(vehicle: VehicleParams, config: VehicleConfig, name: str, source: str
                    ) -> dict:
    """The JSON of a preset file (:func:`rrjax.dynamics.preset` reads it)."""
    return {"name": name, "source": source,
            "params": {f.name: float(getattr(vehicle, f.name))
                       for f in dataclasses.fields(VehicleParams)},
            "config": {"model": config.model, "substeps": config.substeps, "dt": config.dt,
                       "steer_delay_ticks": config.steer_delay_ticks,
                       "sensor_delay_ticks": config.sensor_delay_ticks,
                       "overruns": config.overruns,
                       "compute_timeout": config.compute_timeout}}


def write_outputs(out, result: dict, sources) -> None:
    """``identified.json``, ``preset.json`` and the figures, written together at the end
    (a temporary directory renamed into place: an interrupted run leaves nothing half
    written)."""
    import shutil
    import tempfile

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".identify.", dir=out.parent))
    try:
        keys = ("params", "std", "val", "preset", "identifiability", "better_than_preset")
        doc = {k: result[k] for k in keys if k in result}
        (tmp / "identified.json").write_text(json.dumps(doc, indent=2))
        pre = preset_document(result["vehicle"], result["config"],
                              f"identified from {result['preset']}",
                              "rrjax identify on " + ", ".join(map(str, sources)))
        # a fit that predicts worse than the preset is not a car to use: kept for reading
        # as fitted_preset.json, never as the preset.json commands take
        name = "preset.json" if result.get("better_than_preset", True) else \
            "fitted_preset.json"
        (tmp / name).write_text(json.dumps(pre, indent=2))
        (tmp / "fit.json").write_text(json.dumps(result["fit"], indent=2))
        plot_identification(tmp, result)
        if out.exists():
            if name != "preset.json" and (out / "preset.json").exists():
                (out / "preset.json").unlink()      # an earlier run's: not this fit's car
            for f in tmp.iterdir():
                shutil.move(str(f), out / f.name)
            tmp.rmdir()
        else:
            tmp.rename(out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def plot_identification(out, result: dict) -> None:
    """``predictions.png`` (predicted vs measured paths of validation windows),
    ``residuals.png`` (errors over the 1-s horizon, identified vs preset) and
    ``handling.png`` (the identified car's steady-state handling diagram over the data)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    trn, val, H, Dmax = result["_windows"]
    p, cfg = result["vehicle"], result["config"]
    p0, cfg_0 = result["start"]
    pr = np.asarray(predict_windows(p, cfg, val, cfg.steer_delay_ticks, Dmax, H))
    pb = np.asarray(predict_windows(p0, cfg_0, val, cfg_0.steer_delay_ticks, Dmax, H))
    fig, ax = plt.subplots(figsize=(6, 5))
    pick = np.linspace(0, val.size - 1, min(val.size, 12)).astype(int)
    for n, i in enumerate(pick):
        ax.plot(val.target[i, :, 0], val.target[i, :, 1], "k-", lw=2,
                label="measured" if n == 0 else None)
        ax.plot(pr[i, :, 0], pr[i, :, 1], "-", color="tab:green", lw=1.2,
                label="identified" if n == 0 else None)
        ax.plot(pb[i, :, 0], pb[i, :, 1], "--", color="tab:red", lw=1,
                label="preset" if n == 0 else None)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("1-s open-loop predictions from logged states (validation)", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(Path(out) / "predictions.png", dpi=120)
    plt.close(fig)

    fig, axs = plt.subplots(1, 3, figsize=(10, 3))
    t = cfg.dt * np.arange(1, val.target.shape[1] + 1)
    for a, (k, lab) in zip(axs, ((None, "position error [m]"), (3, "speed error [m/s]"),
                                 (4, "yaw-rate error [rad/s]"))):
        for pred, name, c in ((pr, "identified", "tab:green"), (pb, "preset", "tab:red")):
            e = pred - val.target
            v = np.hypot(e[..., 0], e[..., 1]) if k is None else np.abs(e[..., k])
            a.plot(t, np.sqrt(np.mean(v ** 2, axis=0)), color=c, label=name)
        a.set_xlabel("prediction time [s]")
        a.set_ylabel("RMS " + lab)
        a.grid(alpha=0.3)
    axs[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(Path(out) / "residuals.png", dpi=120)
    plt.close(fig)

    from rrjax.dynamics.lut import steady_state_ay

    v_data = np.asarray(val.z0[:, 3])
    speeds = np.quantile(v_data, [0.2, 0.5, 0.8]) if v_data.size else np.array([2.0])
    deltas = np.linspace(0.0, float(p.delta_max), 25)
    fig, ax = plt.subplots(figsize=(5.5, 4))
    for v in speeds:
        v = max(float(v), 0.5)
        ay = np.asarray(steady_state_ay(p, cfg.model, deltas, np.full_like(deltas, v)))
        ax.plot(ay, deltas - float(p.wheelbase) * ay / v ** 2, label=f"v = {v:.1f} m/s")
    # the data: every training window's start, the steering in effect (the command one dead
    # time earlier) against the measured lateral acceleration
    d = int(cfg.steer_delay_ticks)
    z = trn.z0
    ok = z[:, 3] > 0.5
    delta_now = trn.steer[:, Dmax + H - d]
    ax.scatter(np.abs(z[ok, 6]),
               np.abs(delta_now[ok]) - float(p.wheelbase) * np.abs(z[ok, 6]) / z[ok, 3] ** 2,
               s=6, c="0.5", alpha=0.5, label="logged (window starts)")
    ax.set_xlabel("steady lateral acceleration ay [m/s^2]")
    ax.set_ylabel("delta - L ay / v^2 [rad] (understeer)")
    ax.set_title(f"identified handling diagram and the logs ({int(ok.sum())} window starts "
                 "above 0.5 m/s)", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(Path(out) / "handling.png", dpi=120)
    plt.close(fig)
