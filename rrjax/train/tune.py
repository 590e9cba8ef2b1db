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
import os
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from flax import struct
from jax.flatten_util import ravel_pytree

from rrjax.dynamics.randomize import sample_plants
from rrjax.scenario import Stack, build
from rrjax.stack import cast_floats, rollout
from rrjax.stack.batch import batched_runner, stack_params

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
    preset: str = "paper"         # the car the stack is tuned on (and its plants around it)
    v_max: float | None = None    # envelope top speed (default 0.96 x the preset car's)
    track_options: tuple = ()     # map options of the track ((name, value) pairs)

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


@struct.dataclass
class Tunables:
    """The tuned quantities by name, in the optimiser's coordinates: positive ones as logs.

    ``ggv``: ``{"ax_scale", "ay_scale"}`` (logs); ``lookahead``: ``{"l_min", "l_max"}`` (logs,
    ``l_min`` clipped to ``l_max`` when applied); ``msnn``: ``{"hd", "taps"}`` (the weights
    themselves). A field not tuned is ``None``. ``jax.flatten_util.ravel_pytree`` turns it into
    the flat vector the optimiser and forward-mode gradients work on, and back.
    """

    ggv: dict | None = None
    lookahead: dict | None = None
    msnn: dict | None = None

    @classmethod
    def of(cls, p, names) -> "Tunables":
        """The current values of ``names`` (a subset of :data:`KNOWN`) in ``p``."""
        f32 = lambda a: jnp.asarray(a, jnp.float32)
        return cls(
            ggv={"ax_scale": jnp.log(f32(p.ggv.ax_scale)),
                 "ay_scale": jnp.log(f32(p.ggv.ay_scale))} if "ggv" in names else None,
            lookahead={"l_min": jnp.log(f32(p.lookahead.l_min)),
                       "l_max": jnp.log(f32(p.lookahead.l_max))} if "lookahead" in names
            else None,
            msnn={"hd": f32(p.msnn.hd), "taps": f32(p.msnn.taps)} if "msnn" in names else None)

    def apply(self, p):
        """``p`` with these values."""
        if self.ggv is not None:
            p = p.replace(ggv=p.ggv.replace(ax_scale=jnp.exp(self.ggv["ax_scale"]),
                                            ay_scale=jnp.exp(self.ggv["ay_scale"])))
        if self.lookahead is not None:
            lo, hi = jnp.exp(self.lookahead["l_min"]), jnp.exp(self.lookahead["l_max"])
            p = p.replace(lookahead=p.lookahead.replace(l_min=jnp.minimum(lo, hi), l_max=hi))
        if self.msnn is not None:
            p = p.replace(msnn=p.msnn.replace(hd=self.msnn["hd"], taps=self.msnn["taps"]))
        return p

    def step_scale(self) -> "Tunables":
        """The optimiser's unit step of each value: 1 in log space; MS-NN weights move at
        5 % of their own size (fine-tuning)."""
        return Tunables(
            ggv=jax.tree_util.tree_map(jnp.ones_like, self.ggv),
            lookahead=jax.tree_util.tree_map(jnp.ones_like, self.lookahead),
            msnn=jax.tree_util.tree_map(lambda w: 0.05 * (jnp.abs(w) + 0.01), self.msnn))

    def names(self) -> list:
        """One name per scalar, in ``ravel_pytree`` order (``ggv.ax_scale``, ``msnn.hd[0]``)."""
        out = []
        for field in ("ggv", "lookahead", "msnn"):
            d = getattr(self, field)
            for k in sorted(d or {}):
                size = int(np.size(d[k]))
                out += [f"{field}.{k}"] if field != "msnn" else \
                    [f"{field}.{k}[{i}]" for i in range(size)]
        return out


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
        self.st = st
        steering = "msnn" if msnn is not None else "kinematic"
        from rrjax.scenario import resolve_track

        track = resolve_track(st.track, **dict(st.track_options))
        sc = build(track, Stack("pp", steering, "fbga"), st.ggv, st.preset, msnn,
                   laps=st.eval_laps, v_max=st.v_max)
        self.scenario = sc
        self.ref64, self.ref, self.s0 = sc.ref64, sc.ref, sc.s0
        vp = self.vp = sc.vehicle
        self.cfg_eval = sc.config
        self.cfg_train = dataclasses.replace(sc.config, n_laps=1, freeze_on_crash=False)
        self.base = sc.params
        self.t0 = Tunables.of(self.base, st.params)
        self.theta0, self.unravel = ravel_pytree(self.t0)
        self.n_ticks = int(round(st.horizon_s / self.cfg_train.dt))
        self.train_cars = cast_floats(sample_plants(vp, jax.random.PRNGKey(st.seed + 11),
                                                    st.batch), jnp.float32)
        self.held_cars = cast_floats(sample_plants(vp, jax.random.PRNGKey(st.seed + 97),
                                                   st.held_out, include_nominal=False),
                                     jnp.float32)

    # the smooth objective ------------------------------------------------------------
    def objective(self, theta, key):
        st = self.st
        keys = jax.random.split(key, st.batch)
        L = self.ref.line.length

        def one(car, k):
            k1, k2, k3 = jax.random.split(k, 3)
            s0 = self.s0 + jax.random.uniform(k2, (), jnp.float32, -1.0, 1.0)
            n0 = jax.random.uniform(k3, (), jnp.float32, -0.05, 0.05)
            p = self.unravel(theta).apply(self.base.replace(vehicle=car))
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
        n_ticks = self.scenario.n_ticks()
        ncar = jax.tree_util.tree_leaves(cars)[0].shape[0]
        params, keys = [], []
        for th in thetas:
            for c in range(ncar):
                car = jax.tree_util.tree_map(lambda a: a[c], cars)
                params.append(self.unravel(jnp.asarray(th)).apply(self.base.replace(vehicle=car)))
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


def _point(prob: Problem, ax_scale, ay_scale, lookahead) -> np.ndarray:
    """The flat parameter vector of a search point: envelope scales and look-ahead distances
    (``(l_min, l_max)`` [m]) where tuned, the rest at the start values."""
    t = prob.t0
    if t.ggv is not None and ax_scale is not None:
        t = t.replace(ggv={"ax_scale": _log32(ax_scale), "ay_scale": _log32(ay_scale)})
    if t.lookahead is not None and lookahead is not None:
        t = t.replace(lookahead={"l_min": _log32(lookahead[0]), "l_max": _log32(lookahead[1])})
    return np.asarray(ravel_pytree(t)[0])


def _log32(x):
    """log in float64, stored in float32 (the optimiser's dtype)."""
    return jnp.asarray(np.float32(np.log(float(x))))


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
        from rrjax.scenario import resolve_msnn
        from rrjax.train.msnn_fit import FitConfig

        say("MS-NN: supervised fit on closed-loop logs (the paper's recipe) ...")
        msnn = resolve_msnn(None, train_to=out / "msnn", progress=False,
                            recipe=FitConfig.paper())
    prob = Problem(settings, msnn)
    names = settings.params
    theta0, desc = prob.theta0, prob.t0.names()
    mode = "forward" if theta0.shape[0] <= FWD_MAX else "reverse"
    say(f"tuning {len(desc)} parameters ({', '.join(names)}) by {mode}-mode gradients through "
        f"{prob.n_ticks} ticks x {settings.batch} randomised plants ...")
    # optimised in normalised coordinates u, theta = theta0 + sigma u: log-scales move at the
    # learning rate, MS-NN weights at a fraction of their own size (fine-tuning)
    sigma, _ = ravel_pytree(prob.t0.step_scale())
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
    p_final = prob.unravel(theta).apply(prob.base)

    # baselines: the grid of the same family, random search with as many rollouts
    say("grid search over envelope scale x look-ahead scale on the training plants ...")
    t = time.perf_counter()
    l_nom = np.array([float(prob.base.lookahead.l_min), float(prob.base.lookahead.l_max)])
    grid = []
    for gs in settings.grid_ggv:
        for ls in settings.grid_lookahead:
            grid.append((gs, ls, _point(prob, gs, gs, ls * l_nom)))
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
        gs = rng.uniform(min(settings.grid_ggv), max(settings.grid_ggv)) \
            if "ggv" in names else None
        ls = rng.uniform(min(settings.grid_lookahead), max(settings.grid_lookahead), 2) \
            if "lookahead" in names else None
        rand.append(_point(prob, gs, gs, None if ls is None else ls * l_nom))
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
