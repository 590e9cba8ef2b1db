"""Tracks from a ROS / f1tenth occupancy map (``map.yaml`` + image), as the slam_toolbox /
map_server write them.

The free space (pixels whose occupancy is below ``free_thresh``, honouring ``negate``) is cut
to the connected region around the start point; its medial axis (scikit-image) is pruned of
spurs until one closed loop is left, ordered into a polyline from the start point in the
chosen direction, and the distance transform (scipy) gives the distance to the nearest wall
at each centre-line pixel: the half-width on both sides (``w_left = w_right``). The polyline
is fitted with :meth:`rrjax.track.Track.from_points` (smoothed by about a pixel), then each
point is moved along its normal to the middle between the walls (rays through the free
space), where the widths are measured, and the line is fitted again.

Image rows run downwards: pixel ``(row, col)`` is at ``x = origin_x + (col + 0.5) res``,
``y = origin_y + (H - row - 0.5) res`` (map_server's convention; the origin's yaw must be 0).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rrjax.track.io import FileFormatError

_REQUIRED = {"image": str, "resolution": float, "origin": list}


def read_map_yaml(path) -> dict:
    """The map's metadata, checked field by field (errors name the file and the field)."""
    import yaml

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file (ROS map.yaml)")
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as e:
        line = getattr(getattr(e, "problem_mark", None), "line", None)
        raise FileFormatError(path, None if line is None else line + 1,
                              f"not valid YAML: {e}") from None
    except UnicodeDecodeError:
        raise FileFormatError(path, None, "not text (bytes that are not UTF-8): expected a "
                              "ROS map.yaml") from None
    if not isinstance(doc, dict):
        raise FileFormatError(path, None, "expected a mapping of map_server fields")
    for key, typ in _REQUIRED.items():
        if key not in doc:
            raise FileFormatError(path, None, f"missing field {key!r} (map_server map.yaml)")
    try:
        res = float(doc["resolution"])
    except (TypeError, ValueError):
        raise FileFormatError(path, None, f"resolution must be a number, got "
                                          f"{doc['resolution']!r}") from None
    if not res > 0:
        raise FileFormatError(path, None, f"resolution must be > 0 m/pixel, got {res}")
    origin = doc["origin"]
    if not (isinstance(origin, list) and len(origin) == 3
            and all(isinstance(v, (int, float)) for v in origin)):
        raise FileFormatError(path, None, f"origin must be [x, y, yaw], got {origin!r}")
    if abs(float(origin[2])) > 1e-9:
        raise FileFormatError(path, None, f"origin yaw {origin[2]} is not supported (only 0)")
    image = Path(doc["image"])
    image = image if image.is_absolute() else path.parent / image
    return {"image": image, "resolution": res, "origin": [float(v) for v in origin],
            "negate": int(doc.get("negate", 0)),
            "occupied_thresh": float(doc.get("occupied_thresh", 0.65)),
            "free_thresh": float(doc.get("free_thresh", 0.196))}


def free_space(meta: dict) -> np.ndarray:
    """Boolean (H, W) mask of free pixels (map_server's trinary interpretation)."""
    from PIL import Image

    if not meta["image"].is_file():
        raise FileNotFoundError(f"{meta['image']}: the map image named in map.yaml is missing")
    img = np.asarray(Image.open(meta["image"]).convert("L"), dtype=float)
    occ = img / 255.0 if meta["negate"] else (255.0 - img) / 255.0
    return occ < meta["free_thresh"]


def _neighbours(mask, r, c):
    out = []
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            if (dr or dc) and 0 <= r + dr < mask.shape[0] and 0 <= c + dc < mask.shape[1] \
                    and mask[r + dr, c + dc]:
                out.append((r + dr, c + dc))
    return out


def _prune(skel):
    """Remove spurs: repeatedly delete end points (one neighbour) until none is left."""
    from scipy.ndimage import convolve

    k = np.ones((3, 3), int)
    k[1, 1] = 0
    skel = skel.copy()
    while True:
        n = convolve(skel.astype(int), k, mode="constant") * skel
        ends = skel & (n <= 1)
        if not ends.any():
            return skel
        skel[ends] = False


def _walk_loop(skel, start):
    """The skeleton loop through ``start`` as an ordered list of pixels."""
    path, prev, cur = [start], None, start
    seen = {start}
    for _ in range(skel.sum() + 1):
        nxt = [p for p in _neighbours(skel, *cur) if p != prev and p not in seen]
        if not nxt:
            break
        # prefer 4-connected steps (the skeleton's diagonal corners have both kinds)
        nxt.sort(key=lambda p: abs(p[0] - cur[0]) + abs(p[1] - cur[1]))
        prev, cur = cur, nxt[0]
        path.append(cur)
        seen.add(cur)
    return path


def track_from_map(yaml_path, start=(0.0, 0.0), direction: str = "ccw", every: int = 3,
                   smoothing_rms: float | None = None, ds: float = 0.05):
    """A :class:`~rrjax.track.Track` from ``map.yaml`` + image: the centre line of the free
    corridor through ``start`` (x, y in the map frame; the nearest centre-line point starts the
    lap), driven ``direction`` = ``"ccw"`` or ``"cw"``; every ``every``-th skeleton pixel.

    ``smoothing_rms`` [m]: of the final centre line (default a tenth of a pixel: the re-centred
    points carry pixel noise that an interpolating spline turns into curvature spikes). A
    line whose curvature is still noise (:func:`curvature_noise` above :data:`NOISE_LIMIT`)
    is refused, saying what to change."""
    from scipy.ndimage import distance_transform_edt, label
    from skimage.morphology import medial_axis

    from rrjax.track import Track

    if direction not in ("ccw", "cw"):
        raise ValueError(f"direction must be 'ccw' or 'cw', got {direction!r}")
    meta = read_map_yaml(yaml_path)
    free = free_space(meta)
    res, (ox, oy, _) = meta["resolution"], meta["origin"]
    H = free.shape[0]
    to_px = lambda x, y: (int(round(H - 0.5 - (y - oy) / res)), int(round((x - ox) / res - 0.5)))
    lab, _ = label(free)
    r0, c0 = to_px(*start)
    if 0 <= r0 < H and 0 <= c0 < free.shape[1] and lab[r0, c0] > 0:
        region = lab == lab[r0, c0]
    else:                                    # start off the free space: the largest region
        sizes = np.bincount(lab.ravel())
        sizes[0] = 0
        region = lab == int(np.argmax(sizes))
    # specks inside the corridor (sensor noise, a cone) would each put a loop in the medial
    # axis: holes smaller than HOLE_AREA are filled; the track's inner wall is far larger
    region = _fill_small_holes(region, max(1, int(HOLE_AREA / res ** 2)))
    dist = distance_transform_edt(region) * res
    skel = _prune(medial_axis(region))
    if skel.sum() < 20:
        raise FileFormatError(yaml_path, None, "no closed corridor in the free space: the map's "
                              "free region around the start has no loop (is the track closed?)")
    rows, cols = np.nonzero(skel)
    k = int(np.argmin((rows - r0) ** 2 + (cols - c0) ** 2))
    loop = _walk_loop(skel, (int(rows[k]), int(cols[k])))
    if len(loop) < 0.8 * skel.sum():
        raise FileFormatError(yaml_path, None, "the centre line of the free space is not a "
                              "single loop (several corridors, islands or an open track): pass "
                              "--start X,Y on the track, erase the islands and close the "
                              "openings in the map image, or use the track's centre-line file")
    pr = np.array(loop)[::max(1, every)]
    x = ox + (pr[:, 1] + 0.5) * res
    y = oy + (H - pr[:, 0] - 0.5) * res
    w = dist[pr[:, 0], pr[:, 1]]
    area = 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)     # > 0: counter-clockwise
    if (area > 0) != (direction == "ccw"):
        x, y, w = x[::-1], y[::-1], w[::-1]
        x, y, w = np.roll(x, 1), np.roll(y, 1), np.roll(w, 1)          # keep the start first
    sm = res if smoothing_rms is None else smoothing_rms
    first = Track.from_points(np.c_[x, y], w, w, ds=ds, smoothing_rms=sm)
    # re-centre between the walls along the normals (the digital medial axis wanders by a
    # pixel or two) and measure the two widths there
    px, py = np.asarray(first.x, float), np.asarray(first.y, float)
    psi = np.asarray(first.psi, float)
    nx, ny = -np.sin(psi), np.cos(psi)
    to_rc = lambda x, y: (np.round(H - 0.5 - (y - oy) / res).astype(int),
                          np.round((x - ox) / res - 0.5).astype(int))
    wl = _ray(region, to_rc, px, py, nx, ny, res)
    wr = _ray(region, to_rc, px, py, -nx, -ny, res)
    # pixel-quantised ray lengths: averaged over ~0.25 m along the loop
    k = max(1, int(round(0.25 / float(first.ds))))
    avg = lambda a: np.convolve(np.r_[a[-k:], a, a[:k]], np.ones(2 * k + 1) / (2 * k + 1),
                                "valid")
    shift = avg(0.5 * (wl - wr))
    half = avg(0.5 * (wl + wr))
    track = Track.from_points(np.c_[px + shift * nx, py + shift * ny], half, half, ds=ds,
                              smoothing_rms=0.1 * res if smoothing_rms is None
                              else smoothing_rms, name=Path(yaml_path).stem)
    _check_curvature_noise(yaml_path, track)
    return track


HOLE_AREA = 0.05   # [m^2] obstacles in the free space smaller than this are filled

# rms of dkappa/ds [1/m^2] above which an extracted centre line is pixel noise, not a track:
# drawn and surveyed 1:10 tracks stay below ~5 (f1tenth_racetracks, ForzaETH's waypoints)
NOISE_LIMIT = 25.0


def curvature_noise(track) -> float:
    """RMS of ``d kappa / d s`` over the knots [1/m^2]."""
    k = np.asarray(track.kappa, float)
    return float(np.sqrt(np.mean(np.diff(np.r_[k, k[:1]]) ** 2)) / float(track.ds))


def _check_curvature_noise(yaml_path, track) -> None:
    noise = curvature_noise(track)
    if noise > NOISE_LIMIT:
        w = np.asarray(track.width, float)
        raise FileFormatError(
            yaml_path, None,
            f"the centre line extracted from the map is noise, not a track: curvature up to "
            f"{float(np.max(np.abs(np.asarray(track.kappa)))):.1f} 1/m, rms dkappa/ds "
            f"{noise:.0f} 1/m^2 (a drivable line stays below {NOISE_LIMIT:.0f}); widths "
            f"{w.min():.2f}-{w.max():.2f} m. The free space around the start is probably not "
            "one closed corridor: pass --start X,Y on the track, close the map's openings, "
            "or use the track's centre-line file (CSV or global_waypoints.json)")


def _fill_small_holes(region, max_pixels: int):
    """``region`` with its enclosed holes of fewer than ``max_pixels`` pixels filled."""
    from scipy.ndimage import label

    holes, n = label(~region)
    if n == 0:
        return region
    sizes = np.bincount(holes.ravel())
    border = np.unique(np.r_[holes[0], holes[-1], holes[:, 0], holes[:, -1]])
    small = sizes < max_pixels
    small[0] = False
    small[border] = False
    return region | small[holes]


def _ray(region, to_rc, x, y, nx, ny, res, max_m=10.0):
    """Distance [m] from each point along its direction to the edge of ``region``."""
    steps = np.arange(0.0, max_m, 0.25 * res)
    out = np.full(len(x), steps[-1])
    alive = np.ones(len(x), bool)
    for t in steps:
        r, c = to_rc(x + t * nx, y + t * ny)
        inside = (r >= 0) & (r < region.shape[0]) & (c >= 0) & (c < region.shape[1])
        free = np.zeros(len(x), bool)
        free[inside] = region[r[inside], c[inside]]
        hit = alive & ~free
        out[hit] = t
        alive &= free
        if not alive.any():
            break
    return out
