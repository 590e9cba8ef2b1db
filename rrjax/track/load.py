"""Track specs: a built-in name (``A``, ``B``), a TUM centreline CSV, a ForzaETH
``global_waypoints.json`` or a ROS ``map.yaml`` (+ image), resolved to a
:class:`~rrjax.track.Track` in one place for every command (memoised per file content and
options, so a command loads each file once)."""

from __future__ import annotations

import hashlib
from pathlib import Path

TRACK_SUFFIXES = (".csv", ".json", ".yaml", ".yml")


def builtin_track_names() -> tuple:
    from rrjax.track.builtin_tracks import builtin_names

    return tuple(builtin_names())


def is_builtin(spec) -> bool:
    return isinstance(spec, str) and spec.upper() in builtin_track_names()


def track_label(spec) -> str:
    """How a spec is named in outputs: the built-in's upper-case name, else the path."""
    if not isinstance(spec, str):
        return getattr(spec, "name", "track")
    return spec.upper() if is_builtin(spec) else spec


def check_track_spec(spec: str) -> None:
    """Raise ``ValueError`` naming what was expected unless ``spec`` names a track."""
    if is_builtin(spec):
        return
    path = Path(spec)
    if path.is_dir():
        raise ValueError(f"{spec}: is a directory; expected a track file (a TUM centreline "
                         "CSV, a ForzaETH global_waypoints.json or a ROS map.yaml) or "
                         f"{' or '.join(builtin_track_names())}")
    if path.suffix.lower() not in TRACK_SUFFIXES:
        raise ValueError(f"unknown track {spec!r}: expected {' or '.join(builtin_track_names())}"
                         ", a TUM centreline CSV, a ForzaETH global_waypoints.json or a ROS "
                         "map.yaml")
    if not path.is_file():
        raise FileNotFoundError(f"{spec}: no such track file")


_TRACKS: dict = {}


def resolve_track(spec, *, direction: str | None = None, start=None,
                  smoothing_rms: float | None = None, index: bool = True):
    """A :class:`~rrjax.track.Track` from a spec (see the module docstring) or a Track.

    ``direction`` (``ccw``/``cw``), ``start`` (x, y) [m] and ``smoothing_rms`` [m] apply to
    map imports (the start defaults to the map origin, the direction to counter-clockwise);
    ``smoothing_rms`` also to CSV and JSON centre lines (default: interpolate). ``index=False``
    skips a centre-line file's projection index (what `rrjax track info` needs has none;
    the index takes ~1 s on a 450 m track); an indexed track already loaded is returned.
    """
    from rrjax.track.builtin_tracks import builtin
    from rrjax.track.reference_line import Track

    if isinstance(spec, Track):
        return spec
    check_track_spec(spec)
    if is_builtin(spec):
        key = (spec.upper(),)
    else:
        path = Path(spec)
        key = (str(path.resolve()), digest_file(path), direction,
               None if start is None else tuple(float(v) for v in start), smoothing_rms)
    if key in _TRACKS:
        return _TRACKS[key]
    if not index and key + ("no index",) in _TRACKS:
        return _TRACKS[key + ("no index",)]
    if is_builtin(spec):
        track = builtin(spec)
    else:
        from rrjax.track.crossings import check_track_geometry

        track = _load_track_file(Path(spec), direction, start, smoothing_rms, index)
        check_track_geometry(track, str(spec))
    # what the track was made from, the same on every machine (its arrays are computed
    # floats, which differ in the last bits across devices and jax versions): the reference
    # cache's key. On this object only: a track derived from it (Track.replace, with_widths,
    # a tree map) is a new object without it, keyed by its values.
    object.__setattr__(track, "_source", (key[0],) if is_builtin(spec) else key[1:])
    _TRACKS[key if track.has_index else key + ("no index",)] = track
    return track


def track_source(track):
    """The content key :func:`resolve_track` gave ``track`` (the built-in's name, or the file's
    digest and the import options), or ``None`` for a track made otherwise."""
    return getattr(track, "_source", None)


def track_digest(spec) -> str:
    """What a track spec's content is: the built-in's name, or the sha1 of the file's bytes
    (a map's image included)."""
    if is_builtin(spec):
        return f"builtin:{spec.upper()}"
    return digest_file(Path(spec))


def digest_file(path: Path) -> str:
    """The sha1 of a track file's bytes (for a ``map.yaml``, its image's too)."""
    h = hashlib.sha1(path.read_bytes())
    if path.suffix.lower() in (".yaml", ".yml"):       # the map image counts too
        try:
            from rrjax.track.occupancy import read_map_yaml

            h.update(Path(read_map_yaml(path)["image"]).read_bytes())
        except Exception:                              # reported by the loader itself
            pass
    return h.hexdigest()


def _load_track_file(path: Path, direction, start, smoothing_rms, index: bool = True):
    from rrjax.track.io import track_from_csv, track_from_forzaeth

    suffix = path.suffix.lower()
    if suffix in (".yaml", ".yml"):
        from rrjax.track.occupancy import track_from_map

        kw = {"direction": direction or "ccw"}
        if start is not None:
            kw["start"] = tuple(start)
        if smoothing_rms is not None:
            kw["smoothing_rms"] = smoothing_rms
        return track_from_map(path, **kw)
    if direction is not None or start is not None:
        raise ValueError(f"{path}: --direction and --start apply to map.yaml imports only "
                         "(a centre line file has its own direction and start)")
    sm = 0.0 if smoothing_rms is None else smoothing_rms
    if suffix == ".json":
        return track_from_forzaeth(path, smoothing_rms=sm, index=index)
    return track_from_csv(path, smoothing_rms=sm, index=index)
