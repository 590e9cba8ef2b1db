"""The paper's three g-g-v envelopes for the virtual car, and loading one by name or file.

* cautious: the paper's ellipse ``ay 3, ax +-1`` (Sec. IV-A), tracked without replanning.
* nominal / extended: the paper finds these on the car by growing the envelope until the
  closed loop fails (nominal: without velocity replanning; extended: with FBGA). The
  constants below are the ellipses whose limits match the accelerations the paper's Table IV
  reports (nominal: max |ay| ~5.9, max |ax| ~2.1; extended: max |ay| ~7.1-7.7, |ax| ~2.2-2.6
  m/s^2). ``rrjax reproduce`` re-finds both for the virtual car by a batched search over
  envelope scales (:mod:`rrjax.experiments.reproduce`); its results are what its report
  uses. They are other ellipses, named apart: ``reproduce-nominal`` and
  ``reproduce-extended`` are the search base (:data:`SEARCH_BASE`) at the scales the last
  full run found on the paper car (:data:`REPRODUCE_SCALES`; a test keeps them equal to
  that run's ``full_reference.json``).
"""

from __future__ import annotations

from pathlib import Path

from rrjax.fbga_jax import GGV

TOP_SPEED = 4.8  # [m/s], the paper's car tops out at ~4.5-5 m/s

NAMES = ("cautious", "nominal", "extended", "reproduce-nominal", "reproduce-extended")

# the conservative start of `rrjax reproduce`'s envelope search: an ellipse ay 3.5, ax
# +1.2/-1.3 m/s^2 (a little above the paper's cautious one), grown by a common scale
SEARCH_BASE = {"ax_max": 1.2, "ax_min": -1.3, "ay_max": 3.5}
# the scales of SEARCH_BASE the last full `rrjax reproduce` found on the paper car
# (rrjax/experiments/reproduce/full_reference.json, "envelopes")
REPRODUCE_SCALES = {"nominal": 1.6, "extended": 2.0}


def search_envelope(scale: float) -> GGV:
    """:data:`SEARCH_BASE` grown by ``scale``, top speed :data:`TOP_SPEED`."""
    b = SEARCH_BASE
    return GGV.ellipse(ax_max=b["ax_max"] * scale, ax_min=b["ax_min"] * scale,
                       ay_max=b["ay_max"] * scale, v_max=TOP_SPEED)


def envelope_limits(g: GGV) -> dict:
    """The envelope's limits at its first speed knot, scales and grip applied, and its top
    speed [m/s^2, m/s] (how reports and ``stages/envelopes.json`` name an envelope)."""
    return {"ay_max": float(g.ay_max[0] * g.ay_scale * g.grip),
            "ax_max": float(g.ax_max[0] * g.ax_scale * g.grip),
            "ax_min": float(g.ax_min[0] * g.ax_scale * g.grip), "v_max": float(g.v_max)}


def nominal() -> GGV:
    return GGV.ellipse(ax_max=2.0, ax_min=-2.2, ay_max=5.8, v_max=TOP_SPEED)


def extended() -> GGV:
    return GGV.ellipse(ax_max=2.5, ax_min=-2.8, ay_max=7.4, v_max=TOP_SPEED)


def check_envelope_spec(spec: str) -> None:
    """Raise ``ValueError`` naming what was expected unless ``spec`` names an envelope (one
    of :data:`NAMES` or an existing TUM ``ggv.csv``); cheap, so entry points call it before
    any work."""
    if spec in NAMES or Path(spec).is_file():
        return
    raise ValueError(f"unknown envelope {spec!r}: expected one of {', '.join(NAMES)} or a "
                     "TUM ggv.csv file")


def load_envelope(spec, v_max: float | None = None) -> GGV:
    """``cautious``, ``nominal``, ``extended``, a TUM ``ggv.csv`` file or a GGV, always with a
    top speed: its own capped at ``v_max`` (default :data:`TOP_SPEED`, the paper car's; TUM
    files and the cautious ellipse carry none of their own)."""
    import jax.numpy as jnp
    import numpy as np

    if isinstance(spec, GGV):
        g = spec
    else:
        check_envelope_spec(spec)
        named = {"cautious": GGV.cautious, "nominal": nominal, "extended": extended,
                 **{f"reproduce-{k}": (lambda s=s: search_envelope(s))
                    for k, s in REPRODUCE_SCALES.items()}}
        g = named[spec]() if spec in named else GGV.from_tum(Path(spec))
    top = TOP_SPEED if v_max is None else float(v_max)
    if not (np.isfinite(top) and top > 0):
        raise ValueError(f"envelope top speed must be a finite speed > 0 m/s, got {top}")
    if float(g.v_max) > top:
        g = g.replace(v_max=jnp.asarray(top, dtype=jnp.asarray(g.v_max).dtype))
    return g
