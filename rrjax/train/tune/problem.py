"""The tuning problem: the robust objective (mean loss plus CVaR over randomised plants), its
training and held-out plants, the compiled batched closed loop it differentiates
(:class:`Problem`, reused within a process) and the tuned stack's scenario."""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np

from jax.flatten_util import ravel_pytree

from rrjax.dynamics.randomize import sample_plants
from rrjax.scenario import build
from rrjax.stack import cast_floats, rollout
from rrjax.stack.batch import batched_runner, stack_params
from rrjax.train.tune import settings as tune_settings
from rrjax.train.tune.settings import (OUTSIDE_PROBLEM, SPREADS, Tunables, TuneSettings, step_key,
                                       tuning_envelope)


def gradient_mode(n: int) -> str:
    """``"forward"`` (``jax.jacfwd``) for up to :data:`~rrjax.train.tune.settings.FWD_MAX`
    tuned scalars, else ``"reverse"`` (with ``jax.checkpoint`` over re-planning periods)."""
    return "forward" if n <= tune_settings.FWD_MAX else "reverse"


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
        self.envelope = tuning_envelope(st)
        sc = tuning_scenario(st, self.track, self.envelope, msnn)
        self.scenario = sc
        self.ref64, self.ref, self.s0 = sc.ref64, sc.ref, sc.s0
        vp = self.vp = sc.vehicle
        self.cfg_eval = sc.config
        self.cfg_train = dataclasses.replace(sc.config, n_laps=1, freeze_on_crash=False)
        self.base = sc.params
        self.t0 = Tunables.of(self.base, st.params, st.component_fields())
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
                               checkpoint=gradient_mode(theta.shape[0]) == "reverse")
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
            if gradient_mode(theta.shape[0]) == "forward":   # one tangent per parameter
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
        # the rows are made on the CPU (tiny ops: on a GPU each is a kernel launch), each
        # chunk goes to the device once (stack_params)
        with jax.default_device(jax.devices("cpu")[0]):
            host_cars, base = jax.device_get((cars, sc.params))
            for th in thetas:
                for c in range(ncar):
                    car = jax.tree_util.tree_map(lambda a: a[c], host_cars)
                    p = base.replace(vehicle=car)
                    params.append(p if th is None else self.unravel(jnp.asarray(th)).apply(p))
                    keys.append(jax.random.PRNGKey(seed + c))
        # in chunks of one size (the last one padded): one compile per scenario, whatever the
        # number of candidates (the grid, the held-out set and a resumed run share it)
        run = batched_runner(sc.config, n_ticks)
        n = len(params)
        size = self.st.eval_chunk or (32 if jax.default_backend() == "cpu" else 4096)
        chunk = size if n >= size else 1 << (n - 1).bit_length()
        parts = []
        for i in range(0, n, chunk):
            idx = [min(j, n - 1) for j in range(i, i + chunk)]
            P, K = jax.device_put((stack_params([params[j] for j in idx]),
                                   stack_params([keys[j] for j in idx])), jax.devices()[0])
            mi, _ = run(sc.ref, P, K, sc.s0)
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


def problem_for(st: TuneSettings, msnn) -> Problem:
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


def grid_point(prob: Problem, ax_scale, ay_scale, lookahead) -> np.ndarray:
    """The flat parameter vector of a search point: envelope scales and look-ahead distances
    (``(l_min, l_max)`` [m]) where tuned, the rest at the start values."""
    t = prob.t0
    if t.ggv is not None and ax_scale is not None:
        t = t.replace(ggv={"ax_scale": log32(ax_scale), "ay_scale": log32(ay_scale)})
    if t.lookahead is not None and lookahead is not None:
        t = t.replace(lookahead={"l_min": log32(lookahead[0]), "l_max": log32(lookahead[1])})
    return np.asarray(ravel_pytree(t)[0])


def log32(x):
    """log in float64, stored in float32 (the optimiser's dtype)."""
    return jnp.asarray(np.float32(np.log(float(x))))


def better(a, b) -> bool:
    """Lower crash rate first, then lower lap time."""
    if b is None:
        return True
    if a["crash_rate"] != b["crash_rate"]:
        return a["crash_rate"] < b["crash_rate"]
    la, lb = a["lap_time_s"], b["lap_time_s"]
    return lb is None or (la is not None and la < lb)

