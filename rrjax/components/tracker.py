"""The path-tracker interface: one stage of the tick, in the style of optax's transformations
(a component is a small object with pure functions; its numbers are a pytree the loop carries).

A tracker gets the tick's context (:class:`TrackContext`: the reference, the stack's
parameters and static config, the state estimate, its foot point on the raceline, the
horizon's arc-length grid and the tracker's *own* parameters) and returns a
:class:`TrackOut`: the curvature horizon (what FBGA plans over and the MS-NN's windows read:
the tracking curve, then the raceline) and, optionally, its own steering angle (what the
``kinematic`` steering law sends; ``None``: ``atan(rho(v steer_preview) L)`` read off the
horizon, the paper's law for PP and CL).

A tracker owns:

- ``init_params(vehicle, cfg)``: its traced parameters (any pytree of arrays, or ``None``),
  held in :attr:`rrjax.stack.StackParams.components` under its name: ``vmap`` over them,
  sweep them, tune them by gradient (``rrjax tune --params NAME.FIELD``);
- ``track(ctx)``: its arithmetic in the tick (pure jax, differentiable, NaN-free);
- ``compute_means(vehicle, own)``: the mean compute times [s] of its tick on the car's computer
  (the tracking stage, and FBGA's over its horizon), for the overrun model;
- ``bundle_arrays(own)``: its numbers for the deploy bundle (``{name: array}``, each name in
  the rrdeploy schema with its unit: the twin registers them, ``rrdeploy.twins``), read by
  its numpy twin in ``rrdeploy`` of the same name;
- ``tunable``: the fields of its parameters ``rrjax tune`` may reach.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from rrjax.control.tracking import CurvatureHorizon


class TrackContext(NamedTuple):
    ref: Any            # rrjax.stack.Reference (the raceline and its offline profile)
    p: Any              # rrjax.stack.StackParams
    cfg: Any            # rrjax.stack.StackConfig (static)
    est: Any            # the state estimate (x, y, psi, v, r, ax, ay)
    s_est: jax.Array    # the estimate's foot point on the raceline [m]
    s_grid: jax.Array   # the horizon's nodes (N,) [m] from the car
    own: Any            # this tracker's parameters (StackParams.components[name]) or None


class TrackOut(NamedTuple):
    horizon: CurvatureHorizon
    steer: jax.Array | None = None


class Tracker:
    """Base class of a path tracker (see the module). Subclasses set ``name`` (as
    registered) and implement :meth:`track`."""

    name: str = ""
    tunable: tuple = ()
    # whether the MS-NN can replace its steering (it reads the horizon's curvature)
    msnn: bool = True

    def init_params(self, vehicle, cfg):
        return None

    def track(self, ctx: TrackContext) -> TrackOut:
        raise NotImplementedError

    def compute_means(self, vehicle, own):
        """``(tracking, fbga)`` mean compute times [s] on the car's computer: by default
        Pure Pursuit's (``VehicleParams.compute_track``, ``compute_fbga_pp``)."""
        return vehicle.compute_track, vehicle.compute_fbga_pp

    def bundle_arrays(self, own) -> dict:
        return {}


def arc_horizon(ref, s_grid, rho, length, s_on_line) -> CurvatureHorizon:
    """A constant-curvature arc ``rho`` of ``length`` metres, then the raceline's curvature
    from ``s_on_line`` on (the horizon of a tracker that steers a circle: PP, Stanley, MAP)."""
    beyond = ref.line.curvature(s_on_line + jnp.maximum(s_grid - length, 0.0))
    return CurvatureHorizon(s_grid, jnp.where(s_grid < length, rho, beyond), rho, length)


def f64(a):
    """A traced scalar leaf."""
    return jnp.asarray(float(a))
