"""Gradient-based tuning through the batched, differentiable closed loop, robust to the car.

Tuned parameters (any subset, chosen by name):

* ``ggv``: the envelope's two acceleration scales ``ax_scale``, ``ay_scale`` (FBGA re-plans
  with them every tick, so they set how hard the car is driven);
* ``ggv_knots``: the envelope's speed dependence: its traction, braking and lateral limits at
  ``ggv_knots`` speeds from 0 to its top speed (linear in between), each tuned; the
  tuning's FBGA envelope becomes that table (the same limits at the start), the raceline
  stays the one of the starting envelope;
* ``lookahead``: the look-ahead schedule's ``l_min`` and ``l_max``;
* ``msnn``: every MS-NN weight (handling diagram and FIR taps), from the supervised fit;
* ``preview``: the speed command's preview time (the plan's speed this far ahead).

Positive quantities are optimised in log space. Each randomised plant ``i`` of the training
batch (grip, mass, inertia, steering lag, tyres: :data:`ROBUST_SPREADS`, wide enough to hold
the MuJoCo multibody car's identified single-track equivalent) and start state (arc length,
lateral offset) gives a loss

    l_i = - progress_i(T) / L_lap + w_dev * mean_t(n^2) + w_bar * mean_t(eps softplus(-margin / eps))

and the objective is the mean plus a risk term, the CVaR of the worst ``risk_alpha`` share of
the cars (the mean of the ``ceil(risk_alpha B)`` largest losses):

    J = mean_i(l_i) + w_risk * CVaR_alpha(l)

with the car kept running after a crash during tuning (``freeze_on_crash=False``) so that J
stays differentiable; crash flags are still recorded. Gradients: forward mode
(``jax.jacfwd``) for up to ``FWD_MAX`` parameters, reverse mode with ``jax.checkpoint`` over
re-planning periods above. optax Adam; progress printed each step; the optimiser state is
checkpointed to ``DIR/tune_state.npz`` after every step and resumed from there.

Baselines at the same wall clock on the same objective and plants (:mod:`rrjax.train.search`):
CMA-ES (evosax) and dense batched random search; and the grid over envelope scale x
look-ahead scale. Held out (``tune.json``): new randomised plants (other keys; checked to
share no car with the training batch), a track not used for tuning, the MuJoCo multibody car;
``reference_extended`` is the hand-found extended stack (PP + MS-NN + FBGA on the extended
envelope, the paper's look-ahead, the supervised MS-NN) on the same held-out plants.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import os
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from rrjax.train import search
from rrjax.train.tune.problem import (Problem, better, check_disjoint, cvar,  # noqa: F401
                                      gradient_mode, grid_point, problem_for,
                                      robust_objective, speed_knots,
                                      training_and_held_out_plants, tuning_scenario)
from rrjax.train.tune.report import (ellipse_limits, held_out_mjx, held_out_track,  # noqa: F401
                                     msnn_gain, plot_curve, plot_vs_wall, reference_scenario)
from rrjax.train.tune.settings import (KNOWN, ROBUST_SPREADS, SPREADS,  # noqa: F401
                                       Tunables, TuneSettings, describe, reference_envelope,
                                       step_key)


def _gradient(prob: Problem, out: Path, say) -> tuple:
    """Adam on the robust objective, resumed from ``DIR/tune_state.npz``; returns ``(u,
    history)`` (each step with its wall time and its point)."""
    st = prob.st
    # optimised in normalised coordinates u, theta = theta0 + sigma u: log-scales move at the
    # learning rate, MS-NN weights at a fraction of their own size (fine-tuning)
    opt = optax.adam(st.lr)
    u = jnp.zeros_like(prob.theta0)
    state = opt.init(u)
    hist: list = []
    ck = out / "tune_state.npz"
    fp = st.fingerprint()
    if ck.exists():
        z = np.load(ck, allow_pickle=False)
        if str(z["fingerprint"]) == fp:
            u = jnp.asarray(z["u"])
            leaves = [jnp.asarray(z[f"opt{i}"]) for i in range(int(z["n_opt"]))]
            state = jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(state), leaves)
            hist = json.loads(str(z["history"]))
            say(f"resumed at step {len(hist)}")
    vg = prob.value_and_grad()
    sigma = prob.sigma
    for step in range(len(hist), st.steps):
        t = time.perf_counter()
        j, (prog, crash, risk), g = vg(prob.theta0 + sigma * u, step_key(st, step))
        g = jnp.where(jnp.isfinite(g), g, 0.0) * sigma
        upd, state = opt.update(g, state, u)
        u = optax.apply_updates(u, upd)
        jax.block_until_ready(u)
        hist.append({"step": step, "objective": float(j), "progress_laps": float(prog),
                     "crash_rate": float(crash), "cvar": float(risk),
                     "grad_norm": float(jnp.linalg.norm(g)),
                     "wall_s": time.perf_counter() - t, "u": np.asarray(u).tolist()})
        leaves = jax.tree_util.tree_leaves(state)
        tmp = out / "tune_state.tmp.npz"
        np.savez(tmp, fingerprint=np.array(fp), u=np.asarray(u),
                 n_opt=np.array(len(leaves)), history=np.array(json.dumps(hist)),
                 **{f"opt{i}": np.asarray(a) for i, a in enumerate(leaves)})
        os.replace(tmp, ck)
        bar = "#" * int(30 * (step + 1) / st.steps)
        say(f"  [{bar:<30}] step {step + 1}/{st.steps}  J {float(j):+.4f}  progress "
            f"{float(prog):.3f} laps  CVaR {float(risk):+.4f}  crash {float(crash):.2f}")
    return u, hist


def _baselines(prob: Problem, out: Path, budget_s: float, say) -> dict:
    """CMA-ES and dense random search at the gradient's wall clock; each kept in
    ``DIR/baselines.json`` when done (a resumed run does not search again)."""
    st = prob.st
    path = out / "baselines.json"
    key = f"{st.fingerprint()}:{budget_s:.3f}:{st.es_std}:{st.search_radius}"
    done = {}
    if path.exists():
        d = json.loads(path.read_text())
        if d.get("key") == key:
            done = d["results"]
    fp = None
    for method in st.baselines:
        if method in done:
            continue
        if fp is None:
            fp = prob.population_objective()
        say(f"{method}: {budget_s:.0f} s of wall clock on the same objective and plants ...")
        done[method] = search.run(method, fp, int(prob.theta0.shape[0]), budget_s,
                                  seed=st.seed + 31, es_std=st.es_std,
                                  radius=st.search_radius, say=say)
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps({"key": key, "results": done}))
        os.replace(tmp, path)
    return done


def _grid(prob: Problem, say) -> tuple:
    """The grid over envelope scale x look-ahead scale, picked on the training plants."""
    st = prob.st
    say("grid search over envelope scale x look-ahead scale on the training plants ...")
    t = time.perf_counter()
    l_nom = np.array([float(prob.base.lookahead.l_min), float(prob.base.lookahead.l_max)])
    grid = [(gs, ls, grid_point(prob, gs, gs, ls * l_nom))
            for gs in st.grid_ggv for ls in st.grid_lookahead]
    res = prob.evaluate([g[2] for g in grid], prob.train_cars, seed=777)
    best = 0
    for i, r in enumerate(res):
        if better(r, res[best]):
            best = i
    return grid[best], res[best], len(grid), time.perf_counter() - t


def _other_track(st: TuneSettings) -> str:
    if st.held_out_track != "auto":
        return st.held_out_track
    return {"A": "B", "B": "A"}.get(str(st.track).upper(), "")


def tune(out_dir, settings: TuneSettings, progress: bool = True, msnn=None) -> dict:
    """Run (or resume) a tuning job; writes ``tune.json``, ``learning_curve.png`` and
    ``vs_wall_clock.png``. ``msnn``: the MS-NN the stack starts from, needed with MS-NN
    steering (``rrjax tune`` fits the paper's default: :func:`rrjax.experiments.msnn_data.
    tuning_msnn`)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    st = settings
    st.check()
    say = (lambda m: print(m, file=sys.stderr, flush=True)) if progress else (lambda m: None)
    t_all = time.perf_counter()
    if st.steering == "msnn" and msnn is None:
        raise ValueError("tune: MS-NN steering needs the MS-NN to start from (msnn=; the "
                         "paper's default: rrjax.experiments.msnn_data.tuning_msnn(settings, "
                         "out_dir))")
    if st.steering != "msnn":
        msnn = None
    prob = problem_for(st, msnn)
    names = st.params
    cf = (st.component_fields(),)
    theta0, desc = prob.theta0, prob.t0.names()
    mode = gradient_mode(theta0.shape[0])
    say(f"tuning {len(desc)} parameters ({', '.join(names)}) by {mode}-mode gradients through "
        f"{prob.n_ticks} ticks x {st.batch} randomised plants (CVaR of the worst "
        f"{st.risk_alpha:.0%}, weight {st.w_risk:g}) ...")
    u, hist = _gradient(prob, out, say)
    tune_wall = float(sum(h["wall_s"] for h in hist))
    theta = prob.theta_of(u)
    p_final = prob.unravel(jnp.asarray(theta)).apply(prob.base)

    budget = tune_wall if st.baseline_budget_s is None else float(st.baseline_budget_s)
    base = _baselines(prob, out, budget, say)
    gbest, gtrain, n_grid, grid_wall = _grid(prob, say)

    # held-out plants: the tuned stack, the baselines, the start, and each method's best
    # point at a quarter, a half and all of the wall clock (the figure)
    say(f"held-out evaluation on {st.held_out} new plants ...")
    finals = {"gradient": theta, "grid": gbest[2], "initial": np.asarray(theta0)}
    finals.update({m: prob.theta_of(r["u_best"]) for m, r in base.items()})
    fracs = (0.25, 0.5)
    curve_pts = []
    elapsed = list(itertools.accumulate(h["wall_s"] for h in hist))
    for f in fracs:
        w = f * tune_wall
        done = [h for h, e in zip(hist, elapsed) if e <= w]
        curve_pts.append(("gradient", w, prob.theta_of(done[-1]["u"]) if done else
                          np.asarray(theta0)))
        for m, r in base.items():
            ub = search.best_at(r["trace"], w)
            curve_pts.append((m, w, np.asarray(theta0) if ub is None else prob.theta_of(ub)))
    names_f = list(finals)
    ref_sc = reference_scenario(prob)
    held = prob.evaluate([finals[k] for k in names_f] + [c[2] for c in curve_pts],
                         prob.held_cars)
    res = dict(zip(names_f, held[:len(names_f)]))
    reference = prob.evaluate([None], prob.held_cars, ref_sc)[0] if ref_sc is not None \
        else res["initial"]
    curve = {m: [] for m in ["gradient", *base]}
    for (m, w, _), r in zip(curve_pts, held[len(names_f):]):
        curve[m].append({"wall_s": w, **r})
    curve["gradient"].append({"wall_s": tune_wall, **res["gradient"]})
    for m, r in base.items():
        curve[m].append({"wall_s": r["wall_s"], **res[m]})

    doc = {
        "settings": dataclasses.asdict(st), "gradient_mode": mode, "stack": st.stack().name,
        "parameters": desc, "spreads": SPREADS[st.spreads] or "default",
        "raceline_envelope": ellipse_limits(prob.scenario_envelope()),
        "initial": describe(prob.base, names, *cf), "final": describe(p_final, names, *cf),
        "history": hist,
        "held_out": {**res["gradient"], "plants": st.held_out, "wall_s": tune_wall},
        "reference_extended": {**reference, "envelope": ellipse_limits(
            (ref_sc or prob.scenario).params.ggv)},
        "baselines": {m: {**res[m], "wall_s": r["wall_s"], "evaluations": r["evaluations"],
                          "generations": r["generations"], "population": r["population"],
                          "train_objective": r["objective"],
                          "final": describe(prob.unravel(jnp.asarray(finals[m])).apply(
                              prob.base), names, *cf)} for m, r in base.items()},
        "grid_best": {**res["grid"], "ggv_scale": gbest[0], "lookahead_scale": gbest[1],
                      "train": gtrain, "configurations": n_grid, "wall_s": grid_wall},
        "initial_held_out": res["initial"],
        "vs_wall_clock": curve,
        "tuning": {"rollouts": st.steps * st.batch, "wall_s": tune_wall,
                   "wall_per_step_s": tune_wall / max(1, len(hist))},
    }
    if "msnn" in names:
        doc["msnn_gain"] = msnn_gain(prob, theta, res["gradient"], say)
    track = _other_track(st)
    if track:
        doc["held_out_track"] = held_out_track(prob, track, finals, say)
    if st.mjx_seeds > 0:
        doc["held_out_mjx"] = held_out_mjx(prob, finals, say)
    doc["total_wall_s"] = time.perf_counter() - t_all
    (out / "tune.json").write_text(json.dumps(doc, indent=2))
    plot_curve(out / "learning_curve.png", hist)
    plot_vs_wall(out / "vs_wall_clock.png", curve, reference)
    return doc

