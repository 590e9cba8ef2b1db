"""``rrjax reproduce``: the paper's experimental section, end to end, on the virtual car.

Stages (each writes ``DIR/stages/<name>.json`` when done; a rerun skips finished stages, so an
interrupted reproduction loses at most the stage in flight):

1. ``envelopes``: the nominal and extended g-g-v envelopes, found the paper's way and
   automated: racelines for a grid of scales of a conservative ellipse (solved with equal
   knot counts, so they stack), the closed loop run on all of them as one batched rollout per
   stack, and the largest scale whose runs (and all smaller ones') stay healthy: no crash,
   every lap completed, max path deviation <= ``MAX_DEV_M``, RMS speed error <=
   ``MAX_RMS_V_ERR``. The MS-NN needs data from the nominal raceline and the nominal needs the
   MS-NN, so: (a) the limit of PP + kinematic steering (the data-collection stack), (b) logs
   there and a first MS-NN, (c) a first nominal with PP and CL + MS-NN without replanning,
   (d) the paper's data: logs of PP + kinematic on that nominal and the MS-NN trained on
   them, (e) the nominal searched again with it, (f) the extended grown from the nominal with
   PP + MS-NN + FBGA.
2. ``msnn``: Table I (extended vs baseline MS-NN, RMSE and FVU), Table II (the AIC grid, n x
   w), the
   FIR taps and their peak, measured vs predicted steering. Every MS-NN here is fitted with
   the paper's recipe (Adam from the neutral start, early stopping with patience 400; a
   budget of 30000 epochs instead of 6000, so that the fits converge), which keeps the
   taps smooth on collinear closed-loop data; the least-squares warm start of
   ``rrjax msnn train`` fits tighter but extrapolates worse to other racelines.
3. ``table3``: Track A, cautious raceline, no replanning: CL, PP, CL + MS-NN, PP + MS-NN;
   ``msnn_target``: the same MS-NN trained on the other steering angle (commanded or the
   servo's measured one), Table III driven with it.
4. ``table4``: Track B: {CL, PP} + MS-NN x {no replanning, FBGA} x {nominal, extended}.
5. ``sim_to_real``: the Table IV stacks on the MuJoCo multibody car.
6. ``sensitivity``: Tables III and IV on the car with each imperfection (sensor noise,
   steering dead time, steering lag, speed-loop lag, compute time) at 0 and 2x, the speed
   loop's gain at 0.5x, 2x and 4x, and some of the stack's open details at another value
   (FBGA's curvature, the MS-NN's, FBGA's start speed), the findings read again on every
   variant.
7. ``execution`` (beyond the paper's tables): the controlled experiment of its central claim,
   FBGA's lap-time and top-speed gain against the car's speed execution error (the speed
   loop's gain and the speed command varied, the same seeds;
   :mod:`rrjax.experiments.reproduce.execution`).
8. ``compute``: per-module compute time of a stack step on this machine.
9. ``trackers`` (beyond the paper; the findings do not read it): every registered path
   tracker x steering x speed source on Tracks A, B and two real tracks, both envelopes,
   randomised plants and the MuJoCo car (:mod:`rrjax.experiments.reproduce.trackers`).
10. ``report.md``, ``results.json`` and the figures.
"""

from __future__ import annotations

import dataclasses
import json

from rrjax._xla import drop_compiled
from rrjax.experiments.reproduce import execution, sensitivity, trackers
from rrjax.experiments.reproduce.findings import findings
from rrjax.experiments.reproduce.report import write_report
from rrjax.experiments.reproduce.runs import (MAX_DEV_M, MAX_RMS_V_ERR, N_KNOTS, Context,  # noqa: F401
                                              Settings, json_default, base_envelope,
                                              run_batch, search)
from rrjax.experiments.reproduce.stages import (load_msnn, stage_compute, stage_envelopes,
                                                stage_msnn, stage_msnn_target,
                                                stage_sim_to_real, stage_table3, stage_table4)


def stage_sensitivity(ctx: Context, env_doc: dict) -> dict:
    """Table III and IV stacks on the car with each imperfection at 0 / preset / 2x (see
    :mod:`rrjax.experiments.reproduce.sensitivity`)."""
    done = ctx.stage("sensitivity")
    if done is not None:
        return done
    names = ctx.settings.sensitivity_factors or (tuple(sensitivity.FACTORS)
                                                 + tuple(sensitivity.DETAILS))
    ctx.say("sensitivity: Tables III and IV with each imperfection of the car at 0 and 2x, "
            f"the speed loop's gain at 0.5x, 2x and 4x, stack details at other values "
            f"({', '.join(names)}) ...")
    return ctx.save("sensitivity", sensitivity.run(ctx, env_doc))


def stage_execution(ctx: Context, env_doc: dict) -> dict:
    done = ctx.stage("execution")
    if done is not None:
        return done
    return ctx.save("execution", execution.run(ctx, env_doc))


def stage_trackers(ctx: Context, env_doc: dict) -> dict:
    done = ctx.stage("trackers")
    if done is not None:
        return done
    return ctx.save("trackers", trackers.run(ctx, env_doc))


def reproduce(out, quick: bool = False, progress: bool = True, preset: str = "paper",
              details: tuple = (), msnn_target: str = "commanded") -> dict:
    """Run every stage (skipping finished ones) and write the report. Returns results.json.
    The racelines are solved in float64: call :func:`rrjax.scenario.offline_precision` first
    (the CLI does)."""
    ctx = Context(out, Settings.make(quick, preset, details, msnn_target), progress)
    ctx.check_settings()

    def run(stage, *args):
        # each stage compiles programs of its own: drop them after it, or the process holds
        # every program of the reproduction at its end (--quick peaked at 2.9 GB; now 1.6 GB)
        doc = stage(ctx, *args)
        drop_compiled()
        return doc

    env = run(stage_envelopes)
    if ctx.msnn is None:
        ctx.msnn = load_msnn(ctx)
    ms = run(stage_msnn)
    t3 = run(stage_table3)
    mt = run(stage_msnn_target)
    t4 = run(stage_table4, env)
    s2r = run(stage_sim_to_real, env)
    sens = run(stage_sensitivity, env)
    exe = run(stage_execution, env)
    ct = run(stage_compute)
    trk = run(stage_trackers, env)
    res = {"table1": ms["table2"], "aic_grid": ms["aic_grid"], "table3": t3["rows"],
           "table4": t4["rows"], "sim_to_real": s2r, "sensitivity": sens, "execution": exe,
           "msnn_target": mt,
           "compute_times": ct, "envelopes": env, "trackers": trk,
           "fir_peak_index": ms["fir_peak_index"], "fir_peak_s": ms["fir_peak_s"],
           "msnn_data": ms["data"], "settings": dataclasses.asdict(ctx.settings),
           "raceline_lap_time_s": {"A_cautious": t3["raceline_lap_time_s"],
                                   **{f"B_{k}": v for k, v in
                                      t4["raceline_lap_time_s"].items()}}}
    res["findings"] = findings(res)
    exe["findings_on"] = execution.claim_on_variants(res, exe)
    execution.plot(exe, ctx.out / "figures" / "execution_error.png")
    trackers.plot(trk, ctx.out / "figures" / "trackers.png")
    res["sensitivity_table"] = sensitivity.table(res)
    sensitivity.plot(res["sensitivity_table"], ctx.out / "figures" / "sensitivity.png")
    (ctx.out / "results.json").write_text(json.dumps(res, indent=2, default=json_default))
    write_report(ctx, res)
    ctx.say(f"wrote {ctx.out}/report.md, results.json, figures/")
    return res
