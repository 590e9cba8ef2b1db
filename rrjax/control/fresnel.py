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
    """``(X, Y)`` of shape ``(..., moments)`` (or ``(...)`` for ``moments == 1``)."""
    t_np, w_np = _rule(n)
    a, b, c = jnp.broadcast_arrays(jnp.asarray(a), jnp.asarray(b), jnp.asarray(c))
    t = jnp.asarray(t_np, dtype=a.dtype)
    w = jnp.asarray(w_np, dtype=a.dtype)
    phase = (0.5 * a[..., None] * t + b[..., None]) * t + c[..., None]
    sin, cos = sincos(phase)   # vectorised: XLA's CPU sin/cos are scalar calls (4-11 ns each)
    cos, sin = cos * w, sin * w
    if moments == 1:
        return cos.sum(-1), sin.sum(-1)
    powers = jnp.stack([t**k for k in range(moments)], axis=0)  # (moments, n)
    return jnp.einsum("...n,mn->...m", cos, powers), jnp.einsum("...n,mn->...m", sin, powers)
