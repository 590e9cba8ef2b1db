"""`rrjax reproduce --quick`: the whole pipeline end to end, the results file's contract, and
resuming a finished run without recomputing."""

import json
import time

import numpy as np

from rrjax import cli


def _numbers(obj):
    if isinstance(obj, dict):
        for v in obj.values():
            yield from _numbers(v)
    elif isinstance(obj, list):
        for v in obj:
            yield from _numbers(v)
    elif isinstance(obj, (int, float)) and not isinstance(obj, bool):
        yield obj


def test_reproduce_quick_writes_report_and_results(tmp_path, capsys):
    out = tmp_path / "rep"
    assert cli.main(["reproduce", "--quick", "--out", str(out), "--quiet"]) == 0
    res = json.loads((out / "results.json").read_text())
    for key in ("table1", "aic_grid", "table3", "table4", "compute_times", "execution"):
        assert key in res and list(_numbers(res[key])), key
        assert all(np.isfinite(x) for x in _numbers(res[key])), key
    t2 = res["table1"]
    for kind in ("extended", "baseline"):
        for part in ("train", "val"):
            assert 0 < t2[kind][part]["rmse"] < 0.1 and t2[kind][part]["fvu"] >= 0
    assert len(res["aic_grid"]) == 6 and {r["rank"] for r in res["aic_grid"]} == set(range(1, 7))
    assert set(res["table3"]) == {"CL", "PP", "CL + MS-NN", "PP + MS-NN"}
    assert not res["table3"]["PP"]["crashed"]                      # the cautious baseline
    assert len(res["table4"]) == 8
    s2r = res["sim_to_real"]["rows"]                                # the MJX car (mjx extra)
    assert len(s2r) == 8 and all(0.0 <= r["crash_rate"] <= 1.0 for r in s2r)
    assert any(r["lap_time_s"] is not None for r in s2r)
    assert {"PP", "CL", "FBGA (PP)", "FBGA (CL)", "MS-NN"} <= set(res["compute_times"]["modules"])
    env = res["envelopes"]
    assert env["nominal"]["ay_max"] > 3.0                          # above the cautious one
    report = (out / "report.md").read_text()
    for title in ("Table I:", "Table II: AIC grid", "Table III", "Table IV", "Sim-to-real",
                  "Compute times", "Findings", "The central claim"):
        assert title in report
    # the figures render in a Markdown viewer: embedded, and each file is there
    import re

    embedded = re.findall(r"!\[[^\]]*\]\((figures/[^)]+\.png)\)", report)
    assert len(embedded) >= 10 and all((out / p).exists() for p in embedded), embedded
    # the stricter rule beside the sign rule, the circular findings marked
    found_ = res["findings"]
    assert all({"holds_strict", "circular"} <= set(f) for f in found_)
    assert sum(f["holds_strict"] for f in found_) <= sum(f["holds"] for f in found_)
    assert next(f for f in found_ if f["id"] == "fir_peak")["circular"]
    # the controlled experiment: the preset's speed path and the identified one, both
    # speed commands, the same Table IV stacks on each
    exe = res["execution"]
    labels = [v["label"] for v in exe["variants"]]
    assert sum(v["preset"] for v in exe["variants"]) == 2 and len(labels) == 6
    assert {v["raceline_speed"] for v in exe["variants"]} == {"preview", "position"}
    assert all(len(v["table4"]) == 8 for v in exe["variants"])
    assert exe["preset_rms_v_err"] is not None and len(exe["findings_on"]) == len(labels)
    assert (out / "figures" / "execution_error.png").exists()
    # the findings: every comparison, each with the paper's and our value, the report's table
    # generated from the list (one row per entry), each marked against the full run
    found = res["findings"]
    assert len(found) >= 90 and all({"id", "paper", "rrjax", "holds", "quick"} <= set(f)
                                    for f in found)
    table = report.split("## Findings")[1]
    assert sum(table.count(f"| `{f['id']}` |") for f in found) == len(found)
    assert {"t4_cl_msnn_fbga_extended_outcome", "t3_rms_steer_rate_5hz_pp_msnn_vs_pp",
            "aic_best"} <= {f["id"] for f in found}
    assert res["envelopes"]["data_rounds"] and "data_within_nominal" in res["envelopes"]
    # each search row names the feasibility indicators it broke
    rows = res["envelopes"]["search"]["nominal"] + res["envelopes"]["search"]["extended"]
    assert all(isinstance(r["broken"], list) and (r["healthy"] == (not r["broken"]))
               for r in rows)
    # the sensitivity study: the preset car, each imperfection at 0 and 2x, the speed loop's
    # gain at 0.5x, 2x and 4x, and each of the stack's open details at its other values
    sens = res["sensitivity"]["variants"]
    assert len(sens) == 18 and sens[0]["factor"] == "preset"      # the full run's variants
    assert [v["steer_delay_ticks"] for v in sens if v["factor"] == "steering dead time"] == [0, 16]
    assert [(v["factor"], v["level"], v["details"]) for v in sens if v["details"]] == [
        ("fbga_curvature", "raceline", {"fbga_curvature": "raceline"}),
        ("fbga_curvature", "tracker", {"fbga_curvature": "tracker"}),
        ("msnn_curvature", "tracker", {"msnn_curvature": "tracker"}),
        ("fbga_start", "plan", {"fbga_start": "plan"})]
    sens_text = report.split("## Sensitivity")[1]
    assert "msnn_curvature=tracker" in sens_text and "fbga_start=plan" in sens_text
    if res["sensitivity_table"]["fails_on_every_variant"]:     # each shown where it comes nearest
        assert "| finding | paper | preset | nearest the paper | variant |" in sens_text
    assert [v["level"] for v in sens if v["factor"] == "speed-loop gain"] == [0.5, 2.0, 4.0]
    assert all(len(v["table3"]) == 4 and len(v["table4"]) == 8 for v in sens)
    assert "## Sensitivity" in report and (out / "figures" / "sensitivity.png").exists()
    # beyond the paper: every registered tracker (quick: Track B and ForzaETH's hangar, the
    # nominal envelope, two plants), outside the findings
    trk = res["trackers"]
    assert {r["controller"] for r in trk["rows"]} >= {"pp", "cl", "stanley", "map", "mpc"}
    assert set(trk["tracks"]) == {"B", "hangar"} and len(trk["rows"]) == 2 * len(trk["stacks"])
    assert all(0.0 <= r["crash_rate"] <= 1.0 and r["plants"] == 2 for r in trk["rows"])
    assert not any(r["crash_rate"] for r in trk["rows"] if r["track"] == "B"
                   and r["steering"] == "kinematic")
    assert set(trk["rrdeploy_p99_ms"]) == {"pp", "cl", "stanley", "map", "mpc"}
    assert "## Beyond the paper: every tracker" in report
    for fig in ("fir_taps", "msnn_steering", "table3_boxplots", "table3_steering", "table4_gg",
                "compute_times", "envelope_search", "trackers"):
        assert (out / "figures" / f"{fig}.png").exists(), fig
    # a rerun finds every stage done and only rewrites the report
    t = time.perf_counter()
    assert cli.main(["reproduce", "--quick", "--out", str(out), "--quiet"]) == 0
    assert time.perf_counter() - t < 30
    assert json.loads((out / "results.json").read_text())["table4"] == res["table4"]
