"""``rrjax reproduce``: the paper's experimental section, end to end, on the virtual car.

Stages (each writes ``DIR/stages/<name>.json`` when done; a rerun skips finished stages, so an
interrupted reproduction loses at most the stage in flight):

1. ``envelopes``: the nominal and extended g-g-v envelopes, found the paper's way and
   automated: racelines for a grid of scales of a conservative ellipse (solved with equal
   knot counts, so they stack), the closed loop run on all of them as one batched rollout per
   stack, and the largest scale whose runs (and all smaller ones') stay healthy: no crash,
   every lap completed, max path deviation <= ``MAX_DEV_M``, RMS speed error <=
   ``MAX_RMS_V_ERR``. The MS-NN needs data from the nominal raceline and the nominal needs the
   MS-NN, so: (a) a first nominal with PP + kinematic steering (the data-collection stack),
   (b) logs and MS-NN training on it, (c) the nominal re-searched with PP and CL + MS-NN
   without replanning, (d) the extended grown from it with PP + MS-NN + FBGA.
2. ``msnn``: Table II (extended vs baseline MS-NN, RMSE and FVU), the AIC grid (n x w), the
   FIR taps and their peak, measured vs predicted steering. Every MS-NN here is fitted with
   the paper's recipe exactly (Adam from the neutral start, early stopping), which keeps the
   taps smooth on collinear closed-loop data; the least-squares warm start of
   ``rrjax msnn train`` fits tighter but extrapolates worse to other racelines.
3. ``table3``: Track A, cautious raceline, no replanning: CL, PP, CL + MS-NN, PP + MS-NN.
4. ``table4``: Track B: {CL, PP} + MS-NN x {no replanning, FBGA} x {nominal, extended}.
5. ``compute``: per-module compute time of a stack step on this machine.
6. ``report.md``, ``results.json`` and the figures.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from rrjax.control import LookaheadSchedule
from rrjax.dynamics import preset as vehicle_preset
from rrjax.experiments import paper
from rrjax.fbga_jax import GGV
from rrjax.stack import StackConfig, make_params, ticks_for
from rrjax.stack.batch import batched_runner, stack_params
from rrjax.stack.envelopes import TOP_SPEED, load_envelope
from rrjax.stack.loop import cast_floats, newton_steps_for, straight_start
from rrjax.stack.reference import cached_reference, stack_references

MAX_DEV_M = 0.20
MAX_RMS_V_ERR = 0.5
N_KNOTS = 400
IDS = {"pp": 0, "cl": 1, "raceline": 0, "fbga": 1, "kinematic": 0, "msnn": 1}


@dataclasses.dataclass(frozen=True)
class Settings:
    quick: bool = False
    nominal_scales: tuple = tuple(np.round(np.arange(1.0, 2.41, 0.05), 3))
    extended_factors: tuple = tuple(np.round(np.arange(1.0, 1.81, 0.025), 4))
    search_laps: int = 3
    search_seeds: int = 3
    laps: int = 3
    msnn_epochs: int = 6000
    grid_epochs: int = 6000
    timing_calls: int = 300
    sim_seeds: int = 3            # sensor-noise seeds per stack on the MJX car

    @classmethod
    def make(cls, quick: bool) -> "Settings":
        if not quick:
            return cls()
        return cls(quick=True, nominal_scales=tuple(np.round(np.arange(1.0, 2.41, 0.2), 3)),
                   extended_factors=tuple(np.round(np.arange(1.0, 1.61, 0.1), 3)),
                   search_laps=2, search_seeds=2, laps=2, msnn_epochs=6000, grid_epochs=2000,
                   timing_calls=100, sim_seeds=1)


def base_envelope() -> GGV:
    """The conservative starting point of the search: an ellipse ``ay 3.5, ax +1.2/-1.3``
    (a little above the paper's cautious one), top speed :data:`TOP_SPEED`."""
    return GGV.ellipse(ax_max=1.2, ax_min=-1.3, ay_max=3.5, v_max=TOP_SPEED)


def envelope_at(scale: float) -> GGV:
    b = base_envelope()
    return GGV.ellipse(ax_max=1.2 * scale, ax_min=-1.3 * scale, ay_max=3.5 * scale,
                       v_max=float(b.v_max))


def _limits(g: GGV) -> dict:
    return {"ay_max": float(g.ay_max[0] * g.ay_scale * g.grip),
            "ax_max": float(g.ax_max[0] * g.ax_scale * g.grip),
            "ax_min": float(g.ax_min[0] * g.ax_scale * g.grip), "v_max": float(g.v_max)}


class Context:
    """What the stages share: output folder, settings, the car, the trained MS-NN."""

    def __init__(self, out, settings: Settings, progress=True):
        self.out = Path(out)
        self.settings = settings
        self.progress = progress
        self.vp, self.vc = vehicle_preset("paper")
        self.msnn = None
        (self.out / "stages").mkdir(parents=True, exist_ok=True)
        (self.out / "figures").mkdir(parents=True, exist_ok=True)
        self.t0 = time.perf_counter()

    def say(self, msg):
        if self.progress:
            print(f"[{time.perf_counter() - self.t0:6.0f} s] {msg}", file=sys.stderr, flush=True)

    def stage(self, name):
        p = self.out / "stages" / f"{name}.json"
        return json.loads(p.read_text()) if p.exists() else None

    def save(self, name, doc):
        p = self.out / "stages" / f"{name}.json"
        tmp = p.with_suffix(".tmp")
        tmp.write_text(json.dumps(doc, indent=2, default=_json_default))
        tmp.replace(p)
        return doc

    def config(self, controller, steering, velocity, laps, env: GGV, log_every=0, plant=None):
        msnn_cfg = self.msnn[1] if self.msnn is not None else StackConfig().msnn
        vc = self.vc if plant is None else dataclasses.replace(self.vc, model=plant)
        return StackConfig(controller=controller, steering=steering, velocity=velocity,
                           vehicle=vc, n_laps=laps, log_every=log_every, msnn=msnn_cfg,
                           fbga_newton_steps=newton_steps_for(env))

    def params(self, cfg, env, controller, steering, velocity):
        la = LookaheadSchedule.cl_paper() if controller == "cl" else LookaheadSchedule.pp_paper()
        return cast_floats(make_params(
            self.vp, env, la, self.msnn[0] if self.msnn is not None else None, cfg,
            controller_id=IDS[controller], steering_id=IDS[steering],
            velocity_id=IDS[velocity]), jnp.float32)


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o))


# ------------------------------------------------------------------ runs

def run_batch(ctx: Context, refs, stacks, laps, envs, seeds=(0,), log_every=0, plant=None):
    """Run ``stacks`` = [(controller, steering, velocity)] on each reference of ``refs`` (one
    per envelope of ``envs``) for every seed, as one batched rollout (on the preset's car, or
    the vehicle model ``plant``). Returns a list of
    ``{"ref": i, "stack": j, "seed": k, "metrics": {...}, "log": {...}}``."""
    ctrl = {c for c, _, _ in stacks}
    steer = {s for _, s, _ in stacks}
    vel = {v for _, _, v in stacks}
    pick = lambda vals: next(iter(vals)) if len(vals) == 1 else "switch"
    cfg = ctx.config(pick(ctrl), pick(steer), pick(vel), laps, envs[0], log_every, plant)
    jobs, params, refs_b, keys, s0s = [], [], [], [], []
    for i, (ref, env) in enumerate(zip(refs, envs)):
        for j, (c, s, v) in enumerate(stacks):
            for k in seeds:
                jobs.append({"ref": i, "stack": j, "seed": k})
                params.append(ctx.params(cfg, env, c, s, v))
                refs_b.append(ref)
                keys.append(jax.random.PRNGKey(1000 + k))
                s0s.append(straight_start(ref))
    n_ticks = max(ticks_for(r, cfg) for r in refs)
    batched = len(refs) > 1
    R = stack_references([r.astype(jnp.float32) for r in refs_b]) if batched \
        else refs[0].astype(jnp.float32)
    s0 = jnp.asarray(s0s, jnp.float32) if batched else s0s[0]
    m, logs = batched_runner(cfg, n_ticks, batched)(R, stack_params(params), jnp.stack(keys), s0)
    m = {k: np.asarray(v) for k, v in m.items()}
    logs = {k: np.asarray(v) for k, v in logs._asdict().items()} if logs is not None else None
    for b, job in enumerate(jobs):
        job["metrics"] = {k: v[b] for k, v in m.items()}
        job["log"] = {k: v[b] for k, v in logs.items()} if logs is not None else None
    return jobs


def healthy(metrics) -> bool:
    return bool((not metrics["crashed_any"]) and metrics["completed"].all()
                and np.all(metrics["max_dev_cm"] <= 100 * MAX_DEV_M)
                and np.all(metrics["rms_v_err"] <= MAX_RMS_V_ERR))


def search(ctx: Context, scales, stacks, label: str):
    """The largest scale of ``scales`` (increasing) at which every stack and seed is healthy,
    with all smaller scales healthy too. Returns ``(scale, rows)``."""
    envs = [envelope_at(float(s)) for s in scales]
    ctx.say(f"{label}: {len(scales)} racelines (Track B) ...")
    refs = [cached_reference("B", e, f"scale{float(s):.4f}", N_KNOTS) for s, e in
            zip(scales, envs)]
    seeds = tuple(range(ctx.settings.search_seeds))
    ctx.say(f"{label}: {len(scales) * len(stacks) * len(seeds)} closed-loop runs, one batch ...")
    jobs = run_batch(ctx, refs, stacks, ctx.settings.search_laps, envs, seeds)
    rows, best = [], None
    ok_so_far = True
    for i, s in enumerate(scales):
        mine = [j for j in jobs if j["ref"] == i]
        ok = all(healthy(j["metrics"]) for j in mine)
        worst = max(float(np.max(j["metrics"]["max_dev_cm"])) for j in mine)
        lt = [float(np.nanmean(j["metrics"]["lap_time_s"])) for j in mine
              if j["metrics"]["completed"].any()]
        rows.append({"scale": float(s), **_limits(envs[i]), "healthy": ok,
                     "crashed": any(bool(j["metrics"]["crashed_any"]) for j in mine),
                     "max_dev_cm": worst, "raceline_lap_time_s": float(refs[i].lap_time),
                     "lap_time_s": float(np.mean(lt)) if lt else None})
        ok_so_far = ok_so_far and ok
        if ok_so_far:
            best = float(s)
    if best is None:
        best = float(scales[0])
        ctx.say(f"{label}: even the smallest scale failed; using it")
    ctx.say(f"{label}: scale {best:g} ({_limits(envelope_at(best))})")
    return best, rows


# ------------------------------------------------------------------ stages

def stage_envelopes(ctx: Context) -> dict:
    from rrjax.train.msnn_data import collect_logs, default_msnn
    from rrjax.train.msnn_fit import FitConfig

    st = ctx.settings
    done = ctx.stage("envelopes")
    if done is not None:
        ctx.msnn = _load_msnn(ctx)
        return done
    first, rows0 = search(ctx, st.nominal_scales, [("pp", "kinematic", "raceline")],
                          "nominal (PP + kinematic, data stack)")
    ctx.say("MS-NN data: PP + kinematic on the first nominal raceline of Track B (24 s) ...")
    log = collect_logs("B", f"scale{first:.4f}", envelope=envelope_at(first))
    ctx.msnn = default_msnn(ctx.out / "msnn" / "extended_n1_w9", progress=False,
                            recipe=FitConfig.paper(epochs=st.msnn_epochs), log=log)
    nominal, rows1 = search(ctx, st.nominal_scales,
                            [("pp", "msnn", "raceline"), ("cl", "msnn", "raceline")],
                            "nominal (PP and CL + MS-NN, no replanning)")
    ext_scales = tuple(np.round(nominal * np.asarray(st.extended_factors), 4))
    extended, rows2 = search(ctx, ext_scales, [("pp", "msnn", "fbga")],
                             "extended (PP + MS-NN + FBGA)")
    doc = {"base": _limits(base_envelope()), "data_scale": first, "nominal_scale": nominal,
           "extended_scale": extended, "nominal": _limits(envelope_at(nominal)),
           "extended": _limits(envelope_at(extended)),
           "criteria": {"max_dev_m": MAX_DEV_M, "max_rms_v_err_mps": MAX_RMS_V_ERR,
                        "crash": "footprint outside the bounds", "laps": st.search_laps,
                        "seeds": st.search_seeds},
           "search": {"data_stack": rows0, "nominal": rows1, "extended": rows2}}
    _plot_search(ctx, doc)
    return ctx.save("envelopes", doc)


def _load_msnn(ctx):
    from rrjax.train.msnn_fit import load_params

    return load_params(ctx.out / "msnn" / "extended_n1_w9")


def stage_msnn(ctx: Context) -> dict:
    from rrjax.msnn import MSNNConfig, make_windows, read_log_csv
    from rrjax.msnn.plot import plot_steering, plot_taps
    from rrjax.train.msnn_fit import FitConfig, evaluate, load_params
    from rrjax.train.msnn_grid import aic_grid, train_one

    done = ctx.stage("msnn")
    if done is not None:
        return done
    st = ctx.settings
    logs = ctx.out / "msnn" / "extended_n1_w9"        # written by the envelopes stage
    trn = [read_log_csv(logs / "train_log.csv")]
    val = [read_log_csv(logs / "val_log.csv")]
    L = float(ctx.vp.wheelbase)
    ctx.say("Table II: extended and baseline MS-NN (n = 1, w = 9), paper recipe ...")
    out = {}
    params = {}
    for kind in ("extended", "baseline"):
        cfg = MSNNConfig(kind, 1, 9, wheelbase=L)
        d = ctx.out / "msnn" / f"{kind}_n1_w9"
        if (d / "metrics.json").exists():
            m = json.loads((d / "metrics.json").read_text())
            params[kind] = load_params(d)[0]
        else:
            m = train_one(cfg, trn, val, FitConfig.paper(epochs=st.msnn_epochs), d, progress=False)
            params[kind] = m.pop("_params")
        out[kind] = {"train": m["train"], "val": m["val"], "n_params": m["n_params"],
                     "epochs_run": m["epochs_run"]}
    ctx.say("AIC grid: n in {1, 2, 3} x w in {9, 14} ...")
    grid = aic_grid(trn, val, "extended", recipe=FitConfig.paper(epochs=st.grid_epochs),
                    out_dir=ctx.out / "msnn" / "aic_grid", progress=False, wheelbase=L)
    cfg = MSNNConfig("extended", 1, 9, wheelbase=L)
    ext = load_params(ctx.out / "msnn" / "extended_n1_w9")[0]
    taps = np.asarray(ext.taps)[0]
    peak = int(np.argmax(taps))
    plot_taps([ext], ["extended MS-NN, n = 1, w = 9"], cfg.ts, ctx.out / "figures" / "fir_taps.png")
    tw, vw = make_windows(trn, 9), make_windows(val, 9)
    series = {}
    for name, win in (("training", tw), ("validation", vw)):
        preds = {}
        for kind in ("extended", "baseline"):
            c = MSNNConfig(kind, 1, 9, wheelbase=L)
            preds[kind] = evaluate(params[kind], c, win)
        series[name] = (win.target, preds)
    plot_steering(series, cfg.ts, ctx.out / "figures" / "msnn_steering.png")
    doc = {"table2": out, "aic_grid": grid, "fir_taps": taps.tolist(), "fir_peak_index": peak,
           "fir_peak_s": peak * cfg.ts,
           "data": {"train_s": trn[0].duration, "val_s": val[0].duration}}
    return ctx.save("msnn", doc)


T3_STACKS = [("CL", ("cl", "kinematic", "raceline")), ("PP", ("pp", "kinematic", "raceline")),
             ("CL + MS-NN", ("cl", "msnn", "raceline")), ("PP + MS-NN", ("pp", "msnn", "raceline"))]


def _lap_summary(m, log=None) -> dict:
    done = m["completed"]
    lt = m["lap_time_s"][done]
    return {"lap_time_s": float(np.mean(lt)) if lt.size else None,
            "lap_times_s": [float(x) if c else None for x, c in zip(m["lap_time_s"], done)],
            "mean_dev_cm": float(np.mean(m["mean_dev_cm"][done])) if done.any() else
            float(m["mean_dev_cm"][0]),
            "max_dev_cm": float(np.max(m["max_dev_cm"])),
            "rms_steer_rate": float(np.sqrt(np.mean(m["rms_steer_rate"][done] ** 2)))
            if done.any() else float(m["rms_steer_rate"][0]),
            "max_v": float(np.max(m["max_v"])), "max_ax": float(np.max(m["max_ax"])),
            "max_ay": float(np.max(m["max_ay"])),
            "rms_v_err": float(np.sqrt(np.mean(m["rms_v_err"][done] ** 2))) if done.any()
            else float(m["rms_v_err"][0]),
            "crashed": bool(m["crashed_any"]),
            "crash_time_s": float(m["crash_time"]) if bool(m["crashed_any"]) else None}


def stage_table3(ctx: Context) -> dict:
    done = ctx.stage("table3")
    if done is not None:
        return done
    ctx.say("Table III: Track A, cautious raceline, no replanning, 4 stacks ...")
    env = load_envelope("cautious")
    ref = cached_reference("A", env)
    jobs = run_batch(ctx, [ref], [s for _, s in T3_STACKS], ctx.settings.laps, [env],
                     log_every=1)
    rows = {}
    logs = {}
    for (name, _), job in zip(T3_STACKS, jobs):
        rows[name] = _lap_summary(job["metrics"])
        logs[name] = job["log"]
    _plot_table3(ctx, logs, rows)
    return ctx.save("table3", {"rows": rows, "raceline_lap_time_s": float(ref.lap_time)})


T4_STACKS = [("CL + MS-NN", "no", ("cl", "msnn", "raceline")),
             ("CL + MS-NN", "FBGA", ("cl", "msnn", "fbga")),
             ("PP + MS-NN", "no", ("pp", "msnn", "raceline")),
             ("PP + MS-NN", "FBGA", ("pp", "msnn", "fbga"))]


def stage_table4(ctx: Context, env_doc: dict) -> dict:
    done = ctx.stage("table4")
    if done is not None:
        return done
    ctx.say("Table IV: Track B, {CL, PP} + MS-NN x {no, FBGA} x {nominal, extended} ...")
    scales = {"nominal": env_doc["nominal_scale"], "extended": env_doc["extended_scale"]}
    envs = [envelope_at(scales[k]) for k in ("nominal", "extended")]
    refs = [cached_reference("B", e, f"scale{scales[k]:.4f}", N_KNOTS)
            for k, e in zip(("nominal", "extended"), envs)]
    jobs = run_batch(ctx, refs, [s for _, _, s in T4_STACKS], ctx.settings.laps, envs,
                     log_every=1)
    rows, logs = [], {}
    for job in jobs:
        name, rep, _ = T4_STACKS[job["stack"]]
        env_name = ("nominal", "extended")[job["ref"]]
        r = {"controller": name, "replanning": rep, "ggv": env_name,
             **_lap_summary(job["metrics"])}
        rows.append(r)
        logs[(name, rep, env_name)] = job["log"]
    _plot_table4(ctx, rows, logs, refs)
    return ctx.save("table4", {"rows": rows,
                               "raceline_lap_time_s": {"nominal": float(refs[0].lap_time),
                                                       "extended": float(refs[1].lap_time)}})


def stage_sim_to_real(ctx: Context, env_doc: dict) -> dict:
    """The Table IV stacks, tuned on the single-track car (envelopes, look-aheads, MS-NN),
    driven on the MuJoCo multibody car (``rrjax.dynamics.mjx_car``): roll, pitch, per-wheel
    loads, suspension, steering servos. Needs the ``mjx`` extra; skipped (and retried on the
    next run) without it."""
    done = ctx.stage("sim_to_real")
    if done is not None:
        return done
    try:
        from rrjax.dynamics.mjx_car import require_mjx

        require_mjx()
    except ImportError as e:
        ctx.say(f"sim-to-real table skipped: {e}")
        return {"skipped": str(e)}
    seeds = tuple(range(ctx.settings.sim_seeds))
    ctx.say(f"sim-to-real: the Table IV stacks on the MuJoCo multibody car ({len(seeds)} "
            "sensor-noise seeds each) ...")
    scales = {"nominal": env_doc["nominal_scale"], "extended": env_doc["extended_scale"]}
    envs = [envelope_at(scales[k]) for k in ("nominal", "extended")]
    refs = [cached_reference("B", e, f"scale{scales[k]:.4f}", N_KNOTS)
            for k, e in zip(("nominal", "extended"), envs)]
    t = time.perf_counter()
    jobs = run_batch(ctx, refs, [s for _, _, s in T4_STACKS], ctx.settings.laps, envs,
                     seeds=seeds, plant="mjx")
    rows = []
    for (i, j) in sorted({(job["ref"], job["stack"]) for job in jobs}):
        mine = [job for job in jobs if job["ref"] == i and job["stack"] == j]
        name, rep, _ = T4_STACKS[j]
        per = [_lap_summary(job["metrics"]) for job in mine]
        times = [r["lap_time_s"] for r in per if r["lap_time_s"] is not None and not r["crashed"]]
        rows.append({"controller": name, "replanning": rep,
                     "ggv": ("nominal", "extended")[i],
                     "lap_time_s": float(np.mean(times)) if times else None,
                     "mean_dev_cm": float(np.mean([r["mean_dev_cm"] for r in per])),
                     "max_dev_cm": float(np.max([r["max_dev_cm"] for r in per])),
                     "max_ay": float(np.max([r["max_ay"] for r in per])),
                     "crash_rate": float(np.mean([r["crashed"] for r in per])),
                     "runs": len(per)})
    return ctx.save("sim_to_real", {"rows": rows, "seeds": len(seeds),
                                    "wall_s": time.perf_counter() - t})


def stage_compute(ctx: Context) -> dict:
    from rrjax.experiments.compute_times import module_times, plot_times, summarise

    done = ctx.stage("compute")
    if done is not None:
        return done
    ctx.say("compute times per module (one car, float32, this machine) ...")
    env = envelope_at(ctx.stage("envelopes")["nominal_scale"])
    ref = cached_reference("B", env, f"scale{ctx.stage('envelopes')['nominal_scale']:.4f}",
                           N_KNOTS).astype(jnp.float32)
    cfg = ctx.config("pp", "msnn", "fbga", 1, env)
    p = ctx.params(cfg, env, "pp", "msnn", "fbga")
    times = module_times(ref, p, cfg, ctx.settings.timing_calls)
    plot_times(times, ctx.out / "figures" / "compute_times.png", paper.COMPUTE_MS)
    dev = jax.devices()[0]
    return ctx.save("compute", {"modules": summarise(times),
                                "device": f"{dev.platform} ({dev.device_kind})"})


# ------------------------------------------------------------------ figures

def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _plot_search(ctx, doc):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.5, 3.4))
    for key, mark in (("data_stack", "o"), ("nominal", "s"), ("extended", "^")):
        rows = doc["search"][key]
        x = [r["ay_max"] for r in rows]
        y = [r["max_dev_cm"] for r in rows]
        c = ["tab:green" if r["healthy"] else "tab:red" for r in rows]
        ax.scatter(x, y, c=c, marker=mark, label=key.replace("_", " "))
        ax.plot(x, y, color="0.7", lw=0.8)
    ax.axhline(100 * MAX_DEV_M, color="0.4", ls="--", lw=1)
    ax.set_xlabel("envelope ay_max [m/s^2]")
    ax.set_ylabel("max path deviation [cm]")
    ax.set_title("envelope search on Track B (green: healthy, red: failed)", fontsize=9)
    ax.set_yscale("log")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(ctx.out / "figures" / "envelope_search.png", dpi=130)
    plt.close(fig)


def _plot_table3(ctx, logs, rows):
    plt = _plt()
    names = list(logs)
    dev = [100 * np.abs(logs[k]["n"]) for k in names]
    verr = [logs[k]["v"] - logs[k]["v_ref"] for k in names]
    fig, axes = plt.subplots(1, 2, figsize=(8, 3.2))
    axes[0].boxplot(dev)
    axes[0].set_xticks(range(1, 5), names, fontsize=7)
    axes[0].set_ylabel("path deviation [cm]")
    axes[1].boxplot(verr)
    axes[1].set_xticks(range(1, 5), names, fontsize=7)
    axes[1].set_ylabel("velocity deviation [m/s]")
    for a in axes:
        a.grid(alpha=0.3)
    fig.suptitle("Track A, cautious raceline, no replanning", fontsize=9)
    fig.tight_layout()
    fig.savefig(ctx.out / "figures" / "table3_boxplots.png", dpi=130)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(8, 3.2))
    for k in names:
        lt = rows[k]["lap_times_s"]
        t = logs[k]["t"]
        t1 = lt[0] if lt and lt[0] else t[-1]
        m = t <= t1 + (lt[1] if len(lt) > 1 and lt[1] else 0)
        m &= t > t1
        ax.plot(t[m] - t1, logs[k]["steer"][m], lw=1, label=k)
    ax.set_xlabel("t [s] (second lap)")
    ax.set_ylabel("steering command [rad]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=4)
    fig.tight_layout()
    fig.savefig(ctx.out / "figures" / "table3_steering.png", dpi=130)
    plt.close(fig)


def _plot_table4(ctx, rows, logs, refs):
    from rrjax.experiments.simulate import plot_trajectory

    plt = _plt()
    fig, axes = plt.subplots(2, 4, figsize=(11, 5.5), sharex=True, sharey=True)
    for ax, ((name, rep, env), log) in zip(axes.ravel(), logs.items()):
        ok = ~log["crashed"].astype(bool)
        ax.scatter(log["ay"][ok], log["ax"][ok], s=1, alpha=0.4)
        ax.set_title(f"{name}, {rep}, {env}", fontsize=7)
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("ay [m/s^2]")
    for ax in axes[:, 0]:
        ax.set_ylabel("ax [m/s^2]")
    fig.suptitle("executed accelerations, Track B", fontsize=9)
    fig.tight_layout()
    fig.savefig(ctx.out / "figures" / "table4_gg.png", dpi=130)
    plt.close(fig)
    done = [r for r in rows if r["lap_time_s"] is not None and not r["crashed"]]
    if not done:
        return
    best = min(done, key=lambda r: r["lap_time_s"])
    crash = next((r for r in rows if r["crashed"]), None)
    other = crash or next(r for r in rows if r["replanning"] == "no" and r["ggv"] == "nominal"
                          and r["controller"] == best["controller"])
    k = lambda r: (r["controller"], r["replanning"], r["ggv"])
    ref = refs[("nominal", "extended").index(best["ggv"])]
    plot_trajectory(ctx.out / "figures" / "table4_trajectory.png", ref,
                    [(logs[k(best)], f"best: {' + '.join(k(best))}"),
                     (logs[k(other)], ("crash: " if crash else "") + " + ".join(k(other)))],
                    title="Track B: the fastest configuration, coloured by speed")


# ------------------------------------------------------------------ report

def _pct(a, b):
    return None if (a is None or b is None or b == 0) else 100.0 * (a - b) / b


def _fmt(x, f=".3f"):
    return "-" if x is None else format(x, f)


def findings(res) -> list[dict]:
    """The paper's findings read from our numbers: direction and size, and whether it holds."""
    t2 = res["table2"]
    t3 = res["table3"]
    t4 = {(r["controller"], r["replanning"], r["ggv"]): r for r in res["table4"]}
    out = []

    def add(key, text, ours, paper_val, holds):
        out.append({"key": key, "finding": text, "ours_pct": ours, "paper_pct": paper_val,
                    "holds": holds})

    o = _pct(t2["extended"]["val"]["rmse"], t2["baseline"]["val"]["rmse"])
    add("table2_rmse_val", "extended MS-NN beats the baseline (validation RMSE)", o,
        paper.FINDINGS["table2_rmse_val"], o is not None and o < 0)
    o = _pct(t2["extended"]["val"]["fvu"], t2["baseline"]["val"]["fvu"])
    add("table2_fvu_val", "extended MS-NN beats the baseline (validation FVU)", o,
        paper.FINDINGS["table2_fvu_val"], o is not None and o < 0)
    best = res["aic_grid"][0]
    add("aic_best", f"AIC is lowest at n = 1, w = 9 (ours: n = {best['n']}, w = {best['w']})",
        None, None, (best["n"], best["w"]) == paper.AIC_BEST)
    for key, a, b, metric, text in (
            ("t3_pp_msnn_mean_dev", "PP + MS-NN", "PP", "mean_dev_cm",
             "PP + MS-NN lowers the mean path deviation vs PP"),
            ("t3_pp_msnn_steer_rate", "PP + MS-NN", "PP", "rms_steer_rate",
             "PP + MS-NN lowers the RMS steering rate vs PP"),
            ("t3_cl_msnn_steer_rate", "CL + MS-NN", "CL", "rms_steer_rate",
             "CL + MS-NN lowers the RMS steering rate vs CL"),
            ("t3_cl_msnn_max_dev", "CL + MS-NN", "CL", "max_dev_cm",
             "CL + MS-NN lowers the max path deviation vs CL")):
        o = _pct(t3[a][metric], t3[b][metric])
        add(key, text, o, paper.FINDINGS[key], o is not None and o < 0)
    crash_no = [t4[(c, "no", "extended")]["crashed"] for c in ("PP + MS-NN", "CL + MS-NN")]
    add("t4_extended_without_fbga_crashes",
        "without FBGA the extended envelope crashes (PP and CL + MS-NN)", None, None,
        all(crash_no))
    done = {k: r for k, r in t4.items() if r["lap_time_s"] is not None and not r["crashed"]}
    fastest = min(done, key=lambda k: done[k]["lap_time_s"]) if done else None
    add("t4_fastest", "PP + MS-NN + FBGA with the extended envelope is the fastest "
        f"(ours: {' / '.join(fastest) if fastest else 'none completed'})", None, None,
        fastest == ("PP + MS-NN", "FBGA", "extended"))
    a = t4[("PP + MS-NN", "FBGA", "extended")]["lap_time_s"]
    b = t4[("PP + MS-NN", "no", "nominal")]["lap_time_s"]
    o = _pct(a, b)
    add("t4_best_vs_pp_nominal", "PP + MS-NN + FBGA (extended) is faster than PP + MS-NN "
        "without FBGA (nominal)", o, paper.FINDINGS["t4_best_vs_pp_nominal"],
        o is not None and o < 0)
    for key, c in (("t4_fbga_gain_pp_nominal", "PP + MS-NN"),
                   ("t4_fbga_gain_cl_nominal", "CL + MS-NN")):
        o = _pct(t4[(c, "FBGA", "nominal")]["lap_time_s"], t4[(c, "no", "nominal")]["lap_time_s"])
        add(key, f"FBGA shortens the lap of {c} with the nominal envelope", o,
            paper.FINDINGS[key], o is not None and o < 0)
    ct = res["compute_times"]["modules"]
    add("compute_realtime", "every module fits the 150 Hz budget (6.7 ms)", None, None,
        all(v["mean_ms"] < 1000 / 150 for v in ct.values()))
    return out


def write_report(ctx: Context, res: dict) -> None:
    env = res["envelopes"]
    L = []
    w = L.append
    w("# rrjax reproduce: the paper's benchmark on the virtual RoboRacer\n")
    w(f"Settings: {'quick' if ctx.settings.quick else 'full'} run; vehicle preset `paper` "
      "(Magic-Formula single track, steering dead time 8 ticks + lag, PI speed loop, mocap "
      "and IMU noise); 150 Hz closed loop in float32; racelines by the point-mass OCP "
      "(CasADi + IPOPT) re-planned with FBGA. The paper's numbers come from the real car; "
      "ours from the virtual one, so values differ: what is compared is the *findings* "
      "(directions and orders of magnitude), listed at the end.\n")
    w("## Envelopes (found by the automated search)\n")
    w("| envelope | ay_max [m/s^2] | ax_max | ax_min | v_max [m/s] | scale of the base |")
    w("|---|---:|---:|---:|---:|---:|")
    w("| cautious (paper) | 3.00 | 1.00 | -1.00 | - | - |")
    for k in ("nominal", "extended"):
        e = env[k]
        w(f"| {k} | {e['ay_max']:.2f} | {e['ax_max']:.2f} | {e['ax_min']:.2f} | "
          f"{e['v_max']:.1f} | {env[k + '_scale']:.3g} |")
    w(f"\nSearch: racelines on Track B for scales of the base ellipse ay {env['base']['ay_max']}"
      f", ax +{env['base']['ax_max']}/{env['base']['ax_min']}; a scale is healthy when no run "
      f"crashes, every lap completes, max path deviation <= {100 * MAX_DEV_M:.0f} cm and RMS "
      f"speed error <= {MAX_RMS_V_ERR} m/s; the nominal is the largest scale healthy (with all "
      "smaller ones) for PP and CL + MS-NN without replanning, the extended the largest for PP + "
      "MS-NN + FBGA, grown from the nominal. The paper's own nominal / extended reached max "
      "|ay| ~6.6 / ~9.1 m/s^2 (Table IV). Figure: `figures/envelope_search.png`.\n")
    t2 = res["table2"]
    w("## Table II: MS-NN, training and validation\n")
    w("| data | MS-NN | RMSE [rad] | paper | FVU | paper |")
    w("|---|---|---:|---:|---:|---:|")
    for part, label in (("train", "training"), ("val", "validation")):
        for kind in ("baseline", "extended"):
            m, pp_ = t2[kind][part], paper.TABLE2[kind][part]
            w(f"| {label} | {kind} | {m['rmse']:.4f} | {pp_['rmse']:.4f} | {m['fvu']:.4f} | "
              f"{pp_['fvu']:.4f} |")
    for part in ("train", "val"):
        ours_r = _pct(t2["extended"][part]["rmse"], t2["baseline"][part]["rmse"])
        ours_f = _pct(t2["extended"][part]["fvu"], t2["baseline"][part]["fvu"])
        pr = _pct(paper.TABLE2["extended"][part]["rmse"], paper.TABLE2["baseline"][part]["rmse"])
        pf = _pct(paper.TABLE2["extended"][part]["fvu"], paper.TABLE2["baseline"][part]["fvu"])
        w(f"\nExtended vs baseline ({part}): RMSE {_fmt(ours_r, '+.1f')} % (paper "
          f"{_fmt(pr, '+.1f')} %), FVU {_fmt(ours_f, '+.1f')} % (paper {_fmt(pf, '+.1f')} %).")
    w(f"\nData: {res['msnn_data']['train_s']:.1f} s training, {res['msnn_data']['val_s']:.1f} s "
      "validation of PP + kinematic steering on the first nominal raceline of Track B (the "
      "paper: ~18 s / ~6 s). FVU is the mean of Var(e)/Var(y) and Var(e)/Var(yhat). FIR taps "
      f"peak at index {res['fir_peak_index']} = {res['fir_peak_s']:.2f} s (paper: 4 = 0.20 s); "
      "`figures/fir_taps.png`, `figures/msnn_steering.png`.\n")
    w("## AIC grid (validation, extended MS-NN)\n")
    w("| n | w | params | AIC (ours) | rank | AIC (paper) |")
    w("|---:|---:|---:|---:|---:|---:|")
    for r in sorted(res["aic_grid"], key=lambda r: (-r["n"], -r["w"])):
        w(f"| {r['n']} | {r['w']} | {r['n_params']} | {r['val_aic']:.1f} | {r['rank']} | "
          f"{paper.AIC_GRID[(r['n'], r['w'])]:.1f} |")
    w("\nAIC = 2k + N (ln(2 pi sigma^2) + 1), every configuration scored on the same validation "
      "targets. The paper's absolute AICs use its own N and constant; compare the ranking.\n")
    t3 = res["table3"]
    w("## Table III: Track A, cautious raceline, no replanning\n")
    w("| controller | mean dev [cm] | paper | max dev [cm] | paper | lap time [s] | paper | "
      "RMS steer rate [rad/s] | paper |")
    w("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for k, p_ in paper.TABLE3.items():
        r = t3[k]
        lt = "crash" if r["crashed"] else _fmt(r["lap_time_s"])
        w(f"| {k} | {r['mean_dev_cm']:.2f} | {p_['mean_dev_cm']:.2f} | {r['max_dev_cm']:.2f} | "
          f"{p_['max_dev_cm']:.2f} | {lt} | {p_['lap_time_s']:.3f} | "
          f"{r['rms_steer_rate']:.4f} | {p_['rms_steer_rate']:.4f} |")
    w("\nFigures: `figures/table3_boxplots.png` (path and velocity deviation), "
      "`figures/table3_steering.png` (steering traces).\n")
    w("## Table IV: Track B, online velocity replanning\n")
    w("| controller | replanning | g-g-v | max v [m/s] | paper | max abs ax | paper | "
      "max abs ay | paper | lap time [s] | paper |")
    w("|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in res["table4"]:
        p_ = paper.TABLE4[(r["controller"], r["replanning"], r["ggv"])]
        lt = "crash" if r["crashed"] else _fmt(r["lap_time_s"])
        plt_ = "crash" if p_[3] is None else f"{p_[3]:.3f}"
        w(f"| {r['controller']} | {r['replanning']} | {r['ggv']} | {r['max_v']:.3f} | "
          f"{p_[0]:.3f} | {r['max_ax']:.3f} | {p_[1]:.3f} | {r['max_ay']:.3f} | {p_[2]:.3f} | "
          f"{lt} | {plt_} |")
    w("\nFigures: `figures/table4_gg.png` (executed accelerations), "
      "`figures/table4_trajectory.png` (the fastest run coloured by speed, with a crashing one "
      "or the nominal one overlaid).\n")
    s2r = res.get("sim_to_real", {})
    w("## Sim-to-real: the single-track-tuned stacks on the MuJoCo multibody car\n")
    if "rows" not in s2r:
        w(f"Not run: {s2r.get('skipped', 'no result')} (install the `mjx` extra and rerun: "
          "finished stages are kept).\n")
    else:
        t4r = {(r["controller"], r["replanning"], r["ggv"]): r for r in res["table4"]}
        w("| controller | replanning | g-g-v | lap time, single track [s] | lap time, MJX [s] | "
          "change | mean dev, single track [cm] | mean dev, MJX [cm] | max dev, MJX [cm] | "
          "crash rate, MJX |")
        w("|---|---|---|---:|---:|---:|---:|---:|---:|---:|")
        for r in s2r["rows"]:
            a = t4r[(r["controller"], r["replanning"], r["ggv"])]
            lt_a = "crash" if a["crashed"] else _fmt(a["lap_time_s"])
            lt_b = "crash" if r["lap_time_s"] is None else _fmt(r["lap_time_s"])
            ch = None if (a["crashed"] or r["lap_time_s"] is None) else \
                _pct(r["lap_time_s"], a["lap_time_s"])
            w(f"| {r['controller']} | {r['replanning']} | {r['ggv']} | {lt_a} | {lt_b} | "
              f"{_fmt(ch, '+.1f') + ' %' if ch is not None else '-'} | {a['mean_dev_cm']:.2f} | "
              f"{r['mean_dev_cm']:.2f} | {r['max_dev_cm']:.2f} | {r['crash_rate']:.2f} |")
        w(f"\nThe envelopes, look-aheads and MS-NN were all chosen on the single-track car; the "
          f"MJX car adds roll, pitch and heave on suspension, per-wheel loads and tyres (lateral "
          f"load transfer, friction circle), and steering servos as filter actuators "
          f"(`rrjax.dynamics.mjx_car`). {s2r['seeds']} sensor-noise seed(s) per stack; lap "
          "times over completed laps of runs that did not crash.\n")
    ct = res["compute_times"]
    w(f"## Compute times per module ({ct['device']}, one car, jit-compiled, per call)\n")
    w("| module | median [ms] | mean [ms] | p95 [ms] | max [ms] | paper mean (Jetson) [ms] |")
    w("|---|---:|---:|---:|---:|---:|")
    for k, v in ct["modules"].items():
        pm = paper.COMPUTE_MS.get(k)
        w(f"| {k} | {v['median_ms']:.3f} | {v['mean_ms']:.3f} | {v['p95_ms']:.3f} | "
          f"{v['max_ms']:.3f} | {_fmt(pm, '.1f')} |")
    w("\nEach call includes the Python dispatch of a jitted function (~10-30 us); the whole "
      "tick is one fused program. Figure: `figures/compute_times.png`.\n")
    w("## Findings: do the paper's conclusions hold on the virtual car?\n")
    w("| finding | ours | paper | holds |")
    w("|---|---:|---:|---|")
    for f in res["findings"]:
        w(f"| {f['finding']} | {_fmt(f['ours_pct'], '+.1f') + ' %' if f['ours_pct'] is not None else '-'} | "
          f"{_fmt(f['paper_pct'], '+.1f') + ' %' if f['paper_pct'] is not None else '-'} | "
          f"{'yes' if f['holds'] else '**no**'} |")
    w("\nWhy findings can differ: the virtual car's unmodelled dynamics are only a steering "
      "dead time, a first-order lag and a speed loop, so a geometric controller with kinematic "
      "steering already does well and the MS-NN has less to compensate than on the real car; "
      "its training data are far less noisy (validation RMSE of a few mrad against the paper's "
      "~0.033 rad). The crash test is geometric (footprint outside the bounds) with no "
      "localisation failures, tyre heating or battery sag; velocity replanning helps where the "
      "car leaves the raceline and the offline speeds become infeasible for the path actually "
      "driven, which on the virtual car happens less often and later than on the real one.\n")
    (ctx.out / "report.md").write_text("\n".join(L) + "\n")


def reproduce(out, quick: bool = False, progress: bool = True) -> dict:
    """Run every stage (skipping finished ones) and write the report. Returns results.json."""
    jax.config.update("jax_enable_x64", True)   # offline racelines in float64
    ctx = Context(out, Settings.make(quick), progress)
    env = stage_envelopes(ctx)
    if ctx.msnn is None:
        ctx.msnn = _load_msnn(ctx)
    ms = stage_msnn(ctx)
    t3 = stage_table3(ctx)
    t4 = stage_table4(ctx, env)
    s2r = stage_sim_to_real(ctx, env)
    ct = stage_compute(ctx)
    res = {"table2": ms["table2"], "aic_grid": ms["aic_grid"], "table3": t3["rows"],
           "table4": t4["rows"], "sim_to_real": s2r, "compute_times": ct, "envelopes": env,
           "fir_peak_index": ms["fir_peak_index"], "fir_peak_s": ms["fir_peak_s"],
           "msnn_data": ms["data"], "settings": dataclasses.asdict(ctx.settings),
           "raceline_lap_time_s": {"A_cautious": t3["raceline_lap_time_s"],
                                   **{f"B_{k}": v for k, v in
                                      t4["raceline_lap_time_s"].items()}}}
    res["findings"] = findings(res)
    (ctx.out / "results.json").write_text(json.dumps(res, indent=2, default=_json_default))
    write_report(ctx, res)
    ctx.say(f"wrote {ctx.out}/report.md, results.json, figures/")
    return res
