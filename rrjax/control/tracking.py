"""Geometric path tracking: look-ahead schedules, Pure Pursuit (PP), the G2-clothoid
controller (CL), kinematic steering, and the curvature horizon handed to FBGA.

Paper (Piccinini et al. 2026, Sec. III-A):

* PP connects the pose ``[x, y, psi]`` to the look-ahead point ``[x_l, y_l]`` with a circular
  arc: ``rho = 2 sin(lambda) / d``, ``lambda`` the angle between the heading and the chord to
  the point, ``d`` the chord length (= ``l_d`` when the point is chosen at distance ``l_d``;
  here it is chosen by arc length ``l_d`` along the raceline, so the chord is used, which makes
  the arc exact: on a circle PP returns the circle's curvature).
* CL connects ``[x, y, psi, rho]`` to ``[x_l, y_l, psi_l, rho_l]`` with the 3-arc G2 clothoid.
* steering, kinematic: ``delta = atan(rho_0 L)`` (L the wheelbase).

The tracking curve's curvature is continued by the raceline's beyond the look-ahead point, up
to the planning horizon ``H`` (metres): that profile is what FBGA replans over.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from rrjax.components.speed import on_grid
from rrjax.control.clothoid import g2
from rrjax.numerics import safe_div


@struct.dataclass
class LookaheadSchedule:
    """Speed-dependent look-ahead ``l_d(v)``: ``l_min`` below ``v_low``, linear to ``l_max``
    at ``v_high``, and above ``v_high`` a constant look-ahead *time* ``l_max / v_high``
    (``l_d = l_max v / v_high``: the paper gives the ranges tuned up to Track A's speeds; a
    look-ahead frozen at ``l_max`` shrinks in time as the car gets faster, and with the
    actuator's ~0.2 s delay PP oscillates through quick chicanes at 4.8 m/s). All traced
    leaves, so they can be tuned."""

    l_min: jax.Array
    l_max: jax.Array
    v_low: jax.Array
    v_high: jax.Array

    @classmethod
    def make(cls, l_min, l_max, v_low=1.0, v_high=4.0):
        if not (0 < l_min <= l_max):
            raise ValueError(f"look-ahead needs 0 < l_min <= l_max, got {l_min}, {l_max}")
        if not (0 <= v_low < v_high):
            raise ValueError(f"look-ahead needs 0 <= v_low < v_high, got {v_low}, {v_high}")
        f = lambda a: jnp.asarray(float(a))
        return cls(f(l_min), f(l_max), f(v_low), f(v_high))

    @classmethod
    def pp_paper(cls):
        """PP in the paper: 0.8-1.4 m."""
        return cls.make(0.8, 1.4)

    @classmethod
    def cl_paper(cls):
        """CL in the paper: 1.0-1.4 m."""
        return cls.make(1.0, 1.4)

    def __call__(self, v):
        a = jnp.clip((v - self.v_low) / (self.v_high - self.v_low), 0.0, 1.0)
        ramp = self.l_min + a * (self.l_max - self.l_min)
        return jnp.where(v > self.v_high, self.l_max * v / self.v_high, ramp)


class TrackingTarget(NamedTuple):
    """The look-ahead point on the raceline: arc length, pose and curvature."""

    s: jax.Array
    x: jax.Array
    y: jax.Array
    psi: jax.Array
    kappa: jax.Array


def lookahead_point(raceline, s_projected, l_d) -> TrackingTarget:
    """The raceline point ``l_d`` metres (by arc length) ahead of the projected position."""
    s = jnp.mod(s_projected + l_d, raceline.length)
    p = raceline.evaluate(s)
    return TrackingTarget(s, p.x, p.y, p.psi, p.kappa)


def measured_curvature(yaw_rate, v, v_min=0.5):
    """``rho = r / v`` with the speed floored at ``v_min`` (guarded before dividing)."""
    return yaw_rate / jnp.maximum(v, v_min)


def kinematic_steering(rho, wheelbase):
    """``delta = atan(rho L)`` [rad]."""
    return jnp.arctan(rho * wheelbase)


def pure_pursuit(x, y, psi, target: TrackingTarget):
    """PP curvature ``2 sin(lambda) / d`` and the arc length of the PP arc to the point.

    Returns ``(rho, arc_length)``; ``arc_length = d lambda / sin(lambda)`` (-> ``d`` as
    ``lambda -> 0``), both finite for a point at the car (then ``rho = 0``).
    """
    dx, dy = target.x - x, target.y - y
    d2 = dx * dx + dy * dy
    ok = d2 > 1e-12
    d = jnp.sqrt(jnp.where(ok, d2, 1.0))
    lam = jnp.arctan2(dy, dx) - psi
    lam = jnp.arctan2(jnp.sin(lam), jnp.cos(lam))
    rho = jnp.where(ok, 2.0 * jnp.sin(lam) / d, 0.0)
    sinc = safe_div(jnp.sin(lam), lam, jnp.abs(lam) > 1e-6, 1.0 - lam * lam / 6.0)
    arc = jnp.where(ok, d / jnp.where(jnp.abs(sinc) > 1e-9, sinc, 1e-9), 0.0)
    return rho, arc


def clothoid_tracking(x, y, psi, rho, target: TrackingTarget):
    """CL: the G2 clothoid from ``[x, y, psi, rho]`` to the look-ahead pose and curvature."""
    return g2(x, y, psi, rho, target.x, target.y, target.psi, target.kappa)


class CurvatureHorizon(NamedTuple):
    """Curvature ``kappa (N,)`` at arc lengths ``s (N,)`` along the tracking curve then the
    raceline; ``rho0`` is the curvature at the car (the kinematic steering's input)."""

    s: jax.Array
    kappa: jax.Array
    rho0: jax.Array
    length: jax.Array          # arc length of the tracking curve itself [m]


def pp_horizon(raceline, x, y, psi, target: TrackingTarget, s_grid) -> CurvatureHorizon:
    """PP arc (constant ``rho``) up to the look-ahead point, then the raceline's curvature."""
    rho, arc = pure_pursuit(x, y, psi, target)
    beyond = raceline.curvature(target.s + jnp.maximum(s_grid - arc, 0.0))
    return CurvatureHorizon(s_grid, jnp.where(s_grid < arc, rho, beyond), rho, arc)


def cl_horizon(raceline, x, y, psi, rho, target: TrackingTarget, s_grid) -> CurvatureHorizon:
    """CL clothoid's piecewise-linear curvature up to the look-ahead point, then the raceline's.

    If the G2 solve fails (``ok`` False) the PP arc is used instead, so the horizon stays
    finite and physical.
    """
    curve = clothoid_tracking(x, y, psi, rho, target)
    rho_pp, arc_pp = pure_pursuit(x, y, psi, target)
    ok = curve.ok
    length = jnp.where(ok, curve.total_length, arc_pp)
    near = jnp.where(ok, curve.kappa(s_grid), rho_pp)
    # one raceline lookup for whichever curve is used (the same values as two and a select)
    beyond = raceline.curvature(target.s + jnp.maximum(s_grid - length, 0.0))
    return CurvatureHorizon(s_grid, jnp.where(s_grid < length, near, beyond),
                            jnp.where(ok, curve.kappa0[0], rho_pp), length)


def tracker_only(hor: CurvatureHorizon, horizon_m: float, nodes: int):
    """The tracking curve alone: its last node (strictly before the curve's end, where the
    horizon switches to the raceline) held to the horizon's end (``nodes`` nodes over
    ``horizon_m`` metres)."""
    h = horizon_m / (nodes - 1)
    idx = jnp.clip(jnp.ceil(hor.length / h) - 1.0, 0.0, nodes - 1.0)
    return jnp.where(hor.s < hor.length, hor.kappa, on_grid(idx * h, h, hor.kappa))
