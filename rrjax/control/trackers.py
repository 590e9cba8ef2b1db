"""The paper's path trackers as components (:class:`rrjax.components.tracker.Tracker`):
Pure Pursuit and the G2-clothoid controller. Both read the stack's shared look-ahead schedule
(:attr:`rrjax.stack.StackParams.lookahead`, the paper's tuned numbers) and steer by the
paper's kinematic law off their horizon (``steer`` left ``None``)."""

from __future__ import annotations

import jax.numpy as jnp

from rrjax.components.tracker import TrackContext, Tracker, TrackOut
from rrjax.control.tracking import cl_horizon, lookahead_point, measured_curvature, pp_horizon


class PurePursuit(Tracker):
    """PP: a circular arc to the raceline point ``l_d(v)`` ahead, then the raceline."""

    name = "pp"

    def track(self, ctx: TrackContext) -> TrackOut:
        est, p, ref = ctx.est, ctx.p, ctx.ref
        target = lookahead_point(ref.line, ctx.s_est, p.lookahead(est.v))
        return TrackOut(pp_horizon(ref.line, est.x, est.y, est.psi, target, ctx.s_grid))


class Clothoid(Tracker):
    """CL: the G2 clothoid from the pose and measured curvature to the look-ahead pose and
    curvature (at least ``v steer_preview / cl_preview_share`` ahead), then the raceline."""

    name = "cl"

    def track(self, ctx: TrackContext) -> TrackOut:
        est, p, ref, cfg = ctx.est, ctx.p, ctx.ref, ctx.cfg
        l_cl = p.lookahead(est.v)
        if cfg.cl_preview_share is not None:
            l_cl = jnp.maximum(l_cl, jnp.maximum(est.v, 0.0) * p.steer_preview
                               / cfg.cl_preview_share)
        target = lookahead_point(ref.line, ctx.s_est, l_cl)
        rho_meas = measured_curvature(est.r, est.v)
        return TrackOut(cl_horizon(ref.line, est.x, est.y, est.psi, rho_meas, target,
                                   ctx.s_grid))

    def compute_means(self, vehicle, own):
        return vehicle.compute_track, vehicle.compute_fbga_cl
