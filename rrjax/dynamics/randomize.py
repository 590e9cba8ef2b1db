"""Domain randomisation: plausible cars around a nominal one, from an explicit key.

Each randomised field is scaled by ``exp(spread * N(0, 1))`` (log-normal: always positive,
median the nominal value); ``spread`` is the relative standard deviation (0.1 = ~10 %).
Defaults cover what the MS-NN and the tuning must be robust to: grip, mass and inertia, the
steering lag, the tyre stiffness.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from rrjax.dynamics.vehicle import VehicleParams

DEFAULT_SPREADS = {"mu": 0.05, "m": 0.05, "Iz": 0.08, "steer_tau": 0.15, "B_f": 0.08,
                   "B_r": 0.08}


def randomize(params: VehicleParams, key, spreads: dict | None = None) -> VehicleParams:
    """One randomised car (``vmap`` over keys for many)."""
    spreads = DEFAULT_SPREADS if spreads is None else spreads
    unknown = [k for k in spreads if not hasattr(params, k)]
    if unknown:
        raise ValueError(f"randomize: unknown vehicle parameter(s) {unknown}")
    keys = jax.random.split(key, max(len(spreads), 1))
    changes = {}
    for k, (name, spread) in zip(keys, sorted(spreads.items())):
        if spread < 0:
            raise ValueError(f"randomize: spread of {name} must be >= 0, got {spread}")
        base = getattr(params, name)
        changes[name] = base * jnp.exp(spread * jax.random.normal(k, jnp.shape(base), base.dtype))
    return params.replace(**changes)


def sample_plants(params: VehicleParams, key, n: int, spreads: dict | None = None,
                  include_nominal: bool = True) -> VehicleParams:
    """``n`` cars stacked on a leading axis; the first is the nominal one if asked."""
    cars = jax.vmap(lambda k: randomize(params, k, spreads))(jax.random.split(key, n))
    if include_nominal:
        nominal = jax.tree_util.tree_map(lambda a: jnp.asarray(a)[None], params)
        cars = jax.tree_util.tree_map(lambda c, a: c.at[0].set(a[0].astype(c.dtype)), cars,
                                      nominal)
    return cars
