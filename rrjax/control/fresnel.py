"""Generalised Fresnel integrals, branch-free (Gauss-Legendre on the bounded domain [0, 1]).

    X_k(a, b, c) = int_0^1 t^k cos(a t^2 / 2 + b t + c) dt
    Y_k(a, b, c) = int_0^1 t^k sin(a t^2 / 2 + b t + c) dt

A clothoid of length L starting at angle theta0 with curvature kappa0 and sharpness dk has
``x(L) - x(0) = L X_0(dk L^2, kappa0 L, theta0)`` (same for y with Y_0). The phase is a
quadratic on a bounded interval, so a fixed Gauss-Legendre rule is uniformly accurate where the
total phase variation is moderate (error ~ phi^(2n) / (2n)!); ``n = 24`` gives ~1e-14 up to a
variation of ~8 rad, beyond what G2 path tracking and the library's test hypercube produce.
No branches (Bertolazzi's series/asymptotic switch is not needed), so it vmaps, jits and
differentiates everywhere, including a = 0 and b = 0.
"""

from __future__ import annotations

import functools

import jax.numpy as jnp
import numpy as np

from rrjax.numerics import sincos

N_NODES = 24


@functools.lru_cache(maxsize=None)
def _rule(n: int):
    x, w = np.polynomial.legendre.leggauss(n)
    return 0.5 * (x + 1.0), 0.5 * w


def fresnel_cs(a, b, c, moments: int = 1, n: int = N_NODES):
    """``(X, Y)`` of shape ``(..., moments)`` (or ``(...)`` for ``moments == 1``): the moments
    ``k = 0 ... moments - 1``, all from one sine and cosine per node.

    The derivatives are moments too (``dX_k = -(Y_{k+2} da / 2 + Y_{k+1} db + Y_k dc)``,
    ``dY_k = X_{k+2} da / 2 + X_{k+1} db + X_k dc``), so a Newton step's Jacobian costs two
    more sums per node, not a forward-mode pass through the sine and cosine.

    All sums are one reduction over the node axis of one stacked array: XLA's CPU fusion then
    computes each node's sine and cosine once (summed separately, each sum's kernel recomputed
    them)."""
    t_np, w_np = _rule(n)
    a, b, c = jnp.broadcast_arrays(jnp.asarray(a), jnp.asarray(b), jnp.asarray(c))
    t = jnp.asarray(t_np, dtype=a.dtype)
    phase = (0.5 * a[..., None] * t + b[..., None]) * t + c[..., None]
    sin, cos = sincos(phase)   # vectorised: XLA's CPU sin/cos are scalar calls (4-11 ns each)
    tw = jnp.asarray(np.stack([w_np * t_np**k for k in range(moments)]), dtype=a.dtype)
    sums = (jnp.stack([cos, sin], -2)[..., None, :] * tw).sum(-1)    # (..., 2, moments)
    if moments == 1:
        return sums[..., 0, 0], sums[..., 1, 0]
    return sums[..., 0, :], sums[..., 1, :]
