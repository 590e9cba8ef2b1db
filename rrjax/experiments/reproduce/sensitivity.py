"""The sensitivity study of ``rrjax reproduce`` (beyond the paper): each imperfection of the
virtual car at 0, its preset value ("measured") and twice that, one at a time, crossed with
the Table III and Table IV stacks; the findings are read again from every variant, so the
table says which imperfection makes which finding appear or vanish.

The speed loop's gain (``speed_kp`` and ``speed_ki`` together; no published figure backs
the preset's) is varied too, at 0.5x, 2x and 4x (kp 2.5 to 20 1/s): a gain of 0 would be
no speed loop at all.

The imperfections are those the plant has: the mocap and IMU noise (all channels together),
the steering dead time (a ring buffer of the largest, each car reading its own: traced), the
steering lag, the speed loop's acceleration lag and the onboard computer's module times (at 0
no tick overruns; at 2x a computer half as fast). The controllers, the envelopes and the
MS-NN stay the ones the reproduction found on the preset car: only the plant changes. All
variants run as one compiled batch (the car's numbers, its dead time and the stack details
traced).

Beside the car, some of the stack's open details (:data:`DETAILS`, ``StackConfig`` fields)
run at another value on the preset car: the controlled experiments of the findings no
imperfection explains (FBGA over the raceline's own curvature tells FBGA's effect from that
of the tracker's curve; the MS-NN reading the tracking curve alone, its steering rate).
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from rrjax.experiments.reproduce.findings import findings_on
from rrjax.experiments.reproduce.runs import Context, lap_summary, run_batch
from rrjax.experiments.reproduce.stages import (T3_STACKS, table3_scenario, table4_row,
                                                table4_scenarios)

LEVELS = (0.0, 1.0, 2.0)
NOISE = ("pos_noise", "yaw_noise", "speed_noise", "gyro_noise", "accel_noise")
# name -> the VehicleParams fields it scales (traced, batched), or the config's dead time
COMPUTE = ("compute_track", "compute_fbga_pp", "compute_fbga_cl", "compute_msnn")
FACTORS = {"sensor noise": NOISE, "steering dead time": "steer_delay_ticks",
           "steering lag": ("steer_tau",), "speed-loop lag": ("accel_tau",),
           "compute time": COMPUTE, "speed-loop gain": ("speed_kp", "speed_ki")}
# the factors not varied at LEVELS (the preset, 1.0, is always among them)
FACTOR_LEVELS = {"speed-loop gain": (0.5, 1.0, 2.0, 4.0)}
# the stack's open details run at another value (traced: "switch" configs, in the same
# compiled rollout as the car's variants)
DETAILS = {"fbga_curvature": ("raceline", "tracker"), "msnn_curvature": ("tracker",),
           "fbga_start": ("plan",)}
# what each of them does, for the report
DETAIL_MEANING = {
    ("fbga_curvature", "raceline"): "FBGA plans over the raceline's own curvature, not the "
                                    "tracker's curve",
    ("fbga_curvature", "tracker"): "FBGA plans over the tracker's curve alone",
    ("msnn_curvature", "tracker"): "the MS-NN's windows read the tracker's curve alone",
    ("fbga_start", "plan"): "FBGA starts from its previous plan, not the measured speed"}


def levels_of(name: str) -> tuple:
    """The levels a factor is run at (multiples of its preset value; for a stack detail,
    the values it is set to)."""
    return DETAILS.get(name) or FACTOR_LEVELS.get(name, LEVELS)


def column_label(factor: str, level) -> str:
    """``"preset"``, ``"sensor noise x2"`` or ``"fbga_curvature=raceline"``."""
    if factor == "preset":
        return "preset"
    return f"{factor}={level}" if factor in DETAILS else f"{factor} x{level:g}"


def _vehicle(vp, fields, level):
    return vp.replace(**{f: getattr(vp, f) * level for f in fields})


def _variants(ctx: Context):
    """``[(factor, level, vehicle or None, dead-time ticks, details)]``: the preset car
    first, then each factor at its levels (0 and 2x; the speed loop's gain 0.5x, 2x, 4x),
    then each stack detail of :data:`DETAILS` at its other values (``details``: the
    ``((StackConfig field, value),)`` a variant sets; a value the run's own ``--detail``
    already sets is left out)."""
    ticks0 = ctx.vc.steer_delay_ticks
    out = [("preset", 1.0, None, ticks0, ())]
    chosen = ctx.settings.sensitivity_factors
    for name, fields in FACTORS.items():
        if chosen is not None and name not in chosen:
            continue
        for level in levels_of(name):
            if level == 1.0:
                continue
            if fields == "steer_delay_ticks":
                out.append((name, level, None, int(round(level * ticks0)), ()))
            else:
                out.append((name, level, _vehicle(ctx.vp, fields, level), ticks0, ()))
    base = dict(ctx.settings.details)
    for name, values in DETAILS.items():
        if chosen is not None and name not in chosen:
            continue
        for value in values:
            if base.get(name) != value:
                out.append((name, value, None, ticks0, ((name, value),)))
    return out


def run(ctx: Context, env_doc: dict) -> dict:
    """Table III and IV rows of every variant: ``{"variants": [{"factor", "level", "table3",
    "table4"}]}`` (one seed, the settings' laps; no logs)."""
    variants = _variants(ctx)
    sc3 = table3_scenario(ctx)
    sc4 = table4_scenarios(ctx, env_doc)
    rows = {i: {"table3": {}, "table4": []} for i in range(len(variants))}
    # one batch: the car's variants and the stack details are traced in it (a detail some
    # variant sets runs as "switch"); where the variants' steering dead times differ, the
    # ring buffer takes the largest and each car reads its own (steer_delay_traced)
    ticks_all = sorted({v[3] for v in variants})
    traced = len(ticks_all) > 1
    veh = tuple(v[2] for v in variants)
    if traced:
        veh = tuple((ctx.vp if v[2] is None else v[2]).replace(
            steer_delay=jnp.asarray(float(v[3]), ctx.vp.steer_tau.dtype)) for v in variants)
    switched = sorted({k for v in variants for k, _ in v[4]})
    what = ("steering dead times " + " / ".join(str(t) for t in ticks_all) + " ticks"
            + "".join(f", {k} switched" for k in switched))
    ctx.say(f"sensitivity: one batch ({what}, {len(variants)} variants): Tables III and IV ...")

    def cfg(sc):
        vc = dataclasses.replace(sc.config.vehicle, steer_delay_ticks=ticks_all[-1],
                                 steer_delay_traced=traced)
        return sc.with_config(vehicle=vc, **{k: "switch" for k in switched})

    def values(sc):      # each variant's value of the switched details
        return [{k: dict(v[4]).get(k, getattr(sc.config, k)) for k in switched}
                for v in variants]
    for job in run_batch(ctx, [cfg(sc3)], vehicles=veh, details=values(sc3)):
        name = T3_STACKS[job["stack"]][0]
        rows[job["vehicle"]]["table3"][name] = lap_summary(job["metrics"])
    for job in run_batch(ctx, [cfg(sc) for sc in sc4], vehicles=veh, details=values(sc4[0])):
        rows[job["vehicle"]]["table4"].append(table4_row(job, **lap_summary(job["metrics"])))
    return {"factors": {k: (list(v) if isinstance(v, tuple) else [v]) for k, v in
                        FACTORS.items() if any(x[0] == k for x in variants)},
            "levels": list(LEVELS),
            "factor_levels": {k: list(v) for k, v in FACTOR_LEVELS.items()},
            "details": {k: list(v) for k, v in DETAILS.items()
                        if any(x[0] == k for x in variants)},
            "variants": [{"factor": v[0], "level": v[1], "steer_delay_ticks": v[3],
                          "details": dict(v[4]), **rows[i]} for i, v in enumerate(variants)]}


def table(res: dict) -> dict:
    """The findings of Tables III and IV read again on every variant: ``{"columns":
    [(factor, level)], "rows": [{"id", "finding", "holds": [per column]}]}``, only the
    findings some variant changes; ``"unchanged"``: how many no variant changes, and
    ``"fails_on_every_variant"``: the ids of those among them that never hold."""
    sens = res["sensitivity"]
    cols, verdicts = [], []
    for v in sens["variants"]:
        # the variant's tables in place of the preset car's (findings reads, never writes)
        got = findings_on(res, table3=v["table3"], table4=v["table4"])
        cols.append((v["factor"], v["level"]))
        verdicts.append(got)
    ids = list(verdicts[0])
    rows, same, never, never_rows = [], 0, [], []
    for i in ids:
        holds = [bool(vd[i]["holds"]) for vd in verdicts]
        vals = [vd[i]["rrjax"] for vd in verdicts]
        if len(set(holds)) == 1:
            same += 1
            if not holds[0]:
                never.append(i)
                never_rows.append({"id": i, "finding": verdicts[0][i]["finding"],
                                   "paper": verdicts[0][i]["paper"], "rrjax": vals,
                                   "nearest": nearest_to_paper(verdicts[0][i]["paper"], vals)})
            continue
        rows.append({"id": i, "finding": verdicts[0][i]["finding"], "holds": holds,
                     "rrjax": vals})
    return {"columns": cols, "rows": rows, "unchanged": same, "fails_on_every_variant": never,
            "fails_on_every_variant_rows": never_rows}


def nearest_to_paper(paper, values, tol=0.05):
    """The index of the variant whose change (a percentage; ``values[0]`` the preset's) comes
    nearest the paper's: 0 unless another comes nearer by more than ``tol`` points (the
    report's rounding). None where the finding is not a percentage (an outcome, a name) or
    no variant has one."""
    if not isinstance(paper, (int, float)):
        return None
    gap = [abs(v - paper) if isinstance(v, (int, float)) else None for v in values]
    best = min(((g, k) for k, g in enumerate(gap) if g is not None), default=None)
    if best is None:
        return None
    if gap[0] is not None and best[0] > gap[0] - tol:
        return 0
    return best[1]


def plot(tab: dict, path) -> None:
    """A map of the changed findings (rows) over the variants (columns): holds or not."""
    from rrjax.experiments.reproduce.figures import pyplot

    plt = pyplot()
    rows = tab["rows"]
    if not rows:
        return
    m = np.array([[1.0 if h else 0.0 for h in r["holds"]] for r in rows])
    fig, ax = plt.subplots(figsize=(1.2 + 0.55 * m.shape[1], 1.0 + 0.22 * m.shape[0]))
    ax.imshow(m, cmap="RdYlGn", vmin=0, vmax=1, aspect="auto")
    ax.set_xticks(range(m.shape[1]))
    ax.set_xticklabels([column_label(f, lv).replace(" x", "\nx").replace("=", "\n=")
                        for f, lv in tab["columns"]], fontsize=6, rotation=90)
    ax.set_yticks(range(m.shape[0]))
    ax.set_yticklabels([r["id"] for r in rows], fontsize=6)
    ax.set_title("findings that an imperfection or a stack detail changes (green: holds)",
                 fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=130, bbox_inches="tight")      # the finding ids are long
    plt.close(fig)
