"""The shared numerics against analytic values: guarded operations stay NaN-free in value and
gradient, Newton converges, and implicit roots carry the implicit-function-theorem derivative."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rrjax.numerics import dense_jacobian, implicit_newton, implicit_root, newton, safe_div, sqrt0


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


def test_dense_jacobian_keeps_values_and_derivatives_and_the_least_squares_optimum():
    """An exponential-decay fit through a scan: the wrapped residuals have the same values,
    JVPs and Jacobian as the plain ones, and Levenberg-Marquardt reaches the known optimum
    (the noise-free data's parameters) with either."""
    import optimistix as optx

    jax.config.update("jax_enable_x64", True)
    t = jnp.linspace(0.0, 2.0, 41)
    data = 1.5 * jnp.exp(-0.7 * t)

    def resid(u, args):
        scale = args

        def body(y, _):                     # y(t + h) = y(t) exp(-k h): exact on the grid
            y = y * jnp.exp(-u[1] * 0.05)
            return y, y
        _, ys = jax.lax.scan(body, u[0], None, length=40)
        return scale * (jnp.concatenate([u[0][None], ys]) - data)

    wrapped = dense_jacobian(resid)
    u = jnp.array([1.2, 0.5])
    du = jnp.array([0.3, -0.2])
    np.testing.assert_allclose(wrapped(u, 2.0), resid(u, 2.0), rtol=0, atol=0)
    np.testing.assert_allclose(jax.jvp(lambda v: wrapped(v, 2.0), (u,), (du,))[1],
                               jax.jvp(lambda v: resid(v, 2.0), (u,), (du,))[1], rtol=1e-12)
    np.testing.assert_allclose(jax.jacfwd(wrapped)(u, 2.0), jax.jacfwd(resid)(u, 2.0),
                               rtol=1e-12)
    sol = optx.least_squares(wrapped, optx.LevenbergMarquardt(rtol=1e-10, atol=1e-12), u,
                             args=2.0, max_steps=100, options={"jac": "fwd"})
    np.testing.assert_allclose(sol.value, [1.5, 0.7], rtol=1e-8)


@pytest.mark.parametrize("dtype,hi", [(jnp.float64, 4.0), (jnp.float64, 1e5), (jnp.float32, 4.0)])
def test_sincos_against_numpy(dtype, hi):
    """The vectorised sine and cosine (fdlibm / Cephes kernels after a three-part pi/2
    reduction) against numpy's float64 sin and cos: within 2 ulps of the result on random
    arguments; at the multiples of pi/2, where the result is a rounding residue, within
    1e-4 ulp of 1 absolute; and the gradient."""
    from rrjax.numerics import sincos

    eps = float(jnp.finfo(dtype).eps)
    x = np.random.default_rng(7).uniform(-hi, hi, 200_000).astype(dtype)
    x = np.concatenate([x, np.asarray([0.0, -0.0, 1e-30, 0.785398, -0.785399], dtype)])
    s, c = (np.asarray(v, np.float64) for v in jax.jit(sincos)(jnp.asarray(x)))
    for got, want in ((s, np.sin(x.astype(np.float64))), (c, np.cos(x.astype(np.float64)))):
        ulp = np.spacing(np.maximum(np.abs(want), np.finfo(dtype).tiny).astype(dtype))
        assert np.max(np.abs(got - want) / ulp.astype(np.float64)) <= 2.0
    zeros = (np.arange(-8, 9) * np.pi / 2).astype(dtype)
    s, c = (np.asarray(v, np.float64) for v in jax.jit(sincos)(jnp.asarray(zeros)))
    np.testing.assert_allclose(s, np.sin(zeros.astype(np.float64)), rtol=0, atol=1e-4 * eps)
    np.testing.assert_allclose(c, np.cos(zeros.astype(np.float64)), rtol=0, atol=1e-4 * eps)
    g = jax.grad(lambda a: sincos(a)[0] + 2.0 * sincos(a)[1])(jnp.asarray(1.3, dtype))
    np.testing.assert_allclose(float(g), np.cos(1.3) - 2 * np.sin(1.3), rtol=4 * eps)


@pytest.mark.parametrize("dtype,ulps", [(jnp.float32, 2.0), (jnp.float64, 1.0)])
def test_atan_against_numpy(dtype, ulps):
    """The vectorised arctangent (Cephes) against numpy's float64 arctan: within 1 ulp
    (float64) or 2 ulps (float32) over random arguments in [-3, 3] and magnitudes 1e-17 ...
    1e17, with the reduction thresholds, signed zeros, infinities and NaN; the gradient is
    ``1 / (1 + x^2)``."""
    from rrjax.numerics import atan

    rng = np.random.default_rng(3)
    x = np.concatenate([rng.uniform(-3, 3, 100_000),
                        np.exp(rng.uniform(-40, 40, 50_000)) * rng.choice([-1, 1], 50_000),
                        [0.4142135623730950, 0.66, 2.414213562373095, -2.414213562373095,
                         1e-30, 1.0, -1.0]]).astype(dtype)
    got = np.asarray(jax.jit(atan)(jnp.asarray(x)), np.float64)
    want = np.arctan(x.astype(np.float64))
    ulp = np.spacing(np.maximum(np.abs(want), np.finfo(dtype).tiny).astype(dtype))
    assert np.max(np.abs(got - want) / ulp.astype(np.float64)) <= ulps
    special = jnp.asarray([0.0, -0.0, np.inf, -np.inf, np.nan], dtype)
    s = np.asarray(jax.jit(atan)(special))
    assert s[0] == 0 and not np.signbit(s[0]) and s[1] == 0 and np.signbit(s[1])
    np.testing.assert_array_equal(s[2:4], np.asarray([np.pi / 2, -np.pi / 2], dtype))
    assert np.isnan(s[4])
    g = jax.vmap(jax.grad(atan))(jnp.asarray([0.7, -3.0, np.inf], dtype))
    np.testing.assert_allclose(np.asarray(g), [1 / 1.49, 1 / 10.0, 0.0], rtol=2 * float(jnp.finfo(dtype).eps))


def test_once_is_the_identity_and_keeps_the_gradient():
    """``once`` (x / a 1 XLA cannot fold) returns every float unchanged, infinities, NaN and
    -0 included, and has gradient 1."""
    from rrjax.numerics import once

    for dtype in (jnp.float32, jnp.float64):
        x = jnp.asarray([1.5, -2.25e-3, 3e30, 0.0, -0.0, np.inf, -np.inf, np.nan], dtype)
        y = np.asarray(jax.jit(once)(x))
        np.testing.assert_array_equal(y, np.asarray(x))
        assert np.array_equal(np.signbit(y), np.signbit(np.asarray(x)))
    assert float(jax.grad(lambda a: once(a) ** 2)(3.0)) == 6.0


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_wrap_angle_keeps_angles_in_range_to_the_bit_and_wraps_the_rest(dtype):
    """``wrap_angle`` returns angles already in [-pi, pi] unchanged to the bit (where
    ``atan2(sin, cos)`` moves them by its rounding), brings the rest into [-pi, pi] at the
    angle ``atan2`` gives, and has gradient 1."""
    from rrjax.numerics import wrap_angle

    rng = np.random.default_rng(5)
    inside = rng.uniform(-np.pi, np.pi, 10_000).astype(dtype)
    np.testing.assert_array_equal(np.asarray(jax.jit(wrap_angle)(jnp.asarray(inside))), inside)
    x = rng.uniform(-20, 20, 10_000).astype(dtype)
    w = np.asarray(jax.jit(wrap_angle)(jnp.asarray(x)), np.float64)
    assert np.all(np.abs(w) <= np.pi + 1e-6)
    ref = np.arctan2(np.sin(x.astype(np.float64)), np.cos(x.astype(np.float64)))
    d = np.abs((w - ref + np.pi) % (2 * np.pi) - np.pi)  # the same angle, either end of the cut
    assert d.max() <= 8 * float(jnp.finfo(dtype).eps) * 20
    assert float(jax.grad(wrap_angle)(jnp.asarray(7.0, dtype))) == 1.0


def test_set_index_is_at_set_without_a_scatter():
    """``set_index(x, i, v, axis)`` equals ``x.at[..., i].set(v)`` (values, gradients w.r.t.
    both, negative indices, any axis) and compiles to no scatter."""
    from rrjax.numerics import set_index

    x = jax.random.normal(jax.random.PRNGKey(0), (3, 5))
    for axis, i in ((0, 1), (1, 3), (-1, -1), (0, -3)):
        idx = (slice(None),) * (axis % 2) + (i,)
        v = jnp.full(x.shape[:axis % 2] + x.shape[axis % 2 + 1:], 7.0)
        assert jnp.array_equal(set_index(x, i, v, axis), x.at[idx].set(v))
        loss = lambda x, v, f: jnp.sum(jnp.sin(f(x, v)) ** 2)
        g_ours = jax.grad(loss, (0, 1))(x, v, lambda x, v: set_index(x, i, v, axis))
        g_ref = jax.grad(loss, (0, 1))(x, v, lambda x, v: x.at[idx].set(v))
        for a, b in zip(g_ours, g_ref):
            assert jnp.array_equal(a, b)
    hlo = jax.jit(lambda x: set_index(x, 2, x[:, 0] * 2.0)).lower(x).as_text()
    assert "scatter" not in hlo and "dynamic_update_slice" not in hlo
