"""A 2-D LiDAR simulated against the track's bounds: ray casting on the bound polylines near
the car, batched and jit-compiled.

The walls are the track's left and right bounds (:meth:`rrjax.track.Track.bounds`), sampled
every :attr:`LidarConfig.spacing` metres of arc length. A scan casts ``beams`` rays over the
field of view, centred on the heading, from the sensor (``x_offset`` ahead of the car's
reference point), and returns the distance to the first bound each ray crosses, capped at
``range_max``, with Gaussian noise. Only the window of bound segments from
``back * range_max`` behind to ``ahead * range_max`` ahead of the car's foot point is tested
(a ray leaves the corridor through a bound near the car; the window is checked against a
full-track ray cast in ``tests/env/test_lidar.py``), so a scan costs ``beams x window``
segment tests whatever the track's length.

Defaults are the F1TENTH car's Hokuyo UST-10LX: 1080 beams over 270 degrees (0.25 degree
steps), 0.06-10 m range (Hokuyo UST-10LX data sheet); the noise is f1tenth_gym's scan
simulator default (0.01 m standard deviation; the data sheet gives +-40 mm accuracy).
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


@dataclasses.dataclass(frozen=True)
class LidarConfig:
    """The simulated scanner (defaults: a Hokuyo UST-10LX, see the module docstring)."""

    beams: int = 1080
    fov: float = 1.5 * math.pi       # [rad] field of view, centred on the heading
    range_max: float = 10.0          # [m]
    range_min: float = 0.06          # [m]
    noise: float = 0.01              # [m] standard deviation of each range
    spacing: float = 0.2             # [m] bound polyline resolution
    x_offset: float = 0.0            # [m] sensor ahead of the car's reference point
    back: float = 1.0                # window behind the foot point [range_max]
    ahead: float = 2.0               # window ahead of the foot point [range_max]

    def __post_init__(self):
        checks = {"beams": self.beams >= 1, "fov": 0 < self.fov <= 2 * math.pi,
                  "range_max": self.range_max > self.range_min >= 0,
                  "noise": self.noise >= 0, "spacing": self.spacing > 0,
                  "back": self.back >= 0, "ahead": self.ahead > 0}
        bad = [k for k, ok in checks.items() if not ok]
        if bad:
            raise ValueError(f"LidarConfig: invalid {', '.join(bad)} ({self})")

    def angles(self) -> np.ndarray:
        """Beam angles [rad] relative to the heading, from right to left (f1tenth_gym's
        order)."""
        if self.beams == 1:
            return np.zeros(1)
        return np.linspace(-0.5 * self.fov, 0.5 * self.fov, self.beams)


class Walls(NamedTuple):
    """The bound polylines, periodically padded so that the window is one slice: row ``i``
    is bound point ``(i - back) mod M``; ``spacing`` [m] between points, ``window`` points
    per slice."""

    left: jax.Array     # (M + window, 2)
    right: jax.Array    # (M + window, 2)
    spacing: float
    n: int
    back: int
    window: int


def walls(line, cfg: LidarConfig = LidarConfig(), dtype=jnp.float32) -> Walls:
    """The bounds of ``line`` (a :class:`~rrjax.track.Track`, e.g. ``Reference.line``) as
    :class:`Walls` for :func:`scan`."""
    length = float(line.length)
    n = max(8, int(math.ceil(length / cfg.spacing)))
    h = length / n
    s = jnp.asarray(np.arange(n) * h, line.s.dtype)
    (lx, ly), (rx, ry) = line.bounds(s)
    back = int(math.ceil(cfg.back * cfg.range_max / h)) + 1
    window = min(n + 1, back + int(math.ceil(cfg.ahead * cfg.range_max / h)) + 2)
    idx = (np.arange(n + window) - back) % n
    pts = lambda x, y: jnp.asarray(np.stack([np.asarray(x), np.asarray(y)], -1)[idx], dtype)
    return Walls(pts(lx, ly), pts(rx, ry), h, n, back, window)


def ray_distances(origin, angles, segments_a, segments_b, range_max):
    """Distance along each ray ``origin + t (cos a, sin a)`` to the first of the segments
    ``a_j -> b_j`` it crosses, ``range_max`` where none within it. ``angles (B,)`` absolute
    [rad], segments ``(S, 2)``."""
    d = jnp.stack([jnp.cos(angles), jnp.sin(angles)], -1)[:, None, :]      # (B, 1, 2)
    e = (segments_b - segments_a)[None]                                       # (1, S, 2)
    w = (segments_a - origin)[None]
    cross = lambda a, b: a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    den = cross(d, e)
    ok = jnp.abs(den) > 1e-12
    den_safe = jnp.where(ok, den, 1.0)
    t = cross(w, e) / den_safe
    u = cross(w, d) / den_safe
    hit = ok & (t > 0.0) & (u >= 0.0) & (u <= 1.0)
    return jnp.minimum(jnp.min(jnp.where(hit, t, range_max), axis=-1), range_max)


def scan(w: Walls, x, y, psi, s, key, cfg: LidarConfig = LidarConfig()):
    """One scan ``(beams,)`` [m] from the car at ``(x, y, psi)`` whose foot point on the line
    is ``s`` [m] (:class:`Walls` of that line); ``key`` draws the noise (None: none)."""
    dtype = w.left.dtype
    i0 = jnp.mod(jnp.floor(s / w.spacing).astype(jnp.int32), w.n)
    left = jax.lax.dynamic_slice_in_dim(w.left, i0, w.window)
    right = jax.lax.dynamic_slice_in_dim(w.right, i0, w.window)
    a = jnp.concatenate([left[:-1], right[:-1]])
    b = jnp.concatenate([left[1:], right[1:]])
    c, sn = jnp.cos(psi), jnp.sin(psi)
    origin = jnp.stack([x + cfg.x_offset * c, y + cfg.x_offset * sn]).astype(dtype)
    angles = (psi + jnp.asarray(cfg.angles(), dtype)).astype(dtype)
    r = ray_distances(origin, angles, a, b, jnp.asarray(cfg.range_max, dtype))
    if key is not None and cfg.noise > 0:
        r = r + cfg.noise * jax.random.normal(key, r.shape, dtype)
    return jnp.clip(r, cfg.range_min, cfg.range_max)
