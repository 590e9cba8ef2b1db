"""The shared numerics against analytic values: guarded operations stay NaN-free in value and
gradient, Newton converges, and implicit roots carry the implicit-function-theorem derivative."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rrjax.numerics import implicit_newton, implicit_root, newton, safe_div, sqrt0


def test_safe_div_value_and_gradient_at_zero():
    assert float(safe_div(3.0, 2.0)) == 1.5
    assert float(safe_div(3.0, 0.0)) == 0.0
    assert float(safe_div(3.0, 0.0, fallback=7.0)) == 7.0
    g = jax.grad(lambda d: safe_div(1.0, d))(0.0)
    assert np.isfinite(float(g)) and float(g) == 0.0
    # the guard tests the mask given, not only zero: a tiny denominator masked out
    assert float(safe_div(1.0, 1e-30, jnp.abs(1e-30) > 1e-9, 5.0)) == 5.0
    assert float(jax.grad(lambda d: safe_div(1.0, d))(2.0)) == pytest.approx(-0.25)


def test_sqrt0_is_finite_everywhere():
    for x in (-1.0, 0.0, 4.0):
        v, g = jax.value_and_grad(sqrt0)(x)
        assert np.isfinite(float(v)) and np.isfinite(float(g))
    assert float(sqrt0(4.0)) == 2.0 and float(jax.grad(sqrt0)(4.0)) == pytest.approx(0.25)
    assert float(sqrt0(-1.0)) == 0.0


def test_newton_and_both_implicit_roots_match_the_analytic_derivative():
    jax.config.update("jax_enable_x64", True)
    for a in (2.0, 9.0):
        # x^2 = a: x = sqrt(a), dx/da = 1 / (2 sqrt(a))
        x = newton(lambda x: x * x - a, jnp.asarray(1.0), 30)
        assert float(x) == pytest.approx(math.sqrt(a), rel=1e-12)

        def root_in(a_):
            f = lambda z: z * z - a_
            return implicit_newton(f, newton(f, jnp.asarray(1.0), 30))

        def root_ift(a_):
            star = newton(lambda z: z * z - jax.lax.stop_gradient(a_), jnp.asarray(1.0), 30)
            return implicit_root(lambda w, p: w * w - p, star, a_)

        for fn in (root_in, root_ift):
            v, g = jax.value_and_grad(fn)(a)
            assert float(v) == pytest.approx(math.sqrt(a), rel=1e-12)
            assert float(g) == pytest.approx(0.5 / math.sqrt(a), rel=1e-10)
        # forward mode agrees (implicit_root is a custom_jvp)
        assert float(jax.jacfwd(root_ift)(a)) == pytest.approx(0.5 / math.sqrt(a), rel=1e-10)


def test_implicit_root_at_a_flat_residual_has_zero_not_nan_gradient():
    # r(w, p) = p: dr/dw = 0 at every w; the tangent is defined as 0, never NaN
    g = jax.grad(lambda p: implicit_root(lambda w, p_: p_ + 0.0 * w, jnp.asarray(1.0), p))(2.0)
    assert float(g) == 0.0
