"""The findings list of `rrjax reproduce`: complete (every comparison of the paper's Tables
II-IV, the sim-to-real runs, the compute budget), true to the paper (the paper's own numbers
make every finding hold), sensitive (one changed number flips exactly its findings), and the
quick run's marking against the full run's reference."""

import copy
import itertools

import pytest

from rrjax.experiments import paper
from rrjax.experiments.reproduce.findings import (CONTROLLERS, ENVELOPES, REPLANNING,
                                                  T3_METRICS, T3_PAIRS, T4_METRICS, findings,
                                                  slug)


def _paper_as_results() -> dict:
    """A results.json whose numbers are the paper's."""
    t1 = {k: {p: dict(v) for p, v in parts.items()} for k, parts in paper.TABLE1.items()}
    grid = [{"n": n, "w": w, "val_aic": a} for (n, w), a in paper.AIC_GRID.items()]
    for rank, r in enumerate(sorted(grid, key=lambda r: r["val_aic"]), start=1):
        r["rank"] = rank
    t3 = {k: {**v, "rms_steer_rate_5hz": v["rms_steer_rate"], "crashed": False}
          for k, v in paper.TABLE3.items()}
    t4 = [{"controller": c, "replanning": rp, "ggv": g, "max_v": v[0], "max_ax": v[1],
           "max_ay": v[2], "lap_time_s": v[3], "crashed": v[3] is None}
          for (c, rp, g), v in paper.TABLE4.items()]
    s2r = [{"controller": c, "replanning": rp, "ggv": g, "lap_time_s": v[3],
            "crash_rate": 1.0 if v[3] is None else 0.0}
           for (c, rp, g), v in paper.TABLE4.items()]
    compute = {k: {"mean_ms": v} for k, v in paper.COMPUTE_MS.items()}
    return {"table1": t1, "aic_grid": grid, "fir_peak_index": 4, "fir_peak_s": 0.2,
            "table3": t3, "table4": t4, "sim_to_real": {"rows": s2r},
            "compute_times": {"modules": compute}, "settings": {"quick": False},
            "envelopes": {"nominal_scale": 1.6, "extended_scale": 2.0}}


def test_the_papers_own_numbers_make_every_finding_hold_and_the_list_is_complete():
    found = findings(_paper_as_results())
    assert all(f["holds"] for f in found), [f["id"] for f in found if not f["holds"]]
    ids = {f["id"] for f in found}
    assert len(ids) == len(found)
    for f in found:
        assert set(f) >= {"id", "paper", "rrjax", "holds"}
    # Table I: both metrics, both data sets; Table II: the AIC choice; the FIR peak
    assert {f"t1_{p}_{m}" for p in ("train", "val") for m in ("rmse", "fvu")} <= ids
    assert {"aic_best", "fir_peak"} <= ids
    # Table III: every pair the paper discusses, every metric (the 5 Hz rate included)
    assert {f"t3_{m}_{slug(a)}_vs_{slug(b)}" for a, b in T3_PAIRS for m in T3_METRICS} <= ids
    # Table IV: each row's outcome (CL + MS-NN + FBGA extended included), and FBGA vs none,
    # extended vs nominal, PP vs CL in top speed, ax, ay (lap time where both lapped)
    assert {f"t4_{slug(c)}_{slug(r)}_{g}_outcome"
            for c, r, g in itertools.product(CONTROLLERS, REPLANNING, ENVELOPES)} <= ids
    assert "t4_cl_msnn_fbga_extended_outcome" in ids
    for m in T4_METRICS:
        expect = {f"t4_{m}_{slug(c)}_{g}_fbga_vs_no" for c in CONTROLLERS for g in ENVELOPES}
        expect |= {f"t4_{m}_{slug(c)}_{slug(r)}_extended_vs_nominal"
                   for c in CONTROLLERS for r in REPLANNING}
        expect |= {f"t4_{m}_{slug(r)}_{g}_pp_vs_cl" for r in REPLANNING for g in ENVELOPES}
        if m == "lap_time_s":     # the paper's car crashed on the extended without FBGA
            expect = {i for i in expect if "no_extended" not in i
                      and not ("extended_fbga_vs_no" in i)}
        assert expect <= ids, sorted(expect - ids)
    assert {"t4_fastest", "t4_best_vs_pp_nominal", "t4_extended_without_fbga_crashes"} <= ids
    assert sum(i.startswith("s2r_") for i in ids) == 8
    assert {"compute_pp", "compute_cl", "compute_msnn", "compute_fbga_pp",
            "compute_fbga_cl", "compute_ordering"} <= ids
    assert {"env_fbga_grows_the_envelope", "env_without_fbga_breaks_an_indicator"} <= ids
    # the paper's numbers hold strictly too; only the named findings are circular
    assert all(f["holds_strict"] for f in found)
    assert {f["id"] for f in found if f["circular"]} == {
        "fir_peak", "env_without_fbga_breaks_an_indicator"}


def test_the_strict_rule_asks_for_the_magnitude_too():
    """A pair holds strictly when the signs agree and our change is within 3x of the
    paper's: PP + MS-NN's steering rate 36.4 % below PP's in the paper; ours 5 % below
    (sign rule: holds; strict: no), 20 % below (both), 0.5 % (neither)."""
    res = _paper_as_results()
    pp = res["table3"]["PP"]["rms_steer_rate"]
    fid = "t3_rms_steer_rate_pp_msnn_vs_pp"
    for ratio, sign, strict in ((0.95, True, False), (0.80, True, True), (0.995, False, False),
                                (1.10, False, False)):
        r = copy.deepcopy(res)
        r["table3"]["PP + MS-NN"]["rms_steer_rate"] = pp * ratio
        f = next(f for f in findings(r) if f["id"] == fid)
        assert (f["holds"], f["holds_strict"]) == (sign, strict), ratio
    # a paper tie (below 1 %) holds strictly when ours ties too
    from rrjax.experiments.reproduce.findings import _agrees_strict
    assert _agrees_strict(0.4, -0.7) and not _agrees_strict(2.0, 0.5)
    assert _agrees_strict(-18.0, -6.3) and not _agrees_strict(-19.0, -6.3)


def test_the_envelope_findings_read_the_search_and_the_indicators():
    from rrjax.experiments.reproduce.runs import INDICATORS, indicators_broken

    res = _paper_as_results()
    got = {f["id"]: f for f in findings(res)}
    assert got["env_without_fbga_breaks_an_indicator"]["holds"]
    assert "track bounds violation" in got["env_without_fbga_breaks_an_indicator"]["rrjax"]
    # the extended no higher than the nominal: FBGA grew nothing
    r = copy.deepcopy(res)
    r["envelopes"]["extended_scale"] = 1.6
    assert not {f["id"]: f for f in findings(r)}["env_fbga_grows_the_envelope"]["holds"]
    # without FBGA lapping the extended within every indicator: the claim fails; a path
    # error past the threshold is an indicator broken without a crash
    r = copy.deepcopy(res)
    for row in r["table4"]:
        if row["ggv"] == "extended" and row["replanning"] == "no":
            row.update(crashed=False, lap_time_s=6.5, max_dev_cm=12.0, rms_v_err=0.1)
    assert not {f["id"]: f for f in findings(r)}["env_without_fbga_breaks_an_indicator"]["holds"]
    for row in r["table4"]:
        if row["ggv"] == "extended" and row["replanning"] == "no":
            row["max_dev_cm"] = INDICATORS["path error"][0] + 18.4
    f = {f["id"]: f for f in findings(r)}["env_without_fbga_breaks_an_indicator"]
    assert f["holds"] and "without path error" in f["rrjax"]
    # each indicator from a rollout's metrics
    import numpy as np
    m = {"crashed_any": np.array(False), "completed": np.ones(3, bool),
         "max_dev_cm": np.array([5.0, 6.0, 7.0]), "rms_v_err": np.array([0.1, 0.1, 0.1])}
    assert indicators_broken(m) == []
    assert indicators_broken({**m, "rms_v_err": np.array([0.1, 0.6, 0.1])}) == ["velocity error"]
    assert indicators_broken({**m, "completed": np.array([True, False, False])}) == [
        "loss of control"]
    assert indicators_broken({**m, "crashed_any": np.array(True),
                              "completed": np.array([True, False, False])}) == [
        "track bounds violation"]
    assert indicators_broken({**m, "crashed_any": np.array(True), "crash_reason": np.array(2),
                              "completed": np.array([True, False, False])}) == [
        "loss of control"]


def test_the_compute_finding_checks_the_papers_order_of_modules():
    res = _paper_as_results()
    r = copy.deepcopy(res)
    r["compute_times"]["modules"]["MS-NN"]["mean_ms"] = 0.01       # faster than PP now
    f = {f["id"]: f for f in findings(r)}["compute_ordering"]
    assert not f["holds"] and "PP < MS-NN" in f["rrjax"]
    # each module still fits the budget
    assert {f["id"]: f for f in findings(r)}["compute_msnn"]["holds"]


def test_one_changed_number_flips_its_findings_only():
    res = _paper_as_results()
    base = {f["id"]: f["holds"] for f in findings(res)}
    bad = copy.deepcopy(res)
    bad["table3"]["PP + MS-NN"]["rms_steer_rate_5hz"] = 0.2        # above PP's 0.1323
    got = {f["id"]: f["holds"] for f in findings(bad)}
    flipped = {k for k in base if base[k] != got[k]}
    assert flipped == {"t3_rms_steer_rate_5hz_pp_msnn_vs_pp",
                       "t3_rms_steer_rate_5hz_pp_msnn_vs_cl_msnn"}
    bad = copy.deepcopy(res)
    row = next(r for r in bad["table4"] if (r["controller"], r["replanning"], r["ggv"]) ==
               ("CL + MS-NN", "FBGA", "extended"))
    row.update(crashed=True, lap_time_s=None)
    got = {f["id"]: f["holds"] for f in findings(bad)}
    flipped = {k for k in base if base[k] != got[k]}
    assert "t4_cl_msnn_fbga_extended_outcome" in flipped
    assert "t4_lap_time_s_cl_msnn_fbga_extended_vs_nominal" in flipped
    # (the envelope finding reads the extended rows with FBGA too)
    assert all("cl_msnn" in k or "pp_vs_cl" in k or k == "env_without_fbga_breaks_an_indicator"
               for k in flipped), flipped
    # a paper tie (below 1 %) holds only when ours ties too
    bad = copy.deepcopy(res)
    for r in bad["table4"]:
        if r["replanning"] == "no" and r["ggv"] == "nominal" and r["controller"] == "PP + MS-NN":
            r["max_v"] = 1.05 * 4.001                                # +5 %: no longer a tie
    got = {f["id"]: f["holds"] for f in findings(bad)}
    assert base["t4_max_v_no_nominal_pp_vs_cl"] and not got["t4_max_v_no_nominal_pp_vs_cl"]


@pytest.mark.parametrize("full_holds,mark", [(True, "agrees with the full run"),
                                             (False, "not resolved at quick size")])
def test_quick_runs_are_marked_against_the_full_reference(full_holds, mark):
    res = _paper_as_results()
    res["settings"]["quick"] = True
    found = findings(res, reference={"aic_best": full_holds})
    f = next(f for f in found if f["id"] == "aic_best")
    assert f["holds"] and f["quick"] == mark
    assert next(f for f in found if f["id"] == "fir_peak")["quick"] == "no full reference"


def test_the_sensitivity_table_lists_what_each_variant_changes():
    from rrjax.experiments.reproduce import sensitivity

    res = _paper_as_results()
    worse = copy.deepcopy(res["table3"])
    worse["PP + MS-NN"]["mean_dev_cm"] = 6.0                       # above PP's 5.13
    res["sensitivity"] = {"variants": [
        {"factor": "preset", "level": 1.0, "table3": res["table3"], "table4": res["table4"]},
        {"factor": "sensor noise", "level": 2.0, "table3": worse, "table4": res["table4"]}]}
    tab = sensitivity.table(res)
    assert tab["columns"] == [("preset", 1.0), ("sensor noise", 2.0)]
    assert {r["id"]: r["holds"] for r in tab["rows"]} == {
        "t3_mean_dev_cm_pp_msnn_vs_pp": [True, False],
        "t3_mean_dev_cm_pp_msnn_vs_cl_msnn": [True, False]}
    assert tab["fails_on_every_variant"] == []
    assert tab["unchanged"] + len(tab["rows"]) == sum(
        f["table"] in ("III", "IV") for f in findings(res))


def test_a_finding_no_variant_makes_hold_is_shown_where_it_comes_nearest_the_paper():
    from rrjax.experiments.reproduce import sensitivity
    from rrjax.experiments.reproduce.report import _write_sensitivity

    res = _paper_as_results()
    pp = res["table3"]["PP"]["rms_steer_rate"]
    variants = [("preset", 1.0, 1.20), ("sensor noise", 0.0, 1.05), ("sensor noise", 2.0, 1.40)]
    res["sensitivity"] = {"variants": []}
    for factor, level, ratio in variants:     # PP + MS-NN above PP on all three (paper -36 %)
        t3 = copy.deepcopy(res["table3"])
        t3["PP + MS-NN"]["rms_steer_rate"] = t3["PP + MS-NN"]["rms_steer_rate_5hz"] = pp * ratio
        res["sensitivity"]["variants"].append(
            {"factor": factor, "level": level, "table3": t3, "table4": res["table4"]})
    tab = sensitivity.table(res)
    fid = "t3_rms_steer_rate_pp_msnn_vs_pp"
    assert fid in tab["fails_on_every_variant"]
    row = next(r for r in tab["fails_on_every_variant_rows"] if r["id"] == fid)
    assert row["rrjax"] == pytest.approx([20.0, 5.0, 40.0], abs=0.01)
    assert row["nearest"] == 1                       # +5 % is the nearest to -36.4 %
    lines = []
    _write_sensitivity(lines.append, {"sensitivity_table": tab, "sensitivity": {}})
    text = "\n".join(lines)
    assert f"| `{fid}` | -36.4 % | +20.0 % | +5.0 % | sensor noise x0 |" in text
    # a variant within the report's rounding of the preset does not count as nearer
    assert sensitivity.nearest_to_paper(-1.7, [0.6, 0.58, 2.0]) == 0
    # an outcome finding has no nearest value
    assert sensitivity.nearest_to_paper("crash", ["lap 5.0 s", "crash"]) is None


def test_each_imperfection_is_varied_alone_at_zero_and_twice_the_preset():
    from types import SimpleNamespace

    from rrjax.dynamics import preset
    from rrjax.experiments.reproduce import sensitivity

    vp, vc = preset("paper")
    full = SimpleNamespace(sensitivity_factors=None, details=())
    vs = sensitivity._variants(SimpleNamespace(vp=vp, vc=vc, settings=full))
    n_levels = sum(len(sensitivity.levels_of(f)) - 1 for f in sensitivity.FACTORS)
    n_details = sum(len(v) for v in sensitivity.DETAILS.values())
    assert vs[0][:2] == ("preset", 1.0) and len(vs) == 1 + n_levels + n_details
    assert {lv for f, lv, *_ in vs if f == "speed-loop gain"} == {0.5, 2.0, 4.0}
    # the stack details: the preset car, the dead time of the preset, one field set each
    got = [(f, lv, d) for f, lv, veh, ticks, d in vs
           if f in sensitivity.DETAILS and veh is None and ticks == vc.steer_delay_ticks]
    assert got == [(f, v, ((f, v),)) for f, vals in sensitivity.DETAILS.items() for v in vals]
    assert ("fbga_curvature", "raceline", (("fbga_curvature", "raceline"),)) in got
    assert set(sensitivity.DETAIL_MEANING) == {(f, v) for f, v, _ in got}   # the report's text
    assert sensitivity.column_label("fbga_curvature", "raceline") == "fbga_curvature=raceline"
    assert sensitivity.column_label("sensor noise", 2.0) == "sensor noise x2"
    # a value the run's own --detail sets is no variant
    own = SimpleNamespace(sensitivity_factors=None, details=(("fbga_curvature", "tracker"),))
    vs_own = sensitivity._variants(SimpleNamespace(vp=vp, vc=vc, settings=own))
    assert len(vs_own) == len(vs) - 1
    assert ("fbga_curvature", "tracker") not in [v[:2] for v in vs_own]
    for factor, level, vehicle, ticks, details in vs[1:]:
        if factor in sensitivity.DETAILS:
            continue
        assert details == ()
        if factor == "steering dead time":
            assert vehicle is None and ticks == int(level * vc.steer_delay_ticks)
            continue
        assert ticks == vc.steer_delay_ticks
        for f in ("pos_noise", "gyro_noise", "steer_tau", "accel_tau", "compute_msnn",
                  "compute_fbga_cl", "speed_kp", "speed_ki"):
            changed = f in sensitivity.FACTORS[factor]
            want = float(getattr(vp, f)) * (level if changed else 1.0)
            assert float(getattr(vehicle, f)) == pytest.approx(want), (factor, f)


def test_maxima_are_over_the_laps_after_the_spawn_lap():
    """Every run starts at the raceline's speed on its straightest point, so the first lap's
    top speed is that spawn speed for every stack (it made all Table III / IV top speeds
    equal): the maxima are taken over the later laps, the first only when no later one was
    finished, so a crash early in lap 2 does not report the maxima of its last few ticks."""
    import numpy as np

    from rrjax.experiments.reproduce.runs import _flying_max

    yes = np.ones(3, bool)
    assert _flying_max(np.array([4.4392, 4.3297, 4.3372]), yes) == 4.3372
    assert _flying_max(np.array([[4.44, 4.20], [4.44, 4.31]]), np.ones((2, 2), bool)) == 4.31
    assert _flying_max(np.array([3.10, 0.0, 0.0]), [False] * 3) == 3.10   # crashed in lap 1
    assert _flying_max(np.array([2.5]), [True]) == 2.5                    # a one-lap run
    # lapped once, crashed early in lap 2 (what read +5298 % in a sensitivity cell): all laps
    assert _flying_max(np.array([6.9, 0.13, 0.0]), [True, False, False]) == 6.9
    # crashed in lap 3: the flying lap 2 and the partial lap 3 count, the spawn lap does not
    assert _flying_max(np.array([6.9, 6.1, 6.4]), [True, True, False]) == 6.4
    # seeds apart: one seed crashed early in lap 2, the other drove flying laps
    assert _flying_max(np.array([[7.0, 0.1], [6.0, 5.0]]),
                       np.array([[True, False], [True, True]])) == 7.0


def test_the_named_reproduce_envelopes_are_the_last_full_runs():
    """``reproduce-nominal`` / ``reproduce-extended`` (simulate, sweep, tune) are the search
    base at the scales the last full run found (full_reference.json), apart from the fixed
    ``nominal`` / ``extended`` ellipses."""
    import json

    from rrjax.experiments.reproduce.findings import REFERENCE
    from rrjax.stack.envelopes import (REPRODUCE_SCALES, envelope_limits, load_envelope,
                                       search_envelope)
    from rrjax.train.tune import TuneSettings, reference_envelope

    ref = json.loads(REFERENCE.read_text())["envelopes"]
    assert REPRODUCE_SCALES == ref
    assert envelope_limits(reference_envelope(TuneSettings())) == \
        envelope_limits(search_envelope(ref["extended"]))
    for k, s in ref.items():
        assert envelope_limits(load_envelope(f"reproduce-{k}")) == envelope_limits(search_envelope(s))
        assert envelope_limits(load_envelope(k)) != envelope_limits(search_envelope(s))


def test_the_deviation_findings_of_the_extended_envelope():
    """Where the Table IV rows carry deviations (ours do; the paper's table has none): FBGA's
    lower max deviation at the extended envelope, and the paper's remark that the fastest
    stack deviates more than PP + MS-NN on the nominal."""
    res = _paper_as_results()
    assert "t4_max_dev_extended_fbga_vs_no" not in {f["id"] for f in findings(res)}
    devs = {("PP + MS-NN", "no", "extended"): (8.0, 38.4), ("PP + MS-NN", "FBGA", "extended"):
            (5.7, 19.8), ("CL + MS-NN", "no", "extended"): (6.2, 14.0),
            ("CL + MS-NN", "FBGA", "extended"): (7.8, 12.0),
            ("PP + MS-NN", "no", "nominal"): (5.9, 18.4), ("PP + MS-NN", "FBGA", "nominal"):
            (5.6, 18.3), ("CL + MS-NN", "no", "nominal"): (9.3, 25.8),
            ("CL + MS-NN", "FBGA", "nominal"): (6.8, 10.5)}
    for r in res["table4"]:
        r["mean_dev_cm"], r["max_dev_cm"] = devs[(r["controller"], r["replanning"], r["ggv"])]
    got = {f["id"]: f for f in findings(res)}
    assert got["t4_max_dev_extended_fbga_vs_no"]["holds"]
    assert not got["t4_fbga_extended_deviates_more"]["holds"]          # 5.7 < 5.9
    res["table4"][7]["max_dev_cm"] = 50.0     # PP + MS-NN + FBGA extended: above no FBGA's
    row = res["table4"][7]
    assert (row["controller"], row["replanning"], row["ggv"]) == ("PP + MS-NN", "FBGA",
                                                                  "extended")
    # the paper's own no-FBGA extended rows crashed: a crash counts as the larger deviation
    assert {f["id"]: f for f in findings(res)}["t4_max_dev_extended_fbga_vs_no"]["holds"]
    row_no = next(r for r in res["table4"] if (r["controller"], r["replanning"], r["ggv"]) ==
                  ("PP + MS-NN", "no", "extended"))
    row_no["crashed"], row_no["lap_time_s"] = False, 5.0
    assert not {f["id"]: f for f in findings(res)}["t4_max_dev_extended_fbga_vs_no"]["holds"]
