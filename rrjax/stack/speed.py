"""The paper's two speed sources (:mod:`rrjax.components.speed`): the offline raceline's
profile, and FBGA re-planned online over the tracker's horizon (Sec. III-B)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from rrjax.components.speed import Plan, PlanContext, SpeedSource, plan_times
from rrjax.control.tracking import tracker_only
from rrjax.fbga_jax.planner import solve_profile


# FBGA's unroll factor on a GPU where StackConfig.fbga_unroll is None: 5 ran 1.54x faster than
# the loops on an H200 (benchmarks/RESULTS.md, issue 42)
GPU_UNROLL = 5


def fbga_unrolled(cfg) -> int:
    """The unroll factor of the tick's FBGA passes (:attr:`StackConfig.fbga_unroll`; None:
    :data:`GPU_UNROLL` on a GPU, loops elsewhere)."""
    if cfg.fbga_unroll is not None:
        return int(cfg.fbga_unroll)
    return GPU_UNROLL if jax.default_backend() == "gpu" else 1


class Raceline(SpeedSource):
    """The offline profile along the horizon (scaled by ``speed_scale``), read every tick."""

    name = "raceline"
    replans = False
    offline = True

    def plan(self, ctx: PlanContext) -> Plan:
        p, ref, s_grid = ctx.p, ctx.ref, ctx.horizon.s
        v_r = p.speed_scale * ref.speed(ctx.s_est + s_grid)
        ax_r = p.speed_scale ** 2 * ref.accel(ctx.s_est + s_grid)
        return Plan(s_grid, ctx.horizon.kappa, v_r, ax_r, plan_times(s_grid, v_r))

    def compute_mean(self, vehicle, planning, own):
        return 0.0


class FBGA(SpeedSource):
    """FBGA from ``v_start`` (default the measured speed) over the curvature
    :attr:`~rrjax.stack.StackConfig.fbga_curvature` names, to the end speed
    :attr:`~rrjax.stack.StackConfig.fbga_end` names, under the stack's envelope ``p.ggv``."""

    name = "fbga"

    def plan(self, ctx: PlanContext) -> Plan:
        p, cfg, ref, hor = ctx.p, ctx.cfg, ctx.ref, ctx.horizon
        s_grid = hor.s
        steps = 8 if cfg.fbga_newton_steps is None else cfg.fbga_newton_steps
        k_f = ctx.detail("fbga_curvature", {
            "tracker+raceline": lambda: hor.kappa,
            "tracker": lambda: tracker_only(hor, cfg.horizon_m, cfg.horizon_nodes),
            "raceline": lambda: ref.line.curvature(ctx.s_est + s_grid)})
        v0 = jnp.maximum(ctx.est.v, 0.0) if ctx.v_start is None else ctx.v_start
        v_end = p.ggv.v_max
        if cfg.fbga_end == "raceline":
            v_end = jnp.minimum(p.speed_scale * ref.speed(ctx.s_est + cfg.horizon_m), v_end)
        prof = solve_profile(s_grid, k_f, v0, v_end, p.ggv, "exact", steps, fbga_unrolled(cfg))
        ax_n = jnp.concatenate([prof.ax, prof.ax[-1:]])
        v_f = jnp.where(jnp.isfinite(prof.v), prof.v, 0.0)
        return Plan(s_grid, hor.kappa, v_f, jnp.where(jnp.isfinite(ax_n), ax_n, 0.0),
                    plan_times(s_grid, v_f))
