"""rrjax identify on real F1TENTH logs: the AutoKoopman F1tenthCar measurements.

    python benchmarks/identify_real.py --autokoopman PATH/autoKoopman_codeocean/data/F1tenthCar
           [--preset paper] [--params mu,B_f,...] [--out DIR]

The data (Kochdumper and Bak, "Conformant synthesis for Koopman operator linearized systems",
IEEE Control Systems Letters 2022; in the AutoKoopman repository, GPL-3.0: not vendored
here, give its path): 41 runs of 3 s at 40 Hz, states x, y, heading, speed of the car's
centre, inputs the commanded steering angle and speed (``input.csv`` row k applies from state
k to k + 1). No yaw rate, no accelerations: they are derived from pose and speed
(:func:`rrjax.msnn.logs.derive_rates`), as the CSV reader does for any such log.

The runs are converted to rrjax's driving-log CSV (``DIR/logs``) and fitted with the CLI's
defaults; no validation logs are given, so whole logs are held out. Prints the validation
1-s position RMSE beside the untouched preset's, what the data could not identify, bounds
and convergence; writes ``DIR/identify_real.json``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

import rrjax  # noqa: E402

rrjax.use_fast_cpu_reductions()  # the rrjax command's XLA setting (rrjax/_xla.py)


def convert(src: Path, dst: Path) -> list:
    """Each ``measurement_k`` as ``dst/measurement_k.csv`` (t, x, y, psi, v, steer_cmd,
    v_cmd)."""
    dst.mkdir(parents=True, exist_ok=True)
    out = []
    runs = sorted(src.glob("measurement_*"), key=lambda p: int(p.name.split("_")[1]))
    if not runs:
        raise SystemExit(f"identify_real: no measurement_* folders in {src}")
    for run in runs:
        z = np.loadtxt(run / "trajectory.csv", delimiter=",", ndmin=2)
        u = np.loadtxt(run / "input.csv", delimiter=",", ndmin=2)
        n = min(len(u), len(z) - 1)
        t = np.loadtxt(run / "time.csv", ndmin=1)[:n] if (run / "time.csv").exists() else \
            0.025 * np.arange(n)
        rows = np.c_[t, z[:n, 0], z[:n, 1], z[:n, 2], z[:n, 3], u[:n, 0], u[:n, 1]]
        f = dst / f"{run.name}.csv"
        np.savetxt(f, rows, delimiter=",", header="t,x,y,psi,v,steer_cmd,v_cmd", comments="",
                   fmt="%.17g")
        out.append(f)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--autokoopman", required=True,
                    help="the F1tenthCar folder of AutoKoopman's autoKoopman_codeocean/data")
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--params", default=None, help="comma-separated (default: the CLI's)")
    ap.add_argument("--out", default="identify_real_out")
    args = ap.parse_args(argv)

    import jax

    jax.config.update("jax_enable_x64", True)
    from rrjax.dynamics.identify import DEFAULT_PARAMS, IdentifySettings, identify
    from rrjax.msnn import read_log_csv

    out = Path(args.out)
    files = convert(Path(args.autokoopman), out / "logs")
    logs = [read_log_csv(f) for f in files]
    names = tuple(args.params.split(",")) if args.params else DEFAULT_PARAMS
    t0 = time.perf_counter()
    res = identify(logs, None, args.preset, IdentifySettings(params=names), progress=True)
    wall = time.perf_counter() - t0
    v, rep = res["val"], res["identifiability"]
    speed = np.concatenate([lg.v for lg in logs])
    doc = {"runs": len(logs), "duration_s": [lg.duration for lg in logs][:3],
           "speed_range_mps": [float(speed.min()), float(speed.max())],
           "derived_columns": list(logs[0].derived), "params": res["params"],
           "std": res["std"], "identifiability": rep,
           "better_than_preset": res["better_than_preset"],
           "val_pos_rmse_1s_cm": 100 * v["pos_rmse_1s_m"],
           "preset_val_pos_rmse_1s_cm": 100 * v["baseline_pos_rmse_1s_m"], "wall_s": wall}
    (out / "identify_real.json").write_text(json.dumps(doc, indent=2, default=float))
    print()
    print("| logs | speed [m/s] | val 1-s pos RMSE [cm] | preset's [cm] | better | "
          "not identified | at a bound | converged | wall [s] |")
    print("|---|---|---|---|---|---|---|---|---|")
    print(f"| {len(logs)} x {logs[0].duration:.1f} s | {speed.min():.2f}-{speed.max():.2f} | "
          f"{doc['val_pos_rmse_1s_cm']:.2f} | {doc['preset_val_pos_rmse_1s_cm']:.2f} | "
          f"{'yes' if res['better_than_preset'] else 'no'} | "
          f"{', '.join(rep['not_identified']) or '-'} | {', '.join(rep['at_bound']) or '-'} | "
          f"{'yes' if rep['converged'] else 'no (' + str(rep['steps']) + ' steps)'} | "
          f"{wall:.0f} |")
    print()
    for k, val in res["params"].items():
        s = res["std"].get(k)
        print(f"  {k} = {val:.4g}" + ("" if s is None else f" +- {s:.2g}")
              + (f"   (not identified: {rep['not_identified'][k]})"
                 if k in rep["not_identified"] else ""))


if __name__ == "__main__":
    main()
