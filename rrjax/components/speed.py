"""The speed-source interface: the stage of the tick that plans the speed along the tracker's
horizon (the paper's offline profile and FBGA are two of them; :mod:`rrjax.stack.speed`).

A speed source gets a :class:`PlanContext` (the reference, the stack's parameters and static
config, the state estimate, its foot point, the tracker's curvature horizon, the speed to
start from and its own parameters) and returns a :class:`Plan` over the horizon's nodes. The
loop reads the plan in time: the MS-NN's windows, the speed command ``speed_preview`` ahead.

A speed source owns:

- ``init_params(vehicle, cfg)``: its traced parameters (a pytree or ``None``), held in
  :attr:`rrjax.stack.StackParams.components` under ``"velocity.NAME"``;
- ``plan(ctx)``: its arithmetic in the tick (pure jax, differentiable, NaN-free);
- ``replans``: whether it plans online (then the plan is made every ``replan_every`` ticks and
  held in between, and a replanning tick pays its compute time); False: it is read afresh
  every tick at no compute cost (an offline profile);
- ``offline``: whether it is an offline profile that ``raceline_speed = "position"`` may read
  at the car rather than ``speed_preview`` ahead;
- ``compute_mean(vehicle, planning, own)``: its mean compute time [s] on a replanning tick
  (``planning``: the tracker's figure for FBGA over its horizon);
- ``bundle_arrays(own)``: its numbers for the deploy bundle, read by its numpy twin in
  ``rrdeploy`` of the same name (``rrdeploy.speed.SpeedTwin``);
- ``tunable``: the fields of its parameters ``rrjax tune --params`` may reach.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from rrjax.numerics import safe_div


class Plan(NamedTuple):
    """The horizon's plan in the car's frame: nodes ``s (N,)`` [m] from the car, curvature,
    speed, acceleration at the nodes, arrival times ``t (N,)`` [s]."""

    s: jax.Array
    kappa: jax.Array
    v: jax.Array
    ax: jax.Array
    t: jax.Array


class PlanContext(NamedTuple):
    ref: Any            # rrjax.stack.Reference
    p: Any              # rrjax.stack.StackParams
    cfg: Any            # rrjax.stack.StackConfig (static)
    est: Any            # the state estimate (x, y, psi, v, r, ax, ay)
    s_est: jax.Array    # the estimate's foot point on the raceline [m]
    horizon: Any        # rrjax.control.tracking.CurvatureHorizon (the tracker's)
    v_start: Any        # the speed to plan from (None: the measured speed)
    own: Any            # this source's parameters or None
    detail: Any         # detail(name, {value: thunk}): the stack detail ``name``'s value


class SpeedSource:
    """Base class of a speed source (see the module)."""

    name: str = ""
    tunable: tuple = ()
    replans: bool = True
    offline: bool = False

    def init_params(self, vehicle, cfg):
        return None

    def plan(self, ctx: PlanContext) -> Plan:
        raise NotImplementedError

    def compute_mean(self, vehicle, planning, own):
        return planning

    def bundle_arrays(self, own) -> dict:
        return {}


def plan_times(s, v):
    """Arrival times along nodes ``s`` at speeds ``v`` (trapezoid, guarded at standstill)."""
    ds = jnp.diff(s)
    vs = v[:-1] + v[1:]
    ok = vs > 1e-3
    dt = safe_div(2.0 * ds, vs, ok, 2.0 * ds / 1e-3)
    return jnp.concatenate([jnp.zeros_like(s[:1]), jnp.cumsum(dt)])


def on_grid(x, h, fp):
    """Linear interpolation of node values ``fp (N,)`` at spacing ``h``, clamped at the ends.

    Written as hat-function weights (``max(0, 1 - |x/h - i|)``) contracted with ``fp``: no
    gathers, which under ``vmap`` on a CPU cost far more than the N multiply-adds.
    """
    n = fp.shape[-1]
    u = jnp.clip(x / h, 0.0, n - 1.0)
    hat = jnp.maximum(0.0, 1.0 - jnp.abs(u[..., None] - jnp.arange(n, dtype=fp.dtype)))
    return jnp.sum(hat * fp, axis=-1)
