"""rrjax identify: a car made by the plant itself is recovered from its own (noisy) logs; the
identified preset works wherever a preset is named; a steering lookup table is fitted; bad
logs are refused by file and line with nothing written."""

import dataclasses
import json

import numpy as np
import pytest

import jax

from rrjax import cli
from rrjax.dynamics import preset
from rrjax.dynamics.synthetic import excitation, simulated_log
from rrjax.msnn import read_log_csv, write_log_csv

LUT = "tests/data/forzaeth/NUC2_pacejka_lookup_table.csv"


def _true_car():
    p0, c0 = preset("paper")
    true = p0.replace(mu=p0.mu * 0.85, steer_tau=p0.steer_tau * 1.3,
                      speed_kp=p0.speed_kp * 0.7, B_f=p0.B_f * 1.2, B_r=p0.B_r * 0.85)
    return true, dataclasses.replace(c0, steer_delay_ticks=10)    # the preset has 8


@pytest.fixture(scope="module")
def identified(tmp_path_factory):
    jax.config.update("jax_enable_x64", True)
    d = tmp_path_factory.mktemp("identify")
    true, cfg = _true_car()
    s, v = excitation(40.0, cfg.dt, seed=1)
    write_log_csv(simulated_log(true, cfg, s, v, seed=2), d / "train.csv")
    s, v = excitation(15.0, cfg.dt, seed=5)
    write_log_csv(simulated_log(true, cfg, s, v, seed=6), d / "val.csv")
    out = d / "out"
    assert cli.main(["identify", "--logs", str(d / "train.csv"), "--val", str(d / "val.csv"),
                     "--preset", "paper", "--out", str(out), "--quiet"]) == 0
    return out, true, cfg


def test_synthetic_car_is_recovered(identified):
    out, true, cfg = identified
    doc = json.loads((out / "identified.json").read_text())
    assert set(doc) == {"params", "std", "val", "preset"} and doc["preset"] == "paper"
    p = doc["params"]
    assert p["mu"] == pytest.approx(float(true.mu), rel=0.05)
    for k in ("steer_tau", "speed_kp", "B_f", "B_r", "accel_tau"):
        assert p[k] == pytest.approx(float(getattr(true, k)), rel=0.15), k
    assert round(p["steer_delay_s"] / cfg.dt) == cfg.steer_delay_ticks      # to the tick
    assert all(doc["std"][k] > 0 and np.isfinite(doc["std"][k]) for k in doc["std"])
    v = doc["val"]
    assert v["pos_rmse_1s_m"] < 0.5 * v["baseline_pos_rmse_1s_m"]
    for f in ("predictions.png", "residuals.png", "handling.png", "preset.json"):
        assert (out / f).exists(), f


def test_identified_preset_is_a_preset_and_laps(identified):
    from rrjax.experiments.simulate import run_scenario
    from rrjax.scenario import build

    out, true, cfg = identified
    vp, vc = preset(str(out / "preset.json"))
    assert vc.steer_delay_ticks == cfg.steer_delay_ticks
    assert float(vp.mu) == pytest.approx(float(true.mu), rel=0.05)
    res = run_scenario(build("A", "pp-kinematic-raceline", "cautious",
                             str(out / "preset.json"), laps=1))
    assert not res.crashed and res.laps[0]["lap_time_s"] is not None


def test_bad_logs_are_refused_by_file_and_line_and_nothing_is_written(tmp_path, capsys):
    true, cfg = _true_car()
    s, v = excitation(6.0, cfg.dt, seed=3)
    log = simulated_log(true, cfg, s, v, seed=4)
    good = tmp_path / "good.csv"
    write_log_csv(log, good)
    lines = good.read_text().splitlines()
    cases = {}
    nan = list(lines)
    nan[40] = ",".join(["nan"] + nan[40].split(",")[1:])
    cases["nan.csv"] = ("\n".join(nan), "nan.csv:41")
    gap = [lines[0]] + lines[1:200] + lines[400:]
    cases["gap.csv"] = ("\n".join(gap), "gap.csv:201: time gap")
    deg = lines[:1] + [",".join(f"{float(x) * (57.3 if i == 3 else 1)!r}"
                                 for i, x in enumerate(r.split(","))) for r in lines[1:]]
    cases["deg.csv"] = ("\n".join(deg), "degrees")
    cases["short.csv"] = ("\n".join(lines[:60]), "shorter than one window")
    no_cmd = [",".join(r.split(",")[:-1]) for r in lines]
    cases["nocmd.csv"] = ("\n".join(no_cmd), "no v_cmd column")
    for name, (text, msg) in cases.items():
        f = tmp_path / name
        f.write_text(text + "\n")
        out = tmp_path / f"out_{name}"
        assert cli.main(["identify", "--logs", str(f), "--out", str(out), "--quiet"]) == 2, name
        err = capsys.readouterr().err
        assert msg in err and name in err, (name, err)
        assert not out.exists(), name
    assert read_log_csv(good).v_cmd is not None


def test_forzaeth_nuc2_matches_its_lookup_table_and_a_table_is_fitted(tmp_path):
    from rrjax.dynamics.lut import fit_lut, lateral_limit, lut_mask, read_lut, steady_state

    jax.config.update("jax_enable_x64", True)
    deltas, speeds, ay = read_lut(LUT)
    D, V = np.meshgrid(deltas, speeds, indexing="ij")
    vp, vc = preset("forzaeth_nuc2")
    m = lut_mask(ay, lateral_limit(vp))
    assert m.sum() > 2000
    a = np.asarray(steady_state(vp, vc.model, D[m], V[m])[0])
    assert np.max(np.abs(a - ay[m]) / ay[m]) < 0.05
    # the fit itself, from ForzaETH's own yaml tyres, on a coarser copy of the table
    rows = LUT and open(LUT).read().splitlines()
    sub = [",".join(r.rstrip(",").split(",")[::4]) for r in rows[::3]]
    f = tmp_path / "lut.csv"
    f.write_text("\n".join(sub) + "\n")
    r = fit_lut(f, "forzaeth_nuc2_yaml", max_steps=40, progress=False)
    assert r["max_rel_err"] < 0.05 and r["cells"] > 100
