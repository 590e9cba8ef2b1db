"""Gradient-based tuning through the batched, differentiable closed loop.

Tuned parameters (any subset, chosen by name):

* ``ggv``: the envelope's two acceleration scales ``ax_scale``, ``ay_scale`` (FBGA re-plans
  with them every tick, so they set how hard the car is driven);
* ``lookahead``: the look-ahead schedule's ``l_min`` and ``l_max``;
* ``msnn``: every MS-NN weight (handling diagram and FIR taps), from the supervised fit.

Positive quantities are optimised in log space. The objective is smooth and averaged over a
batch of domain-randomised plants (grip, mass, inertia, steering lag, tyres) and start
states (arc length, lateral offset):

    J = - mean(progress in T seconds) / L_lap
        + w_dev  * mean(n^2)                       (path deviation)
        + w_bar  * mean(sum_t eps softplus(-margin_t / eps)) / (T / dt)  (bounds barrier)

with the car kept running after a crash during tuning (``freeze_on_crash=False``) so the
objective stays differentiable; crash flags are still recorded. Gradients: forward mode
(``jax.jacfwd``) for up to ``FWD_MAX`` parameters, reverse mode with ``jax.checkpoint``
over re-planning periods above. optax Adam; progress printed each step; the optimiser state
is checkpointed to ``DIR/tune_state.npz`` after every step and resumed from there.

Evaluation (``held_out`` and ``grid_best`` in ``tune.json``): full laps on a held-out set of
randomised plants (other keys than the training batch), lap time over completed laps and
crash rate. The comparison baselines: the grid over the same family (envelope scale x
look-ahead scale) picked on the training plants, and random search with as many rollouts as
the tuning used.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from rrjax.control import LookaheadSchedule
from rrjax.dynamics import preset as vehicle_preset
from rrjax.dynamics.randomize import sample_plants
from rrjax.stack import StackConfig, make_params, rollout, ticks_for
from rrjax.stack.batch import batched_runner, stack_params
from rrjax.stack.envelopes import load_envelope
from rrjax.stack.loop import cast_floats, newton_steps_for, straight_start
from rrjax.stack.reference import cached_reference

FWD_MAX = 16
KNOWN = ("ggv", "lookahead", "msnn")


@dataclasses.dataclass(frozen=True)
class TuneSettings:
    track: str = "B"
    params: tuple = ("ggv", "lookahead")
    ggv: str = "nominal"          # the raceline's envelope and the starting FBGA envelope
    steps: int = 40
    lr: float = 0.03
    batch: int = 8                # training plants per step
    held_out: int = 16
    horizon_s: float = 7.0        # T of the objective [s] (longer than a lap: every corner)
    w_dev: float = 20.0
    w_bar: float = 200.0
    grid_ggv: tuple = (0.8, 0.9, 1.0, 1.1, 1.2, 1.3)
    grid_lookahead: tuple = (0.8, 1.0, 1.2)
    eval_laps: int = 2
    seed: int = 0

    @classmethod
    def make(cls, quick: bool, **kw) -> "TuneSettings":
        if quick:
            base = dict(steps=15, batch=4, held_out=8, horizon_s=5.5,
                        grid_ggv=(0.9, 1.0, 1.1, 1.2), grid_lookahead=(0.8, 1.0, 1.2))
            base.update(kw)
            return cls(**base)
        return cls(**kw)

    def fingerprint(self) -> str:
        """Identifies the optimisation problem (``steps`` excluded: a longer run resumes a
        shorter one)."""
        d = dataclasses.asdict(self)
        d.pop("steps")
        return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _theta_from(p, names):
    """Flat parameter vector (log space where positive) and its description."""
    parts, desc = [], []
    if "ggv" in names:
        parts += [jnp.log(p.ggv.ax_scale), jnp.log(p.ggv.ay_scale)]
        desc += ["ggv.ax_scale", "ggv.ay_scale"]
    if "lookahead" in names:
        parts += [jnp.log(p.lookahead.l_min), jnp.log(p.lookahead.l_max)]
        desc += ["lookahead.l_min", "lookahead.l_max"]
    vec = jnp.stack([jnp.asarray(a, jnp.float32) for a in parts]) if parts else \
        jnp.zeros((0,), jnp.float32)
    if "msnn" in names:
        vec = jnp.concatenate([vec, p.msnn.hd.astype(jnp.float32).ravel(),
                               p.msnn.taps.astype(jnp.float32).ravel()])
        desc += [f"msnn.hd[{i}]" for i in range(p.msnn.hd.size)]
        desc += [f"msnn.taps[{i}]" for i in range(p.msnn.taps.size)]
    return vec, desc


def _apply(p, theta, names):
    i = 0
    if "ggv" in names:
        p = p.replace(ggv=p.ggv.replace(ax_scale=jnp.exp(theta[i]), ay_scale=jnp.exp(theta[i + 1])))
        i += 2
    if "lookahead" in names:
        lo, hi = jnp.exp(theta[i]), jnp.exp(theta[i + 1])
        p = p.replace(lookahead=p.lookahead.replace(l_min=jnp.minimum(lo, hi), l_max=hi))
        i += 2
    if "msnn" in names:
        nh, nt = p.msnn.hd.size, p.msnn.taps.size
        p = p.replace(msnn=p.msnn.replace(hd=theta[i:i + nh],
                                          taps=theta[i + nh:i + nh + nt].reshape(p.msnn.taps.shape)))
    return p


def _describe(p, names) -> dict:
    out = {}
    if "ggv" in names:
        out["ggv"] = {"ax_scale": float(p.ggv.ax_scale), "ay_scale": float(p.ggv.ay_scale)}
    if "lookahead" in names:
        out["lookahead"] = {"l_min": float(p.lookahead.l_min), "l_max": float(p.lookahead.l_max)}
    if "msnn" in names:
        out["msnn"] = {"hd": np.asarray(p.msnn.hd).tolist(),
                       "taps": np.asarray(p.msnn.taps).tolist()}
    return out


class Problem:
    """The reference, the stack, the base parameters and the plant batches of a tuning run."""

    def __init__(self, st: TuneSettings, msnn=None):
        jax.config.update("jax_enable_x64", True)    # the raceline in float64, the loop float32
        self.st = st
        env = load_envelope(st.ggv)
        self.ref64 = cached_reference(st.track, env, st.ggv)
        self.ref = self.ref64.astype(jnp.float32)
        self.s0 = straight_start(self.ref64)
        vp, vc = vehicle_preset("paper")
        self.vp = vp
        steering = "msnn" if msnn is not None else "kinematic"
        common = dict(controller="pp", steering=steering, velocity="fbga", vehicle=vc,
                      fbga_newton_steps=newton_steps_for(env),
                      msnn=msnn[1] if msnn is not None else StackConfig().msnn)
        self.cfg_train = StackConfig(n_laps=1, freeze_on_crash=False, **common)
        self.cfg_eval = StackConfig(n_laps=st.eval_laps, **common)
        self.base = cast_floats(make_params(vp, env, LookaheadSchedule.pp_paper(),
                                            msnn[0] if msnn is not None else None,
                                            self.cfg_train), jnp.float32)
        self.n_ticks = int(round(st.horizon_s / self.cfg_train.dt))
        self.train_cars = cast_floats(sample_plants(vp, jax.random.PRNGKey(st.seed + 11),
                                                    st.batch), jnp.float32)
        self.held_cars = cast_floats(sample_plants(vp, jax.random.PRNGKey(st.seed + 97),
                                                   st.held_out, include_nominal=False),
                                     jnp.float32)

    # the smooth objective ------------------------------------------------------------
    def objective(self, theta, key):
        st, names = self.st, self.st.params
        keys = jax.random.split(key, st.batch)
        L = self.ref.line.length

        def one(car, k):
            k1, k2, k3 = jax.random.split(k, 3)
            s0 = self.s0 + jax.random.uniform(k2, (), jnp.float32, -1.0, 1.0)
            n0 = jax.random.uniform(k3, (), jnp.float32, -0.05, 0.05)
            p = _apply(self.base.replace(vehicle=car), theta, names)
            final, _ = rollout(self.ref, p, self.cfg_train, k1, self.n_ticks, s0, None, n0,
                               checkpoint=theta.shape[0] > FWD_MAX)
            return (final.progress / L, final.dev2 / self.n_ticks,
                    final.barrier / self.n_ticks, final.crashed)

        prog, dev2, bar, crashed = jax.vmap(one)(self.train_cars, keys)
        j = -jnp.mean(prog) + st.w_dev * jnp.mean(dev2) + st.w_bar * jnp.mean(bar)
        return j, (jnp.mean(prog), jnp.mean(crashed.astype(jnp.float32)))

    def value_and_grad(self):
        f = self.objective

        def vg(theta, key):
            if theta.shape[0] <= FWD_MAX:         # forward mode: one tangent per parameter
                (j, aux) = f(theta, key)
                g = jax.jacfwd(lambda t: f(t, key)[0])(theta)
                return j, aux, g
            (j, aux), g = jax.value_and_grad(f, has_aux=True)(theta, key)
            return j, aux, g
        return jax.jit(vg)

    # evaluation on plants ------------------------------------------------------------
    def evaluate(self, thetas, cars, seed: int = 12345):
        """Full laps for every ``theta`` (list) on every car: ``[{lap_time_s, crash_rate}]``."""
        names = self.st.params
        n_ticks = ticks_for(self.ref64, self.cfg_eval)
        ncar = jax.tree_util.tree_leaves(cars)[0].shape[0]
        params, keys = [], []
        for th in thetas:
            for c in range(ncar):
                car = jax.tree_util.tree_map(lambda a: a[c], cars)
                params.append(_apply(self.base.replace(vehicle=car), jnp.asarray(th), names))
                keys.append(jax.random.PRNGKey(seed + c))
        m, _ = batched_runner(self.cfg_eval, n_ticks)(self.ref, stack_params(params),
                                                      jnp.stack(keys), self.s0)
        m = {k: np.asarray(v) for k, v in m.items()}
        out = []
        for i in range(len(thetas)):
            sl = slice(i * ncar, (i + 1) * ncar)
            done = m["completed"][sl]
            lt = m["lap_time_s"][sl][done]
            out.append({"lap_time_s": float(np.mean(lt)) if lt.size else None,
                        "crash_rate": float(np.mean(m["crashed_any"][sl])),
                        "completed_laps": int(done.sum()),
                        "max_dev_cm": float(np.max(m["max_dev_cm"][sl]))})
        return out


def _better(a, b) -> bool:
    """Lower crash rate first, then lower lap time."""
    if b is None:
        return True
    if a["crash_rate"] != b["crash_rate"]:
        return a["crash_rate"] < b["crash_rate"]
    la, lb = a["lap_time_s"], b["lap_time_s"]
    return lb is None or (la is not None and la < lb)


def tune(out_dir, settings: TuneSettings, progress: bool = True) -> dict:
    """Run (or resume) a tuning job; writes ``tune.json`` and ``learning_curve.png``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    bad = [n for n in settings.params if n not in KNOWN]
    if bad or not settings.params:
        raise ValueError(f"tune: --params must be a comma list of {KNOWN}, got "
                         f"{','.join(settings.params)}")
    say = (lambda m: print(m, file=sys.stderr, flush=True)) if progress else (lambda m: None)
    t_all = time.perf_counter()
    msnn = None
    if "msnn" in settings.params:
        from rrjax.train.msnn_data import default_msnn
        from rrjax.train.msnn_fit import FitConfig

        say("MS-NN: supervised fit on closed-loop logs (the paper's recipe) ...")
        msnn = default_msnn(out / "msnn", progress=False, recipe=FitConfig.paper())
    prob = Problem(settings, msnn)
    names = settings.params
    theta0, desc = _theta_from(prob.base, names)
    mode = "forward" if theta0.shape[0] <= FWD_MAX else "reverse"
    say(f"tuning {len(desc)} parameters ({', '.join(names)}) by {mode}-mode gradients through "
        f"{prob.n_ticks} ticks x {settings.batch} randomised plants ...")
    # optimised in normalised coordinates u, theta = theta0 + sigma u: log-scales move at the
    # learning rate, MS-NN weights at a fraction of their own size (fine-tuning)
    n_log = len(desc) - (0 if "msnn" not in names else
                         int(prob.base.msnn.hd.size + prob.base.msnn.taps.size))
    sigma = jnp.concatenate([jnp.ones((n_log,), jnp.float32),
                             0.05 * (jnp.abs(theta0[n_log:]) + 0.01)])
    opt = optax.adam(settings.lr)
    u = jnp.zeros_like(theta0)
    state = opt.init(u)
    hist: list = []
    ck = out / "tune_state.npz"
    fp = settings.fingerprint()
    if ck.exists():
        z = np.load(ck, allow_pickle=False)
        if str(z["fingerprint"]) == fp:
            u = jnp.asarray(z["u"])
            leaves = [jnp.asarray(z[f"opt{i}"]) for i in range(int(z["n_opt"]))]
            state = jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(state), leaves)
            hist = json.loads(str(z["history"]))
            say(f"resumed at step {len(hist)}")
    vg = prob.value_and_grad()
    t_tune = time.perf_counter()
    for step in range(len(hist), settings.steps):
        key = jax.random.PRNGKey(settings.seed * 1000 + step)
        j, (prog, crash), g = vg(theta0 + sigma * u, key)
        g = jnp.where(jnp.isfinite(g), g, 0.0) * sigma
        upd, state = opt.update(g, state, u)
        u = optax.apply_updates(u, upd)
        hist.append({"step": step, "objective": float(j), "progress_laps": float(prog),
                     "crash_rate": float(crash), "grad_norm": float(jnp.linalg.norm(g))})
        leaves = jax.tree_util.tree_leaves(state)
        tmp = out / "tune_state.tmp.npz"
        np.savez(tmp, fingerprint=np.array(fp), u=np.asarray(u),
                 n_opt=np.array(len(leaves)), history=np.array(json.dumps(hist)),
                 **{f"opt{i}": np.asarray(a) for i, a in enumerate(leaves)})
        os.replace(tmp, ck)
        bar = "#" * int(30 * (step + 1) / settings.steps)
        say(f"  [{bar:<30}] step {step + 1}/{settings.steps}  J {float(j):+.4f}  progress "
            f"{float(prog):.3f} laps  crash {float(crash):.2f}")
    tune_wall = time.perf_counter() - t_tune
    theta = theta0 + sigma * u
    rollouts = settings.steps * settings.batch
    p_final = _apply(prob.base, theta, names)

    # baselines: the grid of the same family, random search with as many rollouts
    say("grid search over envelope scale x look-ahead scale on the training plants ...")
    t = time.perf_counter()
    grid = []
    for gs in settings.grid_ggv:
        for ls in settings.grid_lookahead:
            th = []
            if "ggv" in names:
                th += [math.log(gs), math.log(gs)]
            if "lookahead" in names:
                th += [math.log(ls * float(prob.base.lookahead.l_min)),
                       math.log(ls * float(prob.base.lookahead.l_max))]
            if "msnn" in names:
                th += np.asarray(theta0[len(th):]).tolist()
            grid.append((gs, ls, np.array(th, np.float32)))
    grid_res = prob.evaluate([g[2] for g in grid], prob.train_cars, seed=777)
    best_i = None
    for i, r in enumerate(grid_res):
        if best_i is None or _better(r, grid_res[best_i]):
            best_i = i
    grid_wall = time.perf_counter() - t
    say("random search with as many rollouts as the tuning ...")
    t = time.perf_counter()
    rng = np.random.default_rng(settings.seed + 5)
    n_rand = max(1, rollouts // settings.batch)
    rand = []
    for _ in range(n_rand):
        th = np.asarray(theta0).copy()
        k = 0
        if "ggv" in names:
            sc = rng.uniform(min(settings.grid_ggv), max(settings.grid_ggv))
            th[0:2] = math.log(sc)
            k = 2
        if "lookahead" in names:
            sc = rng.uniform(min(settings.grid_lookahead), max(settings.grid_lookahead), 2)
            th[k:k + 2] = np.log(sc * np.array([float(prob.base.lookahead.l_min),
                                                float(prob.base.lookahead.l_max)]))
        rand.append(th.astype(np.float32))
    rand_res = prob.evaluate(rand, prob.train_cars, seed=777)
    rbest = 0
    for i, r in enumerate(rand_res):
        if _better(r, rand_res[rbest]):
            rbest = i
    rand_wall = time.perf_counter() - t
    say(f"held-out evaluation on {settings.held_out} new plants ...")
    held = prob.evaluate([np.asarray(theta), grid[best_i][2], rand[rbest],
                          np.asarray(theta0)], prob.held_cars)
    doc = {
        "settings": dataclasses.asdict(settings), "gradient_mode": mode,
        "parameters": desc,
        "initial": _describe(prob.base, names), "final": _describe(p_final, names),
        "history": hist,
        "held_out": {**held[0], "plants": settings.held_out},
        "grid_best": {**held[1], "ggv_scale": grid[best_i][0],
                      "lookahead_scale": grid[best_i][1], "train": grid_res[best_i],
                      "configurations": len(grid), "wall_s": grid_wall},
        "random_best": {**held[2], "rollouts": n_rand * settings.batch, "wall_s": rand_wall},
        "initial_held_out": held[3],
        "tuning": {"rollouts": rollouts, "wall_s": tune_wall,
                   "wall_per_step_s": tune_wall / max(1, settings.steps - 0)},
        "total_wall_s": time.perf_counter() - t_all,
    }
    (out / "tune.json").write_text(json.dumps(doc, indent=2))
    _plot_curve(out / "learning_curve.png", hist)
    return doc


def _plot_curve(path, hist):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(8, 3))
    steps = [h["step"] + 1 for h in hist]
    ax[0].plot(steps, [h["objective"] for h in hist], "o-", ms=3)
    ax[0].set_xlabel("step")
    ax[0].set_ylabel("objective J")
    ax[1].plot(steps, [h["progress_laps"] for h in hist], "o-", ms=3)
    ax[1].set_xlabel("step")
    ax[1].set_ylabel("progress in T [laps]")
    for a in ax:
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
