"""Gradient tuning through the closed loop: the tune.json contract, progress and resume."""

import json

import numpy as np
import pytest

from rrjax.experiments.bundle import export
from rrjax.train.tune import TuneSettings, tune


def _bundle(path):
    return dict(np.load(path / "arrays.npz")), json.loads((path / "manifest.json").read_text())


def test_tune_writes_results_and_resumes(tmp_path):
    st = TuneSettings(track="B", params=("ggv", "lookahead"), steps=2, batch=2, held_out=2,
                      horizon_s=1.5, grid_ggv=(1.0, 1.1), grid_lookahead=(1.0,), eval_laps=1)
    out = tmp_path / "t"
    doc = tune(out, st, progress=False)
    for key in ("initial", "final", "history", "held_out", "grid_best", "random_best"):
        assert key in doc
    for key in ("held_out", "grid_best"):
        assert {"lap_time_s", "crash_rate"} <= set(doc[key])
        assert 0.0 <= doc[key]["crash_rate"] <= 1.0
    assert doc["gradient_mode"] == "forward" and len(doc["parameters"]) == 4
    assert len(doc["history"]) == 2
    h = doc["history"]
    assert all(abs(x["grad_norm"]) > 0 for x in h)        # the loop really has a gradient
    assert doc["final"] != doc["initial"]
    assert (out / "learning_curve.png").exists()
    on_disk = json.loads((out / "tune.json").read_text())
    assert on_disk["history"] == h
    # a longer run of the same problem resumes: the first two steps are kept, one is added
    st3 = TuneSettings(**{**st.__dict__, "steps": 3})
    doc3 = tune(out, st3, progress=False)
    assert doc3["history"][:2] == h and len(doc3["history"]) == 3
    # rrjax export --from the tune run: the tuned envelope scales and look-ahead go to the car
    export(tmp_path / "bundle", "B", "pp-kinematic-fbga", out, progress=False)
    a, m = _bundle(tmp_path / "bundle")
    f = doc3["final"]
    np.testing.assert_allclose([a["lookahead_l_min"], a["lookahead_l_max"]],
                               [f["lookahead"]["l_min"], f["lookahead"]["l_max"]], rtol=1e-6)
    np.testing.assert_allclose([a["ggv_ax_scale"], a["ggv_ay_scale"]],
                               [f["ggv"]["ax_scale"], f["ggv"]["ay_scale"]], rtol=1e-6)
    assert m["tuned_stack"] == "pp-kinematic-fbga" and m["source"] == str(out)
    # a damaged tune.json is refused with the field named
    bad = json.loads((out / "tune.json").read_text())
    bad["final"]["lookahead"]["l_min"] = -1.0
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "tune.json").write_text(json.dumps(bad))
    with pytest.raises(ValueError, match="final.lookahead.l_min"):
        export(tmp_path / "b2", "B", "pp-kinematic-fbga", tmp_path / "bad", progress=False)


def test_tune_rejects_unknown_parameters(tmp_path):
    with pytest.raises(ValueError, match="--params"):
        tune(tmp_path, TuneSettings(params=("ggv", "mass")), progress=False)


def test_msnn_fine_tuning_runs_reverse_mode(tmp_path):
    st = TuneSettings(track="B", params=("lookahead", "msnn"), steps=1, batch=1, held_out=1,
                      horizon_s=0.6, grid_ggv=(1.0,), grid_lookahead=(1.0,), eval_laps=1)
    doc = tune(tmp_path / "m", st, progress=False)
    assert doc["gradient_mode"] == "reverse" and len(doc["parameters"]) == 2 + 6 + 10
    h = doc["history"][0]
    assert h["grad_norm"] > 0 and h["crash_rate"] == 0.0
    # fine-tuning moves the supervised weights by a small fraction of their size
    t0 = doc["initial"]["msnn"]["taps"][0]
    t1 = doc["final"]["msnn"]["taps"][0]
    assert max(abs(a - b) for a, b in zip(t0, t1)) < 0.05
    assert t0 != t1
    # the fine-tuned MS-NN is what the bundle carries
    export(tmp_path / "bundle", "B", "pp-msnn-fbga", tmp_path / "m", progress=False)
    a, _ = _bundle(tmp_path / "bundle")
    np.testing.assert_allclose(a["msnn_taps"], doc["final"]["msnn"]["taps"], rtol=1e-6)
    np.testing.assert_allclose(a["msnn_hd"], doc["final"]["msnn"]["hd"], rtol=1e-6)
