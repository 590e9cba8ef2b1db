"""The findings table and ``report.md`` of ``rrjax reproduce``."""

from __future__ import annotations

from rrjax.experiments import paper
from rrjax.experiments.reproduce.figures import figure
from rrjax.experiments.reproduce.findings import MAGNITUDE_FACTOR, pct
from rrjax.experiments.reproduce.runs import INDICATORS, Context


def _fmt(x, f=".3f"):
    return "-" if x is None else format(x, f)


def _cell(v, unit):
    if v is None:
        return "-"
    return f"{v:+.1f} %" if unit == "%" else str(v)


def _write_findings(w, found: list, quick: bool) -> None:
    """The findings table, generated from ``results.json``'s list (every entry, in order)."""
    n_hold = sum(f["holds"] for f in found)
    n_strict = sum(f.get("holds_strict", f["holds"]) for f in found)
    circ = [f for f in found if f.get("circular")]
    w("## Findings: do the paper's conclusions hold on the virtual car?\n")
    w(f"**{n_hold} of {len(found)}** comparisons hold by the sign rule, **{n_strict}** by the "
      f"strict rule (every comparison of Tables I-IV, the envelope search, the sim-to-real "
      "runs and the compute budget). Sign rule: a pair holds when our change and the "
      "paper's both exceed 1 % with the same sign, or both are below 1 % (no difference). "
      f"Strict rule: the same, and where both changed, our magnitude within {MAGNITUDE_FACTOR:g}x "
      "of the paper's (a label finding: as the sign rule). "
      f"{len(circ)} finding(s) are *circular* (the car was built from the number they "
      "compare, so they cannot fail; marked below): " + (", ".join(
          f"`{f['id']}` ({f['circular']})" for f in circ) or "none") + ".")
    if quick:
        unresolved = [f for f in found if f.get("quick") == "not resolved at quick size"]
        w(f" Quick run: {len(unresolved)} finding(s) differ from the last full run and are "
          "marked *not resolved at quick size*.")
    w("")
    by_table: dict = {}
    for f in found:
        by_table.setdefault(f["table"], []).append(f)
    for table, rows in by_table.items():
        head = f"Table {table}" if table in ("I", "II", "III", "IV") else table
        w(f"### {head} ({sum(f['holds'] for f in rows)} of {len(rows)} hold, "
          f"{sum(f.get('holds_strict', f['holds']) for f in rows)} strictly)\n")
        w("| id | finding | paper | rrjax | holds | strict |"
          + (" quick vs full |" if quick else ""))
        w("|---|---|---:|---:|---|---|" + ("---|" if quick else ""))
        for f in rows:
            yes = "yes (circular)" if f.get("circular") else "yes"
            line = (f"| `{f['id']}` | {f['finding']} | {_cell(f['paper'], f['unit'])} | "
                    f"{_cell(f['rrjax'], f['unit'])} | {yes if f['holds'] else '**no**'} | "
                    f"{'yes' if f.get('holds_strict', f['holds']) else '**no**'} |")
            if quick:
                line += f" {f.get('quick', '-')} |"
            w(line)
        w("")


SENSITIVITY_COLUMNS = 6     # variants per sensitivity table (beside the preset)


def _write_sensitivity(w, res) -> None:
    tab = res.get("sensitivity_table")
    if not tab:
        return
    from rrjax.experiments.reproduce.sensitivity import DETAIL_MEANING, column_label

    details = res.get("sensitivity", {}).get("details", {})
    w("## Sensitivity: which imperfection of the car or stack detail makes which finding "
      "appear or vanish\n")
    w("Tables III and IV run again with one imperfection of the virtual car at 0 or twice its "
      "preset value (sensor noise: all mocap and IMU channels; steering dead time; steering "
      "lag; speed-loop lag; the onboard computer's module times; and the speed loop's gain, "
      "which no published figure fixes, at 0.5x, 2x and 4x), the stacks, envelopes and "
      "MS-NN unchanged; every finding of "
      f"Tables III and IV read again on each. {tab['unchanged']} findings hold or fail on "
      "every variant alike.\n")
    if details:
        w("On the preset car, the stack's open details run at another value too, the "
          "controlled experiments of findings no imperfection explains: " + "; ".join(
              f"`{k}={v}`" + (f": {DETAIL_MEANING[k, v]}" if (k, v) in DETAIL_MEANING else "")
              for k, vs in details.items() for v in vs) + ".\n")
    w(f"The {len(tab['rows'])} findings that change (yes: holds), in tables of at most "
      f"{SENSITIVITY_COLUMNS} variants beside the preset so each reads on a page:\n")
    cols = list(range(1, len(tab["columns"])))
    for start in range(0, len(cols), SENSITIVITY_COLUMNS):
        part = [0] + cols[start:start + SENSITIVITY_COLUMNS]
        head = [column_label(*tab["columns"][k]) for k in part]
        w("| finding | " + " | ".join(head) + " |")
        w("|---|" + "---|" * len(head))
        for r in tab["rows"]:
            cells = [("yes" if r["holds"][k] else "**no**")
                     + f" ({_cell(r['rrjax'][k], '%' if isinstance(r['rrjax'][k], float) else '')})"
                     for k in part]
            w(f"| `{r['id']}` | " + " | ".join(cells) + " |")
        w("")
    never = tab.get("fails_on_every_variant", [])
    w(f"\nFailing on every variant ({len(never)}; no single imperfection of the car, at 0 or "
      "2x, nor the speed loop's gain" + (", nor a stack detail" if details else "")
      + ", makes them hold: their cause lies elsewhere, in the stack, the envelopes or what "
      "the car does not model, or in several of these at once): "
      + (", ".join(f"`{i}`" for i in never) or "none") + ".")
    near = tab.get("fails_on_every_variant_rows", [])
    if near:
        w("\nWhere each of them comes nearest the paper (the variant whose change is closest "
          "to the paper's; a finding holds when both exceed 1 % with the same sign, or both "
          "are below 1 %):\n")
        w("| finding | paper | preset | nearest the paper | variant |")
        w("|---|---:|---:|---:|---|")
        for r in near:
            k = r["nearest"]
            unit = "%" if isinstance(r["paper"], (int, float)) else ""
            w(f"| `{r['id']}` | {_cell(r['paper'], unit)} | {_cell(r['rrjax'][0], unit)} | "
              + ("- | - |" if k is None else
                 f"{_cell(r['rrjax'][k], unit)} | {column_label(*tab['columns'][k])} |"))
    w("\n" + figure("figures/sensitivity.png",
                    "Findings an imperfection or a stack detail changes (green: holds)"))


def _write_msnn_target(w, res) -> None:
    """Table III's MS-NN findings with the MS-NN trained on each steering angle."""
    from rrjax.experiments.reproduce.findings import findings_on

    mt = res.get("msnn_target")
    if not mt:
        return
    own, other = mt["own_target"], mt["target"]
    w(f"## The MS-NN's target: {own} (this run) and {other} steering\n")
    w("The paper's loss is the RMSE \"between predicted and measured steering angles\". The "
      "virtual car logs both: the commanded angle and the servo's angle (after its dead time "
      "and lag; no sensor noise is modelled on it). The same logs, recipe and MS-NN "
      f"(extended, n = 1, w = 9), trained on the {other} angle: validation RMSE "
      f"{mt['val']['rmse']:.4f} rad (on its own target), FIR peak {mt['fir_peak_s']:.2f} s "
      f"(index {mt['fir_peak_index']}), {mt['epochs_run']} epochs. Table III driven with "
      "it:\n")
    w("| controller | lap time [s] | mean dev [cm] | max dev [cm] | RMS steer rate [rad/s] | "
      "5 Hz |")
    w("|---|---:|---:|---:|---:|---:|")
    for k, r in mt["table3"].items():
        lt = "crash" if r["crashed"] else _fmt(r["lap_time_s"])
        w(f"| {k} | {lt} | {r['mean_dev_cm']:.2f} | {r['max_dev_cm']:.2f} | "
          f"{r['rms_steer_rate']:.4f} | {r['rms_steer_rate_5hz']:.4f} |")
    a = {f["id"]: f for f in res["findings"] if f["table"] == "III"}
    b = findings_on(res, ("III",), table3=mt["table3"])
    w("\nTable III's MS-NN findings both ways (the rate findings are PP + MS-NN's steering "
      "rate against PP's, and CL + MS-NN's against CL's):\n")
    w(f"| finding | paper | {own} | holds | {other} | holds |")
    w("|---|---:|---:|---|---:|---|")
    for i, f in a.items():
        if "msnn" not in i:
            continue
        g = b[i]
        w(f"| `{i}` | {_cell(f['paper'], f['unit'])} | {_cell(f['rrjax'], f['unit'])} | "
          f"{'yes' if f['holds'] else '**no**'} | {_cell(g['rrjax'], g['unit'])} | "
          f"{'yes' if g['holds'] else '**no**'} |")
    w("")


def write_report(ctx: Context, res: dict) -> None:
    env = res["envelopes"]
    L = []
    w = L.append
    w("# rrjax reproduce: the paper's benchmark on the virtual RoboRacer\n")
    w(f"Settings: {'quick' if ctx.settings.quick else 'full'} run; vehicle preset "
      f"`{ctx.settings.preset}` ({ctx.vc.model} single track, steering dead time "
      f"{ctx.vc.steer_delay_ticks} ticks + lag, PI speed loop, mocap "
      "and IMU noise); 150 Hz closed loop in float32; racelines by the point-mass OCP "
      "(CasADi + IPOPT) re-planned with FBGA. The paper's numbers come from the real car; "
      "ours from the virtual one, so values differ: what is compared is the *findings* "
      "(directions and orders of magnitude), listed at the end.\n")
    from rrjax.stack import StackConfig

    sc = StackConfig(**dict(ctx.settings.details))
    chosen = ("rrjax's defaults" if not ctx.settings.details else "set by --detail: " +
              ", ".join(f"{k}={v}" for k, v in ctx.settings.details))
    w(f"Details the paper leaves open (`rrjax.stack.StackConfig` switches; {chosen}): "
      f"FBGA plans over `{sc.fbga_curvature}` curvature on a {sc.horizon_m:g} m, "
      f"{sc.horizon_nodes}-node horizon, from the `{sc.fbga_start}` speed to a "
      f"`{sc.fbga_end}` end speed; the speed command is `{sc.speed_command}` (the plan's "
      f"speed 0.2 s ahead), and the stacks without replanning read the offline speed at "
      f"`{sc.raceline_speed}` (the paper's footnote 1 read literally would be `position`, at "
      "the car: the execution-error section runs both); the MS-NN reads "
      f"`{sc.msnn_curvature}` curvature and learns the "
      f"`{ctx.settings.msnn_target}` steering angle. The evidence for these defaults: "
      "`benchmarks/RESULTS.md`, \"The FBGA curvature default, with evidence\".\n")
    if ctx.settings.preset == "paper":
        from rrjax.dynamics.presets import PAPER_PROVENANCE

        w("## The virtual car and where its numbers come from\n")
        w("| parameters | source |")
        w("|---|---|")
        for fields, src in PAPER_PROVENANCE:
            w(f"| {fields} | {src} |")
        w("\nNo log of the paper's car is public here, so no number is identified from its "
          "data; `rrjax identify` fits a preset to logs where they exist. The sensitivity "
          "section below varies each imperfection at 0 and 2x, and the speed loop's gain at "
          "0.5x, 2x and 4x.\n")
        if ctx.vc.overruns:
            w("What these compute times make of the 6.7 ms tick (share of re-planning ticks, "
              "100000 draws): " + "; ".join(
                  f"{name} {100 * a:.2f} % past 6.7 ms, {100 * b:.3f} % past "
                  f"{1e3 * ctx.vc.compute_timeout:g} ms"
                  for name, (a, b) in overrun_shares(ctx.vp, ctx.vc).items()) + ". The paper "
              "calls its overruns rare and each stack's mean within the budget: the second "
              "holds for every stack, the first not for CL + MS-NN + FBGA if the modules' "
              "times add up, as they do here.\n")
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
      "breaks one of the paper's feasibility indicators (\"excessive path or velocity errors, "
      "track bounds violations, or loss of control\", Sec. V-A; the paper gives no "
      "thresholds, so each is a named value, `rrjax.experiments.reproduce.runs.INDICATORS`):\n")
    w("| indicator | broken when past | source |")
    w("|---|---:|---|")
    for name, (thr, unit, src) in INDICATORS.items():
        w(f"| {name} | {f'{thr:g} {unit}' if unit else '-'} | {src} |")
    w("\nThe nominal is the largest scale healthy (with all smaller ones) for PP and CL + "
      "MS-NN without replanning, the extended the largest for PP + MS-NN + FBGA, grown from "
      "the nominal, as the paper grows them. The paper's own nominal / extended reached max "
      "|ay| ~6.6 / ~9.1 m/s^2 (Table IV). `simulate`, `sweep` and `tune` name the last "
      "full run's as `reproduce-nominal` / `reproduce-extended` (`rrjax.stack.envelopes."
      "REPRODUCE_SCALES`); their `nominal` / `extended` are other, fixed ellipses (ay 5.8 "
      "/ 7.4 m/s^2, from the paper's Table IV accelerations).")
    for k, label in (("nominal", "nominal search (no replanning)"),
                     ("extended", "extended search (FBGA)")):
        rows = env.get("search", {}).get(k) or []
        first = next((r for r in rows if not r["healthy"]), None)
        if first is not None and first.get("broken") is not None:
            w(f" First unhealthy scale of the {label}: {first['scale']:.4g}, breaking "
              + (", ".join(first["broken"]) or "-") + ".")
    w("\n" + figure("figures/envelope_search.png", "The envelope search on Track B"))
    t2 = res["table1"]
    w("## Table I: MS-NN, training and validation\n")
    w("| data | MS-NN | RMSE [rad] | paper | FVU | paper |")
    w("|---|---|---:|---:|---:|---:|")
    for part, label in (("train", "training"), ("val", "validation")):
        for kind in ("baseline", "extended"):
            m, pp_ = t2[kind][part], paper.TABLE1[kind][part]
            w(f"| {label} | {kind} | {m['rmse']:.4f} | {pp_['rmse']:.4f} | {m['fvu']:.4f} | "
              f"{pp_['fvu']:.4f} |")
    for part in ("train", "val"):
        ours_r = pct(t2["extended"][part]["rmse"], t2["baseline"][part]["rmse"])
        ours_f = pct(t2["extended"][part]["fvu"], t2["baseline"][part]["fvu"])
        pr = pct(paper.TABLE1["extended"][part]["rmse"], paper.TABLE1["baseline"][part]["rmse"])
        pf = pct(paper.TABLE1["extended"][part]["fvu"], paper.TABLE1["baseline"][part]["fvu"])
        w(f"\nExtended vs baseline ({part}): RMSE {_fmt(ours_r, '+.1f')} % (paper "
          f"{_fmt(pr, '+.1f')} %), FVU {_fmt(ours_f, '+.1f')} % (paper {_fmt(pf, '+.1f')} %).")
    ds = env.get("data_scale")
    rounds = env.get("data_rounds", [])
    trail = "; ".join(f"data at scale {r['data_scale']:.4g} -> nominal {r['nominal_scale']:.4g}"
                      for r in rounds)
    if not env.get("data_within_nominal"):
        fixed = "the MS-NN stacks are not healthy on the data's raceline: the rounds ran out"
    elif ds == env["nominal_scale"]:
        fixed = "the data come from the nominal raceline itself, as in the paper"
    else:
        fixed = ("the data come from a raceline below the nominal, where the MS-NN stacks are "
                 "healthy (the paper's come from the nominal itself)")
    w(f"\nData: {res['msnn_data']['train_s']:.1f} s training, {res['msnn_data']['val_s']:.1f} s "
      "validation of PP + kinematic steering on Track B at envelope scale "
      f"{_fmt(ds, '.4g')} (rounds of data collection: {trail}; {fixed}; the first round's "
      "data come from the data stack's own limit) (paper: ~18 s / ~6 s). FVU is the mean "
      "of Var(e)/Var(y) and Var(e)/Var(yhat). FIR taps "
      f"peak at index {res['fir_peak_index']} = {res['fir_peak_s']:.2f} s (paper: 4 = 0.20 s); "
      "the virtual car's steering delay was set from that number, so this one is circular. "
      f"Training budget: {ctx.settings.msnn_epochs} epochs with early stopping (patience "
      "400), against the paper's 6000; the fits ran "
      + " / ".join(f"{t2[k].get('epochs_run', '-')} ({k})" for k in ("extended", "baseline"))
      + f" epochs. The MS-NN learns the `{ctx.settings.msnn_target}` steering angle.\n")
    w(figure("figures/fir_taps.png", "The extended MS-NN's FIR taps"))
    w(figure("figures/msnn_steering.png", "Measured and predicted steering"))
    w("## Table II: AIC grid (validation, extended MS-NN)\n")
    w("| n | w | params | AIC (ours) | rank | AIC (paper) | best epoch / budget | converged |")
    w("|---:|---:|---:|---:|---:|---:|---:|---|")
    for r in sorted(res["aic_grid"], key=lambda r: (-r["n"], -r["w"])):
        w(f"| {r['n']} | {r['w']} | {r['n_params']} | {r['val_aic']:.1f} | {r['rank']} | "
          f"{paper.AIC_GRID[(r['n'], r['w'])]:.1f} | {r.get('best_epoch', '-')} / "
          f"{r.get('budget', '-')} | {'yes' if r.get('converged') else '**no**'} |")
    w("\nAIC = 2k + N (ln(2 pi sigma^2) + 1), every configuration scored on the same validation "
      "targets; converged: early stopping (patience 400) ended the fit, or its best epoch is "
      "not in the last 1 % of the budget. The paper's absolute AICs use its own N and "
      "constant; compare the ranking.\n")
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
    w("\n" + figure("figures/table3_boxplots.png", "Table III: path and velocity deviation"))
    w(figure("figures/table3_steering.png", "Table III: steering traces"))
    _write_msnn_target(w, res)
    w("## Table IV: Track B, online velocity replanning\n")
    w("Maxima (speed, abs(ax), abs(ay); also Table III's top speed) are over the laps after "
      "the first: the first lap starts at the raceline's own speed on its straightest point, "
      "which would otherwise be every stack's top speed.\n")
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
    w("\n" + figure("figures/table4_gg.png", "Table IV: executed accelerations"))
    w(figure("figures/table4_trajectory.png", "Table IV: the fastest run coloured by speed, "
             "with a crashing one or the nominal one overlaid"))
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
                pct(r["lap_time_s"], a["lap_time_s"])
            w(f"| {r['controller']} | {r['replanning']} | {r['ggv']} | {lt_a} | {lt_b} | "
              f"{_fmt(ch, '+.1f') + ' %' if ch is not None else '-'} | {a['mean_dev_cm']:.2f} | "
              f"{r['mean_dev_cm']:.2f} | {r['max_dev_cm']:.2f} | {r['crash_rate']:.2f} |")
        w(f"\nThe envelopes, look-aheads and MS-NN were all chosen on the single-track car; the "
          f"MJX car adds roll, pitch and heave on suspension, per-wheel loads and tyres (lateral "
          f"load transfer, friction circle), and steering servos as filter actuators "
          f"(`rrjax.dynamics.mjx_car`). {s2r['seeds']} sensor-noise seed(s) per stack; lap "
          "times over completed laps of runs that did not crash.\n")
    _write_sensitivity(w, res)
    from rrjax.experiments.reproduce import execution

    execution.write(w, res)
    ct = res["compute_times"]
    w(f"## Compute times per module ({ct['device']}, one car, jit-compiled, per call)\n")
    w("| module | median [ms] | mean [ms] | p95 [ms] | max [ms] | paper mean (Jetson) [ms] |")
    w("|---|---:|---:|---:|---:|---:|")
    for k, v in ct["modules"].items():
        pm = paper.COMPUTE_MS.get(k)
        w(f"| {k} | {v['median_ms']:.3f} | {v['mean_ms']:.3f} | {v['p95_ms']:.3f} | "
          f"{v['max_ms']:.3f} | {_fmt(pm, '.1f')} |")
    w("\nEach call includes the Python dispatch of a jitted function (~10-30 us); the whole "
      "tick is one fused program.\n")
    w(figure("figures/compute_times.png", "Compute time per module"))
    _write_findings(w, res["findings"], ctx.settings.quick)
    w("\nWhy findings can differ: the virtual car's unmodelled dynamics are only a steering "
      "dead time, a first-order lag and a speed loop, so a geometric controller with kinematic "
      "steering already does well and the MS-NN has less to compensate than on the real car; "
      "its training data are far less noisy (validation RMSE of a few mrad against the paper's "
      "~0.033 rad). The crash test is geometric (footprint outside the bounds) with no "
      "localisation failures, tyre heating or battery sag; velocity replanning helps where the "
      "car leaves the raceline and the offline speeds become infeasible for the path actually "
      "driven, which on the virtual car happens less often and later than on the real one.\n")
    if res.get("trackers"):
        from rrjax.experiments.reproduce import trackers

        trackers.write(w, res["trackers"])
    (ctx.out / "report.md").write_text("\n".join(L) + "\n")


def overrun_shares(vehicle, vc, n: int = 100_000) -> dict:
    """``{stack: (share past dt, share past the timeout)}`` of re-planning ticks for the
    Table IV stacks, from the car's compute-time model (:func:`rrjax.stack.loop.compute_time`)."""
    import jax
    import numpy as np

    from rrjax.experiments.reproduce.stages import T4_STACKS
    from rrjax.fbga_jax import GGV
    from rrjax.stack import StackConfig, make_params
    from rrjax.stack.loop import compute_time

    keys = jax.random.split(jax.random.PRNGKey(0), n)
    out = {}
    for base, rep, (c, s, v) in T4_STACKS:
        name = base + (" + FBGA" if rep == "FBGA" else "")
        cfg = StackConfig(controller=c, steering=s, velocity=v, vehicle=vc)
        p = make_params(vehicle, GGV.cautious(), config=cfg)
        t = np.asarray(jax.jit(jax.vmap(lambda k: compute_time(p, cfg, k)))(keys))
        out[name] = (float(np.mean(t > vc.dt)), float(np.mean(t > vc.compute_timeout)))
    return out
