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


# the shape of the curves below the peak (B, C); the peak (mu) joins when the table's own peak
# lateral acceleration is off the preset car's limit by more than FRICTION_OFF; a table of a
# linear-tyre car (no saturation) is fitted by the linear single track's cornering stiffnesses
DEFAULT_LUT_PARAMS = ("B_f", "C_f", "B_r", "C_r")
LINEAR_LUT_PARAMS = ("C_Sf", "C_Sr")
LUT_FITTABLE = DEFAULT_LUT_PARAMS + LINEAR_LUT_PARAMS + ("mu", "D_f", "D_r", "E_f", "E_r")
FRICTION_OFF = 0.15
OWN_SHARE = 0.9        # cells compared: below this share of the table's own peak at each speed
LINEAR_SLOPE = 0.995   # every column keeping this share of its first slope: linear tyres (their
                       # columns only gain slope; MF tables of race_stack lose 3-97 %)


def table_model(deltas, ay) -> str:
    """``"linear"`` when no speed column saturates: at every speed with 3 finite cells or
    more, ``ay / delta`` at the column's last finite cell is at least :data:`LINEAR_SLOPE` of
    its value over the first cells (linear tyres never lose slope; Magic-Formula tyres bend
    over towards their peak), else ``"mf"``."""
    slopes = []
    for j in range(ay.shape[1]):
        m = np.isfinite(ay[:, j]) & (deltas > 0)
        if m.sum() < 3:
            continue
        d, a = deltas[m], ay[m, j]
        slopes.append((a[-1] / d[-1]) / (a[0] / d[0]))
    return "linear" if slopes and min(slopes) >= LINEAR_SLOPE else "mf"


def own_range(ay, share: float = OWN_SHARE):
    """Cells inside the table's own range: finite, positive, up to the first maximum of their
    speed's column (ForzaETH's generator keeps each column to there; some tables still hold
    the falling part past the peak) and below ``share`` of it (the cells near it are where
    the car still slides)."""
    ay = np.asarray(ay, float)
    fin = np.isfinite(ay)
    out = np.zeros(ay.shape, bool)
    for j in range(ay.shape[1]):
        idx = np.flatnonzero(fin[:, j])
        if not idx.size:
            continue
        col = ay[idx, j]
        down = np.flatnonzero(np.diff(col) < 0)
        top = int(down[0]) if down.size else int(np.argmax(col))
        keep = np.arange(len(col)) <= top
        out[idx[keep & (col > 0) & (col < share * col[top])], j] = True
    return out


def fit_lut(path, preset="paper", params=None, max_steps: int = 80,
            progress: bool = True, model: str | None = None) -> dict:
    """Fit the tyres of ``preset`` to the steady states of a lookup table (relative error of
    ay, pseudo-Huber, Levenberg-Marquardt).

    ``model``: the car's model for the table (default :func:`table_model`: ``linear`` for a
    table of a linear-tyre car, else the preset's). ``params`` default: ``C_Sf, C_Sr`` for a
    linear table; ``B_f, C_f, B_r, C_r`` for a Magic-Formula one, plus ``mu`` when the table's
    peak lateral acceleration is more than :data:`FRICTION_OFF` off the preset car's limit.

    The fit domain: the cells in the table's own range (:func:`own_range`), then, with the
    fitted car, those below :data:`OWN_SHARE` of its lateral limit (past it the car has no
    steady state: a Magic-Formula car fitted again on them). Returns ``{"params", "std",
    "vehicle", "config", "model", "max_rel_err", "rms_rel_err", "cells", "domain",
    "lateral_limit", "correlation", ...}``; ``domain`` counts the cells used and dropped, and
    why; ``std`` are Gauss-Newton standard errors and ``correlation`` their correlations (a
    steady-state table of a linear-tyre car determines its understeer gradient, i.e.
    ``1 / C_Sf - 1 / C_Sr``, far better than either stiffness: correlation near 1)."""
    import dataclasses
    import sys

    import optimistix as optx

    from rrjax.dynamics.identify import PARAMS, gauss_newton_cov, param_transform, std_errors
    from rrjax.dynamics.presets import preset as load_preset

    p0, config = load_preset(preset)
    deltas, speeds, ay = read_lut(path)
    model = model or ("linear" if table_model(deltas, ay) == "linear" else config.model)
    fin = np.isfinite(ay)
    a0 = np.where(fin, ay, 0.0)            # NaN cells (no steady state) as 0 for comparisons
    peak = float(np.nanmax(ay))
    friction = model != "linear" and abs(peak / lateral_limit(p0) - 1.0) > FRICTION_OFF
    if params is None:
        params = LINEAR_LUT_PARAMS if model == "linear" else \
            DEFAULT_LUT_PARAMS + (("mu",) if friction else ())
    params = tuple(params)
    bad = [k for k in params if k not in PARAMS]
    if bad:
        raise ValueError(f"fit_lut: unknown parameter(s) {bad}; choose from {', '.join(PARAMS)}")
    if "mu" in params and model != "linear":
        # friction starts where the table's peak puts it (the lateral limit scales with mu)
        p0 = p0.replace(mu=float(p0.mu) * peak / lateral_limit(p0))
    D, V = np.meshgrid(deltas, speeds, indexing="ij")
    own = own_range(ay)
    apply = param_transform(params, p0)

    def cells(mask):
        return (jnp.asarray(a[mask]) for a in (D, V, ay))

    def resid(u, args):
        d, v, target = args
        a, _ok = steady_state(apply(u), model, d, v)
        e = (a - target) / jnp.maximum(jnp.abs(target), 0.05)
        # pseudo-Huber on the relative error: a cell where a trial car spins out does not
        # swamp the thousands it matches
        return jnp.sign(e) * jnp.sqrt(2.0 * (jnp.sqrt(1.0 + (e / 0.05) ** 2) - 1.0)) * 0.05

    solve = jax.jit(lambda u, args: optx.least_squares(
        dense_jacobian(resid), optx.LevenbergMarquardt(rtol=1e-8, atol=1e-10), u, args=args,
        max_steps=max_steps, throw=False, options={"jac": "fwd"}).value)
    t0 = time.perf_counter()
    u_fit = solve(jnp.zeros((len(params),)), tuple(cells(own)))
    p = apply(u_fit)
    limit = lateral_limit(p) if model != "linear" else np.inf
    mask = own & (a0 < OWN_SHARE * limit)
    if model != "linear" and mask.sum() < own.sum():        # fitted again on its own domain
        u_fit = solve(u_fit, tuple(cells(mask)))
        p = apply(u_fit)
        limit = lateral_limit(p)
        mask = own & (a0 < OWN_SHARE * limit)
    d, v, target = cells(mask)
    a_fit, ok = steady_state(p, model, d, v)
    rel_all = np.full(ay.shape, np.nan)
    rel_all[mask] = np.abs(np.asarray(a_fit) - ay[mask]) / ay[mask]
    rel = np.abs(np.asarray(a_fit) - np.asarray(target)) / np.abs(np.asarray(target))
    # standard errors by the Gauss-Newton Hessian of the relative errors at the optimum
    jac = jax.jacfwd(lambda u: resid(u, (d, v, target)))(u_fit)
    r = np.asarray(resid(u_fit, (d, v, target)), float)
    cov = gauss_newton_cov(jac, float(r @ r), len(r))
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    corr = cov / np.maximum(np.outer(sd, sd), 1e-300)
    std = std_errors(params, p0, np.asarray(u_fit), cov)
    domain = {"cells": int(ay.size), "used": int(mask.sum()),
              "no_steady_state_in_table": int((~fin).sum()),
              "not_positive": int((fin & ~(a0 > 0)).sum()),
              "near_the_tables_own_peak": int((fin & (a0 > 0) & ~own).sum()),
              "beyond_the_fitted_cars_limit": int((own & ~mask).sum()),
              "own_share": OWN_SHARE, "table_peak_ay": peak}
    if progress:
        print(f"fit_lut: {path}: {model} tyres, {', '.join(params)}; {int(mask.sum())} of "
              f"{ay.size} cells: max relative error {rel.max() * 100:.2f} %, RMS "
              f"{np.sqrt(np.mean(rel ** 2)) * 100:.2f} % ({time.perf_counter() - t0:.1f} s)",
              file=sys.stderr, flush=True)
    return {"params": {k: float(getattr(p, k)) for k in params}, "std": std,
            "correlation": {f"{a}:{c}": float(corr[i, j]) for i, a in enumerate(params)
                            for j, c in enumerate(params) if i < j},
            "vehicle": p,
            "config": dataclasses.replace(config, model=model), "model": model,
            "max_rel_err": float(rel.max()), "rms_rel_err": float(np.sqrt(np.mean(rel ** 2))),
            "cells": int(mask.sum()), "domain": domain,
            "converged_cells": int(np.asarray(ok).sum()),
            "lateral_limit": float(limit), "table": (deltas, speeds, ay), "rel_err": rel_all}
