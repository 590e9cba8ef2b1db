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
    assert set(doc) == {"params", "std", "val", "preset", "identifiability",
                        "better_than_preset"} and doc["preset"] == "paper"
    # a rich drive: everything identified, off its bounds, converged, better than the preset
    rep = doc["identifiability"]
    assert not rep["not_identified"] and not rep["at_bound"] and doc["better_than_preset"]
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
    assert r["max_rel_err"] < 0.05 and r["cells"] > 100 and r["model"] == "mf"
    dom = r["domain"]
    assert dom["used"] == r["cells"] and dom["used"] + dom["no_steady_state_in_table"] + \
        dom["not_positive"] + dom["near_the_tables_own_peak"] + \
        dom["beyond_the_fitted_cars_limit"] == dom["cells"]
    assert all(np.isfinite(v) and v > 0 for v in r["std"].values())


def test_a_linear_tyre_table_gives_forzaeth_understeer_gradient(tmp_path):
    """ForzaETH's NUC2_linear table is recognised as a linear-tyre car and fitted by the
    cornering stiffnesses; a steady-state table determines the understeer gradient
    1/C_Sf - 1/C_Sr, which matches the one of ForzaETH's own model (NUC2_linear.txt)."""
    from rrjax.dynamics.lut import fit_lut

    jax.config.update("jax_enable_x64", True)
    rows = open("tests/data/forzaeth/NUC2_linear_lookup_table.csv").read().splitlines()
    f = tmp_path / "lin.csv"
    f.write_text("\n".join(",".join(r.rstrip(",").split(",")[::4]) for r in rows[::3]) + "\n")
    r = fit_lut(f, "forzaeth_nuc2_yaml", max_steps=40, progress=False)
    assert r["model"] == "linear" and set(r["params"]) == {"C_Sf", "C_Sr"}
    k = 1 / r["params"]["C_Sf"] - 1 / r["params"]["C_Sr"]
    assert k == pytest.approx(1 / 5.035741752330491 - 1 / 9.618871913816136, rel=0.03)
    assert r["correlation"]["C_Sf:C_Sr"] > 0.9          # the stiffnesses only together
    # within 6 %: the worst cells are at large steering, where ForzaETH's model leaves out
    # the cos(delta) of the front tyre's force (presets.py, NUC2_LUT_FIT)
    assert r["max_rel_err"] < 0.06 and r["rms_rel_err"] < 0.02



def test_logs_without_imu_columns_get_derived_rates(tmp_path):
    """A log of pose, speed and commands only (as real F1TENTH logs are, at 37.5 Hz): r, ax,
    ay derived by the documented filter, close to what the car's IMU would have said."""
    jax.config.update("jax_enable_x64", True)
    p0, c0 = preset("paper")
    n = int(round(4.0 / c0.dt))
    t = c0.dt * np.arange(n)
    lg = simulated_log(p0, c0, 0.15 * np.sin(2 * np.pi * 0.5 * t), np.full(n, 1.5), seed=3,
                       v0=1.5)
    cols = ("t", "x", "y", "psi", "v", "steer_cmd", "v_cmd")
    f = tmp_path / "pose_only.csv"
    np.savetxt(f, np.stack([getattr(lg, c) for c in cols], 1)[::4], delimiter=",",
               header=",".join(cols), comments="")
    got = read_log_csv(f)
    assert got.derived == ("r", "ax", "ay")
    inner = slice(10, -10)                        # the filter's ends extrapolate
    r_true = np.interp(got.t, lg.t, lg.r)
    assert np.sqrt(np.mean((got.r - r_true)[inner] ** 2)) < 0.1 * np.sqrt(np.mean(r_true ** 2))
    np.testing.assert_allclose(got.ay, got.v * got.r)


def test_derived_rates_on_a_circle_are_exact():
    from rrjax.msnn.logs import derive_rates

    t = np.linspace(0.0, 5.0, 201)
    R, v = 2.0, 1.2 + 0.1 * t                        # speeding up on a circle
    psi = (1.2 * t + 0.05 * t ** 2) / R
    d = derive_rates(t, np.angle(np.exp(1j * psi)), v)       # a wrapped heading
    np.testing.assert_allclose(d["r"], v / R, atol=1e-9)
    np.testing.assert_allclose(d["ax"], 0.1, atol=1e-9)
    np.testing.assert_allclose(d["ay"], v * v / R, atol=1e-9)


def test_validation_is_held_out_by_whole_logs_when_logs_are_short():
    from rrjax.dynamics.identify import IdentifySettings, hold_out
    from rrjax.msnn.logs import DriveLog

    def log(T, name):
        t = np.arange(0.0, T, 0.025)
        z = np.zeros_like(t)
        return DriveLog(t=t, x=t, y=z, psi=z, v=z + 1, r=z, ax=z, ay=z, steer_cmd=z,
                        v_cmd=z + 1, source=name)

    st = IdentifySettings()
    trn, val = hold_out([log(20.0, "long")], st)                # the last quarter of each
    assert len(trn) == len(val) == 1 and val[0].duration == pytest.approx(5.0, abs=0.05)
    short = [log(3.0, f"run{k}") for k in range(9)]
    trn, val = hold_out(short, st)                              # every fourth whole log
    assert [v.source for v in val] == ["run0", "run4", "run8"] and len(trn) == 6
    with pytest.raises(ValueError, match="run0.*shorter than one window"):
        hold_out([log(1.2, "run0")], st)


def test_identifiability_names_what_the_data_cannot_tell():
    from rrjax.dynamics.identify import BOUND, identifiability

    rng = np.random.default_rng(0)
    names = ("mu", "B_f", "steer_tau", "speed_kp", "accel_tau")
    jac = rng.normal(size=(400, 5))
    jac[:, 1] = 0.0                                       # B_f: the predictions ignore it
    jac[:, 2] *= 1e-3                                     # steer_tau: barely seen
    u = np.zeros(5)
    u[4] = -3.0 * np.log(BOUND)                           # accel_tau: pushed to its bound
    rep = identifiability(names, u, jac, cost=400.0, n_res=400, ay_max=0.12)
    assert "lateral acceleration" in rep["not_identified"]["mu"]
    assert "flat direction" in rep["not_identified"]["B_f"]
    assert "standard error" in rep["not_identified"]["steer_tau"]
    assert rep["at_bound"] == {"accel_tau": "lower"}
    assert "speed_kp" not in rep["not_identified"]
    # with lateral acceleration, friction is judged by its Jacobian like the rest
    rep = identifiability(names, u, jac, cost=400.0, n_res=400, ay_max=5.0)
    assert "mu" not in rep["not_identified"]
