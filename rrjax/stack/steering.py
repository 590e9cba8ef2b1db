"""The paper's two steering laws (:mod:`rrjax.components.steering`): the kinematic law
``atan(rho L)`` read at the preview (or a tracker's own law), and the MS-NN (Sec. III-C)."""

from __future__ import annotations

import jax.numpy as jnp

from rrjax.components.speed import on_grid
from rrjax.components.steering import SteerContext, SteeringLaw
from rrjax.msnn.model import predict
from rrjax.numerics import set_index


def kinematic_angle(p, cfg, hor, v_est):
    """delta(s) = atan(rho(s) L) read where the car will be when the command takes effect
    (for CL, rho(0) is the car's own measured curvature: no feedback at s = 0)."""
    h = cfg.horizon_m / (cfg.horizon_nodes - 1)
    rho_k = on_grid(jnp.maximum(v_est, 0.0) * p.steer_preview, h, hor.kappa)
    return jnp.arctan(rho_k * p.wheelbase)


class Kinematic(SteeringLaw):
    """The tracker's own law where it has one (Stanley, MAP, MPC), else ``atan(rho L)`` at
    ``v steer_preview`` along its horizon (PP, CL: the paper's)."""

    name = "kinematic"

    def steer(self, ctx: SteerContext):
        if ctx.tracked.steer is not None:
            return ctx.tracked.steer
        return kinematic_angle(ctx.p, ctx.cfg, ctx.tracked.horizon, ctx.v_est)


class MSNN(SteeringLaw):
    """The MS-NN on the plan's windows (its first curvature the car's own, ``rho0``)."""

    name = "msnn"

    def steer(self, ctx: SteerContext):
        rho_w, v_w, _, ax_w = ctx.windows
        rho_m = set_index(rho_w, 0, ctx.tracked.horizon.rho0, axis=0)
        return predict(ctx.p.msnn, ctx.cfg.msnn, rho_m, v_w, rho_m * v_w * v_w, ax_w)

    def compute_mean(self, vehicle, own):
        return vehicle.compute_msnn
