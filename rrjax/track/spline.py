"""Periodic, arc-length-parametrised cubic splines for closed reference lines (numpy, offline).

A closed line is fitted in two stages:

1. a periodic smoothing spline ``c(u) = (x(u), y(u))`` through the input points, with the
   chord length as parameter ``u``; the smoothing is set in metres: the fit is the smoothest
   periodic cubic whose RMS distance to the points (at their parameters) is at most
   ``smoothing_rms``. FITPACK's ``s`` is a bound on the *sum* of squared residuals, so
   ``s = M * smoothing_rms**2`` for ``M`` points: the same number means the same thing on a
   1:10 track and on a full-size circuit.
2. the arc length of ``c`` is integrated (Gauss-Legendre per parameter interval), the curve
   is re-sampled at ``N`` equally spaced arc lengths ``s_i = i * L / N`` and a periodic
   *interpolating* cubic spline ``(x(s), y(s))`` is fitted through those samples. That spline
   is C2 (curvature-continuous) and parametrised by arc length up to ``| |c'(s)| - 1 | ~ 1e-6``;
   heading and curvature are computed from its exact derivatives, so the residual
   non-unit speed does not bias them.

The result is stored as per-interval polynomial coefficients on the uniform knot grid, which
is what the JAX side evaluates in O(1) per query.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy import interpolate


@dataclasses.dataclass(frozen=True)
class PeriodicSpline:
    """A closed planar curve as uniform-knot cubic pieces (numpy).

    Attributes:
      length: total arc length L [m].
      coef_x, coef_y: (N, 4) coefficients, piece i is ``c0 u^3 + c1 u^2 + c2 u + c3`` with
        ``u = s - s_i`` in [0, L/N).
      s_input: (M,) arc length of each input point along the fitted line [m].
    """

    length: float
    coef_x: np.ndarray
    coef_y: np.ndarray
    s_input: np.ndarray

    @property
    def n_knots(self) -> int:
        return self.coef_x.shape[0]

    @property
    def ds(self) -> float:
        return self.length / self.n_knots

    def evaluate(self, s: np.ndarray, derivative: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Position (or its ``derivative``-th derivative) at arc lengths ``s`` (any shape)."""
        s = np.mod(np.asarray(s, dtype=float), self.length)
        i = np.minimum((s / self.ds).astype(int), self.n_knots - 1)
        u = s - i * self.ds
        return _poly(self.coef_x[i], u, derivative), _poly(self.coef_y[i], u, derivative)


def _poly(c: np.ndarray, u: np.ndarray, derivative: int) -> np.ndarray:
    c0, c1, c2, c3 = c[..., 0], c[..., 1], c[..., 2], c[..., 3]
    if derivative == 0:
        return ((c0 * u + c1) * u + c2) * u + c3
    if derivative == 1:
        return (3.0 * c0 * u + 2.0 * c1) * u + c2
    if derivative == 2:
        return 6.0 * c0 * u + 2.0 * c1
    if derivative == 3:
        return 6.0 * c0 + 0.0 * u
    raise ValueError(f"derivative must be 0..3, got {derivative}")


FINE_POINTS = 20_000


def closed_line_mask(points: np.ndarray) -> np.ndarray:
    """(M,) mask of the points a closed-line fit keeps: consecutive duplicates and a closing
    point equal to the first are dropped (so per-point data can be masked alike)."""
    keep = np.ones(len(points), dtype=bool)
    keep[1:] = np.linalg.norm(np.diff(points, axis=0), axis=1) > 1e-9
    kept = np.flatnonzero(keep)
    if kept.size > 1 and np.linalg.norm(points[kept[-1]] - points[0]) <= 1e-9:
        keep[kept[-1]] = False
    return keep


def fit_periodic(
    points: np.ndarray,
    smoothing_rms: float = 0.0,
    ds: float = 0.05,
    n_knots: int | None = None,
) -> PeriodicSpline:
    """Fit a closed, arc-length-parametrised C2 cubic spline to ordered points.

    Args:
      points: (M, 2) ordered points [m] of a closed line (a repeated closing point is allowed).
      smoothing_rms: RMS distance [m] allowed between the points and the line; 0 interpolates.
      ds: target knot spacing of the exported spline [m]; the actual spacing is ``L / N``.
      n_knots: the number of knots ``N`` instead (overrides ``ds``; equal shapes batch).

    Returns:
      The fitted :class:`PeriodicSpline`.
    """
    points = np.asarray(points, dtype=float)
    if points.ndim != 2 or points.shape[1] != 2:
        raise ValueError(f"points must have shape (M, 2), got {points.shape}")
    if not np.all(np.isfinite(points)):
        raise ValueError("points contain NaN or inf")
    if smoothing_rms < 0 or not np.isfinite(smoothing_rms):
        raise ValueError(f"smoothing_rms must be a finite distance >= 0 m, got {smoothing_rms}")
    if not ds > 0:
        raise ValueError(f"ds must be > 0 m, got {ds}")
    points = points[closed_line_mask(points)]
    m = len(points)
    if m < 4:
        raise ValueError(f"a closed line needs at least 4 distinct points, got {m}")

    closed = np.vstack([points, points[:1]])
    chord = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    u = np.concatenate([[0.0], np.cumsum(chord)])
    tck, _ = interpolate.splprep(
        [closed[:, 0], closed[:, 1]], u=u, per=1, k=3, s=m * smoothing_rms**2, quiet=1
    )

    # Arc length of the smoothing spline: 5-point Gauss-Legendre on a fine parameter grid
    # (64 intervals a point; past FINE_POINTS points 2, which keeps the memory linear at
    # ~1 kB a point, a 1e6-point line in < 2 GB: pieces that short need no more)
    n_fine = max(64 * m, 4096) if m <= FINE_POINTS else 2 * m
    u_edges = np.linspace(0.0, u[-1], n_fine + 1)
    gx, gw = np.polynomial.legendre.leggauss(5)
    mid = 0.5 * (u_edges[1:] + u_edges[:-1])
    half = 0.5 * np.diff(u_edges)
    uq = mid[:, None] + half[:, None] * gx[None, :]
    dx, dy = interpolate.splev(uq.ravel(), tck, der=1)
    speed = np.hypot(dx, dy).reshape(uq.shape)
    arc = np.concatenate([[0.0], np.cumsum((speed * gw[None, :]).sum(axis=1) * half)])
    length = float(arc[-1])

    n_knots = max(int(np.ceil(length / ds)), 8) if n_knots is None else int(n_knots)
    s_knots = np.arange(n_knots) * (length / n_knots)
    # Invert s(u) by monotone interpolation on the fine grid, then one Newton polish.
    u_knots = np.interp(s_knots, arc, u_edges)
    for _ in range(2):
        s_at = np.interp(u_knots, u_edges, arc)
        dxk, dyk = interpolate.splev(u_knots, tck, der=1)
        u_knots = u_knots - (s_at - s_knots) / np.maximum(np.hypot(dxk, dyk), 1e-12)
    xk, yk = interpolate.splev(u_knots, tck)

    s_closed = np.concatenate([s_knots, [length]])
    cs_x = interpolate.CubicSpline(s_closed, np.concatenate([xk, xk[:1]]), bc_type="periodic")
    cs_y = interpolate.CubicSpline(s_closed, np.concatenate([yk, yk[:1]]), bc_type="periodic")
    s_input = np.interp(u[:-1], u_edges, arc)
    return PeriodicSpline(
        length=length,
        coef_x=np.ascontiguousarray(cs_x.c.T),
        coef_y=np.ascontiguousarray(cs_y.c.T),
        s_input=s_input,
    )
