"""The command implementations of the ``rrjax`` CLI (:mod:`rrjax.cli` holds the vocabulary:
the shared options, their checks and the parser). Each ``_cmd_*`` takes the parsed
arguments, does the work through the library, prints a rounded summary and returns the exit
status."""

from __future__ import annotations

import sys
from pathlib import Path

from rrjax.cli_checks import (EXIT_CRASHED, check_common, check_track_args, show,
                              track_options)


def _load_track(args, index: bool = True):
    """The track of ``args.track``: a built-in name, a TUM centreline CSV, a ForzaETH
    global_waypoints.json or a ROS map.yaml (+ image), with the map options (float64;
    ``index``: its projection index, which only the commands that drive or project need)."""
    from rrjax.track.load import resolve_track     # not rrjax.scenario: `track info` needs
                                                   # no stack, and importing one costs 2 s
    check_track_args(args)
    return resolve_track(args.track, index=index, **track_options(args))


def _load_ggv(args):
    """The envelope of ``args.ggv`` with a top speed (``--v-max``, else the preset car's)."""
    from rrjax.scenario import resolve_envelope

    return resolve_envelope(args.ggv, v_max=getattr(args, "v_max", None),
                            preset=getattr(args, "preset", "paper"))


def _track_summary(track) -> dict:
    import numpy as np

    k = np.asarray(track.kappa)
    w = np.asarray(track.width)
    sign_changes = int(np.sum(np.sign(k) != np.sign(np.roll(k, 1))))
    return {
        "name": track.name,
        "length_m": float(track.length),
        "width_min_m": float(w.min()),
        "width_max_m": float(w.max()),
        "kappa_min_1pm": float(k.min()),
        "kappa_max_1pm": float(k.max()),
        "kappa_sign_changes": sign_changes,
        "knots": int(track.n_knots),
    }


def _cmd_track_info(args) -> int:
    print(show(_track_summary(_load_track(args, index=False))))
    return 0


def _cmd_track_export(args) -> int:
    from rrjax.track.io import track_to_csv

    track = _load_track(args)
    track_to_csv(track, args.out)
    print(f"wrote {args.out} ({track.n_knots} points, {float(track.length):.3f} m)")
    return 0


def _cmd_track_show(args) -> int:
    from rrjax.track.plot import plot_track

    track = _load_track(args)
    plot_track(track, args.out)
    info = _track_summary(track)
    print(
        f"{info['name']}: length {info['length_m']:.2f} m, width "
        f"{info['width_min_m']:.2f}-{info['width_max_m']:.2f} m, curvature "
        f"{info['kappa_min_1pm']:.2f} to {info['kappa_max_1pm']:.2f} 1/m "
        f"({info['kappa_sign_changes']} sign changes)"
    )
    print(f"wrote {args.out}")
    return 0


def _cmd_plant_report(args) -> int:
    from rrjax.dynamics import preset
    from rrjax.dynamics.report import plant_report

    params, config = preset(args.preset)
    if args.plant is not None:
        import dataclasses

        config = dataclasses.replace(config, model=args.plant)
    report = plant_report(params, config, args.out)
    print(show(report))
    return 0


def _cmd_raceline(args) -> int:
    import warnings

    from rrjax.dynamics import preset
    from rrjax.raceline.export import write_raceline
    from rrjax.raceline.pipeline import RacelineWarning, solve_raceline, vehicle_limits

    check_common(args)
    ggv = _load_ggv(args)
    track = _load_track(args)
    vp, _ = preset(args.preset)
    print(f"solving the minimum-time raceline on {track.name} ({track.n_knots} nodes, "
          f"{float(track.length):.1f} m, top speed {float(ggv.v_max):.2f} m/s) ...", flush=True)
    say = None if args.quiet else (lambda m: print(m, flush=True))

    def solve(tr):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RacelineWarning)  # reported below, with the files
            return solve_raceline(tr, ggv, **vehicle_limits(vp), progress=say)

    rl = solve(track)
    drive = None
    if rl.feasible and not args.no_drive_check:
        from rrjax.raceline.ocp import SAFETY_MARGIN as SOLVE_MARGIN
        from rrjax.scenario.drivable import drivable_reference
        from rrjax.stack.reference import reference_of

        def as_ref(tr):
            r = rl if tr is track else solve(tr)
            return reference_of(r), r

        print("driving it (PP + FBGA on the preset car, 2 laps) ...", flush=True)
        _, drive, rl = drivable_reference(track, ggv, preset=args.preset, v_max=args.v_max,
                                          solve=as_ref, line_margin=0.5 * float(vp.width)
                                          + SOLVE_MARGIN, progress=say)
    info = write_raceline(args.out, track, rl, ggv, args.ggv, drive_check=drive)
    print(show(info))
    print(f"wrote {args.out}/raceline.csv (TUM), raceline_f1tenth_gym.csv, "
          "global_waypoints.json (ForzaETH), raceline.json, raceline.png")
    if not info["feasible"]:
        print("rrjax: warning: the exported line is not feasible: "
              + ("; ".join(info["problems"]) or "FBGA found no feasible profile"),
              file=sys.stderr)
        return 1
    if drive is not None and not drive["laps"]:
        t = drive["tries"][-1]
        print(f"rrjax: warning: the car does not lap the line: {drive['stack']} crashed at "
              f"s = {t['crash_s_m']:.2f} m even with the track narrowed by "
              f"{100 * t['narrowed_max_m']:.1f} cm there (raceline.json drive_check)",
              file=sys.stderr)
        return 1
    return 0


def _load_logs(spec: str, topics: dict | None = None):
    """Driving logs: a CSV, a ROS 2 bag directory (has metadata.yaml), or a folder of CSVs."""
    from rrjax.msnn import read_log_csv, read_rosbag

    path = Path(spec)
    if not path.exists():
        raise FileNotFoundError(f"{spec}: no such driving log, bag or folder")
    if path.is_dir() and (path / "metadata.yaml").exists():
        return [read_rosbag(path, topics)]
    if path.is_dir():
        files = sorted(path.glob("*.csv"))
        if not files:
            raise FileNotFoundError(f"{spec}: folder holds no *.csv driving logs")
        return [read_log_csv(f) for f in files]
    return [read_log_csv(path)]


def _cmd_identify(args) -> int:
    import json

    from rrjax.dynamics import preset
    from rrjax.dynamics.identify import DEFAULT_PARAMS, PARAMS, IdentifySettings, identify
    from rrjax.dynamics.identify_outputs import preset_document, write_outputs

    preset(args.preset)                                  # checked before any work
    if not args.logs and args.lut is None:
        raise ValueError("identify needs --logs FILE... (driving logs) and/or --lut FILE "
                         "(a steady-state steering lookup table)")
    names = tuple(p.strip() for p in args.params.split(",") if p.strip()) if args.params \
        else None
    bad = [n for n in (names or ()) if n not in PARAMS]
    if bad:
        raise ValueError(f"--params: unknown parameter(s) {bad}; choose from {', '.join(PARAMS)}")
    topics = {"speed_cmd": args.speed_topic} if args.speed_topic else None
    train = [lg for spec in args.logs for lg in _load_logs(spec, topics)]
    val = [lg for spec in (args.val or []) for lg in _load_logs(spec, topics)]
    start = args.preset
    lut_doc = None
    if args.lut is not None:
        from rrjax.dynamics.lut import LUT_FITTABLE, fit_lut

        lut_names = tuple(n for n in names if n in LUT_FITTABLE) if names else None
        lut = fit_lut(args.lut, args.preset, lut_names or None, progress=not args.quiet)
        lut_doc = {k: lut[k] for k in ("params", "std", "correlation", "model", "max_rel_err",
                                       "rms_rel_err", "cells", "domain", "lateral_limit")}
        if not train:                # a table alone: the tyres, written as a preset
            out = Path(args.out)
            out.mkdir(parents=True, exist_ok=True)
            doc = {"params": lut["params"], "std": lut["std"], "val": {"lut": lut_doc},
                   "preset": args.preset}
            (out / "identified.json").write_text(json.dumps(doc, indent=2))
            pre = preset_document(lut["vehicle"], lut["config"], f"{args.preset} + {args.lut}",
                                  f"rrjax identify --lut {args.lut}")
            (out / "preset.json").write_text(json.dumps(pre, indent=2))
            print(show(doc))
            print(f"wrote {out}/identified.json, preset.json")
            return 0
        start = (lut["vehicle"], lut["config"])
    st = IdentifySettings(params=names or DEFAULT_PARAMS, window_s=args.window,
                          max_delay_ticks=args.max_delay)
    res = identify(train, val, start, st, progress=not args.quiet)
    res["preset"] = args.preset
    if lut_doc is not None:
        res["val"]["lut"] = lut_doc
        res["params"].update({k: v for k, v in lut_doc["params"].items()
                              if k not in res["params"]})
    write_outputs(args.out, res, args.logs)
    print(show({k: res[k] for k in ("params", "std", "val")}))
    rep = res["identifiability"]
    for k, why in rep["not_identified"].items():
        print(f"{k}: not identified, kept at the preset ({why})")
    for k, side in rep["at_bound"].items():
        print(f"{k}: on its {side} bound: widen the search or check the logs")
    if not rep["converged"]:
        print(f"the fit stopped at max_steps ({rep['steps']} steps) before converging")
    if not res["better_than_preset"]:
        print(f"rrjax: warning: the fit predicts the validation logs worse than the preset "
              f"{args.preset!r} (1-s position RMSE {res['val']['pos_rmse_1s_m'] * 100:.2f} vs "
              f"{res['val']['baseline_pos_rmse_1s_m'] * 100:.2f} cm): no preset.json written "
              f"(the fit is in {args.out}/fitted_preset.json)", file=sys.stderr)
    print(f"wrote {args.out}/identified.json, "
          + ("preset.json" if res["better_than_preset"] else "fitted_preset.json")
          + ", fit.json, predictions.png, residuals.png, handling.png")
    return 0


def _recipe(args):
    from rrjax.train.msnn_fit import FitConfig

    return FitConfig(lr=args.lr, batch_size=args.batch, epochs=args.epochs,
                     patience=None if args.patience <= 0 else args.patience,
                     warm_start=not args.paper)


def _cmd_msnn_train(args) -> int:
    from rrjax.msnn import MSNNConfig
    from rrjax.train.msnn_grid import train_one

    cfg = MSNNConfig(args.model, args.n, args.w, args.ts, args.wheelbase)
    trn, val = _load_logs(args.train), _load_logs(args.val)
    m, _ = train_one(cfg, trn, val, _recipe(args), args.out, progress=not args.quiet,
                     target=args.target)
    print(show({k: m[k] for k in ("model", "n", "w", "n_params", "train", "val",
                              "epochs_run")}))
    print(f"wrote {args.out}/metrics.json, params.json, params.npz, fir_taps.png, steering.png")
    return 0


def _cmd_msnn_grid(args) -> int:
    from rrjax.train.msnn_grid import aic_grid

    trn, val = _load_logs(args.train), _load_logs(args.val)
    rows = aic_grid(trn, val, args.model, recipe=_recipe(args), out_dir=args.out,
                    progress=not args.quiet, ts=args.ts, wheelbase=args.wheelbase,
                    target=args.target)
    print((Path(args.out) / "aic_grid.md").read_text())
    best = rows[0]
    print(f"best by validation AIC: n = {best['n']}, w = {best['w']}")
    return 0


def _cmd_simulate(args) -> int:
    from rrjax.experiments.simulate import run_scenario, write_run
    from rrjax.scenario import Stack, build, track_label
    from rrjax.experiments.msnn_data import msnn_or_default

    check_common(args)             # --laps: checked by the CLI before any command runs
    track = _load_track(args)
    stack = Stack(args.controller, args.steering, args.velocity)
    msnn = None
    if args.steering == "msnn":
        msnn = msnn_or_default(args.msnn, train_to=Path(args.out) / "msnn",
                            progress=not args.quiet)
    print(f"raceline ({args.ggv}) on {track_label(args.track)} ...", flush=True)
    sc = build(track, stack, args.ggv, args.preset, msnn, plant=args.plant, laps=args.laps,
               v_max=args.v_max, log_every=1)
    cfg = sc.config
    print(f"simulating {args.laps} laps at 150 Hz ({args.controller.upper()} + "
          f"{args.steering}, velocity {args.velocity}) ...", flush=True)
    res = run_scenario(sc, seed=args.seed, device=args.device)
    drive = None
    if res.crashed and not args.no_drive_check:
        from rrjax.scenario.drivable import drivable_reference

        print(f"the car crashed at t = {res.crash_time_s:.2f} s on the OCP's line: solving it "
              "again where the car could not hold it (--no-drive-check: keep it) ...",
              flush=True)
        ref, drive, _ = drivable_reference(
            track, sc.envelope, stack=stack, preset=args.preset, plant=args.plant, msnn=msnn,
            laps=args.laps, v_max=args.v_max,
            progress=None if args.quiet else (lambda m: print(m, flush=True)))
        t = drive["tries"]
        print(f"drive check: {len(t) - 1} re-solve(s), the track narrowed by up to "
              f"{100 * max(x['narrowed_max_m'] for x in t):.1f} cm near s = "
              f"{t[0]['crash_s_m']:.2f} m: "
              + ("the car laps it" if drive["laps"] else "the car still crashes"), flush=True)
        if drive["resolved"]:
            sc = build(ref=ref, stack=stack, ggv=sc.envelope, preset=args.preset, msnn=msnn,
                       plant=args.plant, laps=args.laps, v_max=args.v_max, log_every=1)
            res = run_scenario(sc, seed=args.seed, device=args.device)
    label = f"{args.controller.upper()} + {args.steering} / {args.velocity} / {args.ggv}"
    doc = write_run(args.out, res, {"track": track_label(args.track), "controller": args.controller,
                                    "steering": args.steering, "velocity": args.velocity,
                                    "ggv": args.ggv, "preset": args.preset,
                                    "plant": cfg.vehicle.model, "seed": args.seed,
                                    "label": label, "drive_check": drive})
    print(show(doc["laps"]))
    print(f"raceline lap time {doc['raceline_lap_time_s']:.3f} s; "
          + (f"crashed at t = {res.crash_time_s:.2f} s ({res.crash_reason})" if res.crashed
             else "no crash"))
    print(f"wrote {args.out}/metrics.json, trajectory.png")
    return EXIT_CRASHED if res.crashed else 0


def _cmd_sweep(args) -> int:
    from rrjax.experiments.sweep import load_spec, run_sweep

    spec = load_spec(args.config)
    run_sweep(spec, args.out, progress=not args.quiet, distributed=args.distributed)
    print((Path(args.out) / "summary.md").read_text())
    print(f"wrote {args.out}/results.sqlite, summary.md, summary.json")
    return 0


def _cmd_reproduce(args) -> int:
    from rrjax.experiments.reproduce import reproduce

    from rrjax.stack.config import parse_details

    check_common(args)
    details = parse_details(args.detail)
    reproduce(args.out, quick=args.quick, progress=not args.quiet, preset=args.preset,
              details=details, msnn_target=args.msnn_target)
    print((Path(args.out) / "report.md").read_text())
    print(f"wrote {args.out}/report.md, results.json, figures/")
    return 0


def _cmd_tune(args) -> int:
    from rrjax.train.tune import TuneSettings, tune

    from rrjax.scenario import is_builtin

    check_common(args)
    names = tuple(p.strip() for p in args.params.split(",") if p.strip())
    kw = {"track": args.track.upper() if is_builtin(args.track) else args.track,
          "params": names, "ggv": args.ggv, "preset": args.preset, "v_max": args.v_max,
          "steering": args.steering, "reference": args.reference,
          "controller": args.controller, "velocity": args.velocity,
          "track_options": tuple(sorted(track_options(args).items()))}
    for k in ("steps", "w_risk", "risk_alpha", "ggv_knots", "batch"):
        if getattr(args, k) is not None:
            kw[k] = getattr(args, k)
    if args.baselines is not None:
        kw["baselines"] = () if args.baselines == "none" else \
            tuple(b.strip() for b in args.baselines.split(",") if b.strip())
    st = TuneSettings.make(args.quick, **kw)
    st.check()
    from rrjax.experiments.msnn_data import tuning_msnn

    say = (lambda m: None) if args.quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    doc = tune(args.out, st, progress=not args.quiet, msnn=tuning_msnn(st, args.out, say))
    keys = ("final", "held_out", "reference_extended", "baselines", "grid_best",
            "held_out_track", "held_out_mjx", "msnn_gain")
    print(show({k: doc[k] for k in keys if k in doc}))
    print(f"wrote {args.out}/tune.json, learning_curve.png, vs_wall_clock.png")
    return 0


def _cmd_export(args) -> int:
    from rrjax.deploy.bundle import export
    from rrjax.scenario import is_builtin

    check_common(args)
    if is_builtin(args.track):
        args.track = args.track.upper()

    m = export(args.out, args.track, args.stack, args.from_dir, args.ggv,
               progress=not args.quiet, preset=args.preset, v_max=args.v_max,
               track_options=track_options(args))
    print(f"wrote {args.out}/manifest.json, arrays.npz ({len(m['arrays'])} arrays, stack "
          f"{m['stack']['controller']} + {m['stack']['steering']} + {m['stack']['velocity']})")
    return 0
