"""The controlled experiment behind the paper's central claim (beyond the paper's tables):
does FBGA pay, and from how much speed execution error on?

The paper: online velocity replanning "improves lap times by compensating for execution
errors". On the virtual car the execution error is what its speed path makes of the offline
speed: a PI speed loop (``speed_kp``, ``speed_ki``) behind an acceleration lag
(``accel_tau``), and the speed command of the stacks without replanning, read at the car
(``raceline_speed = "position"``, the paper's footnote read literally) or ``speed_preview``
(0.2 s) ahead (``"preview"``, rrjax's default, which leads the loop's lag and so hides most
of the error). Nothing else changes: the Table IV stacks, the envelopes and the MS-NN the
reproduction found, the same seeds on every variant.

Variants: the speed loop's gain ``speed_kp`` over :data:`KP` (``speed_ki`` scaled with it,
as the sensitivity study does), each with both speed commands, and the speed loop
``rrjax identify`` found on the public AutoKoopman F1TENTH logs (:data:`IDENTIFIED`). Per
variant: the execution error (RMS and mean speed error of the stacks without FBGA against
the offline speed), FBGA's change in lap time and top speed for PP and CL + MS-NN on the
nominal envelope, whether the stacks without FBGA break an indicator on the extended one,
and the Table IV findings read again. One compiled batch (the car's numbers and the speed
command traced).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from rrjax.experiments.reproduce.findings import CONTROLLERS, TIE_PCT, findings_on, pct
from rrjax.experiments.reproduce.runs import (Context, indicators_broken, lap_summary,
                                              run_batch)
from rrjax.experiments.reproduce.stages import table4_row, table4_scenarios

# the speed loop's proportional gains [1/s] (the preset: 5); the quick run takes QUICK_KP
KP = (0.5, 0.9, 1.5, 2.5, 5.0, 10.0, 20.0)
QUICK_KP = (0.9, 5.0)
SPEEDS = ("preview", "position")
# `rrjax identify` on the AutoKoopman F1tenthCar logs (benchmarks/identify_real.py,
# benchmarks/RESULTS.md "Identification on real logs"): 41 runs at 0.0-0.39 m/s
IDENTIFIED = {"speed_kp": 0.90, "accel_tau": 0.008,
              "source": "rrjax identify on the public AutoKoopman F1tenthCar logs (41 x 3 s, "
                        "0-0.39 m/s): speed_kp 0.90 +- 0.035 1/s, accel_tau on its lower bound "
                        "(0.008 s); speed_ki kept at the preset's"}
# FBGA "pays" where its lap time is at least this much lower than without it (the findings'
# tie: a change below 1 % is no difference)
PAYS_PCT = -TIE_PCT


def variants(ctx: Context) -> list[dict]:
    """``[{"label", "speed_kp", "speed_ki", "accel_tau", "raceline_speed", "preset"}]``."""
    vp = ctx.vp
    kp0, ki0, tau0 = (float(vp.speed_kp), float(vp.speed_ki), float(vp.accel_tau))
    out = []
    for kp in (QUICK_KP if ctx.settings.quick else KP):
        for sp in SPEEDS:
            out.append({"label": f"kp {kp:g}, {sp}", "speed_kp": kp, "speed_ki": ki0 * kp / kp0,
                        "accel_tau": tau0, "raceline_speed": sp,
                        "preset": bool(np.isclose(kp, kp0))})
    for sp in SPEEDS:
        out.append({"label": f"identified (kp {IDENTIFIED['speed_kp']:g}, "
                             f"tau {IDENTIFIED['accel_tau']:g} s), {sp}",
                    "speed_kp": IDENTIFIED["speed_kp"], "speed_ki": ki0,
                    "accel_tau": IDENTIFIED["accel_tau"], "raceline_speed": sp,
                    "preset": False})
    return out


def run(ctx: Context, env_doc: dict) -> dict:
    """Table IV on every variant of :func:`variants`: ``{"variants": [{..., "table4": rows,
    "per_controller": {...}}], "pays_from": ..., "preset": ...}``."""
    vs = variants(ctx)
    seeds = tuple(range(ctx.settings.search_seeds))
    ctx.say(f"execution error: Table IV on {len(vs)} speed paths (speed-loop gain x speed "
            f"command), {len(seeds)} seeds each, one batch ...")
    scs = [sc.with_config(raceline_speed="switch") for sc in table4_scenarios(ctx, env_doc)]
    veh = tuple(ctx.vp.replace(**{k: jnp.asarray(v[k], ctx.vp.speed_kp.dtype)
                                  for k in ("speed_kp", "speed_ki", "accel_tau")})
                for v in vs)
    jobs = run_batch(ctx, scs, seeds=seeds, vehicles=veh,
                     details=[{"raceline_speed": v["raceline_speed"]} for v in vs])
    out = []
    for i, v in enumerate(vs):
        rows = []
        for (r, j) in sorted({(job["ref"], job["stack"]) for job in jobs}):
            mine = [job for job in jobs if job["vehicle"] == i and job["ref"] == r
                    and job["stack"] == j]
            rows.append(table4_row(mine[0], **_over_seeds([lap_summary(job["metrics"])
                                                           for job in mine])))
        out.append({**v, "table4": rows, "per_controller": _per_controller(rows)})
    return {"variants": out, "seeds": len(seeds), "identified": IDENTIFIED,
            "pays_pct": PAYS_PCT, **summary(out)}


def _over_seeds(rows: list[dict]) -> dict:
    """One Table IV row from the seeds' rows: lap time and errors their mean over runs that
    lapped, maxima their largest, crashed if any seed crashed."""
    lapped = [r for r in rows if not r["crashed"] and r["lap_time_s"] is not None]

    def mean(k, among):
        return float(np.mean([r[k] for r in among])) if among else None
    out = {k: mean(k, lapped or rows) for k in ("mean_dev_cm", "rms_steer_rate",
                                                 "rms_steer_rate_5hz")}
    out.update({k: float(np.max([r[k] for r in rows]))
                for k in ("max_dev_cm", "max_v", "max_ax", "max_ay")})
    out["lap_time_s"] = mean("lap_time_s", lapped)
    out["lap_times_s"] = [out["lap_time_s"]] if out["lap_time_s"] is not None else [None]
    out["rms_v_err"] = float(np.sqrt(np.mean([r["rms_v_err"] ** 2 for r in rows])))
    out["mean_v_err"] = mean("mean_v_err", rows)
    out["crashed"] = any(r["crashed"] for r in rows)
    out["crash_rate"] = float(np.mean([r["crashed"] for r in rows]))
    return out


def _per_controller(rows: list[dict]) -> dict:
    t4 = {(r["controller"], r["replanning"], r["ggv"]): r for r in rows}
    out = {}
    for c in CONTROLLERS:
        no, fb = t4[(c, "no", "nominal")], t4[(c, "FBGA", "nominal")]
        out[c] = {"exec_rms_v_err": no["rms_v_err"], "exec_mean_v_err": no["mean_v_err"],
                  "fbga_lap_pct": None if (no["crashed"] or fb["crashed"]) else
                  pct(fb["lap_time_s"], no["lap_time_s"]),
                  "fbga_top_speed_pct": pct(fb["max_v"], no["max_v"]),
                  "no_fbga_crashed": no["crashed"], "fbga_crashed": fb["crashed"],
                  "extended_without_fbga": indicators_broken(t4[(c, "no", "extended")]),
                  "extended_with_fbga": indicators_broken(t4[(c, "FBGA", "extended")])}
    return out


def pays_for(v: dict, controller: str) -> bool:
    """FBGA pays for ``controller`` on this variant: its lap time at least ``-PAYS_PCT`` %
    lower on the nominal envelope."""
    x = v["per_controller"][controller]["fbga_lap_pct"]
    return x is not None and x <= PAYS_PCT


def pays(v: dict) -> bool:
    """FBGA pays on this variant: for PP and for CL + MS-NN (:func:`pays_for`)."""
    return all(pays_for(v, c) for c in CONTROLLERS)


def exec_error(v: dict) -> float:
    """The variant's execution error: the RMS speed error of PP + MS-NN without FBGA on the
    nominal envelope [m/s]."""
    return float(v["per_controller"]["PP + MS-NN"]["exec_rms_v_err"])


def summary(vs: list[dict]) -> dict:
    """Where FBGA starts to pay: the smallest execution error of a variant it pays on (for
    both controllers, and for each), the largest it does not pay on, the preset's; and
    FBGA's lap-time change for PP + MS-NN at the largest and the smallest execution error
    (does it grow with the error, as the claim reads?)."""
    paying = [exec_error(v) for v in vs if pays(v)]
    not_paying = [exec_error(v) for v in vs if not pays(v)]
    preset = next((v for v in vs if v["preset"] and v["raceline_speed"] == "preview"), None)
    by_err = sorted(vs, key=exec_error)
    pp = "PP + MS-NN"
    return {"pays_on": [v["label"] for v in vs if pays(v)],
            "pays_on_for": {c: [v["label"] for v in vs if pays_for(v, c)] for c in CONTROLLERS},
            "pays_from_rms_v_err": min(paying) if paying else None,
            "largest_not_paying_rms_v_err": max(not_paying) if not_paying else None,
            "preset_rms_v_err": exec_error(preset) if preset else None,
            "preset_pays": pays(preset) if preset else None,
            "pp_at_smallest_error": {"label": by_err[0]["label"], "rms_v_err":
                                     exec_error(by_err[0]), "fbga_lap_pct":
                                     by_err[0]["per_controller"][pp]["fbga_lap_pct"]},
            "pp_at_largest_error": {"label": by_err[-1]["label"], "rms_v_err":
                                    exec_error(by_err[-1]), "fbga_lap_pct":
                                    by_err[-1]["per_controller"][pp]["fbga_lap_pct"]}}


def claim_on_variants(res: dict, doc: dict) -> list[dict]:
    """The Table IV findings (and the envelope ones) read again on each variant:
    ``[{"label", "holds": {id: bool}}]``."""
    return [{"label": v["label"], "holds": {i: f["holds"] for i, f in findings_on(
                res, ("IV", "envelopes"), table4=v["table4"]).items()}}
            for v in doc["variants"]]


CLAIM = ("t4_lap_time_s_pp_msnn_nominal_fbga_vs_no", "t4_lap_time_s_cl_msnn_nominal_fbga_vs_no",
         "t4_max_v_pp_msnn_nominal_fbga_vs_no", "t4_max_v_cl_msnn_nominal_fbga_vs_no",
         "t4_extended_without_fbga_crashes", "env_without_fbga_breaks_an_indicator")


def write(w, res: dict) -> None:
    """The report's section."""
    doc = res.get("execution")
    if not doc:
        return
    doc = {**doc, **summary(doc["variants"])}       # read again from the rows
    w("## The central claim: FBGA against the car's speed execution error\n")
    w("The paper: online velocity replanning \"improves lap times by compensating for "
      "execution errors\". A controlled experiment: the Table IV stacks, envelopes and MS-NN "
      "as found, the same seeds, and only the car's speed path changed: the speed loop's "
      "gain (`speed_kp`, `speed_ki` scaled with it; the preset's 5 1/s is an rrjax "
      "assumption) and the speed command of the stacks without replanning (`preview`: the "
      "offline speed 0.2 s ahead, rrjax's default; `position`: at the car, the paper's "
      "footnote read literally). Also the speed loop identified on public F1TENTH logs: "
      f"{doc['identified']['source']}. Execution error: RMS speed error of PP + MS-NN without "
      "FBGA against the offline speed, nominal envelope. FBGA pays where it laps at least "
      f"{-doc['pays_pct']:g} % faster for both PP and CL + MS-NN. {doc['seeds']} seed(s) per "
      "run.\n")
    w("| speed path | exec. error RMS [m/s] | mean [m/s] | FBGA lap time PP | CL | FBGA top "
      "speed PP | CL | extended without FBGA (PP / CL) | FBGA pays |")
    w("|---|---:|---:|---:|---:|---:|---:|---|---|")

    def p(x):
        return "crash" if x is None else f"{x:+.1f} %"
    for v in sorted(doc["variants"], key=exec_error):
        pc = v["per_controller"]
        pp, cl = pc["PP + MS-NN"], pc["CL + MS-NN"]
        ext = " / ".join(", ".join(pc[c]["extended_without_fbga"]) or "passes"
                         for c in CONTROLLERS[::-1])
        mean = pp["exec_mean_v_err"]
        label = v["label"] + (" (**preset**)" if v["preset"] and v["raceline_speed"] ==
                              "preview" else "")
        w(f"| {label} | {pp['exec_rms_v_err']:.3f} | "
          f"{'-' if mean is None else format(mean, '+.3f')} | {p(pp['fbga_lap_pct'])} | "
          f"{p(cl['fbga_lap_pct'])} | {p(pp['fbga_top_speed_pct'])} | "
          f"{p(cl['fbga_top_speed_pct'])} | {ext} | {'yes' if pays(v) else 'no'} |")
    f_from, f_not = doc["pays_from_rms_v_err"], doc["largest_not_paying_rms_v_err"]
    w("")
    if f_from is None:
        w("FBGA pays on none of these speed paths.")
    else:
        w(f"FBGA pays on {len(doc['pays_on'])} of {len(doc['variants'])} speed paths, the "
          f"smallest execution error among them {f_from:.3f} m/s RMS"
          + ("" if f_not is None else f"; the largest it does not pay on {f_not:.3f}") + ".")
    for c, labels in doc.get("pays_on_for", {}).items():
        w(f" For {c} alone FBGA pays on " + (", ".join(labels) if labels else "none") + ".")
    lo, hi = doc.get("pp_at_smallest_error"), doc.get("pp_at_largest_error")
    if lo and hi:
        w(f" PP + MS-NN's lap-time change with FBGA is {p(lo['fbga_lap_pct'])} at the smallest "
          f"execution error ({lo['rms_v_err']:.3f} m/s, {lo['label']}) and "
          f"{p(hi['fbga_lap_pct'])} at the largest ({hi['rms_v_err']:.3f} m/s, "
          f"{hi['label']}).")
    if doc["preset_rms_v_err"] is not None:
        w(f" The preset car's execution error is {doc['preset_rms_v_err']:.3f} m/s RMS: FBGA "
          f"{'pays' if doc['preset_pays'] else 'does not pay'} there.")
    rows = doc.get("findings_on", [])
    if rows:
        w("\n\nThe claim's findings on each speed path (yes: holds):\n")
        w("| speed path | " + " | ".join(f"`{i}`" for i in CLAIM) + " |")
        w("|---|" + "---|" * len(CLAIM))
        for r in rows:
            w(f"| {r['label']} | " + " | ".join(
                "-" if i not in r["holds"] else ("yes" if r["holds"][i] else "no")
                for i in CLAIM) + " |")
    from rrjax.experiments.reproduce.figures import figure

    w("\n" + figure("figures/execution_error.png",
                    "FBGA's lap-time change against the execution error"))


def plot(doc: dict, path) -> None:
    from rrjax.experiments.reproduce.figures import pyplot

    if not doc or not doc.get("variants"):
        return
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.0, 3.6))
    for c, mk in zip(CONTROLLERS, ("o", "s")):
        for sp, col in zip(SPEEDS, ("tab:blue", "tab:orange")):
            pts = sorted((exec_error(v), v["per_controller"][c]["fbga_lap_pct"])
                         for v in doc["variants"] if v["raceline_speed"] == sp
                         and v["per_controller"][c]["fbga_lap_pct"] is not None)
            if pts:
                x, y = zip(*pts)
                ax.plot(x, y, marker=mk, color=col, ls="-" if c.startswith("PP") else "--",
                        label=f"{c}, {sp}")
    if doc.get("preset_rms_v_err") is not None:
        ax.axvline(doc["preset_rms_v_err"], color="k", lw=0.8, ls=":", label="preset car")
    ax.axhline(doc["pays_pct"], color="grey", lw=0.8)
    ax.set_xlabel("execution error: RMS speed error without FBGA [m/s]")
    ax.set_ylabel("FBGA vs none, lap time [%]")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)

