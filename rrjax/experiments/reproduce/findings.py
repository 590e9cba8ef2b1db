"""The findings of ``rrjax reproduce``: every comparison the paper's Tables I-IV make, read
from our numbers beside the paper's, and whether each holds.

One entry per comparison, ``{"id", "table", "finding", "paper", "rrjax", "holds",
"holds_strict", "circular", "unit"}``:

* Table I: extended vs baseline MS-NN, RMSE and FVU, training and validation.
* Table II: the AIC's choice (n = 1, w = 9); the FIR taps' peak (0.20 s).
* Table III (Track A, cautious): for CL, PP, CL + MS-NN, PP + MS-NN, the pairs the paper
  discusses (each MS-NN against its geometric stack, PP against CL, with and without MS-NN)
  in lap time, mean and max deviation, RMS steering rate raw and low-passed at 5 Hz (the
  paper reports one rate; the 5 Hz one separates oscillation from sensor noise and is
  compared with the same paper number).
* Table IV (Track B): each row's outcome (lap or crash), and every pair the table's factors
  make: FBGA vs none, extended vs nominal, PP vs CL, in lap time (where the paper's car
  lapped both), top speed, max |ax| and max |ay|; the fastest stack; the best against the
  nominal without replanning.
* Sim-to-real: each Table IV stack on the MuJoCo multibody car against the real car's
  outcome in the paper.
* Envelopes: FBGA grows the envelope the paper's indicators allow (extended above nominal),
  and at the extended envelope the stacks without FBGA break an indicator.
* Compute: each module within the 150 Hz budget; the modules in the paper's order.

``paper`` and ``rrjax`` are a relative change [%] for pairs (``unit`` ``"%"``), else a label.
A pair holds when both changes exceed :data:`TIE_PCT` with the same sign, or both are
below it (no difference). ``holds_strict`` is the stricter rule: the same, and where both
changed, the magnitudes within :data:`MAGNITUDE_FACTOR` of each other (a label finding: as
``holds``). ``circular`` is ``None``, or why the finding cannot fail on the virtual car (a
number of the car set from the very figure the finding compares: :data:`CIRCULAR`). In a
quick run each finding whose
``holds`` differs from the last full run's (:data:`REFERENCE`) is marked ``"quick": "not
resolved at quick size"``.
"""

from __future__ import annotations

import json
from pathlib import Path

from rrjax.experiments import paper

REFERENCE = Path(__file__).with_name("full_reference.json")

T3_PAIRS = (("PP + MS-NN", "PP"), ("CL + MS-NN", "CL"), ("PP", "CL"),
            ("PP + MS-NN", "CL + MS-NN"))
T3_METRICS = {"lap_time_s": "lap time", "mean_dev_cm": "mean deviation",
              "max_dev_cm": "max deviation", "rms_steer_rate": "RMS steering rate",
              "rms_steer_rate_5hz": "RMS steering rate (5 Hz)"}
T4_METRICS = {"lap_time_s": "lap time", "max_v": "top speed", "max_ax": "max abs(ax)",
              "max_ay": "max abs(ay)"}
_T4_INDEX = {"max_v": 0, "max_ax": 1, "max_ay": 2, "lap_time_s": 3}
CONTROLLERS = ("CL + MS-NN", "PP + MS-NN")
REPLANNING = ("no", "FBGA")
ENVELOPES = ("nominal", "extended")


def slug(name: str) -> str:
    """``"FBGA (PP)" -> "fbga_pp"``, ``"PP + MS-NN" -> "pp_msnn"``."""
    return (name.lower().replace(" + ", "_").replace("-", "").replace("(", "")
            .replace(")", "").replace(" ", "_"))


def pct(a, b):
    return None if (a is None or b is None or b == 0) else 100.0 * (a - b) / b


TIE_PCT = 1.0     # a change below 1 % is no difference, in the paper's numbers and in ours
# the stricter rule: where both changed, ours within this factor of the paper's magnitude
# (+2 % against the paper's +6 % holds; +0.3 % against -6.3 % never did; +25 % against +3 %
# no longer does)
MAGNITUDE_FACTOR = 3.0
# the findings that hold by construction on the virtual car, and why
CIRCULAR = {
    "fir_peak": "the car's steering delay (8 ticks of dead time + a 90 ms lag) was set from "
                "this very 0.20 s peak (rrjax.dynamics.presets.PAPER_PROVENANCE)",
    "env_without_fbga_breaks_an_indicator": "in part: the nominal is the largest scale at "
                "which the stacks without FBGA pass, so above it they fail somewhere "
                "(not necessarily at the extended scale)",
}


def _agrees(ours, theirs) -> bool:
    """Our change agrees with the paper's: both below :data:`TIE_PCT` (no difference), or
    both above it with the same sign."""
    if ours is None or theirs is None:
        return False
    if abs(theirs) < TIE_PCT:
        return abs(ours) < TIE_PCT
    return abs(ours) >= TIE_PCT and (ours < 0) == (theirs < 0)


def _agrees_strict(ours, theirs) -> bool:
    """:func:`_agrees`, and where both changed, magnitudes within :data:`MAGNITUDE_FACTOR`."""
    if not _agrees(ours, theirs):
        return False
    if abs(theirs) < TIE_PCT:
        return True
    ratio = abs(ours) / abs(theirs)
    return 1.0 / MAGNITUDE_FACTOR <= ratio <= MAGNITUDE_FACTOR


def _outcome(lap_time, crashed) -> str:
    return "crash" if crashed or lap_time is None else f"lap {lap_time:.3f} s"


def findings(res: dict, reference: dict | None = None) -> list[dict]:
    """The findings list of ``results.json`` (see the module docstring)."""
    out: list[dict] = []

    def add(id_, table, text, paper_val, ours, holds, unit="%", strict=None):
        out.append({"id": id_, "table": table, "finding": text, "paper": paper_val,
                    "rrjax": ours, "holds": bool(holds),
                    "holds_strict": bool(holds if strict is None else strict),
                    "circular": CIRCULAR.get(id_), "unit": unit})

    def pair(id_, table, text, ours_a, ours_b, pap_a, pap_b):
        o, p = pct(ours_a, ours_b), pct(pap_a, pap_b)
        if p is None:
            return
        add(id_, table, text, round(p, 2), None if o is None else round(o, 2), _agrees(o, p),
            strict=_agrees_strict(o, p))

    # ---- Table I (the MS-NN comparison), Table II (the AIC grid), the FIR taps
    t1 = res["table1"]
    for part in ("train", "val"):
        for m, name in (("rmse", "RMSE"), ("fvu", "FVU")):
            pair(f"t1_{part}_{m}", "I", f"extended MS-NN vs baseline, {name} ({part})",
                 t1["extended"][part][m], t1["baseline"][part][m],
                 paper.TABLE1["extended"][part][m], paper.TABLE1["baseline"][part][m])
    grid = sorted(res["aic_grid"], key=lambda r: r["rank"])
    best = (grid[0]["n"], grid[0]["w"])
    rank19 = next((r["rank"] for r in grid if (r["n"], r["w"]) == paper.AIC_BEST), None)
    add("aic_best", "II", "AIC is lowest at n = 1, w = 9", "n = 1, w = 9",
        f"n = {best[0]}, w = {best[1]} (n = 1, w = 9 ranks {rank19} of {len(grid)})",
        best == paper.AIC_BEST, unit="")
    add("fir_peak", "II", "the FIR taps peak at 0.20 s (index 4), the steering delay",
        "index 4 (0.20 s)", f"index {res['fir_peak_index']} ({res['fir_peak_s']:.2f} s)",
        abs(int(res["fir_peak_index"]) - 4) <= 1, unit="")

    # ---- Table III
    t3 = res["table3"]
    for a, b in T3_PAIRS:
        for m, name in T3_METRICS.items():
            pm = "rms_steer_rate" if m == "rms_steer_rate_5hz" else m
            ra, rb = t3[a], t3[b]
            pair(f"t3_{m}_{slug(a)}_vs_{slug(b)}", "III", f"{a} vs {b}: {name}",
                 None if ra["crashed"] else ra.get(m), None if rb["crashed"] else rb.get(m),
                 paper.TABLE3[a][pm], paper.TABLE3[b][pm])

    # ---- Table IV
    t4 = {(r["controller"], r["replanning"], r["ggv"]): r for r in res["table4"]}

    def ours4(key, m):
        r = t4[key]
        return None if (m == "lap_time_s" and r["crashed"]) else r.get(m)

    def paper4(key, m):
        return paper.TABLE4[key][_T4_INDEX[m]]

    for key in paper.TABLE4:
        c, rp, g = key
        r, p_ = t4[key], paper.TABLE4[key]
        add(f"t4_{slug(c)}_{slug(rp)}_{g}_outcome", "IV", f"{c}, {rp} replanning, {g}: outcome",
            _outcome(p_[3], p_[3] is None), _outcome(r["lap_time_s"], r["crashed"]),
            (p_[3] is None) == bool(r["crashed"] or r["lap_time_s"] is None), unit="")
    for m, name in T4_METRICS.items():
        for c in CONTROLLERS:
            for g in ENVELOPES:
                a, b = (c, "FBGA", g), (c, "no", g)
                pair(f"t4_{m}_{slug(c)}_{g}_fbga_vs_no", "IV",
                     f"{c}, {g}: FBGA vs no replanning, {name}",
                     ours4(a, m), ours4(b, m), paper4(a, m), paper4(b, m))
            for rp in REPLANNING:
                a, b = (c, rp, "extended"), (c, rp, "nominal")
                pair(f"t4_{m}_{slug(c)}_{slug(rp)}_extended_vs_nominal", "IV",
                     f"{c}, {rp} replanning: extended vs nominal, {name}",
                     ours4(a, m), ours4(b, m), paper4(a, m), paper4(b, m))
        for rp in REPLANNING:
            for g in ENVELOPES:
                a, b = ("PP + MS-NN", rp, g), ("CL + MS-NN", rp, g)
                pair(f"t4_{m}_{slug(rp)}_{g}_pp_vs_cl", "IV",
                     f"{rp} replanning, {g}: PP + MS-NN vs CL + MS-NN, {name}",
                     ours4(a, m), ours4(b, m), paper4(a, m), paper4(b, m))
    crash_no = [t4[(c, "no", "extended")]["crashed"] for c in CONTROLLERS]
    _envelope_findings(res, t4, add)
    add("t4_extended_without_fbga_crashes", "IV",
        "without FBGA the extended envelope crashes (PP and CL + MS-NN)", "both crash",
        " / ".join("crash" if x else "laps" for x in crash_no), all(crash_no), unit="")
    done = {k: r for k, r in t4.items() if r["lap_time_s"] is not None and not r["crashed"]}
    fastest = min(done, key=lambda k: done[k]["lap_time_s"]) if done else None
    add("t4_fastest", "IV", "PP + MS-NN + FBGA with the extended envelope is the fastest",
        "PP + MS-NN / FBGA / extended",
        " / ".join(fastest) if fastest else "none completed",
        fastest == ("PP + MS-NN", "FBGA", "extended"), unit="")
    best_k, nom_k = ("PP + MS-NN", "FBGA", "extended"), ("PP + MS-NN", "no", "nominal")
    pair("t4_best_vs_pp_nominal", "IV",
         "PP + MS-NN + FBGA (extended) vs PP + MS-NN without FBGA (nominal), lap time",
         ours4(best_k, "lap_time_s"), ours4(nom_k, "lap_time_s"),
         paper4(best_k, "lap_time_s"), paper4(nom_k, "lap_time_s"))

    # ---- sim-to-real: the MJX car against the real car's outcome
    for r in res.get("sim_to_real", {}).get("rows", []):
        key = (r["controller"], r["replanning"], r["ggv"])
        p_ = paper.TABLE4[key]
        mjx_crash = r["lap_time_s"] is None or r["crash_rate"] > 0
        ours = ("crash" if r["lap_time_s"] is None else
                f"lap {r['lap_time_s']:.3f} s, crash rate {r['crash_rate']:.2f}")
        add(f"s2r_{slug(key[0])}_{slug(key[1])}_{key[2]}_outcome", "sim-to-real",
            f"{key[0]}, {key[1]} replanning, {key[2]}: the real car (paper) vs the MJX car",
            _outcome(p_[3], p_[3] is None), ours, (p_[3] is None) == mjx_crash, unit="")

    # ---- compute
    mods = res["compute_times"]["modules"]
    for name, v in mods.items():
        pm = paper.COMPUTE_MS.get(name)
        add(f"compute_{slug(name)}", "compute",
            f"{name} fits the 150 Hz budget (6.7 ms)",
            "-" if pm is None else f"{pm:.2f} ms (Jetson)", f"{v['mean_ms']:.3f} ms",
            v["mean_ms"] < 1000 / 150, unit="")
    pairs = compute_order_pairs({k: v["mean_ms"] for k, v in mods.items()})
    if pairs:
        same = [p for p in pairs if p[2]]
        add("compute_ordering", "compute",
            "the modules' mean times in the paper's order (each pair the paper's times "
            f"separate by more than {100 * ORDER_TIE:.0f} %)",
            " < ".join(sorted(paper.COMPUTE_MS, key=paper.COMPUTE_MS.get)),
            f"{len(same)} of {len(pairs)} pairs as the paper's"
            + ("" if len(same) == len(pairs) else "; reversed: " + ", ".join(
                f"{a} < {b}" for a, b, ok in pairs if not ok)),
            len(same) == len(pairs), unit="")

    ids = [f["id"] for f in out]
    assert len(ids) == len(set(ids)), "findings: duplicate ids"
    if res.get("settings", {}).get("quick"):
        ref = load_reference() if reference is None else reference
        for f in out:
            full = ref.get(f["id"])
            f["quick"] = ("no full reference" if full is None else
                          "agrees with the full run" if full == f["holds"] else
                          "not resolved at quick size")
    return out


ORDER_TIE = 0.10    # module times within 10 % of each other in the paper are not ordered


def compute_order_pairs(ours: dict) -> list:
    """``[(faster, slower, same_order_in_ours)]`` for each pair of modules whose paper means
    differ by more than :data:`ORDER_TIE` (PP and CL, 0.5 ms each, are no pair), named as the
    paper orders them."""
    P = paper.COMPUTE_MS
    names = [k for k in P if k in ours]
    out = []
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            lo, hi = (a, b) if P[a] < P[b] else (b, a)
            if P[hi] <= (1 + ORDER_TIE) * P[lo]:
                continue
            out.append((lo, hi, bool(ours[lo] < ours[hi])))
    return out


def _envelope_findings(res: dict, t4: dict, add) -> None:
    """The envelope search read as the paper states it (Sec. V-A): FBGA lets the envelope grow
    (the extended, found with it, lies above the nominal, found without it), and at the
    extended envelope the stacks without FBGA break a feasibility indicator
    (:data:`rrjax.experiments.reproduce.runs.INDICATORS`; the paper's: they crash)."""
    from rrjax.experiments.reproduce.runs import indicators_broken

    env = res.get("envelopes")
    if not env:
        return
    nom, ext = env["nominal_scale"], env["extended_scale"]
    add("env_fbga_grows_the_envelope", "envelopes",
        "FBGA lets the envelope grow: the extended (searched with FBGA) above the nominal "
        "(searched without it)", "extended above nominal",
        f"scale {ext:.4g} vs {nom:.4g}", ext > nom, unit="")
    _deviation_findings(t4, add)       # (listed here, between the two envelope findings)
    broken = {c: indicators_broken(t4[(c, "no", "extended")]) for c in CONTROLLERS}
    kept = {c: indicators_broken(t4[(c, "FBGA", "extended")]) for c in CONTROLLERS}
    add("env_without_fbga_breaks_an_indicator", "envelopes",
        "at the extended envelope the stacks without FBGA break a feasibility indicator, "
        "those with it none (PP and CL + MS-NN)", "without: crash; with: lap",
        " / ".join(f"{c}: without " + (", ".join(broken[c]) or "none") + "; with "
                   + (", ".join(kept[c]) or "none") for c in CONTROLLERS),
        all(broken[c] for c in CONTROLLERS) and not any(kept[c] for c in CONTROLLERS),
        unit="")


def _deviation_findings(t4: dict, add) -> None:
    """Table IV's path deviations, where the rows carry them (ours do; the paper's table has
    none): FBGA's lower max deviation at the extended envelope, and the paper's remark that
    the fastest stack deviates more than PP + MS-NN on the nominal."""
    dev = {c: (t4[(c, "no", "extended")], t4[(c, "FBGA", "extended")]) for c in CONTROLLERS}
    if all("max_dev_cm" in a and "max_dev_cm" in b for a, b in dev.values()):
        add("t4_max_dev_extended_fbga_vs_no", "IV",
            "at the extended envelope FBGA lowers the max deviation from the raceline (PP and "
            "CL + MS-NN; the paper's stacks without FBGA left the track)", "without: crash",
            " / ".join(f"{c}: {b['max_dev_cm']:.1f} vs {a['max_dev_cm']:.1f} cm"
                       + (" (crashed)" if a["crashed"] else "") for c, (a, b) in dev.items()),
            all(b["max_dev_cm"] < a["max_dev_cm"] or a["crashed"] for a, b in dev.values()),
            unit="")
    best, base = t4[("PP + MS-NN", "FBGA", "extended")], t4[("PP + MS-NN", "no", "nominal")]
    if "mean_dev_cm" in best and "mean_dev_cm" in base:
        add("t4_fbga_extended_deviates_more", "IV",
            "PP + MS-NN + FBGA (extended) deviates more from the raceline than PP + MS-NN "
            "(nominal): replanning changes the driven path (the paper's Track B trajectory "
            "figure)",
            "larger deviations",
            f"mean {best['mean_dev_cm']:.2f} vs {base['mean_dev_cm']:.2f} cm",
            best["mean_dev_cm"] > base["mean_dev_cm"], unit="")


def findings_on(res: dict, tables=("III", "IV"), **replaced) -> dict:
    """``{id: finding}`` of ``tables`` read on ``res`` with some of its tables replaced (a
    variant's ``table3`` / ``table4``), as a full run's: the findings of a sensitivity
    variant, a speed path of the execution experiment, the other MS-NN target."""
    r = {**res, **replaced, "settings": {**res.get("settings", {}), "quick": False}}
    return {f["id"]: f for f in findings(r) if f["table"] in tables}


def load_reference() -> dict:
    """``{id: holds}`` of the last full run (:data:`REFERENCE`; empty when absent)."""
    if not REFERENCE.exists():
        return {}
    return json.loads(REFERENCE.read_text())["holds"]


def write_reference(results_json, path: Path = REFERENCE) -> dict:
    """Store the ``holds`` of a *full* run's findings as the quick runs' reference."""
    res = json.loads(Path(results_json).read_text())
    if res.get("settings", {}).get("quick"):
        raise ValueError(f"{results_json}: a quick run; the reference must be a full one")
    doc = {"source": "rrjax reproduce (full), results.json",
           "preset": res.get("settings", {}).get("preset"),
           "holds": {f["id"]: f["holds"] for f in res["findings"]},
           "envelopes": {k: res["envelopes"][f"{k}_scale"] for k in ("nominal", "extended")}}
    path.write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n")
    return doc


if __name__ == "__main__":       # python -m rrjax.experiments.reproduce.findings RESULTS.json
    import sys

    d = write_reference(sys.argv[1])
    print(f"wrote {REFERENCE}: {sum(d['holds'].values())} of {len(d['holds'])} findings hold")
