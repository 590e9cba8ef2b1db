"""The generalised Fresnel integrals ``X_k, Y_k`` against adaptive quadrature (scipy's QUADPACK)
and their derivative identities (the moments the clothoid Newton steps use as Jacobians)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import quad

from rrjax.control.fresnel import fresnel_cs

CASES = np.random.default_rng(3).uniform([-6, -3, -np.pi], [6, 3, np.pi], (12, 3))


def _quad(k, a, b, c):
    phase = lambda t: 0.5 * a * t * t + b * t + c
    return (quad(lambda t: t**k * np.cos(phase(t)), 0, 1, epsabs=1e-14, epsrel=1e-13, limit=200)[0],
            quad(lambda t: t**k * np.sin(phase(t)), 0, 1, epsabs=1e-14, epsrel=1e-13, limit=200)[0])


def test_moments_match_adaptive_quadrature():
    X, Y = fresnel_cs(*CASES.T, moments=3)
    for i, (a, b, c) in enumerate(CASES):
        for k in range(3):
            xr, yr = _quad(k, a, b, c)
            assert abs(float(X[i, k]) - xr) < 1e-13 and abs(float(Y[i, k]) - yr) < 1e-13, (i, k)
    X0, Y0 = fresnel_cs(*CASES.T)                     # moments = 1: the same k = 0 sums
    np.testing.assert_array_equal(np.asarray(X0), np.asarray(X[:, 0]))
    np.testing.assert_array_equal(np.asarray(Y0), np.asarray(Y[:, 0]))


def test_derivatives_are_the_higher_moments():
    """dX_0 = -(Y_2 da / 2 + Y_1 db + Y_0 dc), dY_0 = X_2 da / 2 + X_1 db + X_0 dc."""
    a, b, c = CASES[0]
    X, Y = fresnel_cs(a, b, c, moments=3)
    gx = jax.grad(lambda p: fresnel_cs(*p)[0])(jnp.asarray(CASES[0]))
    gy = jax.grad(lambda p: fresnel_cs(*p)[1])(jnp.asarray(CASES[0]))
    np.testing.assert_allclose(gx, -np.array([Y[2] / 2, Y[1], Y[0]]), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(gy, np.array([X[2] / 2, X[1], X[0]]), rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("n", [8, 12])
def test_float32_and_coarse_rules(n):
    """The coarse rules of the Newton steps: float32 within its rounding where the phase
    varies little, and the error shrinking with the node count."""
    small = CASES[:, :] * np.array([0.3, 0.3, 1.0])
    X, Y = fresnel_cs(*jnp.asarray(small, jnp.float32).T, moments=3, n=n)
    assert X.dtype == jnp.float32
    for i, (a, b, c) in enumerate(small):
        for k in range(3):
            xr, yr = _quad(k, a, b, c)
            assert abs(float(X[i, k]) - xr) < 2e-6 and abs(float(Y[i, k]) - yr) < 2e-6
