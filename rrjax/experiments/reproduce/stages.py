"""The stages of ``rrjax reproduce``; each writes ``DIR/stages/<name>.json`` when done and is
skipped when that file exists."""

from __future__ import annotations

import json
import time

import jax
import numpy as np

from rrjax.experiments import paper
from rrjax.experiments.reproduce.figures import plot_search, plot_table3, plot_table4
from rrjax.experiments.reproduce.runs import (MAX_DEV_M, MAX_RMS_V_ERR, Context, base_envelope,
                                              lap_summary, run_batch, search)
from rrjax.stack.envelopes import envelope_limits, search_envelope


DATA_ROUNDS = 3     # rounds of MS-NN data collection on the nominal raceline


def stage_envelopes(ctx: Context) -> dict:
    from rrjax.experiments.msnn_data import collect_logs, default_msnn
    from rrjax.train.msnn_fit import FitConfig

    st = ctx.settings
    done = ctx.stage("envelopes")
    if done is not None:
        ctx.msnn = load_msnn(ctx)
        return done
    first, rows0 = search(ctx, st.nominal_scales, [("pp", "kinematic", "raceline")],
                          "nominal (PP + kinematic, data stack)")

    def train_on(scale, what):
        ctx.say(f"MS-NN data: PP + kinematic on the {what} raceline of Track B (scale "
                f"{scale:g}, 24 s) ...")
        log = collect_logs("B", f"scale{scale:.4f}", envelope=search_envelope(scale),
                           preset=st.preset)
        return default_msnn(ctx.out / "msnn" / "extended_n1_w9", progress=False,
                            recipe=FitConfig.paper(epochs=st.msnn_epochs), log=log,
                            target=st.msnn_target, overwrite=True, preset=st.preset)

    # the paper's data come from PP on the *nominal* raceline, and the nominal is found with
    # the MS-NN: a first MS-NN from the data stack's own limit finds a first nominal; while
    # the data's raceline lies above the nominal their MS-NN finds (the MS-NN stacks are not
    # healthy where their data came from), the data are collected again on that nominal and
    # the MS-NN retrained (at most DATA_ROUNDS rounds)
    def search_nominal(round_no):
        return search(ctx, st.nominal_scales,
                      [("pp", "msnn", "raceline"), ("cl", "msnn", "raceline")],
                      f"nominal (PP and CL + MS-NN, no replanning), round {round_no}")

    ctx.msnn = train_on(first, "data stack's limit")
    nominal, rows1 = search_nominal(1)
    rounds = [{"data_scale": first, "nominal_scale": nominal}]
    while len(rounds) < DATA_ROUNDS and rounds[-1]["data_scale"] > nominal:
        data_scale = nominal
        ctx.msnn = train_on(data_scale, "nominal")
        nominal, rows1 = search_nominal(len(rounds) + 1)
        rounds.append({"data_scale": data_scale, "nominal_scale": nominal})
    data_scale = rounds[-1]["data_scale"]
    ext_scales = tuple(np.round(nominal * np.asarray(st.extended_factors), 4))
    extended, rows2 = search(ctx, ext_scales, [("pp", "msnn", "fbga")],
                             "extended (PP + MS-NN + FBGA)")
    doc = {"base": envelope_limits(base_envelope()), "data_scale": data_scale,
           "data_stack_scale": first, "data_rounds": rounds,
           "data_within_nominal": data_scale <= nominal, "nominal_scale": nominal,
           "extended_scale": extended, "nominal": envelope_limits(search_envelope(nominal)),
           "extended": envelope_limits(search_envelope(extended)),
           "criteria": {"max_dev_m": MAX_DEV_M, "max_rms_v_err_mps": MAX_RMS_V_ERR,
                        "crash": "footprint outside the bounds", "laps": st.search_laps,
                        "seeds": st.search_seeds},
           "search": {"data_stack": rows0, "nominal": rows1, "extended": rows2}}
    plot_search(ctx, doc)
    return ctx.save("envelopes", doc)


def load_msnn(ctx):
    from rrjax.msnn.io import load

    return load(ctx.out / "msnn" / "extended_n1_w9")


def stage_msnn(ctx: Context) -> dict:
    from rrjax.msnn import MSNNConfig, make_windows, read_log_csv
    from rrjax.msnn.plot import plot_steering, plot_taps
    from rrjax.msnn.io import load
    from rrjax.train.msnn_fit import FitConfig, evaluate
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
            params[kind] = load(d).params
        else:
            m, fitted = train_one(cfg, trn, val, FitConfig.paper(epochs=st.msnn_epochs), d,
                                  progress=False, target=st.msnn_target)
            params[kind] = fitted.params
        out[kind] = {"train": m["train"], "val": m["val"], "n_params": m["n_params"],
                     "epochs_run": m["epochs_run"]}
    ctx.say("AIC grid: n in {1, 2, 3} x w in {9, 14} ...")
    grid = aic_grid(trn, val, "extended", recipe=FitConfig.paper(epochs=st.grid_epochs),
                    out_dir=ctx.out / "msnn" / "aic_grid", progress=False, wheelbase=L,
                    target=st.msnn_target)
    cfg = MSNNConfig("extended", 1, 9, wheelbase=L)
    ext = load(ctx.out / "msnn" / "extended_n1_w9").params
    taps = np.asarray(ext.taps)[0]
    peak = int(np.argmax(taps))
    plot_taps([ext], ["extended MS-NN, n = 1, w = 9"], cfg.ts, ctx.out / "figures" / "fir_taps.png")
    tw = make_windows(trn, 9, target=st.msnn_target)
    vw = make_windows(val, 9, target=st.msnn_target)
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


def stage_msnn_target(ctx: Context) -> dict:
    """The controlled comparison of the MS-NN's target: the same logs, recipe and
    configuration (extended, n = 1, w = 9), trained on the other steering angle (the
    commanded one, or the servo's measured angle after its dead time and lag), and Table III
    driven with it. The findings of Table III read both ways are in the report."""
    from rrjax.msnn import MSNNConfig, read_log_csv
    from rrjax.train.msnn_fit import FitConfig
    from rrjax.train.msnn_grid import train_one

    done = ctx.stage("msnn_target")
    if done is not None:
        return done
    st = ctx.settings
    other = "measured" if st.msnn_target == "commanded" else "commanded"
    logs = ctx.out / "msnn" / "extended_n1_w9"
    d = ctx.out / "msnn" / f"extended_n1_w9_{other}"
    ctx.say(f"MS-NN target: the same logs and recipe, the {other} steering angle; Table III "
            "with it ...")
    cfg = MSNNConfig("extended", 1, 9, wheelbase=float(ctx.vp.wheelbase))
    m, fitted = train_one(cfg, [read_log_csv(logs / "train_log.csv")],
                          [read_log_csv(logs / "val_log.csv")],
                          FitConfig.paper(epochs=st.msnn_epochs), d, progress=False,
                          target=other, plots=False)
    own = ctx.msnn                     # the run's MS-NN, back after Table III with the other
    try:
        ctx.msnn = fitted
        jobs = run_batch(ctx, [table3_scenario(ctx)])
    finally:
        ctx.msnn = own
    rows = {name: lap_summary(job["metrics"]) for (name, _), job in zip(T3_STACKS, jobs)}
    taps = np.asarray(fitted.params.taps)[0]
    return ctx.save("msnn_target", {
        "target": other, "own_target": st.msnn_target, "train": m["train"], "val": m["val"],
        "epochs_run": m["epochs_run"], "fir_peak_index": int(np.argmax(taps)),
        "fir_peak_s": int(np.argmax(taps)) * cfg.ts, "table3": rows})


T3_STACKS = [("CL", ("cl", "kinematic", "raceline")), ("PP", ("pp", "kinematic", "raceline")),
             ("CL + MS-NN", ("cl", "msnn", "raceline")), ("PP + MS-NN", ("pp", "msnn", "raceline"))]


def table3_scenario(ctx: Context, **kw):
    """Track A, the cautious raceline, the Table III stacks."""
    return ctx.scenario("A", "cautious", [s for _, s in T3_STACKS], ctx.settings.laps,
                        n_knots=None, **kw)


def stage_table3(ctx: Context) -> dict:
    done = ctx.stage("table3")
    if done is not None:
        return done
    ctx.say("Table III: Track A, cautious raceline, no replanning, 4 stacks ...")
    sc = table3_scenario(ctx, log_every=1)
    ref = sc.ref64
    jobs = run_batch(ctx, [sc])
    rows = {}
    logs = {}
    for (name, _), job in zip(T3_STACKS, jobs):
        rows[name] = lap_summary(job["metrics"])
        logs[name] = job["log"]
    plot_table3(ctx, logs, rows)
    return ctx.save("table3", {"rows": rows, "raceline_lap_time_s": float(ref.lap_time)})


T4_STACKS = [("CL + MS-NN", "no", ("cl", "msnn", "raceline")),
             ("CL + MS-NN", "FBGA", ("cl", "msnn", "fbga")),
             ("PP + MS-NN", "no", ("pp", "msnn", "raceline")),
             ("PP + MS-NN", "FBGA", ("pp", "msnn", "fbga"))]


ENVELOPE_NAMES = ("nominal", "extended")


def table4_scenarios(ctx: Context, env_doc: dict, **kw):
    """Track B with the nominal and the extended envelope, the Table IV stacks."""
    return [ctx.scenario("B", search_envelope(env_doc[f"{k}_scale"]), [s for _, _, s in T4_STACKS],
                         ctx.settings.laps, **kw) for k in ENVELOPE_NAMES]


def table4_row(job, **summary) -> dict:
    """A Table IV row from a job of :func:`run_batch` over :func:`table4_scenarios`."""
    name, rep, _ = T4_STACKS[job["stack"]]
    return {"controller": name, "replanning": rep, "ggv": ENVELOPE_NAMES[job["ref"]],
            **summary}


def stage_table4(ctx: Context, env_doc: dict) -> dict:
    done = ctx.stage("table4")
    if done is not None:
        return done
    ctx.say("Table IV: Track B, {CL, PP} + MS-NN x {no, FBGA} x {nominal, extended} ...")
    scs = table4_scenarios(ctx, env_doc, log_every=1)
    refs = [sc.ref64 for sc in scs]
    jobs = run_batch(ctx, scs)
    rows, logs = [], {}
    for job in jobs:
        r = table4_row(job, **lap_summary(job["metrics"]))
        rows.append(r)
        logs[(r["controller"], r["replanning"], r["ggv"])] = job["log"]
    plot_table4(ctx, rows, logs, refs)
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
    scs = table4_scenarios(ctx, env_doc, plant="mjx")
    t = time.perf_counter()
    jobs = run_batch(ctx, scs, seeds=seeds)
    rows = []
    for (i, j) in sorted({(job["ref"], job["stack"]) for job in jobs}):
        mine = [job for job in jobs if job["ref"] == i and job["stack"] == j]
        per = [lap_summary(job["metrics"]) for job in mine]
        times = [r["lap_time_s"] for r in per if r["lap_time_s"] is not None and not r["crashed"]]
        rows.append(table4_row(mine[0],
                               lap_time_s=float(np.mean(times)) if times else None,
                               mean_dev_cm=float(np.mean([r["mean_dev_cm"] for r in per])),
                               max_dev_cm=float(np.max([r["max_dev_cm"] for r in per])),
                               max_ay=float(np.max([r["max_ay"] for r in per])),
                               crash_rate=float(np.mean([r["crashed"] for r in per])),
                               runs=len(per)))
    return ctx.save("sim_to_real", {"rows": rows, "seeds": len(seeds),
                                    "wall_s": time.perf_counter() - t})


def stage_compute(ctx: Context) -> dict:
    from rrjax.experiments.compute_times import module_times, plot_times, summarise

    done = ctx.stage("compute")
    if done is not None:
        return done
    ctx.say("compute times per module (one car, float32, this machine) ...")
    env = search_envelope(ctx.stage("envelopes")["nominal_scale"])
    sc = ctx.scenario("B", env, ["pp-msnn-fbga"], 1)
    times = module_times(sc.ref, sc.params, sc.config, ctx.settings.timing_calls)
    plot_times(times, ctx.out / "figures" / "compute_times.png", paper.COMPUTE_MS)
    dev = jax.devices()[0]
    return ctx.save("compute", {"modules": summarise(times),
                                "device": f"{dev.platform} ({dev.device_kind})"})
