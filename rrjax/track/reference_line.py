"""The closed reference line (a track's centreline or a raceline) as a JAX pytree.

Geometry is a periodic C2 cubic spline in arc length on a uniform knot grid (see
:mod:`rrjax.track.spline`); ``evaluate(s)`` is O(1): the piece index is ``floor(s / ds)``.
The Frenet projection (:meth:`Track.project`) uses a coarse spatial grid built offline: each
cell stores the knot nearest to its centre, a query looks at a fixed window of knots around it
and polishes the foot point with Newton steps on the spline, so it is O(1) per query, jit- and
vmap-able, and correct across the start/finish seam (arc length is periodic).

Conventions (docs/ARCHITECTURE.md): heading ``psi`` 0 = +x, counter-clockwise positive, wrapped to
(-pi, pi]; curvature > 0 turns left; lateral offset ``n`` > 0 to the left of the line.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from scipy.spatial import cKDTree

from rrjax.numerics import safe_div
from rrjax.track.spline import PeriodicSpline, closed_line_mask, fit_periodic

# Projection polish: Newton steps from the best knot (fixed count, no data-dependent loop).
_NEWTON_STEPS = 3


def wrap_angle(a):
    """Wrap angles to (-pi, pi]."""
    return jnp.pi - jnp.mod(jnp.pi - a, 2.0 * jnp.pi)


class FrenetPoint(NamedTuple):
    """Frenet coordinates of a query: arc length ``s`` [m] in [0, L), lateral offset ``n`` [m]
    (> 0 left), heading error ``psi - psi_ref(s)`` [rad] wrapped to (-pi, pi]."""

    s: jax.Array
    n: jax.Array
    heading_error: jax.Array


class LinePoint(NamedTuple):
    """Geometry at arc length s: position [m], heading [rad], curvature [1/m]."""

    x: jax.Array
    y: jax.Array
    psi: jax.Array
    kappa: jax.Array


@struct.dataclass
class Track:
    """A closed reference line with track bounds.

    Knot arrays have shape (N,), at ``s_i = i * length / N``; ``coef_x``/``coef_y`` are the
    (N, 4) cubic pieces in ``u = s - s_i``. ``w_left``/``w_right`` [m] are the distances from
    the line to the left/right bound along the normal, interpolated linearly between knots.
    ``grid_*`` is the coarse spatial index of the projection: ``grid_knot[i, j]`` is the
    knot nearest to the centre of cell ``(i, j)`` of size ``grid_cell`` from ``grid_origin``.
    """

    s: jax.Array
    x: jax.Array
    y: jax.Array
    psi: jax.Array
    kappa: jax.Array
    w_left: jax.Array
    w_right: jax.Array
    coef_x: jax.Array
    coef_y: jax.Array
    length: jax.Array
    grid_origin: jax.Array
    grid_cell: jax.Array
    grid_knot: jax.Array
    window: int = struct.field(pytree_node=False, default=8)
    name: str = struct.field(pytree_node=False, default="")

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_points(
        cls,
        points,
        w_left,
        w_right,
        *,
        smoothing_rms: float = 0.0,
        ds: float = 0.05,
        n_knots: int | None = None,
        name: str = "",
        index: bool = True,
    ) -> "Track":
        """Fit a track to ordered closed centreline points.

        Args:
          points: (M, 2) [m], ordered in the driving direction, closing point optional.
          w_left, w_right: (M,) distances to the bounds [m], or scalars.
          smoothing_rms: allowed RMS deviation of the line from the points [m].
          ds: knot spacing of the fitted line [m].
          n_knots: the number of knots instead (overrides ``ds``: lines of equal knot counts
            stack into one batch).
          index: build the projection's spatial index (False: a line used only for its
            geometry, e.g. inside an optimisation; :meth:`indexed` adds it later).
        """
        points = np.asarray(points, dtype=float)
        m = len(points)
        w_left = np.broadcast_to(np.asarray(w_left, dtype=float), (m,))
        w_right = np.broadcast_to(np.asarray(w_right, dtype=float), (m,))
        for label, w in (("w_left", w_left), ("w_right", w_right)):
            if not np.all(np.isfinite(w)) or np.any(w <= 0):
                raise ValueError(f"{label} must be finite and > 0 m everywhere")
        # Keep the widths of the points that survive de-duplication inside fit_periodic.
        keep = closed_line_mask(points) if points.ndim == 2 and points.shape[-1] == 2 else None
        spline = fit_periodic(points, smoothing_rms=smoothing_rms, ds=ds, n_knots=n_knots)
        return cls.from_spline(
            spline, spline.s_input, w_left[keep], w_right[keep], name=name, index=index
        )

    @classmethod
    def from_spline(
        cls, spline: PeriodicSpline, s_widths, w_left, w_right, *, name: str = "",
        index: bool = True,
    ) -> "Track":
        """Build the pytree from a fitted spline and widths given at arc lengths ``s_widths``
        (``index``: as in :meth:`from_points`)."""
        n = spline.n_knots
        s = np.arange(n) * spline.ds
        x, y = spline.evaluate(s)
        dx, dy = spline.evaluate(s, 1)
        ddx, ddy = spline.evaluate(s, 2)
        psi = np.arctan2(dy, dx)
        kappa = (dx * ddy - dy * ddx) / np.hypot(dx, dy) ** 3
        order = np.argsort(s_widths)
        sw = np.asarray(s_widths, dtype=float)[order]
        wl = np.interp(s, sw, np.asarray(w_left, dtype=float)[order], period=spline.length)
        wr = np.interp(s, sw, np.asarray(w_right, dtype=float)[order], period=spline.length)
        if index:
            origin, cell, knot, window = _build_grid(spline, x, y,
                                                     float(np.max(np.maximum(wl, wr))))
        else:                                  # no index: project() refuses (see indexed)
            origin, cell, knot, window = np.zeros(2), 0.0, np.full((1, 1), -1), 4
        return cls(
            s=jnp.asarray(s),
            x=jnp.asarray(x),
            y=jnp.asarray(y),
            psi=jnp.asarray(psi),
            kappa=jnp.asarray(kappa),
            w_left=jnp.asarray(wl),
            w_right=jnp.asarray(wr),
            coef_x=jnp.asarray(spline.coef_x),
            coef_y=jnp.asarray(spline.coef_y),
            length=jnp.asarray(spline.length),
            grid_origin=jnp.asarray(origin),
            grid_cell=jnp.asarray(cell),
            grid_knot=jnp.asarray(knot, dtype=jnp.int32),
            window=window,
            name=name,
        )

    @property
    def has_index(self) -> bool:
        return not (self.grid_knot.shape == (1, 1) and int(self.grid_knot[0, 0]) < 0)

    def indexed(self) -> "Track":
        """This track with its projection index (built if it was made with ``index=False``)."""
        if self.has_index:
            return self
        return self.with_widths(self.w_left, self.w_right)

    def with_widths(self, w_left, w_right, *, index: bool = True) -> "Track":
        """The same line with other widths [m] at its knots (``index``: as in
        :meth:`from_points`)."""
        s = np.asarray(self.s, float)
        spline = PeriodicSpline(float(self.length), np.asarray(self.coef_x, float),
                                np.asarray(self.coef_y, float), s)
        return Track.from_spline(spline, s, np.asarray(w_left, float),
                                 np.asarray(w_right, float), name=self.name, index=index)

    def astype(self, dtype) -> "Track":
        """The same track with floating leaves cast to ``dtype`` (e.g. float32 for GPU batches)."""
        cast = lambda a: a.astype(dtype) if jnp.issubdtype(a.dtype, jnp.floating) else a
        return jax.tree_util.tree_map(cast, self)

    # ------------------------------------------------------------------ geometry
    @property
    def n_knots(self) -> int:
        return self.s.shape[-1]

    @property
    def ds(self):
        return self.length / self.n_knots

    @property
    def width(self):
        """(N,) total track width ``w_left + w_right`` [m]."""
        return self.w_left + self.w_right

    def _piece(self, s):
        s = jnp.mod(s, self.length)
        i = jnp.clip(jnp.floor(s / self.ds).astype(jnp.int32), 0, self.n_knots - 1)
        return i, s - i * self.ds

    def position(self, s):
        """Position ``(x, y)`` [m] at arc length ``s`` (any shape, periodic)."""
        return _position(self, jnp.asarray(s))

    def _position(self, s):
        i, u = self._piece(s)
        return _horner(self.coef_x[i], u), _horner(self.coef_y[i], u)

    def evaluate(self, s) -> LinePoint:
        """Position, heading and curvature at arc length ``s`` (any shape, periodic).

        ``psi = atan2(y', x')``, ``kappa = (x' y'' - y' x'') / |c'|^3``.
        """
        return _evaluate(self, jnp.asarray(s))

    def _evaluate(self, s) -> LinePoint:
        i, u = self._piece(s)
        cx, cy = self.coef_x[i], self.coef_y[i]
        x, y = _horner(cx, u), _horner(cy, u)
        dx, dy = _d1(cx, u), _d1(cy, u)
        ddx, ddy = _d2(cx, u), _d2(cy, u)
        speed2 = dx * dx + dy * dy
        speed2 = jnp.where(speed2 > 1e-12, speed2, 1.0)
        kappa = (dx * ddy - dy * ddx) / (speed2 * jnp.sqrt(speed2))
        return LinePoint(x, y, jnp.arctan2(dy, dx), kappa)

    def curvature(self, s):
        """Curvature at ``s`` linear between the knots' exact values (periodic) [1/m]: the
        cheap read for long horizons; within O(ds^2) of :meth:`evaluate`'s."""
        return _curvature(self, jnp.asarray(s))

    def _curvature(self, s):
        i, u = self._piece(s)
        a = u / self.ds
        return (1 - a) * self.kappa[i] + a * self.kappa[jnp.mod(i + 1, self.n_knots)]

    def bounds_width(self, s):
        """``(w_left(s), w_right(s))`` [m], linear between knots, periodic."""
        return _bounds_width(self, jnp.asarray(s))

    def _bounds_width(self, s):
        i, u = self._piece(s)
        j = jnp.mod(i + 1, self.n_knots)
        a = u / self.ds
        wl = (1 - a) * self.w_left[i] + a * self.w_left[j]
        wr = (1 - a) * self.w_right[i] + a * self.w_right[j]
        return wl, wr

    def bounds(self, s=None):
        """Left and right bound polylines: two ``(x, y)`` pairs at ``s`` (default: the knots)."""
        return _bounds(self, self.s if s is None else jnp.asarray(s))

    def _bounds(self, s):
        p = self._evaluate(s)
        wl, wr = self._bounds_width(s)
        nx, ny = -jnp.sin(p.psi), jnp.cos(p.psi)
        return (p.x + wl * nx, p.y + wl * ny), (p.x - wr * nx, p.y - wr * ny)

    # ------------------------------------------------------------------ projection
    def project(self, x, y, psi=None) -> FrenetPoint:
        """Frenet projection ``(x, y[, psi]) -> (s, n, heading_error)``.

        Args:
          x, y: positions [m], arrays of any matching (broadcastable) shape.
          psi: optional headings [rad]; without it the heading error is that of a pose with
            ``psi = 0`` (i.e. ``-psi_ref(s)``).

        Returns:
          :class:`FrenetPoint` of the broadcast shape. ``s`` is the arc length of the foot
          point in [0, L), ``n = (p - c(s)) . N(s)`` with the left normal ``N``.

        Valid within the index grid (track bounds plus a margin of the track width); the foot
        point is the nearest one for points closer to the line than its local radius of
        curvature. Differentiable: ``dn/dp = N(s)`` and ``ds/dp = T(s) / (1 - kappa n)``
        exactly (the last Newton step carries the gradient, the earlier ones are stopped).
        """
        if not isinstance(self.grid_knot, jax.core.Tracer) and not self.has_index:
            raise ValueError(f"track {self.name!r} was built without its projection index "
                             "(index=False): use track.indexed()")
        psi = jnp.zeros(()) if psi is None else jnp.asarray(psi)
        return _project(self, jnp.asarray(x), jnp.asarray(y), psi)

    def _project(self, x, y, psi) -> FrenetPoint:
        x, y = jnp.broadcast_arrays(x, y)
        s0 = jax.lax.stop_gradient(self._coarse_foot(x, y))
        return self.project_near(x, y, s0, psi, _NEWTON_STEPS)

    def project_near(self, x, y, s_guess, psi=None, steps: int = 3) -> FrenetPoint:
        """Frenet projection started from a nearby arc length (a car's previous foot point
        advanced by ``v dt``): ``steps`` stopped Newton steps plus one differentiable one, each
        clipped to one knot spacing. O(1), no grid lookup: the closed loop's projection.
        Same outputs and gradients as :meth:`project` when ``s_guess`` is within a few knots.
        """
        psi = jnp.zeros(()) if psi is None else jnp.asarray(psi)
        s_prev = jax.lax.stop_gradient(jnp.asarray(s_guess))
        for _ in range(steps):
            s_prev = jax.lax.stop_gradient(self._newton_step(s_prev, x, y))
        s = jnp.mod(self._newton_step(s_prev, x, y), self.length)
        p = self.evaluate(s)
        n = -(x - p.x) * jnp.sin(p.psi) + (y - p.y) * jnp.cos(p.psi)
        return FrenetPoint(s, n, wrap_angle(psi - p.psi))

    def _newton_step(self, s, x, y):
        """One Newton step on ``f(s) = (p - c(s)) . c'(s) = 0``: ``f' = -|c'|^2 + (p-c).c''``."""
        i, u = self._piece(s)
        cx, cy = self.coef_x[i], self.coef_y[i]
        ex, ey = x - _horner(cx, u), y - _horner(cy, u)
        dx, dy = _d1(cx, u), _d1(cy, u)
        f = ex * dx + ey * dy
        fp = -(dx * dx + dy * dy) + ex * _d2(cx, u) + ey * _d2(cy, u)
        # 1 - kappa*n near 0 means the query sits at the centre of curvature: keep the knot.
        return s + jnp.clip(safe_div(-f, fp, fp < -1e-3), -self.ds, self.ds)

    def _coarse_foot(self, x, y):
        """Arc length of the nearest knot within the window around the cell's knot."""
        gx, gy = self.grid_knot.shape
        ix = jnp.clip(jnp.floor((x - self.grid_origin[0]) / self.grid_cell), 0, gx - 1)
        iy = jnp.clip(jnp.floor((y - self.grid_origin[1]) / self.grid_cell), 0, gy - 1)
        k0 = self.grid_knot[ix.astype(jnp.int32), iy.astype(jnp.int32)]
        offsets = jnp.arange(-self.window, self.window + 1)
        k = jnp.mod(k0[..., None] + offsets, self.n_knots)
        d2 = (self.x[k] - x[..., None]) ** 2 + (self.y[k] - y[..., None]) ** 2
        best = jnp.take_along_axis(k, jnp.argmin(d2, axis=-1)[..., None], axis=-1)[..., 0]
        return self.s[best]


# Jitted once per shape, so eager calls are fast (one compile for the whole read, not one per
# array operation: ~35 ms each, some 180 of them on a first `rrjax raceline`); inside an
# outer jit they simply inline.
_project = jax.jit(Track._project)
_position = jax.jit(Track._position)
_evaluate = jax.jit(Track._evaluate)
_curvature = jax.jit(Track._curvature)
_bounds_width = jax.jit(Track._bounds_width)
_bounds = jax.jit(Track._bounds)


def _horner(c, u):
    return ((c[..., 0] * u + c[..., 1]) * u + c[..., 2]) * u + c[..., 3]


def _d1(c, u):
    return (3.0 * c[..., 0] * u + 2.0 * c[..., 1]) * u + c[..., 2]


def _d2(c, u):
    return 6.0 * c[..., 0] * u + 2.0 * c[..., 1]


_SUB = 4  # samples of the line per knot in the offline nearest-knot searches


def _knot_of(sample, n_knots: int):
    """The knot nearest to dense sample ``sample`` (``_SUB`` samples per knot)."""
    return np.rint(sample / _SUB).astype(np.int64) % n_knots


def _nearest_knot(spline: PeriodicSpline, points: np.ndarray, tree=None):
    """Nearest knot and distance of each point (numpy, offline): a k-d tree over the line
    sampled ``_SUB`` times per knot, O((M + N) log N) for M points and N knots."""
    if tree is None:
        tree = _dense_tree(spline)
    dist, j = tree.query(np.asarray(points, dtype=float), k=1)
    return _knot_of(j, spline.n_knots), dist


def _dense_tree(spline: PeriodicSpline):
    s_dense = np.arange(spline.n_knots * _SUB) * (spline.ds / _SUB)
    xd, yd = spline.evaluate(s_dense)
    return cKDTree(np.c_[xd, yd])


def _build_grid(spline: PeriodicSpline, x, y, max_half_width: float):
    """Spatial index for the projection (numpy, offline).

    The grid covers the line's bounding box grown by the widest half-width plus 0.5 m, with
    cells of about ``2 ds`` (at most 0.2 m); each cell stores the knot nearest to its centre.
    The search window (in knots, static) is the largest index gap between a cell's knot and
    the nearest knot of its corners, over cells within the widest half-width, plus a guard: on
    the inside of a tight turn the foot point moves faster than the query by ``1/(1-kappa n)``.
    """
    margin = max_half_width + 0.5
    lo = np.array([x.min() - margin, y.min() - margin])
    hi = np.array([x.max() + margin, y.max() + margin])
    cell = float(min(0.2, max(2.0 * spline.ds, 1e-3)))
    shape = np.maximum(np.ceil((hi - lo) / cell).astype(int), 1)
    tree = _dense_tree(spline)
    n = spline.n_knots
    # Every cell first gets the sample of the line in its nearest sample-holding cell (a
    # distance transform, O(cells)); cells within reach of the line then get the exact
    # nearest sample (k-d queries on that band only). Cells farther than the widest
    # half-width need only a nearby knot: a query from there is off the track.
    from scipy.ndimage import distance_transform_edt

    idx = np.clip(np.floor((tree.data - lo) / cell).astype(np.int64), 0, shape - 1)
    owner = np.full(tuple(shape), -1, dtype=np.int64)
    owner[idx[:, 0], idx[:, 1]] = np.arange(len(idx))
    cells_away, (ii, jj) = distance_transform_edt(owner < 0, return_indices=True)
    j = owner[ii, jj].reshape(-1)
    dist = np.full(j.shape, np.inf)
    reach = max_half_width + 2.0 * cell
    near = np.flatnonzero(cells_away.reshape(-1) * cell <= reach + 1.5 * cell)
    centres = lo + cell * (np.c_[near // shape[1], near % shape[1]] + 0.5)
    dist[near], j[near] = tree.query(centres, k=1)
    knot = _knot_of(j, n).reshape(tuple(shape))
    dist = dist.reshape(tuple(shape))
    # the window: index gap between a relevant cell's knot and its corners' nearest knots
    relevant = dist <= max_half_width
    ci, cj = np.nonzero(relevant)
    # each lattice corner of a relevant cell is queried once (neighbours share corners)
    used = np.zeros(tuple(shape + 1), dtype=bool)
    for a, b in ((0, 0), (1, 0), (0, 1), (1, 1)):
        used[ci + a, cj + b] = True
    ui, uj = np.nonzero(used)
    corner_knot = np.zeros(tuple(shape + 1), dtype=np.int64)
    corner_knot[ui, uj], _ = _nearest_knot(spline, lo + cell * np.c_[ui, uj], tree=tree)
    gap = np.zeros(len(ci), dtype=np.int64)
    for a, b in ((0, 0), (1, 0), (0, 1), (1, 1)):
        d = np.abs(corner_knot[ci + a, cj + b] - knot[ci, cj]) % n
        gap = np.maximum(gap, np.minimum(d, n - d))
    worst = int(gap.max()) if len(gap) else 0
    window = int(min(max(worst + 3, 4), n // 2))
    return lo, cell, knot.astype(np.int32), window
