"""The deploy bundle's schema: every array by name, with its unit, shape and when it is
present. The one definition both sides use: rrjax's writer (``rrjax export``) imports it, and
:func:`rrdeploy.bundle.load_bundle` checks bundles against it. numpy-only.

A bundle is a directory with ``manifest.json`` (``schema_version``, units, the stack
description, each array's shape, dtype and sha256) and ``arrays.npz`` (float64 arrays named
as below). Version 1 bundles packed scalars into vectors by position (``lookahead``,
``vehicle``, ``ggv_scalars``); :func:`upgrade` names them.
"""

from __future__ import annotations

import numpy as np

SCHEMA_VERSION = 2

# name: (unit, shape, present when, meaning). shape: "N" raceline knots, "N-1,4" cubic
# segments, "G" envelope speed knots, "k" handling-diagram terms, "n,w+1" FIR taps, "n" gates,
# "" a scalar. present: "always", or the stack choice that needs it.
ARRAYS = {
    "line_coef_x": ("m", "N,4", "always", "raceline x(s) cubic coefficients per knot interval"),
    "line_coef_y": ("m", "N,4", "always", "raceline y(s) cubic coefficients per knot interval"),
    "line_kappa": ("1/m", "N", "always", "raceline curvature at the knots"),
    "line_w_left": ("m", "N", "always", "distance from the raceline to the left bound"),
    "line_w_right": ("m", "N", "always", "distance from the raceline to the right bound"),
    "line_length": ("m", "", "always", "raceline length (closed)"),
    "profile_v": ("m/s", "N", "always", "offline speed profile at the knots"),
    "profile_ax": ("m/s^2", "N", "always", "offline longitudinal acceleration at the knots"),
    "lookahead_l_min": ("m", "", "always", "look-ahead distance at and below v_low"),
    "lookahead_l_max": ("m", "", "always", "look-ahead distance at and above v_high"),
    "lookahead_v_low": ("m/s", "", "always", "speed where the look-ahead starts to grow"),
    "lookahead_v_high": ("m/s", "", "always", "speed where the look-ahead reaches l_max"),
    "wheelbase": ("m", "", "always", "the controller's wheelbase L (kinematic steering)"),
    "delta_max": ("rad", "", "always", "steering lock"),
    "v_top": ("m/s", "", "always", "the car's top speed (speed commands are capped at it)"),
    "steer_preview": ("s", "", "always", "kinematic steering reads rho(s) at s = v steer_preview"),
    "speed_preview": ("s", "", "always", "the speed command is the plan speed this far ahead"),
    "speed_scale": ("1", "", "always", "scale of the offline speed profile"),
    "ggv_v_grid": ("m/s", "G", "fbga", "envelope speed knots"),
    "ggv_ax_max": ("m/s^2", "G", "fbga", "traction limit at the speed knots"),
    "ggv_ax_min": ("m/s^2", "G", "fbga", "braking limit at the speed knots (negative)"),
    "ggv_ay_max": ("m/s^2", "G", "fbga", "lateral limit at the speed knots"),
    "ggv_p_acc": ("1", "", "fbga", "traction-side exponent (2 ellipse, inf box)"),
    "ggv_p_brk": ("1", "", "fbga", "braking-side exponent (2 ellipse, inf box)"),
    "ggv_grip": ("1", "", "fbga", "grip factor on every limit"),
    "ggv_ax_scale": ("1", "", "fbga", "scale of the longitudinal limits"),
    "ggv_ay_scale": ("1", "", "fbga", "scale of the lateral limit"),
    "ggv_v_max": ("m/s", "", "fbga", "the envelope's top speed"),
    "msnn_hd": ("mixed", "k", "msnn", "handling-diagram coefficients (q0 qv qx s0 sv sx | A)"),
    "msnn_taps": ("1", "n,w+1", "msnn", "FIR taps per speed gate"),
    "msnn_centres": ("m/s", "n", "msnn", "speed-gate centres"),
}

UNITS = {"length": "m", "angle": "rad", "speed": "m/s", "acceleration": "m/s^2", "time": "s",
         "heading": "0 = +x, counter-clockwise"}

# version 1 packed these vectors by position
_V1_PACKED = {
    "lookahead": ("lookahead_l_min", "lookahead_l_max", "lookahead_v_low", "lookahead_v_high"),
    "vehicle": ("wheelbase", "delta_max", "v_top", "steer_preview", "speed_preview",
                "speed_scale"),
    "ggv_scalars": ("ggv_p_acc", "ggv_p_brk", "ggv_grip", "ggv_ax_scale", "ggv_ay_scale",
                    "ggv_v_max"),
}


def expected(stack: dict) -> list:
    """The array names a bundle of ``stack`` (its ``velocity`` and ``steering``) holds."""
    on = {"always", stack.get("velocity"), stack.get("steering")}
    return [k for k, (_, _, when, _) in ARRAYS.items() if when in on]


def check(arrays: dict, stack: dict, where: str = "bundle") -> None:
    """Raise ``ValueError`` naming each array missing, unknown or of a scalar/vector mix-up."""
    want = set(expected(stack))
    missing = sorted(want - set(arrays))
    unknown = sorted(set(arrays) - want)
    if missing or unknown:
        raise ValueError(f"{where}: arrays {missing} missing, {unknown} not in schema "
                         f"{SCHEMA_VERSION} for a {stack.get('steering')} / "
                         f"{stack.get('velocity')} stack")
    for k in want:
        scalar = ARRAYS[k][1] == ""
        if scalar != (np.ndim(arrays[k]) == 0):
            raise ValueError(f"{where}: array {k!r} has shape {np.shape(arrays[k])}, the "
                             f"schema says {'a scalar' if scalar else ARRAYS[k][1]}")


def upgrade(arrays: dict, version: int) -> dict:
    """Arrays of a schema ``version`` bundle, named as in this version."""
    if version == SCHEMA_VERSION:
        return dict(arrays)
    if version != 1:
        raise ValueError(f"schema_version {version!r}: this rrdeploy reads 1 and "
                         f"{SCHEMA_VERSION}")
    out = {k: v for k, v in arrays.items() if k not in _V1_PACKED}
    for packed, names in _V1_PACKED.items():
        if packed in arrays:
            vec = np.asarray(arrays[packed])
            if vec.shape != (len(names),):
                raise ValueError(f"array {packed!r} has shape {vec.shape}, schema 1 packs "
                                 f"{len(names)} values")
            out.update({n: vec[i] for i, n in enumerate(names)})
    return out
