"""ForzaETH's MAP controller as a component: Model- and Acceleration-based Pursuit (Becker et
al., ICRA 2023; ``race_stack``'s ``controller/map``).

Pure-pursuit geometry gives the lateral acceleration that reaches the L1 point; the car's
steering lookup table (steady-state lateral acceleration over steering angle and speed, the
table ``rrjax identify --lut`` reads and fits) turns it into a steering angle::

    L1 = clip(q_l1 + m_l1 v, max(t_clip_min, sqrt(2) |n|), t_clip_max)
    eta = asin(lateral component of the chord to the L1 point / its length)
    a_lat = 2 v_lu^2 sin(eta) / L1,    delta = sign(a_lat) LUT^-1(|a_lat|, v_lu)

``v_lu`` is the offline profile's speed ``t_steer`` seconds ahead (the race_stack's
``speed_lookahead_for_steer``), the L1 point is ``L1`` metres along the raceline. Left out:
race_stack's empirical steering multipliers (acceleration, speed and ``1 + v / 10`` scalings,
tuned for their cars) and its 0.4 rad per-cycle rate clip.

The lookup table is inverted once, on the host, onto a regular grid of lateral accelerations
and speeds (:func:`invert_lut`); in the tick it is read by bilinear hat weights (no gathers).
Default table: the car's own steady states (:func:`rrjax.dynamics.lut.steady_state`, the
stack's plant model and nominal car), so MAP drives the car it was made for; a ForzaETH CSV
with :meth:`MAPParams.from_lut_file`.
"""

from __future__ import annotations

import numpy as np

import jax
import jax.numpy as jnp
from flax import struct

from rrjax.components.tracker import TrackContext, Tracker, TrackOut, arc_horizon, f64
from rrjax.control.tracking import lookahead_point, pure_pursuit

N_AY, N_V = 48, 24           # the inverted table's grid
_FOR_CAR: dict = {}          # MAPParams.for_car by car


def invert_lut(deltas, speeds, ay, n_ay: int = N_AY, n_v: int = N_V):
    """``(table (n_ay, n_v), a_max, v_lo, v_hi)``: the steering angle for lateral accelerations
    ``0..a_max`` and speeds ``v_lo..v_hi`` (regular grids) of a forward table ``ay (n, m)``
    over ``deltas (n,)`` and ``speeds (m,)``. Per speed the rising part of ``ay(delta)`` (up to
    its first peak; NaN cells ignored) is inverted, demands beyond the peak get the peak's
    angle; speeds in between are interpolated."""
    deltas, speeds, ay = (np.asarray(a, float) for a in (deltas, speeds, ay))
    cols = []
    for j in range(len(speeds)):
        a = ay[:, j]
        ok = np.isfinite(a)
        d, a = deltas[ok], a[ok]
        if len(a) < 2:
            raise ValueError(f"lookup table: speed {speeds[j]:g} m/s has fewer than 2 finite "
                             "cells")
        rise = np.r_[True, np.diff(a) > 0]
        stop = len(a) if rise.all() else int(np.argmin(rise))
        cols.append((d[:stop], a[:stop]))
    a_max = float(max(c[1][-1] for c in cols))
    if not a_max > 0:
        raise ValueError("lookup table: no positive lateral acceleration at some speed")
    grid_a = np.linspace(0.0, a_max, n_ay)
    inv = np.stack([np.interp(grid_a, a, d) for d, a in cols], axis=1)     # (n_ay, m)
    grid_v = np.linspace(speeds[0], speeds[-1], n_v)
    table = np.stack([np.interp(grid_v, speeds, inv[i]) for i in range(n_ay)])
    return table, a_max, float(speeds[0]), float(speeds[-1])


def _hat(u, n, dtype):
    u = jnp.clip(u, 0.0, n - 1.0)
    return jnp.maximum(0.0, 1.0 - jnp.abs(u - jnp.arange(n, dtype=dtype)))


@struct.dataclass
class MAPParams:
    m_l1: jax.Array         # [s] L1 distance per m/s
    q_l1: jax.Array         # [m] L1 distance at standstill
    t_clip_min: jax.Array   # [m] least L1 distance
    t_clip_max: jax.Array   # [m] largest L1 distance
    t_steer: jax.Array      # [s] the lookup speed is the profile's this far ahead
    lut: jax.Array          # (N_AY, N_V) steering angle [rad] over |a_lat|, v
    lut_a_max: jax.Array    # [m/s^2] the table's lateral-acceleration range 0..a_max
    lut_v_lo: jax.Array     # [m/s] its speed range
    lut_v_hi: jax.Array

    @classmethod
    def make(cls, table, a_max, v_lo, v_hi, m_l1=0.3, q_l1=0.5, t_clip_min=1.5,
             t_clip_max=5.0, t_steer=0.0):
        """Defaults: ForzaETH's real-car ``l1_params.yaml`` (``m_l1`` 0.3, ``q_l1`` 0.5,
        ``t_clip_min`` 1.5, ``t_clip_max`` 5.0)."""
        if not (0 < t_clip_min <= t_clip_max and m_l1 >= 0 and t_steer >= 0):
            raise ValueError("MAP needs 0 < t_clip_min <= t_clip_max, m_l1 >= 0, t_steer >= 0")
        return cls(f64(m_l1), f64(q_l1), f64(t_clip_min), f64(t_clip_max), f64(t_steer),
                   jnp.asarray(np.asarray(table, float)), f64(a_max), f64(v_lo),
                   f64(max(v_hi, v_lo + 1e-3)))

    @classmethod
    def from_lut_file(cls, path, **kw):
        """From a ForzaETH steering lookup table CSV (:func:`rrjax.dynamics.lut.read_lut`)."""
        from rrjax.dynamics.lut import read_lut

        return cls.make(*invert_lut(*read_lut(path)), **kw)

    @classmethod
    def for_car(cls, vehicle, model: str, **kw):
        """From the car's own steady states (16 angles up to its lock x 12 speeds up to its
        top speed)."""
        from rrjax.dynamics.lut import steady_state

        lock = float(vehicle.delta_max)
        deltas = np.linspace(0.0, lock, 16)
        speeds = np.linspace(0.5, max(float(vehicle.v_max), 1.0), 12)
        D, V = np.meshgrid(deltas, speeds, indexing="ij")
        with jax.default_device(jax.devices("cpu")[0]):
            ay, ok = steady_state(vehicle, model, jnp.asarray(D), jnp.asarray(V))
        ay = np.where(np.asarray(ok), np.asarray(ay, float), np.nan)
        ay[0] = 0.0                                     # straight running settles exactly
        return cls.make(*invert_lut(deltas, speeds, ay), **kw)

    def steer(self, a_lat, v):
        n_a, n_v = self.lut.shape
        dt = self.lut.dtype
        ha = _hat(jnp.abs(a_lat) / self.lut_a_max * (n_a - 1), n_a, dt)
        hv = _hat((v - self.lut_v_lo) / (self.lut_v_hi - self.lut_v_lo) * (n_v - 1), n_v, dt)
        return jnp.sign(a_lat) * jnp.sum(ha[:, None] * hv[None, :] * self.lut)


class MAP(Tracker):
    name = "map"
    tunable = ("m_l1", "q_l1", "t_clip_min", "t_steer")
    msnn = False        # its steering is the lookup table's

    def init_params(self, vehicle, cfg):
        # one steady-state table per car (every batch element of a sweep asks for it)
        key = (cfg.vehicle.model, tuple(float(np.asarray(a)) for a in
                                        jax.tree_util.tree_leaves(vehicle) if np.ndim(a) == 0))
        if key not in _FOR_CAR:
            _FOR_CAR[key] = MAPParams.for_car(vehicle, cfg.vehicle.model)
        return _FOR_CAR[key]

    def track(self, ctx: TrackContext) -> TrackOut:
        est, p, ref, c = ctx.est, ctx.p, ctx.ref, ctx.own
        v = jnp.maximum(est.v, 0.0)
        pt = ref.line.evaluate(ctx.s_est)                # the lateral error at the foot point
        n = -(est.x - pt.x) * jnp.sin(pt.psi) + (est.y - pt.y) * jnp.cos(pt.psi)
        lo = jnp.maximum(c.t_clip_min, jnp.sqrt(2.0) * jnp.abs(n))
        l1 = jnp.clip(c.q_l1 + c.m_l1 * v, lo, jnp.maximum(lo, c.t_clip_max))
        target = lookahead_point(ref.line, ctx.s_est, l1)
        dx, dy = target.x - est.x, target.y - est.y
        d2 = dx * dx + dy * dy
        ok = d2 > 1e-12
        d = jnp.sqrt(jnp.where(ok, d2, 1.0))
        sin_eta = jnp.where(ok, (-jnp.sin(est.psi) * dx + jnp.cos(est.psi) * dy) / d, 0.0)
        v_lu = p.speed_scale * ref.speed(ctx.s_est + v * c.t_steer)
        a_lat = 2.0 * v_lu * v_lu * sin_eta / l1
        delta = c.steer(a_lat, v_lu)
        rho, arc = pure_pursuit(est.x, est.y, est.psi, target)
        return TrackOut(arc_horizon(ref, ctx.s_grid, rho, arc, target.s), delta)

    def bundle_arrays(self, own) -> dict:
        return {f"map_{k}": getattr(own, k) for k in
                ("m_l1", "q_l1", "t_clip_min", "t_clip_max", "t_steer", "lut", "lut_a_max",
                 "lut_v_lo", "lut_v_hi")}
