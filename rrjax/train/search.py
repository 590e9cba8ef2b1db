"""Derivative-free baselines of ``rrjax tune``, at the gradient's wall clock.

Both search the same parameters, in the same normalised coordinates ``u`` (``theta = theta0 +
sigma u``: log-scales move by ``u``, MS-NN weights by ``u`` times 5 % of their size), on the
same robust objective and the same training plants, one batched call per generation (the
population times the plants in one ``vmap``):

* ``cmaes``: CMA-ES (evosax's ``CMA_ES``, Hansen's default weights and learning rates), mean
  at ``u = 0``, initial step ``es_std``;
* ``random_dense``: uniform draws in the box ``|u_i| <= radius`` (the first generation holds
  ``u = 0``), ``DENSE_FACTOR`` times CMA-ES's population per call.

Each runs until its wall clock (compile included, as the gradient's) reaches the budget; the
best point evaluated so far is the result, and the trace (wall, best objective, best ``u``)
gives the figure of held-out quality against wall clock.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

METHODS = ("cmaes", "random_dense")
DENSE_FACTOR = 4


def population_size(dim: int) -> int:
    """Hansen's default CMA-ES population ``4 + floor(3 ln D)``."""
    return int(4 + np.floor(3 * np.log(max(dim, 1))))


def run(method: str, f_pop, dim: int, budget_s: float, *, seed: int, es_std: float,
        radius: float, say=lambda m: None, max_gens: int | None = None) -> dict:
    """Search until ``budget_s`` seconds have passed. ``f_pop(U (P, D), generation) ->
    objective (P,)`` (numpy in, numpy out; the generation picks the plants' start states, as
    the gradient's step does). Returns ``{u_best, objective, evaluations, generations, wall_s,
    trace: [{wall_s, objective, u}]}``."""
    if method not in METHODS:
        raise ValueError(f"search: unknown method {method!r}, expected one of {METHODS}")
    pop = population_size(dim)
    key = jax.random.PRNGKey(seed)
    if method == "cmaes":
        from evosax.algorithms import CMA_ES

        es = CMA_ES(population_size=pop, solution=jnp.zeros(dim, jnp.float32))
        params = es.default_params.replace(std_init=float(es_std))
        key, k0 = jax.random.split(key)
        state = es.init(k0, jnp.zeros(dim, jnp.float32), params)
        ask, tell = jax.jit(es.ask), jax.jit(es.tell)
    else:
        pop *= DENSE_FACTOR
        rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    best_j, best_u = np.inf, np.zeros(dim, np.float32)
    trace, gen, evals = [], 0, 0
    while time.perf_counter() - t0 < budget_s and (max_gens is None or gen < max_gens):
        if method == "cmaes":
            key, ka, kt = jax.random.split(key, 3)
            U, state = ask(ka, state, params)
            U = np.asarray(U)
        else:
            U = rng.uniform(-radius, radius, (pop, dim)).astype(np.float32)
            if gen == 0:
                U[0] = 0.0
        J = np.asarray(f_pop(U, gen), dtype=np.float64)
        J = np.where(np.isfinite(J), J, np.inf)
        if method == "cmaes":
            state, _ = tell(kt, jnp.asarray(U), jnp.asarray(np.minimum(J, 1e6), jnp.float32),
                            state, params)
        i = int(np.argmin(J))
        if J[i] < best_j:
            best_j, best_u = float(J[i]), U[i].copy()
        gen += 1
        evals += U.shape[0]
        wall = time.perf_counter() - t0
        trace.append({"wall_s": wall, "objective": best_j, "u": best_u.tolist()})
        say(f"  {method}: generation {gen}, {evals} evaluations, best J {best_j:+.4f} "
            f"({wall:.0f}/{budget_s:.0f} s)")
    return {"u_best": best_u.tolist(), "objective": best_j, "evaluations": evals,
            "generations": gen, "population": pop, "wall_s": time.perf_counter() - t0,
            "trace": trace}


def best_at(trace: list, wall_s: float):
    """The best ``u`` a trace held at ``wall_s`` (None before its first generation ended)."""
    u = None
    for t in trace:
        if t["wall_s"] <= wall_s:
            u = t["u"]
    return u
