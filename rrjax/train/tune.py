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
import hashlib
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

from flax import struct
from jax.flatten_util import ravel_pytree

from rrjax.components import registry
from rrjax.dynamics.randomize import sample_plants
from rrjax.scenario import Stack, build
from rrjax.stack import cast_floats, rollout
from rrjax.stack.batch import batched_runner, stack_params
from rrjax.stack.envelopes import REPRODUCE_SCALES

from rrjax.train import search

FWD_MAX = 32
KNOWN = ("ggv", "ggv_knots", "lookahead", "msnn", "preview")

# The tuning's domain randomisation (log-normal relative spreads, see
# :mod:`rrjax.dynamics.randomize`), wide enough to hold the MuJoCo multibody car within about
# 2 sigma of the preset. The multibody car has no single-track parameters of its own; what it
# behaves like was measured (``python benchmarks/identify.py --plant mjx``, RESULTS.md): its
# single-track equivalent has +15 % / +21 % front / rear cornering stiffness (mu B_f, mu B_r),
# +9.6 % lateral limit (``rrjax plant report --plant mjx``), a steering dead time 3 ticks
# (20 ms) longer, steering lag +2 %, speed gain +7 %, acceleration lag -10 %. The dead time is
# a static ring buffer and cannot be randomised under ``vmap``; the spread of the steering lag
# carries it (20 ms more lag is +22 %, 1.1 sigma at 0.2).
ROBUST_SPREADS = {"mu": 0.06, "m": 0.05, "Iz": 0.10, "steer_tau": 0.20, "B_f": 0.12,
                  "B_r": 0.12, "speed_kp": 0.10, "accel_tau": 0.10}
SPREADS = {"robust": ROBUST_SPREADS, "default": None}

# The extended envelope rrjax reproduce found for the paper car by its search (the last
# full run, rrjax.stack.envelopes.REPRODUCE_SCALES: the "reproduce-extended" envelope); a
# reproduce output directory given as ``reference`` is read instead.
REPRODUCE_EXTENDED_SCALE = REPRODUCE_SCALES["extended"]


# settings that neither the compiled objective nor the plants depend on
OUTSIDE_PROBLEM = ("steps", "baselines", "baseline_budget_s", "es_std", "search_radius",
                   "held_out_track", "eval_chunk", "mjx_seeds", "grid_ggv", "grid_lookahead")


@dataclasses.dataclass(frozen=True)
class TuneSettings:
    track: str = "B"
    params: tuple = ("ggv", "lookahead", "msnn", "preview")
    steering: str = "msnn"        # the stack is <controller> + <steering> + FBGA
    controller: str = "pp"        # a registered path tracker (rrjax.components.registry)
    ggv: str = "reproduce"        # the raceline's envelope and the starting FBGA envelope:
                                  # a name, a TUM ggv.csv, or "reproduce" (the reference's)
    reference: str = ""           # a rrjax reproduce directory (its extended envelope) or ""
    steps: int = 40
    lr: float = 0.03
    batch: int = 8                # training plants per step
    held_out: int = 16
    horizon_s: float = 7.0        # T of the objective [s] (longer than a lap: every corner)
    w_dev: float = 20.0
    w_bar: float = 200.0
    w_risk: float = 1.0           # weight of the CVaR term
    risk_alpha: float = 0.25      # the worst share of the cars the CVaR averages
    spreads: str = "robust"       # the plants' randomisation (:data:`SPREADS`)
    baselines: tuple = search.METHODS
    baseline_budget_s: float | None = None   # each baseline's wall clock (None: the gradient's)
    es_std: float = 0.1           # CMA-ES initial step in normalised coordinates
    search_radius: float = 0.3    # dense random search box in normalised coordinates
    grid_ggv: tuple = (0.8, 0.9, 1.0, 1.1, 1.2, 1.3)
    grid_lookahead: tuple = (0.8, 1.0, 1.2)
    eval_laps: int = 2
    eval_chunk: int = 32          # full-lap evaluations per compiled batch
    held_out_track: str = "auto"  # "auto": A when tuned on B, B when on A; "" none
    mjx_seeds: int = 2            # held-out laps on the MuJoCo car (sensor seeds; 0 none)
    seed: int = 0
    preset: str = "paper"         # the car the stack is tuned on (and its plants around it)
    v_max: float | None = None    # envelope top speed (default 0.96 x the preset car's)
    track_options: tuple = ()     # map options of the track ((name, value) pairs)
    ggv_knots: int = 3            # speed knots of the ggv_knots group (0 to the top speed)

    @classmethod
    def make(cls, quick: bool, **kw) -> "TuneSettings":
        if quick:
            base = dict(steps=15, batch=4, held_out=8, horizon_s=5.5,
                        grid_ggv=(0.9, 1.0, 1.1, 1.2), grid_lookahead=(0.8, 1.0, 1.2))
            base.update(kw)
            return cls(**base)
        return cls(**kw)

    def check(self) -> None:
        if self.controller not in registry.names("controller"):
            raise ValueError(f"tune: controller must be one of "
                             f"{registry.names('controller')}, got {self.controller!r}")
        groups = KNOWN + (self.controller,)
        bad = [n for n in self.params if n.split(".")[0] not in groups]
        if bad or not self.params:
            raise ValueError(f"tune: --params must be a comma list of {KNOWN}, the "
                             f"controller's name {self.controller!r} (its tunable fields "
                             f"{_tunable(self.controller)}) or {self.controller}.FIELD, "
                             f"got {','.join(self.params)}")
        for n in self.params:
            if "." in n and n.split(".", 1)[1] not in _tunable(self.controller):
                raise ValueError(f"tune: {n}: {self.controller}'s tunable fields are "
                                 f"{_tunable(self.controller)}")
        if self.controller in self.params and not _tunable(self.controller):
            raise ValueError(f"tune: {self.controller} declares no tunable fields")
        if "lookahead" in self.params and self.controller not in ("pp", "cl"):
            raise ValueError("tune: lookahead is PP's and CL's look-ahead schedule; "
                             f"{self.controller}'s own numbers are --params {self.controller}")
        if self.steering == "msnn" and not registry.component(
                "controller", self.controller).msnn:
            raise ValueError(f"tune: {self.controller} steers by its own law (no MS-NN): "
                             "use --steering kinematic")
        if "ggv_knots" in self.params and self.ggv_knots < 2:
            raise ValueError(f"tune: ggv_knots needs >= 2 speed knots, got {self.ggv_knots}")
        if "msnn" in self.params and self.steering != "msnn":
            raise ValueError("tune: msnn in --params needs steering 'msnn'")
        if self.steering not in ("msnn", "kinematic"):
            raise ValueError(f"tune: steering must be msnn or kinematic, got {self.steering!r}")
        if self.spreads not in SPREADS:
            raise ValueError(f"tune: spreads must be one of {tuple(SPREADS)}, got "
                             f"{self.spreads!r}")
        if not 0.0 < self.risk_alpha <= 1.0 or self.w_risk < 0:
            raise ValueError("tune: risk_alpha must be in (0, 1] and w_risk >= 0, got "
                             f"{self.risk_alpha}, {self.w_risk}")
        bad = [b for b in self.baselines if b not in search.METHODS]
        if bad:
            raise ValueError(f"tune: unknown baseline(s) {bad}, expected {search.METHODS}")

    def stack(self) -> Stack:
        return Stack(self.controller, self.steering, "fbga")

    def component_fields(self) -> tuple:
        """The controller's fields tuned (``--params NAME`` all of its ``tunable``,
        ``NAME.FIELD`` one)."""
        out = []
        for n in self.params:
            head, _, field = n.partition(".")
            if head == self.controller:
                out += [field] if field else list(_tunable(head))
        return tuple(dict.fromkeys(out))

    def fingerprint(self) -> str:
        """Identifies the optimisation problem (``steps``, the baselines and the held-out
        evaluation excluded: a longer run resumes a shorter one)."""
        d = dataclasses.asdict(self)
        for k in OUTSIDE_PROBLEM + ("held_out",):
            d.pop(k)
        return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _tunable(controller: str) -> tuple:
    return tuple(registry.component("controller", controller).tunable)


@struct.dataclass
class Tunables:
    """The tuned quantities by name, in the optimiser's coordinates: positive ones as logs.

    ``ggv``: ``{"ax_scale", "ay_scale"}`` (logs); ``ggv_knots``: ``{"ax_max", "ax_min",
    "ay_max"}`` (logs of the limits' sizes at the envelope's speed knots); ``lookahead``: ``{"l_min", "l_max"}`` (logs,
    ``l_min`` clipped to ``l_max`` when applied); ``msnn``: ``{"hd", "taps"}`` (the weights
    themselves); ``preview``: ``{"speed_preview"}`` (log). A field not tuned is ``None``.
    ``jax.flatten_util.ravel_pytree`` turns it into the flat vector the optimiser and
    forward-mode gradients work on, and back.
    """

    ggv: dict | None = None
    ggv_knots: dict | None = None
    lookahead: dict | None = None
    msnn: dict | None = None
    preview: dict | None = None
    components: dict | None = None     # {tracker: {field: log value}}

    @classmethod
    def of(cls, p, names, controller: str = "pp", fields: tuple = ()) -> "Tunables":
        """The current values of ``names`` (a subset of :data:`KNOWN`) in ``p``."""
        f32 = lambda a: jnp.asarray(a, jnp.float32)
        return cls(
            ggv={"ax_scale": jnp.log(f32(p.ggv.ax_scale)),
                 "ay_scale": jnp.log(f32(p.ggv.ay_scale))} if "ggv" in names else None,
            ggv_knots={"ax_max": jnp.log(f32(p.ggv.ax_max)),
                       "ax_min": jnp.log(-f32(p.ggv.ax_min)),
                       "ay_max": jnp.log(f32(p.ggv.ay_max))} if "ggv_knots" in names else None,
            lookahead={"l_min": jnp.log(f32(p.lookahead.l_min)),
                       "l_max": jnp.log(f32(p.lookahead.l_max))} if "lookahead" in names
            else None,
            msnn={"hd": f32(p.msnn.hd), "taps": f32(p.msnn.taps)} if "msnn" in names else None,
            preview={"speed_preview": jnp.log(f32(p.speed_preview))} if "preview" in names
            else None,
            components=_component_logs(p, controller, fields) if fields else None)

    def apply(self, p):
        """``p`` with these values."""
        if self.ggv is not None:
            p = p.replace(ggv=p.ggv.replace(ax_scale=jnp.exp(self.ggv["ax_scale"]),
                                            ay_scale=jnp.exp(self.ggv["ay_scale"])))
        if self.ggv_knots is not None:
            k = self.ggv_knots
            p = p.replace(ggv=p.ggv.replace(ax_max=jnp.exp(k["ax_max"]),
                                            ax_min=-jnp.exp(k["ax_min"]),
                                            ay_max=jnp.exp(k["ay_max"])))
        if self.lookahead is not None:
            lo, hi = jnp.exp(self.lookahead["l_min"]), jnp.exp(self.lookahead["l_max"])
            p = p.replace(lookahead=p.lookahead.replace(l_min=jnp.minimum(lo, hi), l_max=hi))
        if self.msnn is not None:
            p = p.replace(msnn=p.msnn.replace(hd=self.msnn["hd"], taps=self.msnn["taps"]))
        if self.preview is not None:
            p = p.replace(speed_preview=jnp.exp(self.preview["speed_preview"]))
        if self.components is not None:
            comps = dict(p.components)
            for name, vals in self.components.items():
                own = comps[name]
                comps[name] = own.replace(**{k: jnp.exp(v).astype(jnp.asarray(
                    getattr(own, k)).dtype) for k, v in vals.items()})
            p = p.replace(components=comps)
        return p

    def step_scale(self) -> "Tunables":
        """The optimiser's unit step of each value: 1 in log space; MS-NN weights move at
        5 % of their own size (fine-tuning)."""
        ones = lambda d: jax.tree_util.tree_map(jnp.ones_like, d)
        return Tunables(
            ggv=ones(self.ggv), ggv_knots=ones(self.ggv_knots), lookahead=ones(self.lookahead),
            preview=ones(self.preview), components=ones(self.components),
            msnn=jax.tree_util.tree_map(lambda w: 0.05 * (jnp.abs(w) + 0.01), self.msnn))

    def names(self) -> list:
        """One name per scalar, in ``ravel_pytree`` order (``ggv.ax_scale``, ``msnn.hd[0]``)."""
        out = []
        for field in ("ggv", "ggv_knots", "lookahead", "msnn", "preview"):
            d = getattr(self, field)
            for k in sorted(d or {}):
                size = int(np.size(d[k]))
                out += [f"{field}.{k}"] if field in ("ggv", "lookahead", "preview") else \
                    [f"{field}.{k}[{i}]" for i in range(size)]
        for name in sorted(self.components or {}):
            out += [f"{name}.{k}" for k in sorted(self.components[name])]
        return out


def _component_logs(p, controller: str, fields: tuple) -> dict:
    """The logs of a tracker's tuned fields (each must be > 0: tuned in log space)."""
    own = p.components.get(controller)
    vals = {}
    for k in fields:
        v = float(np.asarray(getattr(own, k)))
        if not v > 0:
            raise ValueError(f"tune: {controller}.{k} is {v:g}; tuned fields are moved in log "
                             "space and must start > 0")
        vals[k] = jnp.log(jnp.asarray(v, jnp.float32))
    return {controller: vals}


def _describe(p, names, controller: str = "pp", fields: tuple = ()) -> dict:
    out = {}
    if fields:
        own = p.components[controller]
        out[controller] = {k: float(np.asarray(getattr(own, k))) for k in fields}
    if "ggv" in names:
        out["ggv"] = {"ax_scale": float(p.ggv.ax_scale), "ay_scale": float(p.ggv.ay_scale)}
    if "ggv_knots" in names:
        out["ggv_knots"] = {k: np.asarray(getattr(p.ggv, k)).tolist() for k in
                            ("v_grid", "ax_max", "ax_min", "ay_max")}
    if "lookahead" in names:
        out["lookahead"] = {"l_min": float(p.lookahead.l_min), "l_max": float(p.lookahead.l_max)}
    if "msnn" in names:
        out["msnn"] = {"hd": np.asarray(p.msnn.hd).tolist(),
                       "taps": np.asarray(p.msnn.taps).tolist()}
    if "preview" in names:
        out["preview"] = {"speed_preview": float(p.speed_preview)}
    return out


def cvar(losses, alpha: float):
    """The mean of the ``ceil(alpha n)`` largest of ``losses`` (n,): the conditional value at
    risk of the worst ``alpha`` share (``alpha = 1``: the mean)."""
    n = losses.shape[0]
    k = max(1, int(np.ceil(alpha * n)))
    return jnp.mean(jax.lax.top_k(losses, k)[0])


def robust_objective(losses, w_risk: float, alpha: float):
    """``mean(l) + w_risk CVaR_alpha(l)`` over the cars of a batch."""
    return jnp.mean(losses) + w_risk * cvar(losses, alpha)


def training_and_held_out_plants(vp, st: TuneSettings):
    """The training batch (the nominal car first) and the held-out plants, from other keys;
    raises if a held-out car equals a training car in every field."""
    spreads = SPREADS[st.spreads]
    train = sample_plants(vp, jax.random.PRNGKey(st.seed + 11), st.batch, spreads)
    held = sample_plants(vp, jax.random.PRNGKey(st.seed + 97), st.held_out, spreads,
                         include_nominal=False)
    check_disjoint(train, held)
    return cast_floats(train, jnp.float32), cast_floats(held, jnp.float32)


def check_disjoint(train, held) -> None:
    """Raise ``ValueError`` if a held-out car equals a training car in every randomised
    field (the held-out evaluation must never see a training plant)."""
    flat = lambda cars: np.concatenate(
        [np.asarray(a, float).reshape(np.shape(a)[0], -1)
         for a in jax.tree_util.tree_leaves(cars)], axis=1)
    a, b = flat(train), flat(held)
    same = np.all(np.isclose(a[:, None, :], b[None, :, :], rtol=1e-9, atol=0), axis=2)
    if same.any():
        i, j = np.argwhere(same)[0]
        raise ValueError(f"tune: held-out plant {j} equals training plant {i}")


class Problem:
    """The reference, the stack, the base parameters and the plant batches of a tuning run."""

    def __init__(self, st: TuneSettings, msnn=None):
        self.st = st
        from rrjax.scenario import resolve_track

        self.track = resolve_track(st.track, **dict(st.track_options))
        self.msnn = msnn
        self.envelope = _envelope(st)
        sc = tuning_scenario(st, self.track, self.envelope, msnn)
        self.scenario = sc
        self.ref64, self.ref, self.s0 = sc.ref64, sc.ref, sc.s0
        vp = self.vp = sc.vehicle
        self.cfg_eval = sc.config
        self.cfg_train = dataclasses.replace(sc.config, n_laps=1, freeze_on_crash=False)
        self.base = sc.params
        self.t0 = Tunables.of(self.base, st.params, st.controller, st.component_fields())
        self.theta0, self.unravel = ravel_pytree(self.t0)
        self.sigma, _ = ravel_pytree(self.t0.step_scale())
        self.n_ticks = int(round(st.horizon_s / self.cfg_train.dt))
        self.train_cars, self.held_cars = training_and_held_out_plants(vp, st)

    # the smooth objective ------------------------------------------------------------
    def losses(self, theta, key):
        """Per-car losses ``l_i`` (B,) and ``(progress [laps], crashed)`` of the batch."""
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
            prog = final.progress / L
            loss = (-prog + st.w_dev * final.dev2 / self.n_ticks
                    + st.w_bar * final.barrier / self.n_ticks)
            return loss, prog, final.crashed

        return jax.vmap(one)(self.train_cars, keys)

    def objective(self, theta, key):
        st = self.st
        loss, prog, crashed = self.losses(theta, key)
        j = robust_objective(loss, st.w_risk, st.risk_alpha)
        return j, (jnp.mean(prog), jnp.mean(crashed.astype(jnp.float32)),
                   cvar(loss, st.risk_alpha))

    def value_and_grad(self):
        """The jitted ``(theta, key) -> (J, aux, dJ/dtheta)`` (compiled once per problem)."""
        if getattr(self, "_vg", None) is None:
            self._vg = self._make_value_and_grad()
        return self._vg

    def _make_value_and_grad(self):
        f = self.objective

        def vg(theta, key):
            if theta.shape[0] <= FWD_MAX:         # forward mode: one tangent per parameter
                # J and aux come out of the same pushforward (no second primal rollout)
                g, (j, aux) = jax.jacfwd(lambda t: (lambda r: (r[0], r))(f(t, key)),
                                         has_aux=True)(theta)
                return j, aux, g
            (j, aux), g = jax.value_and_grad(f, has_aux=True)(theta, key)
            return j, aux, g
        return jax.jit(vg)

    def population_objective(self):
        """``f(U (P, D), generation) -> J (P,)`` at ``theta0 + sigma U``, with the plants'
        start states of that step (the derivative-free baselines)."""
        if getattr(self, "_fp", None) is not None:
            return self._fp
        f = jax.jit(jax.vmap(lambda th, k: self.objective(th, k)[0], in_axes=(0, None)))
        th0, sig = self.theta0, self.sigma

        def fp(U, gen):
            return f(th0 + sig * jnp.asarray(U, jnp.float32), step_key(self.st, gen))
        self._fp = fp
        return fp

    def scenario_envelope(self):
        """The raceline's envelope in float64, as resolved (what ``rrjax export --from``
        rebuilds from ``tune.json``: the same values give the same raceline)."""
        from rrjax.scenario import resolve_envelope

        return resolve_envelope(self.envelope, v_max=self.st.v_max, preset=self.st.preset)

    def theta_of(self, u):
        return np.asarray(self.theta0 + self.sigma * jnp.asarray(u, jnp.float32))

    # evaluation on plants ------------------------------------------------------------
    def evaluate(self, thetas, cars, scenario=None, seed: int = 12345):
        """Full laps for every ``theta`` (list; None: the scenario's own parameters) on
        every car of ``scenario`` (default the tuning's): ``[{lap_time_s, crash_rate, ...}]``
        (lap time over completed laps)."""
        sc = self.scenario if scenario is None else scenario
        n_ticks = sc.n_ticks()
        ncar = jax.tree_util.tree_leaves(cars)[0].shape[0]
        params, keys = [], []
        for th in thetas:
            for c in range(ncar):
                car = jax.tree_util.tree_map(lambda a: a[c], cars)
                p = sc.params.replace(vehicle=car)
                params.append(p if th is None else self.unravel(jnp.asarray(th)).apply(p))
                keys.append(jax.random.PRNGKey(seed + c))
        # in chunks of one size (the last one padded): one compile per scenario, whatever the
        # number of candidates (the grid, the held-out set and a resumed run share it)
        run = batched_runner(sc.config, n_ticks)
        n = len(params)
        chunk = self.st.eval_chunk if n >= self.st.eval_chunk else 1 << (n - 1).bit_length()
        parts = []
        for i in range(0, n, chunk):
            idx = [min(j, n - 1) for j in range(i, i + chunk)]
            mi, _ = run(sc.ref, stack_params([params[j] for j in idx]),
                        jnp.stack([keys[j] for j in idx]), sc.s0)
            parts.append({k: np.asarray(v)[:min(chunk, n - i)] for k, v in mi.items()})
        m = {k: np.concatenate([q[k] for q in parts]) for k in parts[0]}
        out = []
        for i in range(len(thetas)):
            sl = slice(i * ncar, (i + 1) * ncar)
            done = m["completed"][sl]
            mean = lambda k: float(np.mean(m[k][sl][done])) if done.any() else None
            out.append({"lap_time_s": mean("lap_time_s"),
                        "crash_rate": float(np.mean(m["crashed_any"][sl])),
                        "completed_laps": int(done.sum()), "cars": ncar,
                        "mean_dev_cm": mean("mean_dev_cm"),
                        "max_dev_cm": float(np.max(m["max_dev_cm"][sl])),
                        "rms_steer_rate_5hz": mean("rms_steer_rate_5hz")})
        return out


_PROBLEMS: dict = {}


def _problem(st: TuneSettings, msnn) -> Problem:
    """The :class:`Problem` of these settings and MS-NN, reused within a process (a resumed
    or longer run does not compile its gradient again)."""
    from rrjax.stack.reference import value_key

    d = dataclasses.asdict(st)
    for k in OUTSIDE_PROBLEM:
        d.pop(k)
    key = (json.dumps(d, sort_keys=True, default=str),
           None if msnn is None else (value_key(msnn.params), repr(msnn.config)))
    if key not in _PROBLEMS:
        while len(_PROBLEMS) >= 2:
            _PROBLEMS.pop(next(iter(_PROBLEMS)))
        _PROBLEMS[key] = Problem(st, msnn)
    prob = _PROBLEMS[key]
    prob.st = st            # what differs (steps, baselines, held-out) is read from here
    return prob


def tuning_scenario(st: TuneSettings, track, envelope, msnn, plant: str | None = None):
    """The tuned stack on ``track``: the raceline of ``envelope``; with the ``ggv_knots``
    group, FBGA's envelope is :func:`speed_knots` of it (its Newton refinement on, as a
    speed-dependent envelope needs)."""
    from rrjax.stack import newton_steps_for

    sc = build(track, st.stack(), envelope, st.preset, msnn, plant=plant, laps=st.eval_laps,
               v_max=st.v_max)
    if "ggv_knots" not in st.params:
        return sc
    g = speed_knots(sc.params.ggv, st.ggv_knots)
    sc = sc.with_config(fbga_newton_steps=newton_steps_for(g))
    return dataclasses.replace(sc, params=sc.params.replace(ggv=g))


def speed_knots(ggv, k: int):
    """The same envelope as a table over ``k`` speeds from 0 to its top speed (its limits
    read there; its scales and exponents kept)."""
    from rrjax.fbga_jax import GGV

    v = np.linspace(0.0, float(ggv.v_max), k)
    at = lambda a: np.interp(v, np.asarray(ggv.v_grid, float), np.asarray(a, float))
    t = GGV.table(v, at(ggv.ax_max), at(ggv.ay_max), ax_min=at(ggv.ax_min),
                  p_acc=float(ggv.p_acc), p_brk=float(ggv.p_brk), v_max=float(ggv.v_max))
    return cast_floats(t, ggv.ax_max.dtype).replace(
        grip=ggv.grip, ax_scale=ggv.ax_scale, ay_scale=ggv.ay_scale, v_max=ggv.v_max)


def step_key(st: TuneSettings, step: int):
    """The key of step (or generation) ``step``: the plants' start states and noise."""
    return jax.random.PRNGKey(st.seed * 1000 + step)


def _envelope(st: TuneSettings):
    """The tuning's raceline and starting FBGA envelope."""
    if st.ggv == "reproduce":
        return reference_envelope(st)
    return st.ggv


def reference_envelope(st: TuneSettings):
    """The hand-found extended envelope of ``rrjax reproduce``: from ``st.reference`` (a
    reproduce directory) or the full run recorded in :data:`REPRODUCE_EXTENDED_SCALE`."""
    from rrjax.experiments.reproduce.runs import envelope_at

    scale = REPRODUCE_EXTENDED_SCALE
    if st.reference:
        path = Path(st.reference) / "stages" / "envelopes.json"
        try:
            scale = float(json.loads(path.read_text())["extended_scale"])
        except (OSError, KeyError, ValueError) as e:
            raise ValueError(f"tune: reference {st.reference}: expected a rrjax reproduce "
                             f"directory with stages/envelopes.json (extended_scale): {e}") \
                from None
    return envelope_at(scale)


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
    grid = [(gs, ls, _point(prob, gs, gs, ls * l_nom))
            for gs in st.grid_ggv for ls in st.grid_lookahead]
    res = prob.evaluate([g[2] for g in grid], prob.train_cars, seed=777)
    best = 0
    for i, r in enumerate(res):
        if _better(r, res[best]):
            best = i
    return grid[best], res[best], len(grid), time.perf_counter() - t


def _other_track(st: TuneSettings) -> str:
    if st.held_out_track != "auto":
        return st.held_out_track
    return {"A": "B", "B": "A"}.get(str(st.track).upper(), "")


def tune(out_dir, settings: TuneSettings, progress: bool = True) -> dict:
    """Run (or resume) a tuning job; writes ``tune.json``, ``learning_curve.png`` and
    ``vs_wall_clock.png``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    st = settings
    st.check()
    say = (lambda m: print(m, file=sys.stderr, flush=True)) if progress else (lambda m: None)
    t_all = time.perf_counter()
    msnn = None
    if st.steering == "msnn":
        from rrjax.train.msnn_data import msnn_or_default
        from rrjax.train.msnn_fit import FitConfig

        say("MS-NN: supervised fit on closed-loop logs (the paper's recipe) ...")
        msnn = msnn_or_default(None, train_to=out / "msnn", progress=False,
                            recipe=FitConfig.paper())
    prob = _problem(st, msnn)
    names = st.params
    cf = (st.controller, st.component_fields())
    theta0, desc = prob.theta0, prob.t0.names()
    mode = "forward" if theta0.shape[0] <= FWD_MAX else "reverse"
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
    ref_sc = _reference_scenario(prob)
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
        "raceline_envelope": _ellipse_limits(prob.scenario_envelope()),
        "initial": _describe(prob.base, names, *cf), "final": _describe(p_final, names, *cf),
        "history": hist,
        "held_out": {**res["gradient"], "plants": st.held_out, "wall_s": tune_wall},
        "reference_extended": {**reference, "envelope": _ellipse_limits(
            (ref_sc or prob.scenario).params.ggv)},
        "baselines": {m: {**res[m], "wall_s": r["wall_s"], "evaluations": r["evaluations"],
                          "generations": r["generations"], "population": r["population"],
                          "train_objective": r["objective"],
                          "final": _describe(prob.unravel(jnp.asarray(finals[m])).apply(
                              prob.base), names, *cf)} for m, r in base.items()},
        "grid_best": {**res["grid"], "ggv_scale": gbest[0], "lookahead_scale": gbest[1],
                      "train": gtrain, "configurations": n_grid, "wall_s": grid_wall},
        "initial_held_out": res["initial"],
        "vs_wall_clock": curve,
        "tuning": {"rollouts": st.steps * st.batch, "wall_s": tune_wall,
                   "wall_per_step_s": tune_wall / max(1, len(hist))},
    }
    if "msnn" in names:
        doc["msnn_gain"] = _msnn_gain(prob, theta, res["gradient"], say)
    track = _other_track(st)
    if track:
        doc["held_out_track"] = _held_out_track(prob, track, finals, say)
    if st.mjx_seeds > 0:
        doc["held_out_mjx"] = _held_out_mjx(prob, finals, say)
    doc["total_wall_s"] = time.perf_counter() - t_all
    (out / "tune.json").write_text(json.dumps(doc, indent=2))
    _plot_curve(out / "learning_curve.png", hist)
    _plot_vs_wall(out / "vs_wall_clock.png", curve, reference)
    return doc


def _ellipse_limits(g) -> dict:
    return {"ax_max": float(g.ax_max[0]), "ax_min": float(g.ax_min[0]),
            "ay_max": float(g.ay_max[0]), "v_max": float(g.v_max),
            "ax_scale": float(g.ax_scale), "ay_scale": float(g.ay_scale)}


def _reference_scenario(prob: Problem, track=None, plant: str | None = None):
    """The hand-found extended stack (the tuned controller + MS-NN + FBGA, the reproduce
    envelope, the paper's look-ahead or the controller's defaults, the supervised MS-NN) on ``track`` (default the tuning's) with ``plant``;
    None where it is the start."""
    st = prob.st
    if st.ggv == "reproduce" and st.steering == "msnn":
        return None
    return build(prob.track if track is None else track,
                 Stack(st.controller, "msnn" if prob.msnn is not None else "kinematic",
                       "fbga"),
                 reference_envelope(st), st.preset, prob.msnn, plant=plant,
                 laps=st.eval_laps, v_max=st.v_max)


def _msnn_gain(prob: Problem, theta, tuned: dict, say) -> dict:
    """The tuned stack with its MS-NN weights put back to the supervised fit, on the
    held-out plants: what the MS-NN tuning itself bought."""
    say("MS-NN gain: the tuned stack with the supervised MS-NN weights ...")
    t = prob.unravel(jnp.asarray(theta))
    t = t.replace(msnn=prob.t0.msnn)
    sup = prob.evaluate([np.asarray(ravel_pytree(t)[0])], prob.held_cars)[0]
    return {"tuned_msnn": tuned, "supervised_msnn": sup}


def _held_out(prob: Problem, finals: dict, cars, track=None, plant: str | None = None) -> dict:
    """Every method's final point (the grid's aside) and the reference on ``track`` (default
    the tuning's) with ``plant``, on ``cars`` (an int: that many copies of the scenario's
    nominal car): the first method's figures, and all under ``methods``."""
    st = prob.st
    sc = tuning_scenario(st, prob.track if track is None else track, prob.envelope,
                         prob.msnn, plant)
    if isinstance(cars, int):
        cars = jax.tree_util.tree_map(lambda a: jnp.stack([a] * cars), sc.params.vehicle)
    keys = [k for k in finals if k != "grid"]
    res = prob.evaluate([finals[k] for k in keys], cars, sc)
    out = {**res[0], "methods": dict(zip(keys, res))}
    ref_sc = _reference_scenario(prob, track, plant)
    out["methods"]["reference_extended"] = out["methods"]["initial"] if ref_sc is None \
        else prob.evaluate([None], cars, ref_sc)[0]
    return out


def _held_out_track(prob: Problem, track: str, finals: dict, say) -> dict:
    say(f"held-out track {track}: the tuned stack, the baselines and the reference ...")
    from rrjax.scenario import resolve_track

    return {"track": track, **_held_out(prob, finals, prob.held_cars, resolve_track(track))}


def _held_out_mjx(prob: Problem, finals: dict, say) -> dict:
    """Laps on the MuJoCo multibody car (the preset, ``mjx_seeds`` sensor-noise seeds)."""
    st = prob.st
    try:
        from rrjax.dynamics.mjx_car import require_mjx

        require_mjx()
    except ImportError as e:
        say(f"held-out MJX car skipped: {e}")
        return {"skipped": str(e)}
    say(f"held-out MuJoCo multibody car ({st.mjx_seeds} sensor seeds) ...")
    return _held_out(prob, finals, st.mjx_seeds, plant="mjx")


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


def _plot_vs_wall(path, curve: dict, reference: dict):
    """Held-out lap time and crash rate of each method's best point against wall clock."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(9, 3.2))
    for m, pts in curve.items():
        w = [p["wall_s"] for p in pts]
        lt = [np.nan if p["lap_time_s"] is None else p["lap_time_s"] for p in pts]
        ax[0].plot(w, lt, "o-", ms=4, label=m)
        ax[1].plot(w, [p["crash_rate"] for p in pts], "o-", ms=4, label=m)
    if reference.get("lap_time_s") is not None:
        ax[0].axhline(reference["lap_time_s"], color="k", ls="--", lw=1,
                      label="hand-found extended")
    ax[1].axhline(reference["crash_rate"], color="k", ls="--", lw=1)
    ax[0].set_ylabel("held-out lap time [s]")
    ax[1].set_ylabel("held-out crash rate")
    for a in ax:
        a.set_xlabel("wall clock [s]")
        a.grid(alpha=0.3)
    ax[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
