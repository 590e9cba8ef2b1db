"""Shared numerics: NaN-free divisions and square roots, Newton steps, and roots whose
gradients come from the implicit function theorem. Used by fbga_jax, control, track and stack.

Every guard is a *double where*: the unsafe argument is replaced before the operation, so
neither the value nor the gradient of the discarded branch can be NaN or inf
(``jnp.where(ok, f(x), y)`` alone still differentiates ``f`` at the bad ``x``).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp


def safe_div(num, den, ok=None, fallback=0.0):
    """``num / den`` where ``ok`` (default ``den != 0``), else ``fallback``; NaN-free in value
    and gradient."""
    ok = den != 0 if ok is None else ok
    return jnp.where(ok, num / jnp.where(ok, den, 1.0), fallback)


def sqrt0(x):
    """``sqrt(x)`` for ``x > 0`` and 0 elsewhere, with a finite gradient everywhere."""
    pos = x > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


def newton_step(f, x):
    """One Newton step on the scalar equation ``f(x) = 0`` (no step where ``f'(x) = 0``)."""
    fx, dfx = jax.jvp(f, (x,), (jnp.ones_like(x),))
    return x - safe_div(fx, dfx, jnp.abs(dfx) > 0)


def newton(f, x0, steps: int):
    """``steps`` Newton steps from ``x0`` (a ``lax.scan``; differentiate the result through
    :func:`implicit_newton` or :func:`implicit_root`, never through the iterations)."""
    x, _ = jax.lax.scan(lambda x, _: (newton_step(f, x), None), x0, None, length=steps)
    return x


def implicit_newton(f, x_star):
    """The converged root ``x_star`` of ``f(x) = 0``, differentiable: its value is ``x_star``;
    its derivative that of one Newton step with the slope held fixed,
    ``dx = -df / f'(x_star)`` (the implicit function theorem)."""
    x_star = jax.lax.stop_gradient(x_star)
    fx, dfx = jax.jvp(f, (x_star,), (jnp.ones_like(x_star),))
    dfx = jax.lax.stop_gradient(dfx)
    step = safe_div(fx, dfx, jnp.abs(dfx) > 0)
    return x_star - (step - jax.lax.stop_gradient(step))


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def implicit_root(residual, w_star, params):
    """The root ``w_star`` of ``residual(w, params) = 0`` as a function of ``params``.

    Value: ``w_star`` as found by the solver (its iterations are never differentiated).
    Tangent, by the implicit function theorem at the active constraint:
    ``dw = -(dr/dparams . dparams) / (dr/dw)`` (0 where ``dr/dw`` vanishes). A
    ``custom_jvp``, so the forward pass pays nothing for it and reverse mode transposes it.
    """
    return jax.lax.stop_gradient(w_star)


@implicit_root.defjvp
def _implicit_root_jvp(residual, primals, tangents):
    w_star, params = primals
    _, d_params = tangents
    w = jax.lax.stop_gradient(w_star)
    _, r_w = jax.jvp(lambda z: residual(z, params), (w,), (jnp.ones_like(w),))
    _, r_dot = jax.jvp(lambda p: residual(w, p), (params,), (d_params,))
    return w, safe_div(-r_dot, r_w, jnp.abs(r_w) > 1e-300)


def dense_jacobian(resid):
    """``resid(u, args)`` whose forward-mode linearisation is one materialised Jacobian.

    A Gauss-Newton solver (optimistix) linearises the residuals and then applies the linear
    map many times: its transpose for the gradient, once per parameter for the QR. Through a
    long ``scan`` (a simulation) each use is another copy of the scan in the compiled program.
    Here the JVP computes ``J`` once by ``jacfwd`` (one primal run, one tangent per
    parameter) and returns ``J @ du``: every later use is a product with that matrix. For
    few parameters and many residuals; ``u`` a vector, ``args`` not differentiated."""

    def value_and_jac(u, args):
        jac, r = jax.jacfwd(lambda v: (resid(v, args),) * 2, has_aux=True)(u)
        return r, jac

    @jax.custom_jvp
    def wrapped(u, args):
        return resid(u, args)

    @wrapped.defjvp
    def _jvp(primals, tangents):
        u, args = primals
        r, jac = value_and_jac(u, args)
        return r, jac @ tangents[0]

    return wrapped


def once(x, like=None):
    """``x``, computed once for all its readers (the same value bit for bit, infinities and NaN
    included, and the same gradient).

    XLA's CPU fusion copies cheap elementwise work into every kernel that reads it; a value
    read by several kernels, and the chain behind it, is then computed once per reader. A
    division with several readers is kept as one kernel output instead, so ``x`` goes through
    ``x / 1`` with a per-element ``1`` XLA cannot fold, made from ``like`` (any finite array of
    ``x``'s shape, e.g. an int the kernel computes anyway) or from ``x == x``.
    (``optimization_barrier`` would say this directly, but the CPU pipeline removes barriers
    before fusion.)"""
    src = (x == x) if like is None else like
    one = jax.lax.stop_gradient(src.astype(x.dtype) * 0 + 1)
    return x / one


def set_index(x, i: int, value, axis: int = -1):
    """``x`` with entry ``i`` (static) of ``axis`` set to ``value``: ``x.at[..., i].set(value)``
    to the bit, and the same gradient, as one elementwise select. (``.at[].set`` is a scatter;
    XLA turns it into a dynamic-update-slice plus a bounds check of the constant index, and on a
    GPU each is a kernel of its own in every tick of a loop.)"""
    x = jnp.asarray(x)
    n = x.shape[axis]
    shape = [1] * x.ndim
    shape[axis] = n
    hit = (jnp.arange(n) == (i % n)).reshape(shape)
    return jnp.where(hit, jnp.expand_dims(jnp.asarray(value, x.dtype), axis), x)


def wrap_angle(x):
    """``x`` wrapped into ``[-pi, pi]``: ``x - 2 pi round(x / 2 pi)``, ``x`` itself (to the bit)
    where it is already there, and gradient 1. (``atan2(sin x, cos x)`` moves every angle by
    its rounding, and costs three library calls per element on the CPU.)"""
    two_pi = 2.0 * jnp.pi
    return x - jax.lax.stop_gradient(jnp.round(x / two_pi)) * two_pi


# ---------------------------------------------------------------------- sine and cosine
# XLA's CPU backend computes sin and cos by a scalar library call per element (~11 ns each
# in float64, ~5 ns in float32 on the 2-core CI machine, against ~0.3 ns for a multiply-add),
# which made them most of a G2 clothoid fit's time. ``sincos`` computes both from one
# argument reduction with polynomials XLA vectorises: the reduction to [-pi/4, pi/4] by
# pi/2 in three parts (Cody-Waite), then the minimax kernels of fdlibm (float64, Sun
# Microsystems' freely redistributable libm) or Cephes (float32). Within 2 ulps of numpy
# for |x| < 1e5 in float64 and |x| < 4 in float32 (~1e-7 absolute beyond), tested; used by
# the float64 Fresnel integrals (in float32 it is no faster there).
_PIO2_F64 = (1.57079632673412561417e+00, 6.07710050630396597660e-11,
             2.02226624871116645580e-21)
_PIO2_F32 = (1.5703125, 4.837512969970703125e-4, 7.54978995489188216e-8)
_SIN_F64 = (-1.66666666666666324348e-01, 8.33333333332248946124e-03,
            -1.98412698298579493134e-04, 2.75573137070700676789e-06,
            -2.50507602534068634195e-08, 1.58969099521155010221e-10)
_COS_F64 = (4.16666666666666019037e-02, -1.38888888888741095749e-03,
            2.48015872894767294178e-05, -2.75573143513906633035e-07,
            2.08757232129817482790e-09, -1.13596475577881948265e-11)
_SIN_F32 = (-1.6666654611e-1, 8.3321608736e-3, -1.9515295891e-4)
_COS_F32 = (4.166664568298827e-2, -1.388731625493765e-3, 2.443315711809948e-5)


def _horner(z, coeffs):
    acc = coeffs[-1]
    for c in reversed(coeffs[:-1]):
        acc = acc * z + c
    return acc


@jax.custom_jvp
def sincos(x):
    """``(sin x, cos x)`` for a float array, vectorised (see the note above); the gradient is
    ``(cos x, -sin x)`` from the same values."""
    f64 = jnp.result_type(x) == jnp.float64
    p1, p2, p3 = _PIO2_F64 if f64 else _PIO2_F32
    n = jnp.round(x * (2.0 / jnp.pi))
    r = ((x - n * p1) - n * p2) - n * p3
    z = r * r
    s = r + r * z * _horner(z, _SIN_F64 if f64 else _SIN_F32)
    c = 1.0 - 0.5 * z + z * z * _horner(z, _COS_F64 if f64 else _COS_F32)
    q = n.astype(jnp.int32)
    odd = (q & 1) == 1
    sin_x = jnp.where(odd, c, s)
    cos_x = jnp.where(odd, s, c)
    sin_x = jnp.where((q & 2) == 2, -sin_x, sin_x)
    cos_x = jnp.where(((q + 1) & 2) == 2, -cos_x, cos_x)
    return sin_x, cos_x


@sincos.defjvp
def _sincos_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    s, c = sincos(x)
    return (s, c), (c * dx, -s * dx)


def sin(x):
    """``sin x`` by :func:`sincos` (XLA drops the unused cosine)."""
    return sincos(x)[0]


# ---------------------------------------------------------------------- arctangent
# XLA's CPU arctangent is a scalar library call too (~15 ns per float32 element on the CI
# machine), and it rounds otherwise for arrays of fewer than 64 elements than for longer
# ones, so a car's numbers depended on the size of the batch it ran in. ``atan`` is Cephes'
# (Stephen L. Moshier, freely redistributable): the argument reduced by tan(3 pi / 8) and
# tan(pi / 8) (float32: a degree-4 polynomial in x^2) or by tan(3 pi / 8) and 0.66 (float64:
# a rational function of degree 4 / 5 and the low part of pi / 4). Tested against numpy.
_T3P8 = 2.41421356237309504880
_ATAN_F32 = (-3.33329491539e-1, 1.99777106478e-1, -1.38776856032e-1, 8.05374449538e-2)
_ATAN_P64 = (-6.485021904942025371773e1, -1.228866684490136173410e2,
             -7.500855792314704667340e1, -1.615753718733365076637e1,
             -8.750608600031904122785e-1)
_ATAN_Q64 = (1.945506571482613964425e2, 4.853903996359136964868e2,
             4.328810604912902668951e2, 1.650270098316988542046e2,
             2.485846490142306297962e1, 1.0)
_MOREBITS = 6.123233995736765886130e-17
_PIO2_LO_F32 = -4.371139006309477e-08  # pi / 2 - float32(pi / 2)


@jax.custom_jvp
def atan(x):
    """``arctan x`` for a float array, vectorised (see the note above); the gradient is
    ``1 / (1 + x^2)``, which needs no guard."""
    f64 = jnp.result_type(x) == jnp.float64
    a = jnp.abs(x)
    big = a > _T3P8
    mid = jnp.logical_and(~big, a > (0.66 if f64 else 0.4142135623730950))
    # Both reductions read a safe operand: -1/a only where a is large, (a-1)/(a+1) always
    # finite for a >= 0.
    r = jnp.where(big, -1.0 / jnp.where(big, a, 1.0), jnp.where(mid, (a - 1.0) / (a + 1.0), a))
    z = r * r
    if f64:
        p = r * (z * _horner(z, _ATAN_P64) / _horner(z, _ATAN_Q64)) + r
        y0 = jnp.where(big, jnp.pi / 2, jnp.where(mid, jnp.pi / 4, 0.0))
        p = p + jnp.where(big, _MOREBITS, jnp.where(mid, 0.5 * _MOREBITS, 0.0))
    else:
        lo = jnp.where(big, _PIO2_LO_F32, jnp.where(mid, 0.5 * _PIO2_LO_F32, 0.0))
        p = (r * z * _horner(z, _ATAN_F32) + lo) + r
        y0 = jnp.where(big, jnp.float32(jnp.pi / 2), jnp.where(mid, jnp.float32(jnp.pi / 4), 0.0))
    y = (y0 + p).astype(jnp.result_type(x))
    return jnp.copysign(y, x)


@atan.defjvp
def _atan_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    return atan(x), dx / (1.0 + x * x)
