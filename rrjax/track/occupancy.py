"""Tracks from a ROS / f1tenth occupancy map (``map.yaml`` + image), as the slam_toolbox /
map_server write them.

The free space (pixels whose occupancy is below ``free_thresh``, honouring ``negate``) is cut
to the connected region around the start point, its specks filled. The obstacles around it
are its walls: the outer wall (every obstacle reached from the image border) and the inner
walls (the enclosed holes: the infield and any islands in it). The centre line is the closed
line equidistant from both, the zero level of the difference of their distance transforms
(scipy), traced by marching squares (scikit-image) to sub-pixel precision; the widths are
the distances to each wall along it, so they never reach across the corridor at a hairpin
tighter than the half-width. Nothing is random: the same map gives the same track. The line
is fitted with :meth:`rrjax.track.Track.from_points` (smoothed by a pixel), and the widths are
read again at the fitted line's knots.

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


def _walls(region):
    """The obstacles around the free ``region`` (padded by one pixel): the outer wall (every
    obstacle reached from the image border) and the inner walls (enclosed holes)."""
    from scipy.ndimage import label

    obst = np.pad(~region, 1, constant_values=True)
    lab, _ = label(obst, structure=np.ones((3, 3), int))     # 8-connected obstacles
    outer = lab == lab[0, 0]
    return outer, obst & ~outer


def _largest(lab):
    """The largest labelled region of ``lab`` (label 0, the background, left out)."""
    sizes = np.bincount(lab.ravel())
    sizes[0] = 0
    return lab == int(np.argmax(sizes))


def _other_images(meta: dict, yaml_path) -> list:
    """Images beside the map whose free space has a closed corridor (an enclosed wall)."""
    from scipy.ndimage import label

    found = []
    folder = Path(meta["image"]).parent
    for img in sorted(folder.iterdir()):
        if img.suffix.lower() not in (".png", ".pgm", ".bmp", ".jpg", ".jpeg", ".tif") \
                or img.resolve() == Path(meta["image"]).resolve():
            continue
        try:
            free = free_space({**meta, "image": img})
        except Exception:                    # not an image we can read: not a candidate
            continue
        lab, n = label(free)
        if n == 0:
            continue
        _, inner = _walls(_largest(lab))
        if inner.sum() * meta["resolution"] ** 2 > HOLE_AREA:
            found.append(img.name)
    return found


def _centre_contour(outer, inner, res):
    """The closed line midway between the outer and the inner walls (the zero level of
    ``d_outer - d_inner``, marching squares: sub-pixel and deterministic), as (row, col) of
    the padded image, and the two distance fields [m]."""
    from scipy.ndimage import distance_transform_edt
    from skimage.measure import find_contours

    d_out = distance_transform_edt(~outer) * res
    d_in = distance_transform_edt(~inner) * res
    lines = [c for c in find_contours(d_out - d_in, 0.0) if len(c) > 3
             and np.allclose(c[0], c[-1])]
    if not lines:
        return None, d_in, d_out
    rc = max(lines, key=lambda c: float(np.sum(np.hypot(*np.diff(c, axis=0).T))))[:-1]
    return rc, d_in, d_out


def _wall_distance(d, rows, cols, res):
    """A distance field read at sub-pixel (row, col) [m]: the values are to the walls' pixel
    centres, and a wall's face is half a pixel nearer."""
    from scipy.ndimage import map_coordinates

    return map_coordinates(d, np.stack([rows, cols]), order=1, mode="nearest") - 0.5 * res


def track_from_map(yaml_path, start=(0.0, 0.0), direction: str = "ccw", every: int = 1,
                   smoothing_rms: float | None = None, ds: float = 0.05,
                   filter_m: float | None = None):
    """A :class:`~rrjax.track.Track` from ``map.yaml`` + image: the centre line of the free
    corridor through ``start`` (x, y in the map frame; the nearest centre-line point starts the
    lap), driven ``direction`` = ``"ccw"`` or ``"cw"``; every ``every``-th contour point.

    The corridor's walls are the obstacles around the free region: the outer one (reached
    from the image border) and the inner ones (enclosed: the infield, islands). The centre line
    is the closed line equidistant from both (the zero level of the difference of their
    distance transforms), and the widths are the distances to each wall along it: they never
    reach across the corridor, however tight a hairpin. The line is low-passed along its length
    (a periodic Gaussian of ``filter_m`` [m], default :data:`FILTER_PX` pixels: the digital
    walls' staircase and the kinks where the nearest wall point jumps), then fitted with
    ``smoothing_rms`` [m] (default a tenth of a pixel); the widths are measured again where
    the fitted line runs. A line whose curvature is still noise
    (:func:`curvature_noise` above :data:`NOISE_LIMIT`) is refused, saying what to change."""
    from scipy.ndimage import label

    from rrjax.track import Track

    if direction not in ("ccw", "cw"):
        raise ValueError(f"direction must be 'ccw' or 'cw', got {direction!r}")
    meta = read_map_yaml(yaml_path)
    free = free_space(meta)
    res, (ox, oy, _) = meta["resolution"], meta["origin"]
    H = free.shape[0]
    lab, _ = label(free)
    r0 = int(round(H - 0.5 - (start[1] - oy) / res))
    c0 = int(round((start[0] - ox) / res - 0.5))
    if 0 <= r0 < H and 0 <= c0 < free.shape[1] and lab[r0, c0] > 0:
        region = lab == lab[r0, c0]
    elif lab.max() == 0:
        raise FileFormatError(yaml_path, None, f"{meta['image'].name} has no free space "
                              f"(no pixel below free_thresh {meta['free_thresh']})")
    else:                                    # start off the free space: the largest region
        region = _largest(lab)
    # specks inside the corridor (sensor noise, a cone) would each bend the centre line:
    # holes smaller than HOLE_AREA are filled; the track's inner wall is far larger
    region = _fill_small_holes(region, max(1, int(HOLE_AREA / res ** 2)))
    outer, inner = _walls(region)
    rc = None
    if inner.any():
        rc, d_in, d_out = _centre_contour(outer, inner, res)
    if rc is None:
        others = _other_images(meta, yaml_path)
        hint = (f"; {', '.join(others)} in the same folder has one: point the yaml's "
                "'image:' at it" if others else
                ": the free space needs a wall all around the infield (close the openings in "
                "the map image), or use the track's centre-line file")
        raise FileFormatError(yaml_path, None, f"no closed corridor in the free space of "
                              f"{meta['image'].name}: the free region around the start "
                              f"encloses no wall (is the track closed?){hint}")
    rc = rc[::max(1, every)]
    # padded (row, col) <-> map frame
    to_xy = lambda r, c: (ox + (c - 0.5) * res, oy + (H - r + 0.5) * res)
    to_rc = lambda x, y: (H + 0.5 - (y - oy) / res, (x - ox) / res + 0.5)
    x, y = to_xy(rc[:, 0], rc[:, 1])
    area = 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)     # > 0: counter-clockwise
    if (area > 0) != (direction == "ccw"):
        x, y = x[::-1], y[::-1]
    k = int(np.argmin((x - start[0]) ** 2 + (y - start[1]) ** 2))
    x, y = np.roll(x, -k), np.roll(y, -k)
    # the inner walls are enclosed by the line: on its left when it runs counter-clockwise
    left, right = (d_in, d_out) if direction == "ccw" else (d_out, d_in)
    widths = lambda x, y: (_wall_distance(left, *to_rc(x, y), res),
                           _wall_distance(right, *to_rc(x, y), res))
    x, y = _low_pass(x, y, FILTER_PX * res if filter_m is None else filter_m, 0.5 * res)
    sm = 0.1 * res if smoothing_rms is None else smoothing_rms
    first = Track.from_points(np.c_[x, y], *widths(x, y), ds=ds, smoothing_rms=sm,
                              index=False, name=Path(yaml_path).stem)
    # the smoothed line sits up to ``sm`` off the equidistant one: the widths are measured
    # again where it runs
    wl, wr = widths(np.asarray(first.x, float), np.asarray(first.y, float))
    if min(wl.min(), wr.min()) <= 0:
        j = int(np.argmin(np.minimum(wl, wr)))
        raise FileFormatError(yaml_path, None, "the corridor is closed by a wall near "
                              f"({float(first.x[j]):.2f}, {float(first.y[j]):.2f}) m: no free "
                              "pixel between the walls there (open the gap in the map image)")
    track = first.with_widths(wl, wr)
    _check_curvature_noise(yaml_path, track)
    return track


def _low_pass(x, y, sigma_m: float, h: float):
    """The closed line (x, y) resampled every ``h`` [m] of its length and low-passed by a
    periodic Gaussian of ``sigma_m`` [m]."""
    from scipy.ndimage import gaussian_filter1d

    px, py = np.r_[x, x[:1]], np.r_[y, y[:1]]
    s = np.r_[0.0, np.cumsum(np.hypot(np.diff(px), np.diff(py)))]
    n = max(8, int(np.ceil(s[-1] / h)))
    q = np.arange(n) * (s[-1] / n)
    x, y = np.interp(q, s, px), np.interp(q, s, py)
    if sigma_m > 0:
        sig = sigma_m / (s[-1] / n)
        x, y = (gaussian_filter1d(a, sig, mode="wrap") for a in (x, y))
    return x, y


FILTER_PX = 3.0    # the centre line's low-pass along its length [pixels] (see track_from_map)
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
