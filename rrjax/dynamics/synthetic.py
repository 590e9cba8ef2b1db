"""Driving logs made by the plant itself, with a known answer: an identification drive
(steering sweeps and speed steps on an open floor) through :func:`rrjax.dynamics.plant.step`
and its sensors (:func:`rrjax.dynamics.plant.observe`), written in the driving-log schema
with the commanded speed. ``rrjax identify`` must recover the car that made them."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from rrjax.dynamics import plant
from rrjax.dynamics.vehicle import VehicleConfig, VehicleParams


def excitation(T: float, dt: float, seed: int = 0, v_lo: float = 1.5, v_hi: float = 4.5,
               ay_max: float = 7.0, wheelbase: float = 0.33, delta_max: float = 0.4):
    """Commands ``(steer (n,), speed (n,))`` of a ``T``-second identification drive: speed
    steps between ``v_lo`` and ``v_hi`` every 1-2.5 s, steering a sum of sweeps and random
    holds whose kinematic lateral acceleration reaches ``ay_max`` (past the tyres' linear
    range, so grip and tyre shape are both visible)."""
    rng = np.random.default_rng(seed)
    n = int(round(T / dt))
    t = dt * np.arange(n)
    speed = np.empty(n)
    k = 0
    while k < n:
        hold = int(rng.uniform(1.0, 2.5) / dt)
        speed[k:k + hold] = rng.uniform(v_lo, v_hi)
        k += hold
    knots = np.arange(0.0, T + 0.4, 0.4)
    holds = np.interp(t, knots, rng.uniform(-1, 1, knots.size))
    shape = 0.55 * np.sin(2 * np.pi * 0.35 * t) + 0.3 * np.sin(2 * np.pi * 1.1 * t + 1.0) + \
        0.45 * holds
    # scale so that v^2 tan(delta) / L reaches about ay_max at the commanded speed
    lim = np.arctan(ay_max * wheelbase / np.maximum(speed, 0.5) ** 2)
    steer = np.clip(shape, -1, 1) * np.minimum(lim, delta_max)
    return steer, speed


def simulated_log(p: VehicleParams, config: VehicleConfig, steer, speed, seed: int = 0,
                  v0: float = 1.5, source: str = "synthetic"):
    """The :class:`~rrjax.msnn.DriveLog` the sensors of car ``p`` record while it follows
    the commands (one row per tick: what the stack measured, the commands it sent)."""
    from rrjax.msnn.logs import DriveLog

    steer = jnp.asarray(steer)
    speed = jnp.asarray(speed)
    st = plant.init(p, jnp.array([0.0, 0.0, 0.0, v0]), config)
    keys = jax.random.split(jax.random.PRNGKey(seed), steer.shape[0])

    def body(s, x):
        k, u_s, u_v = x
        est = plant.observe(p, s, k, config)
        s = plant.step(p, s, plant.Command(u_s, u_v), None, config)
        return s, jnp.stack(list(est))

    _, z = jax.jit(lambda s0: jax.lax.scan(body, s0, (keys, steer, speed)))(st)
    z = np.asarray(z, float)
    t = config.dt * np.arange(z.shape[0])
    return DriveLog(t=t, x=z[:, 0], y=z[:, 1], psi=z[:, 2], v=z[:, 3], r=z[:, 4], ax=z[:, 5],
                    ay=z[:, 6], steer_cmd=np.asarray(steer, float),
                    v_cmd=np.asarray(speed, float), source=source)
