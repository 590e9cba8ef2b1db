"""Feasible means it laps: on ForzaETH's JFR_racingv5 waypoints the OCP's line is feasible but
PP and CL + FBGA crash in the bottom hairpin (t = 7.05 / 7.34 s); the drive check finds the
crash, narrows the track there and the car laps the re-solved line; a crash makes
``rrjax simulate`` exit 3; a line that laps is kept as it was. And race_stack's SLAM maps,
loaded as they come, are lapped twice by PP + FBGA on the OCP's own line."""

import json
from pathlib import Path

import pytest

DATA = Path(__file__).resolve().parents[1] / "data" / "forzaeth"
V5 = str(DATA / "JFR_racingv5" / "global_waypoints.json")


def test_the_hairpin_crash_is_found_and_fixed(tmp_path):
    from rrjax import cli

    args = ["simulate", "--track", V5, "--ggv", "cautious", "--velocity", "fbga", "--laps", "2",
            "--quiet"]
    assert cli.main(args + ["--no-drive-check", "--out", str(tmp_path / "ocp")]) == 3
    doc = json.loads((tmp_path / "ocp" / "metrics.json").read_text())
    assert doc["crashed"] and doc["crash_reason"] == "off_track" and doc["drive_check"] is None
    assert cli.main(args + ["--out", str(tmp_path / "checked")]) == 0
    doc = json.loads((tmp_path / "checked" / "metrics.json").read_text())
    chk = doc["drive_check"]
    assert not doc["crashed"] and chk["laps"] and chk["resolved"]
    assert chk["tries"][0]["crashed"] and not chk["tries"][-1]["crashed"]
    assert 1.0 < chk["tries"][0]["crash_s_m"] < 2.5        # the bottom hairpin
    assert chk["tries"][-1]["min_margin_m"] > 0
    # the narrowed line is barely slower
    assert chk["tries"][-1]["lap_time_s"] < 1.01 * chk["tries"][0]["lap_time_s"]


def test_a_line_that_laps_is_kept_as_solved():
    from rrjax.dynamics import preset
    from rrjax.scenario import reference, resolve_envelope
    from rrjax.scenario.drivable import drivable_reference

    env = resolve_envelope("cautious")
    ref0 = reference("A", env, vehicle=preset("paper")[0])
    ref, report, _ = drivable_reference("A", env)
    assert ref is ref0 and report["laps"] and not report["resolved"]
    assert len(report["tries"]) == 1 and report["tries"][0]["min_margin_m"] > 0


@pytest.mark.parametrize("name", ["JFR_racingv5", "f"])
def test_race_stack_maps_lap_twice_with_fbga(name):
    from rrjax.experiments.simulate import run_scenario
    from rrjax.scenario import Stack, build, resolve_track

    w = json.loads((DATA / name / "global_waypoints.json").read_text())
    p = w["centerline_waypoints"]["wpnts"][0]
    track = resolve_track(str(DATA / name / f"{name}.yaml"), start=(p["x_m"], p["y_m"]))
    res = run_scenario(build(track, Stack("pp", "kinematic", "fbga"), "nominal", laps=2))
    assert not res.crashed, (name, res.crash_time_s)
    assert all(lap["lap_time_s"] is not None for lap in res.laps)
