"""The deploy bundle's schema: every array by name, with its unit, shape and when it is
present. The one definition both sides use: rrjax's writer (``rrjax export``) imports it, and
:func:`rrdeploy.bundle.load_bundle` checks bundles against it. numpy-only.

A bundle is a directory with ``manifest.json`` (``schema_version``, units, the stack
description, each array's shape, dtype and sha256, and since version 3 ``manifest_sha256``
over all of that) and ``arrays.npz`` (float64 arrays named as below). Version 1 bundles packed
scalars into vectors by position (``lookahead``, ``vehicle``, ``ggv_scalars``); :func:`upgrade`
names them. Every value is checked for sense as well as for corruption: :func:`check_stack`
(the manifest's stack settings) and :func:`check` (each array finite and in its range).
"""

from __future__ import annotations

import math

import numpy as np

SCHEMA_VERSION = 3

# name: (unit, shape, present when, meaning). shape: "N" raceline knots, "N-1,4" cubic
# segments, "G" envelope speed knots, "k" handling-diagram terms, "n,w+1" FIR taps, "n" gates,
# "" a scalar. present: "always", or the stack choice that needs it (the components' own
# arrays are added by their twins, rrdeploy.twins: stanley_*, map_*, mpc_*).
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
    # a learnt steering residual (rrjax.env; stack.residual = "mlp"): an MLP of two tanh
    # layers on the normalised Frenet observation (rrdeploy.controller.residual_observation)
    "residual_w0": ("1", "o,h", "mlp", "residual MLP layer 1 weights (observation x hidden)"),
    "residual_b0": ("1", "h", "mlp", "residual MLP layer 1 biases"),
    "residual_w1": ("1", "h,h", "mlp", "residual MLP layer 2 weights"),
    "residual_b1": ("1", "h", "mlp", "residual MLP layer 2 biases"),
    "residual_w2": ("1", "h,1", "mlp", "residual MLP output weights (the action's mean)"),
    "residual_b2": ("1", "1", "mlp", "residual MLP output bias"),
    "residual_obs_mean": ("mixed", "o", "mlp", "observation normalisation: mean"),
    "residual_obs_var": ("mixed", "o", "mlp", "observation normalisation: variance"),
    "residual_max": ("rad", "", "mlp", "the steering correction at action 1"),
}

# each array's admissible values (every element): a comparison with 0, "+inf" where an
# infinite value means something (a box envelope's exponent), "increasing" for knot grids.
# Arrays not named here must only be finite.
RANGES = {
    "line_w_left": ">= 0", "line_w_right": ">= 0", "line_length": "> 0", "profile_v": ">= 0",
    "lookahead_l_min": "> 0", "lookahead_l_max": "> 0", "lookahead_v_low": ">= 0",
    "lookahead_v_high": "> 0", "wheelbase": "> 0", "delta_max": "> 0", "v_top": "> 0",
    "steer_preview": ">= 0", "speed_preview": ">= 0", "speed_scale": "> 0",
    "ggv_v_grid": ">= 0 increasing", "ggv_ax_max": "> 0", "ggv_ax_min": "< 0",
    "ggv_ay_max": "> 0", "ggv_p_acc": "> 0 +inf", "ggv_p_brk": "> 0 +inf", "ggv_grip": "> 0",
    "ggv_ax_scale": "> 0", "ggv_ay_scale": "> 0", "ggv_v_max": "> 0",
    "msnn_centres": "increasing", "residual_obs_var": ">= 0", "residual_max": "> 0",
}

# the manifest's stack settings: name -> (type, check, meaning); "optional" may be absent
STACK_FIELDS = {
    "dt": ("number", "0 < x <= 0.1", "the control period [s] (150 Hz: 0.00667)"),
    "horizon_m": ("number", "0 < x <= 1000", "the planning horizon [m]"),
    "horizon_nodes": ("int", "2 <= x <= 100000", "nodes of the horizon"),
    "hold_limit_s": ("number optional", "0 <= x <= 2",
                     "how long an unusable estimate may hold the last command [s]"),
    "residual": ("str optional", "mlp", "a learnt steering residual on the stack's steering"),
    "residual_repeat": ("int optional", "1 <= x <= 1000",
                        "cycles the residual is held (its policy rate: 1 / (repeat dt))"),
}
MSNN_FIELDS = {
    "kind": ("str", "extended baseline", "the MS-NN variant"),
    "n": ("int", "1 <= x <= 64", "speed gates"),
    "w": ("int", "0 <= x <= 10000", "window length - 1"),
    "ts": ("number", "0 < x <= 10", "window sampling time [s]"),
    "wheelbase": ("number", "0 < x <= 10", "the MS-NN's wheelbase [m]"),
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
    """The array names a bundle of ``stack`` (its ``controller``, ``velocity`` and
    ``steering``) holds (a component's own arrays: its twin's, :mod:`rrdeploy.twins`)."""
    from rrdeploy.twins import builtins

    builtins()                  # the built-in twins' arrays are in the schema

    on = {"always", stack.get("velocity"), stack.get("steering"), stack.get("controller"),
          stack.get("residual")}
    return [k for k, (_, _, when, _) in ARRAYS.items() if when in on]


def _field(where, name, value, typ, rule):
    """Check one manifest field; ``ValueError`` naming it and what was expected."""
    optional = typ.endswith(" optional")
    typ = typ.split()[0]
    if value is None and optional:
        return
    if typ == "str":
        if value not in rule.split():
            raise ValueError(f"{where}: {name} is {value!r}, expected one of {rule.split()}")
        return
    ok_type = isinstance(value, (int, float)) and not isinstance(value, bool)
    if typ == "int":
        ok_type = ok_type and float(value).is_integer()
    if not ok_type or not math.isfinite(value):
        raise ValueError(f"{where}: {name} is {value!r}, expected a finite "
                         f"{'whole number' if typ == 'int' else 'number'} with {rule}")
    lo, op1, _, op2, hi = rule.split()
    ok = ((float(lo) < value) if op1 == "<" else (float(lo) <= value)) and \
        ((value < float(hi)) if op2 == "<" else (value <= float(hi)))
    if not ok:
        raise ValueError(f"{where}: {name} is {value!r}, expected {rule.replace('x', name)}")


def check_stack_field(name: str, value, where: str = "manifest") -> None:
    """One stack setting of :data:`STACK_FIELDS` (``None`` passes for an optional one)."""
    typ, rule, _ = STACK_FIELDS[name]
    _field(where, f"stack.{name}", value, typ, rule)


def check_stack(stack, where: str = "manifest") -> None:
    """The manifest's stack settings: types, finiteness and ranges (``ValueError`` naming
    the field and what it must be)."""
    if not isinstance(stack, dict):
        raise ValueError(f"{where}: 'stack' must be a mapping (controller, steering, velocity, "
                         f"dt, horizon_m, horizon_nodes, ...), got {type(stack).__name__}")
    for name, (typ, rule, meaning) in STACK_FIELDS.items():
        if name not in stack and not typ.endswith("optional"):
            raise ValueError(f"{where}: stack.{name} is missing ({meaning})")
        check_stack_field(name, stack.get(name), where)
    if stack.get("steering") == "msnn":
        m = stack.get("msnn")
        if not isinstance(m, dict):
            raise ValueError(f"{where}: stack.msnn is missing or not a mapping (an MS-NN stack "
                             f"needs {sorted(MSNN_FIELDS)})")
        for name, (typ, rule, meaning) in MSNN_FIELDS.items():
            if name not in m:
                raise ValueError(f"{where}: stack.msnn.{name} is missing ({meaning})")
            _field(where, f"stack.msnn.{name}", m[name], typ, rule)


def _check_values(k, a, where):
    a = np.asarray(a, dtype=float)
    rule = RANGES.get(k, "")
    inf_ok = "+inf" in rule
    bad = ~np.isfinite(a) & ~(inf_ok & (a == np.inf))
    if bad.any():
        i = int(np.flatnonzero(bad.ravel())[0])
        raise ValueError(f"{where}: array {k!r} must be finite, element {i} is "
                         f"{a.ravel()[i]!r}")
    for op in (">= 0", "> 0", "< 0"):
        if op in rule:
            ok = {"> 0": a > 0, ">= 0": a >= 0, "< 0": a < 0}[op]
            if not ok.all():
                i = int(np.flatnonzero(~ok.ravel())[0])
                raise ValueError(f"{where}: array {k!r} must be {op} ({ARRAYS[k][3]}), "
                                 f"element {i} is {a.ravel()[i]!r}")
    if "increasing" in rule and a.size > 1 and not np.all(np.diff(a.ravel()) > 0):
        raise ValueError(f"{where}: array {k!r} must be increasing, got {a.ravel().tolist()}")


def check(arrays: dict, stack: dict, where: str = "bundle") -> None:
    """Raise ``ValueError`` naming each array missing, unknown, of a scalar/vector mix-up,
    not finite or out of its range (:data:`RANGES`)."""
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
        _check_values(k, arrays[k], where)
    if not float(arrays["lookahead_v_high"]) > float(arrays["lookahead_v_low"]):
        raise ValueError(f"{where}: array 'lookahead_v_high' ({float(arrays['lookahead_v_high'])}"
                         f") must be above 'lookahead_v_low' "
                         f"({float(arrays['lookahead_v_low'])})")
    if not float(arrays["lookahead_l_max"]) >= float(arrays["lookahead_l_min"]):
        raise ValueError(f"{where}: array 'lookahead_l_max' must be >= 'lookahead_l_min'")
    if not float(arrays["delta_max"]) < 0.5 * math.pi:
        raise ValueError(f"{where}: array 'delta_max' ({float(arrays['delta_max'])} rad) must "
                         "be below pi/2")


def upgrade(arrays: dict, version: int) -> dict:
    """Arrays of a schema ``version`` bundle, named as in this version (2 and 3 name them
    alike; 3 adds the manifest's own hash)."""
    if version in (2, SCHEMA_VERSION):
        return dict(arrays)
    if version != 1:
        raise ValueError(f"schema_version {version!r}: this rrdeploy reads 1 to "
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
