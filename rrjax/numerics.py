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
