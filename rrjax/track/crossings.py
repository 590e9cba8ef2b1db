"""Where closed polylines cross: a centre line that crosses itself (a figure 8) or a bound
that runs into another part of the track is no circuit the car can drive. Linear time: each
segment is binned by its midpoint on a grid of cells at least as large as the longest
segment, and only segments of neighbouring cells are tested (exact orientation tests)."""

from __future__ import annotations

import numpy as np


def _orient(a, b, c):
    return (b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1]) - \
        (b[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0])


def segment_crossings(p: np.ndarray, q: np.ndarray | None = None) -> np.ndarray:
    """``(K, 2)`` index pairs ``(i, j)`` of crossing segments: segment ``i`` of the closed
    polyline ``p`` (``p[i] -> p[i + 1]``, wrapping) and segment ``j`` of ``q`` (default ``p``
    itself, then ``i < j`` and segments sharing an end are left out). Proper crossings only
    (touching ends do not count)."""
    p = np.asarray(p, dtype=float)
    same = q is None
    q = p if same else np.asarray(q, dtype=float)
    a, b = p, np.roll(p, -1, axis=0)
    c, d = q, np.roll(q, -1, axis=0)
    seg = max(float(np.max(np.hypot(*(b - a).T))), float(np.max(np.hypot(*(d - c).T))), 1e-9)
    h = seg * 1.01
    lo = np.minimum(np.min(p, axis=0), np.min(q, axis=0))
    cell = lambda m: np.floor((m - lo) / h).astype(np.int64)
    cp, cq = cell(0.5 * (a + b)), cell(0.5 * (c + d))
    width = int(max(cp[:, 1].max(), cq[:, 1].max())) + 3
    key_q = (cq[:, 0] + 1) * width + (cq[:, 1] + 1)
    order = np.argsort(key_q, kind="stable")
    sorted_keys = key_q[order]
    pairs = []
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            k = (cp[:, 0] + 1 + dx) * width + (cp[:, 1] + 1 + dy)
            first = np.searchsorted(sorted_keys, k, "left")
            last = np.searchsorted(sorted_keys, k, "right")
            n = last - first
            if not n.any():
                continue
            i = np.repeat(np.arange(len(p)), n)
            offs = np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)
            j = order[np.repeat(first, n) + offs]
            pairs.append(np.stack([i, j], axis=1))
    if not pairs:
        return np.zeros((0, 2), dtype=np.int64)
    ij = np.concatenate(pairs)
    if same:
        m = len(p)
        gap = np.abs(ij[:, 0] - ij[:, 1])
        ij = ij[(ij[:, 0] < ij[:, 1]) & (gap > 1) & (gap < m - 1)]
    i, j = ij[:, 0], ij[:, 1]
    o1, o2 = _orient(a[i], b[i], c[j]), _orient(a[i], b[i], d[j])
    o3, o4 = _orient(c[j], d[j], a[i]), _orient(c[j], d[j], b[i])
    hit = (o1 * o2 < 0) & (o3 * o4 < 0)
    return ij[hit]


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
        px, py = _crossing_point(centre, centre, i, j)
        raise ValueError(f"{where}: the centre line crosses itself at ({px:.2f}, {py:.2f}) m "
                         f"(s = {s[i]:.2f} m and s = {s[j]:.2f} m); a circuit must not cross "
                         f"itself ({len(hit)} crossing(s) in all)")
    psi = np.asarray(track.psi, dtype=float)
    tangent = np.stack([np.cos(psi), np.sin(psi)], axis=1)
    normal = np.stack([-np.sin(psi), np.cos(psi)], axis=1)
    wl, wr = np.asarray(track.w_left, dtype=float), np.asarray(track.w_right, dtype=float)
    length = float(track.length)
    window = np.pi * float(max(wl.max(), wr.max()))
    # a knot of the line inside another part's corridor (further along than the window):
    # the corridors overlap (two parts of the track share ground)
    from scipy.spatial import cKDTree

    pairs = cKDTree(centre).query_pairs(float(max(wl.max(), wr.max())), output_type="ndarray")
    if pairs.size:
        pairs = np.concatenate([pairs, pairs[:, ::-1]])
        i, j = pairs[:, 0], pairs[:, 1]
        sep = np.abs(s[i] - s[j])
        sep = np.minimum(sep, length - sep)
        d = centre[j] - centre[i]
        along = np.einsum("ij,ij->i", d, tangent[i])
        across = np.einsum("ij,ij->i", d, normal[i])
        ds = length / len(s)
        inside = (sep > window) & (np.abs(along) <= ds) & (across < 0.9 * wl[i]) & \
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


def _crossing_point(p, q, i, j):
    a, b = p[i], p[(i + 1) % len(p)]
    c, d = q[j], q[(j + 1) % len(q)]
    r, s = b - a, d - c
    den = r[0] * s[1] - r[1] * s[0]
    t = ((c[0] - a[0]) * s[1] - (c[1] - a[1]) * s[0]) / den if den != 0 else 0.0
    # rounded to the printed cm, never "-0.00"
    return (round(float(a[0] + t * r[0]), 2) + 0.0, round(float(a[1] + t * r[1]), 2) + 0.0)
