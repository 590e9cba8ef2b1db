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


def check_spreads(spreads: dict) -> None:
    """Each spread names a vehicle parameter and is a finite relative spread >= 0
    (``ValueError`` naming the first that is not)."""
    import dataclasses
    import math

    known = {f.name for f in dataclasses.fields(VehicleParams)}
    for name, b in spreads.items():
        if name not in known:
            raise ValueError(f"{name!r} is not a vehicle parameter (one of {sorted(known)})")
        if isinstance(b, bool) or not isinstance(b, (int, float)) or not math.isfinite(b) \
                or b < 0:
            raise ValueError(f"{name}: the spread must be a finite number >= 0 (a relative "
                             f"standard deviation, 0.1 = ~10 %), got {b!r}")


def randomize(params: VehicleParams, key, spreads: dict | None = None) -> VehicleParams:
    """One randomised car (``vmap`` over keys for many); ``spreads`` checked by
    :func:`check_spreads`."""
    spreads = DEFAULT_SPREADS if spreads is None else spreads
    check_spreads(spreads)
    keys = jax.random.split(key, max(len(spreads), 1))
    changes = {}
    for k, (name, spread) in zip(keys, sorted(spreads.items())):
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
