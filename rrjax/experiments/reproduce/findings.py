"""The findings of ``rrjax reproduce``: every comparison the paper's Tables II-IV make, read
from our numbers beside the paper's, and whether each holds.

One entry per comparison, ``{"id", "table", "finding", "paper", "rrjax", "holds", "unit"}``:

* Table II: extended vs baseline MS-NN, RMSE and FVU, training and validation; the AIC's
  choice (n = 1, w = 9); the FIR taps' peak (0.20 s).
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
* Compute: each module within the 150 Hz budget.

``paper`` and ``rrjax`` are a relative change [%] for pairs (``unit`` ``"%"``), else a label.
A pair holds when both changes exceed :data:`TIE_PCT` with the same sign, or both are
below it (no difference). In a quick run each finding whose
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


def _agrees(ours, theirs) -> bool:
    """Our change agrees with the paper's: both below :data:`TIE_PCT` (no difference), or
    both above it with the same sign."""
    if ours is None or theirs is None:
        return False
    if abs(theirs) < TIE_PCT:
        return abs(ours) < TIE_PCT
    return abs(ours) >= TIE_PCT and (ours < 0) == (theirs < 0)


def _outcome(lap_time, crashed) -> str:
    return "crash" if crashed or lap_time is None else f"lap {lap_time:.3f} s"


def findings(res: dict, reference: dict | None = None) -> list[dict]:
    """The findings list of ``results.json`` (see the module docstring)."""
    out: list[dict] = []

    def add(id_, table, text, paper_val, ours, holds, unit="%"):
        out.append({"id": id_, "table": table, "finding": text, "paper": paper_val,
                    "rrjax": ours, "holds": bool(holds), "unit": unit})

    def pair(id_, table, text, ours_a, ours_b, pap_a, pap_b):
        o, p = pct(ours_a, ours_b), pct(pap_a, pap_b)
        if p is None:
            return
        add(id_, table, text, round(p, 2), None if o is None else round(o, 2), _agrees(o, p))

    # ---- Table II, the AIC grid, the FIR taps
    t2 = res["table2"]
    for part in ("train", "val"):
        for m, name in (("rmse", "RMSE"), ("fvu", "FVU")):
            pair(f"t2_{part}_{m}", "II", f"extended MS-NN vs baseline, {name} ({part})",
                 t2["extended"][part][m], t2["baseline"][part][m],
                 paper.TABLE2["extended"][part][m], paper.TABLE2["baseline"][part][m])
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
    for name, v in res["compute_times"]["modules"].items():
        pm = paper.COMPUTE_MS.get(name)
        add(f"compute_{slug(name)}", "compute",
            f"{name} fits the 150 Hz budget (6.7 ms)",
            "-" if pm is None else f"{pm:.1f} ms (Jetson)", f"{v['mean_ms']:.3f} ms",
            v["mean_ms"] < 1000 / 150, unit="")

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
           "holds": {f["id"]: f["holds"] for f in res["findings"]}}
    path.write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n")
    return doc


if __name__ == "__main__":       # python -m rrjax.experiments.reproduce.findings RESULTS.json
    import sys

    d = write_reference(sys.argv[1])
    print(f"wrote {REFERENCE}: {sum(d['holds'].values())} of {len(d['holds'])} findings hold")
