"""Where a track is no circuit: a centre line that crosses itself (a figure 8), or parts of
the track whose corridors overlap. Both in ~linear time on scipy's k-d tree: candidate
segment pairs are those whose midpoints lie within one longest segment of each other (two
crossing segments always do), tested exactly by orientations."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def _orient(a, b, c):
    return (b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1]) - \
        (b[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0])


def segment_crossings(p: np.ndarray) -> np.ndarray:
    """``(K, 2)`` index pairs ``i < j`` of crossing segments of the closed polyline ``p``
    (segment ``i``: ``p[i] -> p[i + 1]``, wrapping); segments sharing an end are left out,
    and only proper crossings count (touching ends do not)."""
    a = np.asarray(p, dtype=float)
    b = np.roll(a, -1, axis=0)
    reach = max(float(np.max(np.hypot(*(b - a).T))), 1e-9)
    ij = cKDTree(0.5 * (a + b)).query_pairs(reach, output_type="ndarray")
    if not ij.size:
        return np.zeros((0, 2), dtype=np.int64)
    m = len(a)
    gap = ij[:, 1] - ij[:, 0]                            # query_pairs gives i < j
    ij = ij[(gap > 1) & (gap < m - 1)]
    i, j = ij[:, 0], ij[:, 1]
    o1, o2 = _orient(a[i], b[i], a[j]), _orient(a[i], b[i], b[j])
    o3, o4 = _orient(a[j], b[j], a[i]), _orient(a[j], b[j], b[i])
    return ij[(o1 * o2 < 0) & (o3 * o4 < 0)]


def check_track_geometry(track, where: str = "track") -> None:
    """Raise ``ValueError`` saying where if the centre line of ``track`` crosses itself, or
    a bound crosses the centre line of another part of the track (the corridors overlap).
    A bound folding at a hairpin tighter than the track's half-width is left to the raceline
    (which clips it): such a bound meets its own turn's centre line (where the half-width
    passes twice the radius) within ``pi`` times the half-width along the line, so only
    crossings further apart than that (with the widest half-width) count."""
    s = np.asarray(track.s, dtype=float)
    x, y = np.asarray(track.x, dtype=float), np.asarray(track.y, dtype=float)
    centre = np.stack([x, y], axis=1)
    hit = segment_crossings(centre)
    if hit.size:
        i, j = (int(v) for v in hit[0])
        px, py = _crossing_point(centre, i, j)
        raise ValueError(f"{where}: the centre line crosses itself at ({px:.2f}, {py:.2f}) m "
                         f"(s = {s[i]:.2f} m and s = {s[j]:.2f} m); a circuit must not cross "
                         f"itself ({len(hit)} crossing(s) in all)")
    psi = np.asarray(track.psi, dtype=float)
    tangent = np.stack([np.cos(psi), np.sin(psi)], axis=1)
    normal = np.stack([-np.sin(psi), np.cos(psi)], axis=1)
    wl, wr = np.asarray(track.w_left, dtype=float), np.asarray(track.w_right, dtype=float)
    length, w_max = float(track.length), float(max(wl.max(), wr.max()))
    window = np.pi * w_max
    # a knot of the line inside another part's corridor (further along than the window):
    # the corridors overlap (two parts of the track share ground)
    pairs = cKDTree(centre).query_pairs(w_max, output_type="ndarray")
    if pairs.size:
        pairs = np.concatenate([pairs, pairs[:, ::-1]])
        i, j = pairs[:, 0], pairs[:, 1]
        sep = np.abs(s[i] - s[j])
        sep = np.minimum(sep, length - sep)
        d = centre[j] - centre[i]
        along = np.einsum("ij,ij->i", d, tangent[i])
        across = np.einsum("ij,ij->i", d, normal[i])
        inside = (sep > window) & (np.abs(along) <= float(track.ds)) & (across < 0.9 * wl[i]) & \
            (across > -0.9 * wr[i])
        if inside.any():
            k = int(np.flatnonzero(inside)[0])
            side = "left" if across[k] > 0 else "right"
            raise ValueError(
                f"{where}: the centre line at s = {s[j[k]]:.2f} m, "
                f"({x[j[k]]:.2f}, {y[j[k]]:.2f}) m, lies inside the track's {side} half at "
                f"s = {s[i[k]]:.2f} m ({abs(across[k]):.2f} m from its centre, half-width "
                f"{(wl if side == 'left' else wr)[i[k]]:.2f} m): two parts of the track "
                "overlap (widths too large for the line's geometry)")


def _crossing_point(p, i, j):
    a, b = p[i], p[(i + 1) % len(p)]
    c, d = p[j], p[(j + 1) % len(p)]
    r, s = b - a, d - c
    den = r[0] * s[1] - r[1] * s[0]
    t = ((c[0] - a[0]) * s[1] - (c[1] - a[1]) * s[0]) / den if den != 0 else 0.0
    # rounded to the printed cm, never "-0.00"
    return (round(float(a[0] + t * r[0]), 2) + 0.0, round(float(a[1] + t * r[1]), 2) + 0.0)
