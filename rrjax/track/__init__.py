"""Reference lines, the built-in Tracks A/B, Frenet projection and file formats."""

from rrjax.track.builtin_tracks import builtin, builtin_names
from rrjax.track.reference_line import FrenetPoint, LinePoint, Track, wrap_angle

__all__ = ["Track", "FrenetPoint", "LinePoint", "builtin", "builtin_names", "wrap_angle"]
