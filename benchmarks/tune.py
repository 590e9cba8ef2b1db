"""Tuning benchmark: the jointly tuned stack (envelope + look-ahead + MS-NN + speed preview, by
gradient on the CVaR objective) against CMA-ES and dense random search at the same wall clock on
the same machine, the grid, the start and the hand-found extended stack of ``rrjax reproduce``;
each on held-out randomised plants, a held-out track and the MuJoCo multibody car.

    python benchmarks/tune.py [--full] [--out /tmp/rrjax_tune_bench] [--w-risk 1]
    python benchmarks/tune.py --w-risk 0,1,3 --baselines none    # the risk weight's effect
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

# the repo root instead of this folder: benchmarks/rrdeploy.py must not shadow the rrdeploy
# package the exported bundle is driven with
sys.path[0] = str(Path(__file__).resolve().parents[1])

import rrjax  # noqa: E402
rrjax.use_fast_cpu_reductions()  # the rrjax command's XLA setting (rrjax/_xla.py)
import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)       # the offline raceline

from rrjax.experiments.msnn_data import tuning_msnn  # noqa: E402
from rrjax.train.tune import TuneSettings, tune  # noqa: E402

p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
p.add_argument("--full", action="store_true", help="the full settings instead of --quick's")
p.add_argument("--out", default="/tmp/rrjax_tune_bench")
p.add_argument("--w-risk", default="1", help="comma list of CVaR weights (one run each)")
p.add_argument("--baselines", default="cmaes,random_dense", help="comma list, or none")
p.add_argument("--params", default="ggv,lookahead,msnn,preview")
p.add_argument("--steps", type=int, default=None)
p.add_argument("--batch", type=int, default=None, help="training plants per step")
p.add_argument("--mjx-seeds", type=int, default=None)
p.add_argument("--held-out", type=int, default=None, help="held-out plants")
p.add_argument("--lr", type=float, default=None, help="Adam learning rate")
p.add_argument("--keep", action="store_true", help="resume from --out instead of clearing it")
a = p.parse_args()

fmt = lambda r: (f"{r['lap_time_s']:.3f}" if r.get("lap_time_s") is not None else "-",
                 f"{r['crash_rate']:.2f}")


def row(name, r, wall="-", evals="-", track=None, mjx=None):
    t = fmt(track) if track else ("-", "-")
    m = fmt(mjx) if mjx else ("-", "-")
    print(f"| {name} | {wall} | {evals} | {' | '.join(fmt(r))} | {' | '.join(t)} | "
          f"{' | '.join(m)} |")


study = []
for w in [float(x) for x in a.w_risk.split(",")]:
    kw = {"w_risk": w, "params": tuple(a.params.split(",")),
          "baselines": () if a.baselines == "none" else tuple(a.baselines.split(","))}
    for k in ("steps", "batch", "mjx_seeds", "held_out", "lr"):
        if getattr(a, k) is not None:
            kw[k] = getattr(a, k)
    st = TuneSettings.make(not a.full, **kw)
    out = Path(a.out) / f"w_risk_{w:g}"
    if not a.keep:
        shutil.rmtree(out, ignore_errors=True)
    d = tune(out, st, progress=True, msnn=tuning_msnn(st, out, print))
    study.append((w, d))
    dev = jax.devices()[0]
    s = d["settings"]
    print(f"\n## w_risk {w:g}: {d['stack']}, {len(d['parameters'])} parameters "
          f"({', '.join(s['params'])}), {d['gradient_mode']} mode; {s['batch']} plants x "
          f"{s['horizon_s']} s per step, CVaR of the worst {s['risk_alpha']:.0%}; held out: "
          f"{s['held_out']} plants, track {d.get('held_out_track', {}).get('track', '-')}, "
          f"MJX car x {s['mjx_seeds']} seeds; {dev.platform} ({dev.device_kind})")
    print("\n| method | wall [s] | evaluations | held-out lap [s] | crash | held-out track lap "
          "[s] | crash | MJX lap [s] | crash |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    T = d.get("held_out_track", {}).get("methods", {})
    M = d.get("held_out_mjx", {}).get("methods", {})
    t = d["tuning"]
    row(f"gradient ({s['steps']} steps, {t['wall_per_step_s']:.2f} s/step)", d["held_out"],
        f"{t['wall_s']:.1f}", s["steps"] * s["batch"], T.get("gradient"), M.get("gradient"))
    for m, r in d["baselines"].items():
        row(f"{m} (population {r['population']})", r, f"{r['wall_s']:.1f}",
            r["evaluations"] * s["batch"], T.get(m), M.get(m))
    g = d["grid_best"]
    row(f"grid ({g['configurations']} configurations)", g, f"{g['wall_s']:.1f}",
        g["configurations"] * s["batch"])
    row("hand-found extended (reproduce)", d["reference_extended"], track=T.get(
        "reference_extended"), mjx=M.get("reference_extended"))
    row("initial", d["initial_held_out"], track=T.get("initial"), mjx=M.get("initial"))
    if "msnn_gain" in d:
        tm, sm = d["msnn_gain"]["tuned_msnn"], d["msnn_gain"]["supervised_msnn"]
        f = lambda x, n=2: "-" if x is None else f"{x:.{n}f}"
        print(f"\nMS-NN tuning (held-out plants, the rest of the tuned stack kept): lap "
              f"{f(tm['lap_time_s'], 3)} vs {f(sm['lap_time_s'], 3)} s with the supervised "
              f"weights, mean deviation {f(tm['mean_dev_cm'])} vs {f(sm['mean_dev_cm'])} cm, "
              f"5 Hz steering rate {f(tm['rms_steer_rate_5hz'], 3)} vs "
              f"{f(sm['rms_steer_rate_5hz'], 3)} rad/s, crash {tm['crash_rate']:.2f} vs "
              f"{sm['crash_rate']:.2f}")
    print(f"final parameters: { {k: v for k, v in d['final'].items() if k != 'msnn'} }")
    # the tuned stack goes to the car: rrjax export --from, then rrdeploy drives the
    # virtual car from the bundle
    from rrjax.deploy.bundle import drive_bundle, export

    export(out / "bundle", s["track"], d["stack"], out, progress=False)
    lap = drive_bundle(out / "bundle", s["preset"], laps=2)
    print(f"rrdeploy from the exported bundle ({out / 'bundle'}), nominal car, 2 laps: "
          f"lap {lap['lap_time_s']}, laps {lap['laps_done']}, max |n| "
          f"{100 * lap['max_dev_m']:.1f} cm, crashed {lap['crashed']}")

if len(study) > 1:
    print("\n## the risk weight's effect (gradient-tuned stack, held-out plants)")
    print("\n| w_risk | held-out lap [s] | crash | held-out track lap [s] | crash | MJX lap [s] "
          "| crash | final CVaR (train) |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|")
    for w, d in study:
        T = d.get("held_out_track", {})
        M = d.get("held_out_mjx", {})
        print(f"| {w:g} | {' | '.join(fmt(d['held_out']))} | "
              f"{' | '.join(fmt(T) if T else ('-', '-'))} | "
              f"{' | '.join(fmt(M) if M and 'crash_rate' in M else ('-', '-'))} | "
              f"{d['history'][-1]['cvar']:+.4f} |")

