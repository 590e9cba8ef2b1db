"""Gradient tuning through the closed loop: the tune.json contract (baselines, held-out
plants and track, the reference), resume, the robust objective's gradient against finite
differences, and held-out plants that are never training plants."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rrjax.deploy.bundle import drive_bundle, export
from rrjax.train.tune import (TuneSettings, problem_for, check_disjoint, cvar, robust_objective,
                              step_key, training_and_held_out_plants, tune)


def _bundle(path):
    return dict(np.load(path / "arrays.npz")), json.loads((path / "manifest.json").read_text())


def _small(**kw):
    return TuneSettings(**{**dict(
        track="B", params=("ggv", "lookahead", "preview"), steering="kinematic", steps=2,
        batch=2, held_out=2, horizon_s=1.5, grid_ggv=(1.0, 1.1), grid_lookahead=(1.0,),
        eval_laps=1, baseline_budget_s=1.0, held_out_track="A", mjx_seeds=0,
        baselines=("cmaes",), eval_chunk=4), **kw})


def test_tune_writes_results_and_resumes(tmp_path):
    st = _small()
    out = tmp_path / "t"
    doc = tune(out, st, progress=False)
    for key in ("initial", "final", "history", "held_out", "grid_best", "baselines",
                "reference_extended", "held_out_track", "vs_wall_clock"):
        assert key in doc
    for r in (doc["held_out"], doc["grid_best"], doc["reference_extended"],
              doc["held_out_track"], *doc["baselines"].values()):
        assert {"lap_time_s", "crash_rate"} <= set(r)
        assert 0.0 <= r["crash_rate"] <= 1.0
    assert set(doc["baselines"]) == {"cmaes"}        # random_dense: tests/test_search.py
    for m, r in doc["baselines"].items():
        assert r["wall_s"] >= 1.0 and r["evaluations"] >= r["population"] >= 8
        assert len(doc["vs_wall_clock"][m]) == 3
    assert doc["held_out_track"]["track"] == "A"
    assert set(doc["held_out_track"]["methods"]) >= {"gradient", "reference_extended"}
    # the start is the hand-found extended stack only with the MS-NN; here it is built apart
    assert doc["reference_extended"]["envelope"]["ay_max"] == pytest.approx(7.0)
    assert doc["gradient_mode"] == "forward" and len(doc["parameters"]) == 5
    assert len(doc["history"]) == 2
    h = doc["history"]
    assert all(abs(x["grad_norm"]) > 0 for x in h)        # the loop really has a gradient
    assert doc["final"] != doc["initial"]
    assert (out / "learning_curve.png").exists() and (out / "vs_wall_clock.png").exists()
    on_disk = json.loads((out / "tune.json").read_text())
    assert on_disk["history"] == h
    base_before = json.loads((out / "baselines.json").read_text())
    # a longer run of the same problem resumes: the first two steps are kept, one is added
    # (the held-out track is outside the problem: left out here, it was checked above)
    st3 = TuneSettings(**{**st.__dict__, "steps": 3, "held_out_track": ""})
    doc3 = tune(out, st3, progress=False)
    assert doc3["history"][:2] == h and len(doc3["history"]) == 3
    # the baselines' budget is fixed (1 s): the resumed run keeps their results
    assert json.loads((out / "baselines.json").read_text()) == base_before
    # rrjax export --from the tune run: the tuned envelope scales and look-ahead go to the car
    export(tmp_path / "bundle", "B", "pp-kinematic-fbga", out, progress=False)
    a, m = _bundle(tmp_path / "bundle")
    f = doc3["final"]
    np.testing.assert_allclose(a["speed_preview"], f["preview"]["speed_preview"], rtol=1e-6)
    np.testing.assert_allclose([a["lookahead_l_min"], a["lookahead_l_max"]],
                               [f["lookahead"]["l_min"], f["lookahead"]["l_max"]], rtol=1e-6)
    np.testing.assert_allclose([a["ggv_ax_scale"], a["ggv_ay_scale"]],
                               [f["ggv"]["ax_scale"], f["ggv"]["ay_scale"]], rtol=1e-6)
    assert m["tuned_stack"] == "pp-kinematic-fbga" and m["source"] == str(out)
    # ... and rrdeploy laps the virtual car from that bundle
    lap = drive_bundle(tmp_path / "bundle", laps=1)
    assert lap["laps_done"] == 1 and not lap["crashed"], lap
    assert 2.5 < lap["lap_time_s"] < 8.0
    if doc3["held_out"]["lap_time_s"] is not None:      # rrjax's laps on other plants
        assert lap["lap_time_s"] == pytest.approx(doc3["held_out"]["lap_time_s"], rel=0.15)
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


def test_msnn_fine_tuning_runs_reverse_mode(tmp_path, monkeypatch):
    import rrjax.train.tune.settings as T

    monkeypatch.setattr(T, "FWD_MAX", 8)          # 18 parameters: reverse mode above 8
    st = TuneSettings(track="B", params=("lookahead", "msnn"), steps=1,
                      batch=1, held_out=1, horizon_s=0.6, grid_ggv=(1.0,),
                      grid_lookahead=(1.0,), eval_laps=1, baselines=(), held_out_track="",
                      mjx_seeds=0)
    from rrjax.experiments.msnn_data import tuning_msnn

    doc = tune(tmp_path / "m", st, progress=False, msnn=tuning_msnn(st, tmp_path / "m"))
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


def test_cvar_is_the_mean_of_the_worst_share():
    l = jnp.array([1.0, 5.0, 3.0, 2.0])
    assert float(cvar(l, 0.5)) == pytest.approx(4.0)
    assert float(cvar(l, 0.25)) == pytest.approx(5.0)
    assert float(cvar(l, 1.0)) == pytest.approx(2.75)
    assert float(robust_objective(l, 2.0, 0.5)) == pytest.approx(2.75 + 8.0)
    # its gradient puts 1/k on each of the k worst
    g = jax.grad(lambda x: cvar(x, 0.5))(l)
    np.testing.assert_allclose(g, [0, 0.5, 0.5, 0])


def test_robust_objective_gradient_matches_finite_differences():
    # the problem of test_tune_writes_results_and_resumes (its compiled gradient is reused).
    # Checked: the envelope scales and the speed preview, smooth at the difference step. The
    # look-ahead is not: PP reads its point from the horizon by hat weights, so J has a kink
    # wherever a tick's look-ahead crosses a node; over 100+ ticks they lie ~1e-3 apart in
    # log l_max, and a central difference of step 1e-2 sees half the local slope (see
    # benchmarks/RESULTS.md, "Gradient tuning")
    prob = problem_for(_small(), None)
    key = step_key(prob.st, 0)
    th = jnp.asarray(prob.theta0) + jnp.array([0.05, -0.03, 0.02, 0.04, -0.05], jnp.float32)
    names = prob.t0.names()
    smooth = [i for i, n in enumerate(names) if not n.startswith("lookahead")]
    assert [names[i] for i in smooth] == ["ggv.ax_scale", "ggv.ay_scale",
                                          "preview.speed_preview"]
    j, aux, g = prob.value_and_grad()(th, key)
    f = jax.jit(lambda t: prob.objective(t, key)[0])
    h = 1e-2
    fd = np.array([(float(f(th.at[i].add(h))) - float(f(th.at[i].add(-h)))) / (2 * h)
                   for i in smooth])
    g = np.asarray(g)
    assert np.all(np.isfinite(g)) and np.linalg.norm(g) > 0
    np.testing.assert_allclose(g[smooth], fd, rtol=0.12, atol=0.03 * np.abs(fd).max())


def test_speed_knot_envelope_gradient_matches_finite_differences(tmp_path):
    """The ggv_knots group: FBGA's envelope as a 3-knot speed table, the same limits at the
    start (so the objective is the ellipse's), the gradient of every knot's limit against
    finite differences; its tune output exported and lapped by rrdeploy."""
    st = _small(params=("ggv_knots",))
    prob = problem_for(st, None)
    names = prob.t0.names()
    assert names == [f"ggv_knots.{k}[{i}]" for k in ("ax_max", "ax_min", "ay_max")
                     for i in range(3)]
    g0 = prob.base.ggv
    np.testing.assert_allclose(np.asarray(g0.v_grid), [0.0, 2.4, 4.8], rtol=1e-6)
    key = step_key(st, 0)
    ellipse = problem_for(_small(), None)
    j_ell = float(ellipse.objective(jnp.asarray(ellipse.theta0), key)[0])
    j_knots = float(prob.objective(jnp.asarray(prob.theta0), key)[0])
    assert j_knots == pytest.approx(j_ell, rel=1e-5, abs=1e-5)
    th = jnp.asarray(prob.theta0) + 0.03 * jnp.sin(jnp.arange(9.0, dtype=jnp.float32))
    j, aux, g = prob.value_and_grad()(th, key)
    f = jax.jit(lambda t: prob.objective(t, key)[0])
    h = 1e-2
    fd = np.array([(float(f(th.at[i].add(h))) - float(f(th.at[i].add(-h)))) / (2 * h)
                   for i in range(9)])
    g = np.asarray(g)
    assert np.all(np.isfinite(g)) and np.abs(g).max() > 1e-3
    np.testing.assert_allclose(g, fd, rtol=0.12, atol=0.03 * np.abs(fd).max())
    # the tuned table is what the stack runs ...
    p = prob.unravel(th).apply(prob.base)
    np.testing.assert_allclose(np.asarray(p.ggv.ay_max), np.exp(np.asarray(th[6:9])),
                               rtol=1e-6)
    # ... and what rrjax export --from writes for rrdeploy, whose FBGA runs it (with the
    # Newton steps of a speed table) and laps the virtual car
    from rrjax.train.tune import describe, ellipse_limits

    doc = {"settings": {"track": "B", "ggv": "reproduce", "params": ["ggv_knots"],
                        "steering": "kinematic"},
           "raceline_envelope": ellipse_limits(prob.scenario_envelope()),
           "final": describe(p, ("ggv_knots",))}
    (tmp_path / "tune.json").write_text(json.dumps(doc))
    export(tmp_path / "bundle", "B", "pp-kinematic-fbga", from_dir=tmp_path, progress=False)
    a, _ = _bundle(tmp_path / "bundle")
    for k in ("v_grid", "ax_max", "ax_min", "ay_max"):
        np.testing.assert_allclose(a[f"ggv_{k}"], doc["final"]["ggv_knots"][k], rtol=1e-12)
    import rrdeploy

    assert rrdeploy.load(tmp_path / "bundle").env.newton_steps == 8
    lap = drive_bundle(tmp_path / "bundle", laps=1)
    assert lap["laps_done"] == 1 and not lap["crashed"], lap
    # a table that is not one is refused with the field named
    doc["final"]["ggv_knots"]["ay_max"] = doc["final"]["ggv_knots"]["ay_max"][:2]
    (tmp_path / "tune.json").write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="final.ggv_knots.*lists of one length"):
        export(tmp_path / "b2", "B", "pp-kinematic-fbga", from_dir=tmp_path, progress=False)


def test_held_out_plants_are_never_training_plants():
    from rrjax.dynamics import preset

    vp, _ = preset("paper")
    st = TuneSettings(batch=4, held_out=6)
    train, held = training_and_held_out_plants(vp, st)
    assert float(train.mu[0]) == pytest.approx(float(vp.mu))       # the nominal trains
    assert not np.any(np.isclose(np.asarray(held.mu)[:, None], np.asarray(train.mu)[None]))
    with pytest.raises(ValueError, match="held-out plant 1 equals training plant 2"):
        check_disjoint(train, jax.tree_util.tree_map(
            lambda t, h: h.at[1].set(t[2]), train, held))
    # the plants are the robust randomisation's: the speed loop varies too
    assert np.std(np.asarray(held.speed_kp)) > 0 and np.std(np.asarray(held.accel_tau)) > 0


@pytest.mark.parametrize("controller,params", [
    ("stanley", ("stanley",)), ("map", ("map.m_l1", "map.q_l1")), ("mpc", ("mpc",))])
def test_tune_reaches_a_tracker_components_own_numbers(tmp_path, controller, params):
    """``rrjax tune --controller NAME --params NAME[.FIELD]``: the gradient through the closed
    loop reaches Stanley's gains, MAP's look-ahead and the MPC's weights (each finite, and
    each field moves the objective); the MPC's against finite differences; the tuned values
    are what the stack runs and what ``rrjax export --from`` writes into the bundle."""
    st = _small(controller=controller, params=params)
    st.check()
    assert st.fingerprint() != _small().fingerprint()
    prob = problem_for(st, None)
    names = prob.t0.names()
    from rrjax.components import registry

    fields = registry.component("controller", controller).tunable if "." not in params[0] \
        else tuple(p.split(".")[1] for p in params)
    assert names == [f"{controller}.{k}" for k in sorted(fields)]
    key = step_key(st, 0)
    th = jnp.asarray(prob.theta0) + 0.05 * jnp.cos(jnp.arange(len(names), dtype=jnp.float32))
    j, aux, g = prob.value_and_grad()(th, key)
    g = np.asarray(g)
    assert np.all(np.isfinite(g)) and np.all(np.abs(g) > 0), dict(zip(names, g))
    if controller == "mpc":
        f = jax.jit(lambda t: prob.objective(t, key)[0])
        h = 1e-2
        fd = np.array([(float(f(th.at[i].add(h))) - float(f(th.at[i].add(-h)))) / (2 * h)
                       for i in range(len(names))])
        np.testing.assert_allclose(g, fd, rtol=0.15, atol=0.05 * np.abs(fd).max())
    p = prob.unravel(th).apply(prob.base)
    own = p.components[controller]
    for i, n in enumerate(names):
        assert float(getattr(own, n.split(".")[1])) == pytest.approx(float(np.exp(th[i])),
                                                                    rel=1e-6)
    from rrjax.train.tune import describe, ellipse_limits

    doc = {"settings": {"track": "B", "ggv": "reproduce", "params": list(params),
                        "steering": "kinematic", "controller": controller},
           "raceline_envelope": ellipse_limits(prob.scenario_envelope()),
           "final": describe(p, params, st.component_fields())}
    (tmp_path / "tune.json").write_text(json.dumps(doc))
    export(tmp_path / "bundle", "B", f"{controller}-kinematic-fbga", from_dir=tmp_path,
           progress=False)
    a, _ = _bundle(tmp_path / "bundle")
    for k, v in doc["final"][controller].items():
        np.testing.assert_allclose(a[f"{controller}_{k}"], v, rtol=1e-6)


def test_tune_refuses_another_trackers_numbers():
    with pytest.raises(ValueError, match="lookahead is PP's and CL's"):
        _small(controller="stanley", params=("lookahead",)).check()
    with pytest.raises(ValueError, match="tunable fields are"):
        _small(controller="stanley", params=("stanley.nope",)).check()
    with pytest.raises(ValueError, match="--params must be"):
        _small(controller="pp", params=("stanley",)).check()
    with pytest.raises(ValueError, match="no MS-NN"):
        _small(controller="mpc", params=("mpc",), steering="msnn").check()
