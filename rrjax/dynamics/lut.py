"""Steady-state handling: the single-track car's lateral acceleration for a steering angle and
speed, and fitting its tyre parameters to a steering lookup table.

The table format is ForzaETH's (``race_stack``, ``system_identification/steering_lookup/cfg``):
a CSV whose first row holds the speeds [m/s] (its first cell is a placeholder), whose first
column holds the steering angles [rad], and whose cells are the steady lateral acceleration
[m/s^2] at that angle and speed (a trailing comma per row is allowed; a NaN cell means the car
has no steady state there, beyond the tyres' peak).

The steady state is the one those tables hold (their generator, ``id_analyser/
generate_lookup_table.py``): constant steering ``delta`` at a held speed ``v`` from straight
running, ``ay = v r`` after 2 s. Near and past the tyres' peak that is not an equilibrium
(the car still slides), so the comparison is made below 90 % of each speed's maximum.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from rrjax.dynamics.vehicle import G, VehicleParams, chassis_derivative
from rrjax.numerics import dense_jacobian
from rrjax.track.io import FileFormatError



def read_lut(path):
    """``(deltas (n,), speeds (m,), ay (n, m))`` of a ForzaETH steering lookup table."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such lookup table")
    rows = []
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        s = line.strip().rstrip(",")
        if not s or s.startswith("#"):
            continue
        try:
            vals = [float(x) for x in s.split(",")]
        except ValueError:
            raise FileFormatError(path, lineno, "expected comma-separated numbers (first row "
                                  "speeds, first column steering angles, cells ay)") from None
        if rows and len(vals) != len(rows[0][1]):
            raise FileFormatError(path, lineno, f"{len(vals)} fields, the first row has "
                                  f"{len(rows[0][1])}")
        if (not rows and not all(math.isfinite(v) for v in vals[1:])) or \
                (rows and not math.isfinite(vals[0])) or any(math.isinf(v) for v in vals):
            raise FileFormatError(path, lineno, "a speed or steering angle is not finite, or a "
                                  "cell is infinite (NaN cells mean: no steady state)")
        rows.append((lineno, vals))
    if len(rows) < 3 or len(rows[0][1]) < 3:
        raise FileFormatError(path, None, "a lookup table needs at least 2 speeds and 2 angles")
    a = np.array([v for _, v in rows])
    speeds, deltas, ay = a[0, 1:], a[1:, 0], a[1:, 1:]
    if np.any(np.diff(speeds) <= 0) or np.any(np.diff(deltas) < 0):
        raise FileFormatError(path, rows[0][0], "speeds (first row) must increase and steering "
                              "angles (first column) must not decrease")
    keep = np.r_[True, np.diff(deltas) > 0]      # a repeated angle (two ranges joined): once
    return deltas[keep], speeds, ay[keep]


SETTLE_S = 2.0        # ForzaETH's table generator: 2 s from straight running ...
SETTLE_DT = 0.01      # ... integrated at 100 Hz


def _settle_one(p: VehicleParams, model: str, delta, v, settle_s, h):
    """``ay = v r`` after ``settle_s`` of constant steering ``delta`` at the held speed ``v``
    from straight running (RK4 steps of ``h``), and whether ``r`` had settled (its change over
    the last 0.1 s below 0.1 %)."""
    n = int(round(settle_s / h))
    k_last = max(1, int(round(0.1 / h)))

    def f(z):
        vy, r = z[0], z[1]
        q = jnp.stack([0.0 * v, 0.0 * v, 0.0 * v, v, vy, r])
        d = chassis_derivative(p, model, q, delta, 0.0 * v)
        return jnp.stack([d[4], d[5]])            # vx held by the drive: vx' = 0

    def body(z, _):
        k1 = f(z)
        k2 = f(z + 0.5 * h * k1)
        k3 = f(z + 0.5 * h * k2)
        k4 = f(z + h * k3)
        z = z + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        return z, z[1]

    _, r = jax.lax.scan(body, jnp.zeros((2,), jnp.result_type(v, float)), None, length=n)
    settled = jnp.abs(r[-1] - r[-1 - k_last]) <= 1e-3 * jnp.maximum(jnp.abs(r[-1]), 1e-6)
    return v * r[-1], settled


def steady_state(p: VehicleParams, model: str, delta, v, settle_s: float = SETTLE_S,
                 h: float = SETTLE_DT):
    """Steady lateral acceleration ``ay`` [m/s^2] at angles ``delta`` and speeds ``v`` (same
    shape, broadcast), as ForzaETH's lookup tables define it: constant steering at a held
    speed from straight running, ``ay = v r`` after ``settle_s`` seconds; and whether ``r``
    had settled (beyond the tyres' peak it does not)."""
    delta, v = jnp.broadcast_arrays(jnp.asarray(delta, float), jnp.asarray(v, float))
    flat = jax.vmap(lambda d, s: _settle_one(p, model, d, s, settle_s, h))
    ay, ok = flat(delta.reshape(-1), v.reshape(-1))
    return ay.reshape(delta.shape), ok.reshape(delta.shape)


def steady_state_ay(p: VehicleParams, model: str, delta, v):
    return steady_state(p, model, delta, v)[0]


def lateral_limit(p: VehicleParams) -> float:
    """The largest lateral acceleration the car holds in equilibrium [m/s^2]: both tyres at
    their peak, ``mu g (D_f lr + D_r lf) / L`` (Magic Formula; loads without transfer)."""
    return float(p.mu) * G * (float(p.D_f) * float(p.lr) + float(p.D_r) * float(p.lf)) / \
        float(p.lf + p.lr)


def lut_mask(ay, a_max: float, share: float = 0.9):
    """The cells compared: finite, positive and below ``share`` of the car's maximum lateral
    acceleration ``a_max`` (:func:`lateral_limit`). Above it a table cell cannot be a steady
    state (ForzaETH's generator accepts a yaw rate that stopped changing while the car still
    slides sideways: their NUC2 table reaches 8.1 m/s^2 with tyres that hold 6.2)."""
    ay = np.asarray(ay)
    fin = np.isfinite(ay)
    a = np.where(fin, ay, 0.0)
    return fin & (a > 0) & (a < share * a_max)


# the shape of the curves below the peak (B, C); the peaks (D, mu) set the car's lateral
# limit and with it the cells compared, so they stay at the preset's (its source's) values
DEFAULT_LUT_PARAMS = ("B_f", "C_f", "B_r", "C_r")


def fit_lut(path, preset="paper", params=DEFAULT_LUT_PARAMS, max_steps: int = 80,
            progress: bool = True) -> dict:
    """Fit ``params`` of ``preset`` to the steady states of a lookup table (relative error of
    ay on the cells of :func:`lut_mask`, Levenberg-Marquardt). Returns ``{"params",
    "vehicle", "config", "max_rel_err", "rms_rel_err", "cells"}``."""
    import sys

    import optimistix as optx

    from rrjax.dynamics.identify import PARAMS, param_transform
    from rrjax.dynamics.presets import preset as load_preset

    p0, config = load_preset(preset)
    bad = [k for k in params if k not in PARAMS]
    if bad:
        raise ValueError(f"fit_lut: unknown parameter(s) {bad}; choose from {', '.join(PARAMS)}")
    deltas, speeds, ay = read_lut(path)
    mask = lut_mask(ay, lateral_limit(p0))
    D, V = np.meshgrid(deltas, speeds, indexing="ij")
    d, v, target = (jnp.asarray(a[mask]) for a in (D, V, ay))
    apply = param_transform(tuple(params), p0)
    model = config.model

    def resid(u, _):
        a, _ok = steady_state(apply(u), model, d, v)
        e = (a - target) / jnp.maximum(jnp.abs(target), 0.05)
        # pseudo-Huber on the relative error: a cell where a trial car spins out does not
        # swamp the thousands it matches
        return jnp.sign(e) * jnp.sqrt(2.0 * (jnp.sqrt(1.0 + (e / 0.05) ** 2) - 1.0)) * 0.05

    t0 = time.perf_counter()
    u_fit = jax.jit(lambda u: optx.least_squares(
        dense_jacobian(resid), optx.LevenbergMarquardt(rtol=1e-8, atol=1e-10), u,
        max_steps=max_steps,
        throw=False, options={"jac": "fwd"}).value)(jnp.zeros((len(params),)))
    p = apply(u_fit)
    mask = lut_mask(ay, lateral_limit(p))           # checked on the fitted car's own limit
    d, v, target = (jnp.asarray(a[mask]) for a in (D, V, ay))
    a_fit, ok = steady_state(p, model, d, v)
    rel_all = np.full(ay.shape, np.nan)
    rel_all[mask] = np.abs(np.asarray(a_fit) - ay[mask]) / ay[mask]
    rel = np.abs(np.asarray(a_fit) - np.asarray(target)) / np.abs(np.asarray(target))
    if progress:
        print(f"fit_lut: {int(mask.sum())} cells of {path}: max relative error "
              f"{rel.max() * 100:.2f} %, RMS {np.sqrt(np.mean(rel ** 2)) * 100:.2f} % "
              f"({time.perf_counter() - t0:.1f} s)", file=sys.stderr, flush=True)
    return {"params": {k: float(getattr(p, k)) for k in params}, "vehicle": p,
            "config": config, "max_rel_err": float(rel.max()),
            "rms_rel_err": float(np.sqrt(np.mean(rel ** 2))), "cells": int(mask.sum()),
            "converged_cells": int(np.asarray(ok).sum()), "lateral_limit": lateral_limit(p),
            "table": (deltas, speeds, ay), "rel_err": rel_all}
