"""Track bounds measured from another reference line (a raceline, a smoothed centre line).

The drivable region of a track given as a centre line ``c(s)`` with widths is the *tube*
``{p : |p - c(s*)| <= w(s*)}`` around it, ``s*`` the foot point of ``p`` and ``w`` the width
on ``p``'s side. Unlike the widths measured along the centre line's own normals, the tube is
well defined through hairpins tighter than the track is wide: there the inner offset curve
``c + w_left N`` folds over (a swallowtail beyond the centre of curvature), while the tube's
edge is the envelope of the inner wall.

:func:`rebase` measures the tube's edge along the normals of a new reference line, so an
optimisation in its curvilinear coordinates sees the real track and no fold where the new line
is smoother than the centre line. A foot point farther along the centre line than
``window_m`` from the new line's own foot point counts as outside: two legs of a track that
pass close to each other are not merged.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def _dense(track, sub: int = 4):
    s = np.arange(track.n_knots * sub) * (float(track.ds) / sub)
    p = track.evaluate(s)
    wl, wr = track.bounds_width(s)
    return (s, np.c_[np.asarray(p.x, float), np.asarray(p.y, float)], np.asarray(p.psi, float),
            np.asarray(wl, float), np.asarray(wr, float))


def tube_widths(track, x, y, psi, *, window_m: float | None = None, step: float = 0.1,
                bisections: int = 7):
    """Distances ``(w_left, w_right)`` [m] from the points ``(x, y)`` (headings ``psi``) to
    the edge of ``track``'s tube along their left and right normals.

    Each ray is marched in ``step`` increments to the first point outside the tube, then
    refined by ``bisections`` halvings (resolution ``step / 2^bisections``, 0.8 mm by default).
    Raises ``ValueError`` if a point itself lies outside the track.
    """
    s_c, c, psi_c, wl_c, wr_c = _dense(track)
    tree = cKDTree(c)
    L = float(track.length)
    w_max = float(max(wl_c.max(), wr_c.max()))
    window = 2.0 * w_max + 1.0 if window_m is None else float(window_m)
    x, y, psi = (np.asarray(a, float) for a in (x, y, psi))
    _, j0 = tree.query(np.c_[x, y])
    s_home = s_c[j0]

    def inside(px, py, home):
        d, j = tree.query(np.c_[px.ravel(), py.ravel()])
        j = j.reshape(px.shape)
        d = d.reshape(px.shape)
        ex, ey = px - c[j, 0], py - c[j, 1]
        left = -ex * np.sin(psi_c[j]) + ey * np.cos(psi_c[j]) >= 0
        w = np.where(left, wl_c[j], wr_c[j])
        gap = np.abs((s_c[j] - home + 0.5 * L) % L - 0.5 * L)
        return (d <= w) & (gap <= window)

    on_track = inside(x, y, s_home)
    if not np.all(on_track):
        i = int(np.flatnonzero(~on_track)[0])
        raise ValueError(f"rebase: point {i} ({x[i]:.3f}, {y[i]:.3f}) of the new line lies "
                         "outside the track")
    t = np.arange(1, int(np.ceil((2.0 * w_max + 0.5) / step)) + 1) * step
    out = []
    for side in (1.0, -1.0):
        nx, ny = -side * np.sin(psi), side * np.cos(psi)
        px = x[:, None] + t[None, :] * nx[:, None]
        py = y[:, None] + t[None, :] * ny[:, None]
        ok = inside(px, py, s_home[:, None])
        first_out = np.where(ok.all(axis=1), len(t) - 1, np.argmin(ok, axis=1))
        lo = np.where(first_out > 0, t[np.maximum(first_out - 1, 0)], 0.0)
        hi = t[first_out]
        for _ in range(bisections):
            mid = 0.5 * (lo + hi)
            ok = inside(x + mid * nx, y + mid * ny, s_home)
            lo, hi = np.where(ok, mid, lo), np.where(ok, hi, mid)
        out.append(lo)
    return out[0], out[1]


def rebase(track, line, *, smoothing_rms: float = 0.01, ds: float | None = None,
           name: str | None = None, index: bool = True):
    """``track``'s region as a :class:`~rrjax.track.Track` on a new reference: ``line`` (a
    Track inside it, e.g. a raceline) smoothed by ``smoothing_rms`` [m] (any smooth reference
    will do, the bounds are measured anew; a smooth one keeps the curvilinear discretisation
    accurate), with the tube's widths at its knots (spacing ``ds``, default the line's;
    ``index``: build its projection index, as in :meth:`Track.from_points`)."""
    from rrjax.track.reference_line import Track
    from rrjax.track.spline import fit_periodic

    pts = np.c_[np.asarray(line.x, float), np.asarray(line.y, float)]
    spline = fit_periodic(pts, smoothing_rms=smoothing_rms,
                          ds=float(line.ds) if ds is None else ds)
    s = np.arange(spline.n_knots) * spline.ds
    x, y = spline.evaluate(s)
    dx, dy = spline.evaluate(s, 1)
    wl, wr = tube_widths(track, x, y, np.arctan2(dy, dx))
    return Track.from_spline(spline, s, np.maximum(wl, 1e-3), np.maximum(wr, 1e-3),
                             name=name or track.name, index=index)
