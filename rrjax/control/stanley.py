"""Stanley path tracking as a component (Thrun et al. 2006; Hoffmann et al., ACC 2007).

The front axle's cross-track and heading errors to the raceline, read at a preview pose (the
car ``preview`` seconds on along its path at the measured yaw rate, where the steering's dead
time and lag put it when the command acts)::

    delta = k_psi (psi_ref - psi) + atan(k(v) e / (k_soft + v))

(on a circle of curvature kappa the front axle's heading error is kappa L: the law holds the
kinematic angle with no feed-forward term; one would count the curvature twice)
``e`` the lateral offset of the preview point from the line (positive: the line is to the
left), ``k(v)`` the gain scheduled linearly from ``k_low`` at ``v_low`` to ``k_high`` at
``v_high`` (constant outside), ``k_soft`` [m/s] the softening term that keeps the law finite
and gentle at low speed. The horizon handed to FBGA and the MS-NN is the circle this angle
steers (``tan(delta) / L``) to the preview point, then the raceline.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from rrjax.components.tracker import TrackContext, Tracker, TrackOut, arc_horizon, f64

DELTA_CAP = 1.2     # [rad] the law's angle is capped here before tan() (any real lock is less)


@struct.dataclass
class StanleyParams:
    k_low: jax.Array       # [1/s] cross-track gain at and below v_low
    k_high: jax.Array      # [1/s] at and above v_high
    v_low: jax.Array       # [m/s]
    v_high: jax.Array      # [m/s]
    k_soft: jax.Array      # [m/s] softening speed
    k_psi: jax.Array       # [1] heading-error gain
    preview: jax.Array     # [s] the front axle carried this far ahead

    @classmethod
    def make(cls, k_low=4.0, k_high=2.4, v_low=1.0, v_high=5.0, k_soft=1.0, k_psi=0.6,
             preview=0.1):
        """Defaults hand-set from small grids on the paper preset with FBGA (k_low 2-8,
        k_psi 0.5-1, preview 0-0.15 s): with k_psi >= 0.8 the heading term and the steering's
        dead time oscillate on Track A (cautious); these lap Track A (cautious) and B
        (nominal) with 3.7 and 2.5 cm max deviation. ``rrjax tune --params stanley`` goes on
        from there."""
        if not (k_low >= 0 and k_high >= 0 and k_soft > 0 and preview >= 0 and v_high > v_low):
            raise ValueError("Stanley needs gains >= 0, k_soft > 0, preview >= 0, "
                             f"v_high > v_low; got {locals()}")
        return cls(*(f64(a) for a in (k_low, k_high, v_low, v_high, k_soft, k_psi, preview)))

    def gain(self, v):
        a = jnp.clip((v - self.v_low) / (self.v_high - self.v_low), 0.0, 1.0)
        return self.k_low + a * (self.k_high - self.k_low)


class Stanley(Tracker):
    name = "stanley"
    tunable = ("k_low", "k_high", "k_soft", "k_psi", "preview")

    def init_params(self, vehicle, cfg):
        return StanleyParams.make()

    def track(self, ctx: TrackContext) -> TrackOut:
        est, p, ref, c = ctx.est, ctx.p, ctx.ref, ctx.own
        v = jnp.maximum(est.v, 0.0)
        L = p.wheelbase
        # the pose ``preview`` seconds on, turning at the measured yaw rate, and its front axle
        psi_p = est.psi + est.r * c.preview
        psi_m = est.psi + 0.5 * est.r * c.preview
        xf = est.x + v * c.preview * jnp.cos(psi_m) + L * jnp.cos(psi_p)
        yf = est.y + v * c.preview * jnp.sin(psi_m) + L * jnp.sin(psi_p)
        ahead = L + v * c.preview                      # [m] along the car's path
        fp = ref.line.project_near(xf, yf, ctx.s_est + ahead, psi_p)
        delta = -c.k_psi * fp.heading_error + jnp.arctan(c.gain(v) * (-fp.n) / (c.k_soft + v))
        delta = jnp.clip(delta, -DELTA_CAP, DELTA_CAP)
        rho = jnp.tan(delta) / L
        return TrackOut(arc_horizon(ref, ctx.s_grid, rho, ahead, fp.s), delta)

    def bundle_arrays(self, own) -> dict:
        return {f"stanley_{k}": getattr(own, k) for k in
                ("k_low", "k_high", "v_low", "v_high", "k_soft", "k_psi", "preview")}
