"""Resolving the user's words: a track, an envelope, an MS-NN and the reference.

* :func:`resolve_track` turns a track *spec* into a :class:`~rrjax.track.Track`: a built-in
  name (``A``, ``B``), a TUM centreline CSV, a ForzaETH ``global_waypoints.json`` or a ROS
  ``map.yaml`` (+ image), with map options (driving direction, start, smoothing). Loaded
  tracks are memoised per file content and options, so a command loads each file once.
* :func:`resolve_envelope` turns an envelope spec (``cautious``, ``nominal``, ``extended`` or a
  TUM ``ggv.csv``) into a :class:`~rrjax.fbga_jax.GGV` that always has a top speed: the
  envelope's own, capped at the car's (:func:`envelope_top_speed` of the preset).
* :func:`reference` solves (and memoises by *value*: the track's arrays and the envelope's
  leaves, never by a caller's label) the raceline reference the closed loop follows.

Names are checked before any work: :func:`check_track_spec`, :func:`check_envelope_spec`.
Offline work (track fitting, the OCP) runs in float64: entry points enable ``jax_enable_x64``
(:func:`offline_precision`) before they call in here.
"""

from __future__ import annotations

from rrjax.stack.envelopes import NAMES as ENVELOPE_NAMES  # noqa: F401
from rrjax.stack.envelopes import check_envelope_spec  # noqa: F401
from rrjax.track.load import (check_track_spec, is_builtin, resolve_track,  # noqa: F401
                              track_label)

# the envelope's top speed as a share of the car's: the speed loop's headroom (the paper
# car: 4.8 of 5.0 m/s)
TOP_SPEED_SHARE = 0.96


def offline_precision() -> None:
    """Enable float64 (offline track fitting and OCPs); entry points call this first."""
    import jax

    jax.config.update("jax_enable_x64", True)


# ---------------------------------------------------------------------- envelopes
def envelope_top_speed(preset: str = "paper") -> float:
    """The envelope top speed for a vehicle preset: :data:`TOP_SPEED_SHARE` of its v_max."""
    from rrjax.dynamics import preset as vehicle_preset

    vp, _ = vehicle_preset(preset)
    return TOP_SPEED_SHARE * float(vp.v_max)


def resolve_envelope(spec, *, v_max: float | None = None, preset: str = "paper"):
    """A :class:`~rrjax.fbga_jax.GGV` with a top speed: its own capped at ``v_max``, which
    defaults to :func:`envelope_top_speed` of ``preset`` (a GGV passes through, capped)."""
    from rrjax.stack.envelopes import load_envelope

    return load_envelope(spec, envelope_top_speed(preset) if v_max is None else v_max)


# ---------------------------------------------------------------------- references
def reference(track, ggv, *, n_knots: int | None = None, vehicle=None):
    """The raceline reference of ``ggv`` on ``track`` (any spec or a Track), memoised by the
    values of both (:func:`rrjax.stack.reference.cached_reference`). With ``vehicle`` (its
    params) the line is one that car can drive: its width, its steering lock and its
    footprint in turns (:func:`rrjax.raceline.pipeline.vehicle_limits`)."""
    from rrjax.raceline.pipeline import vehicle_limits
    from rrjax.stack.reference import cached_reference

    kw = {} if vehicle is None else vehicle_limits(vehicle)
    return cached_reference(track, ggv, n_knots=n_knots, **kw)


# ---------------------------------------------------------------------- MS-NN
def resolve_msnn(spec):
    """An :class:`~rrjax.msnn.MSNN` from itself or an MS-NN directory / ``params.json``
    (:func:`rrjax.msnn.io.load`); ``None`` stays ``None`` (training a default one is
    :func:`rrjax.experiments.msnn_data.msnn_or_default`, a higher floor)."""
    from rrjax.msnn.io import load
    from rrjax.msnn.model import MSNN

    if isinstance(spec, MSNN):
        return spec
    if spec is not None:
        return load(spec)
    return None
