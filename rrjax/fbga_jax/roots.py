"""FBGA's root solves: the envelope's signed distance, the C++ bracketing root finder, the
lateral speed cap and the boundary accelerations, each differentiable through the implicit
function theorem (:func:`rrjax.numerics.implicit_root`)."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from rrjax.fbga_jax.common import K_SMALL, TOL, V_TOP
from rrjax.fbga_jax.ggv import GGV
from rrjax.numerics import implicit_root, set_index, sqrt0 as _sqrt0

def _square_conversion(a, amin, amax):
    """C++ ``square_conversion``: ``2 (a - amin) / max(amax - amin, 1e-6) - 1`` clamped +-10."""
    return jnp.clip(2.0 * (a - amin) / jnp.maximum(amax - amin, 1e-6) - 1.0, -10.0, 10.0)


def signed_distance(ggv: GGV, ax, ay, v):
    """C++ ``Fb2d::signed_distance``: < 0 inside the envelope, > 0 outside (normalised)."""
    lim = ggv.ay_limit(v)
    ay_c = jnp.clip(ay, -lim, lim)
    x = _square_conversion(ax, ggv.ax_lower(ay_c, v), ggv.ax_upper(ay_c, v))
    y = _square_conversion(ay, -lim, lim)
    return jnp.maximum(jnp.maximum(x - 1.0, -1.0 - x), jnp.maximum(y - 1.0, -1.0 - y))


def cpp_root(f, a, b, active=True, max_iter: int = 200):
    """The C++ library's bracketing root finder (``BrentDekker::solve``), step for step.

    Inverse quadratic interpolation with a bisection fallback; stops when ``|f(x)| < tol``,
    when the bracket is smaller than ``tol``, or when a step is smaller than ``tol``. The
    last test can stop away from a root where ``f`` is flat; FBGA's results depend on that
    behaviour, so parity needs the same iteration. Returns ``(ok, x)``; ``ok`` is False when
    ``[a, b]`` does not bracket a sign change. ``lax.while_loop`` (vmap runs it until every
    element has stopped; ``active=False`` elements stop at once); use it on stopped-gradient
    inputs and differentiate with :func:`rrjax.numerics.implicit_root`.
    """
    # In float32 |f| < 1e-10 is out of reach: stop at a few ulps instead of at max_iter.
    tol = max(TOL, 4.0 * float(jnp.finfo(jnp.result_type(a)).eps))
    f1, f2 = f(a), f(b)
    root_at_a, root_at_b = f1 == 0, f2 == 0
    bracketed = ~(f1 * f2 > 0)
    done0 = root_at_a | root_at_b | ~bracketed | ~active
    x_init = jnp.where(root_at_a, a, jnp.where(root_at_b, b, jnp.nan * a))
    state = (a, b, a, f1, b, f2, 0.5 * (a + b), done0, x_init, jnp.zeros((), jnp.int32))

    def cond(st):
        return ~st[7] & (st[9] <= max_iter)

    def body(st):
        lo, hi, x1, f1, x2, f2, x3, done, x0, it = st
        f3 = f(x3)
        hit = jnp.abs(f3) < tol
        lo_n = jnp.where(f1 * f3 < 0.0, lo, x3)
        hi_n = jnp.where(f1 * f3 < 0.0, x3, hi)
        small = (hi_n - lo_n) < tol * jnp.maximum(jnp.abs(hi_n), 1.0)
        denom = (f2 - f1) * (f3 - f1) * (f2 - f3)
        numer = x3 * (f1 - f2) * (f2 - f3 + f1) + f2 * x1 * (f2 - f3) + f1 * x2 * (f3 - f1)
        dz = denom != 0.0
        dx = jnp.where(dz, f3 * numer / jnp.where(dz, denom, 1.0), hi_n - lo_n)
        x = x3 + dx
        outside = (hi_n - x) * (x - lo_n) < 0.0
        x = jnp.where(outside, lo_n + 0.5 * (hi_n - lo_n), x)
        move2 = x1 < x3
        x2_n, f2_n = jnp.where(move2, x3, x2), jnp.where(move2, f3, f2)
        x1_n, f1_n = jnp.where(move2, x1, x3), jnp.where(move2, f1, f3)
        tiny = jnp.abs(x - x3) < tol
        result = jnp.where(hit, x3, jnp.where(small, 0.5 * (x1 + x2), x))
        stop = hit | small | tiny
        return (lo_n, hi_n, x1_n, f1_n, x2_n, f2_n, x, stop, jnp.where(stop, result, x0), it + 1)

    st = jax.lax.while_loop(cond, body, state)
    ok = root_at_a | root_at_b | (bracketed & st[7])
    return ok, st[8]


def bracket_root(f_of, params, a, b, active=True):
    """``cpp_root`` on stopped-gradient inputs, then the IFT step ``x - f(x)/f'(x)``.

    Inactive elements skip the iteration (``lax.cond`` unbatched, an inactive mask batched).
    """
    sg = jax.lax.stop_gradient
    p0, a0, b0 = sg(params), sg(a), sg(b)
    active = jnp.asarray(active)
    ok, x = jax.lax.cond(
        active,
        lambda: cpp_root(lambda z: f_of(z, p0), a0, b0, active),
        lambda: (jnp.zeros((), bool), a0),
    )
    x = jnp.where(ok, x, a0)
    return ok, implicit_root(f_of, x, params)


def _lateral_speed(ggv: GGV, abs_k, offset, factor):
    """Smallest ``v >= 0`` with ``abs_k v^2 = factor * ay_lim(v) - offset`` (closed form per
    piece of the piecewise-linear lateral limit); ``inf`` when there is none."""
    alpha, beta, lo, hi = ggv.ay_limit_pieces()
    k = abs_k[..., None]
    a_ = factor * alpha - offset
    b_ = factor * beta
    disc = b_ * b_ + 4.0 * k * a_
    k_pos = k > 0
    root = (b_ + _sqrt0(disc)) / jnp.where(k_pos, 2.0 * k, 1.0)
    valid = k_pos & (disc >= 0) & (root >= jnp.maximum(lo, 0.0)) & (root <= hi) & (root >= 0)
    return jnp.min(jnp.where(valid, root, jnp.inf), axis=-1)


def _lateral_speed_root(ggv: GGV, abs_k, offset, factor):
    """:func:`_lateral_speed` with its gradient from the implicit function theorem."""
    v = jax.lax.stop_gradient(_lateral_speed(ggv, abs_k, offset, factor))
    finite = jnp.isfinite(v)
    v_safe = jnp.where(finite, v, 1.0)
    res = _lateral_residual(factor)
    return jnp.where(finite, implicit_root(res, v_safe, (ggv, abs_k, offset)), jnp.inf)


@functools.lru_cache(maxsize=None)
def _lateral_residual(factor: float):
    """``abs_k v^2 - factor ay_lim(v) + offset`` (one function object per factor, so the
    implicit-differentiation rule is traced once)."""

    def res(v, p):
        ggv, abs_k, offset = p
        return abs_k * v * v - factor * ggv.ay_limit(v) + offset

    return res


def boundary_root(ggv: GGV, w_ref, two_l, k, forward: bool, newton_steps: int,
                  unroll: int | bool = 1):
    """Exact root of the C++ boundary equation, without iterating like the C++ solver.

    The constrained node (end node forward, start node backward) has speed^2 ``w`` with
    ``ax = (w - w_ref) / 2L`` (forward) or ``ax = (w_ref - w) / 2L`` (backward), and sits on
    the envelope when its signed distance is ``-tol``: either (a) ``ax`` on the traction /
    braking boundary moved inwards by tol, or (b) ``|k| w = ay_lim(sqrt w) (1 - tol)``. Both
    tighten monotonically, so the root is the one reached first: ``w = min(w_a, w_b)``.
    (a) is solved in closed form for the ellipse (a quadratic in w) and the box, then refined
    by ``newton_steps`` Newton steps for other shapes and speed-dependent limits; (b) in
    closed form per piece of the lateral limit. Gradients by the implicit function theorem.
    Returns ``ax``.
    """
    abs_k = jnp.abs(k)
    v_b = _lateral_speed_root(ggv, jnp.where(abs_k > 0, abs_k, 1.0), 0.0, 1.0 - TOL)
    has_b = (abs_k > 0) & jnp.isfinite(v_b)
    w_b = jnp.where(has_b, jnp.where(has_b, v_b, 0.0) ** 2, jnp.inf)
    sgn = 1.0 if forward else -1.0

    residual_p = _boundary_residual(forward)
    residual = lambda w: residual_p(w, (ggv, w_ref, two_l, k))

    v_ref = _sqrt0(w_ref)
    lim = ggv.ay_limit(v_ref)
    up0, lo0 = ggv.ax_range_at_zero_ay(v_ref)
    c = jnp.abs(up0 - 0.5 * TOL * (up0 - lo0) if forward else lo0 + 0.5 * TOL * (up0 - lo0))
    q = 1.0 / two_l
    # Ellipse: (q (w - w_ref))^2 = c^2 (1 - (k w / lim)^2), the larger root.
    m = (c * k / jnp.where(lim > 0, lim, 1.0)) ** 2
    disc = c * c * (q * q + m) - m * q * q * w_ref * w_ref
    w_ell = (q * q * w_ref + _sqrt0(disc)) / (q * q + m)
    is_box = jnp.isinf(ggv.p_acc if forward else ggv.p_brk)
    w_a = jax.lax.stop_gradient(jnp.where(is_box, w_ref + two_l * c, w_ell))

    # Newton, kept inside [w_ref, w_b]: beyond the lateral limit the boundary is flat (zero)
    # and an unbounded step would land on a spurious root there.
    lo0 = jax.lax.stop_gradient(w_ref)
    hi0 = jax.lax.stop_gradient(jnp.where(jnp.isfinite(w_b), jnp.maximum(w_b, w_ref), jnp.inf))

    def newton(w, _):
        r, r_w = jax.jvp(residual, (w,), (jnp.ones_like(w),))
        ok = jnp.abs(r_w) > 1e-12
        return jnp.clip(w - jnp.where(ok, r / jnp.where(ok, r_w, 1.0), 0.0), lo0, hi0), None

    if newton_steps:
        w_a, _ = jax.lax.scan(newton, jnp.clip(w_a, lo0, hi0), None, length=newton_steps,
                              unroll=unroll)
    w_a = implicit_root(residual_p, w_a, (ggv, w_ref, two_l, k))
    w = jnp.minimum(w_a, w_b)
    return sgn * (w - w_ref) / two_l


@functools.lru_cache(maxsize=None)
def _boundary_residual(forward: bool):
    """``+-(w - w_ref) / 2L - B(k w, sqrt w)``, B the traction (forward) or braking boundary
    moved inwards by tol."""
    sgn = 1.0 if forward else -1.0

    def residual(w, p):
        ggv, w_ref, two_l, k = p
        v = _sqrt0(w)
        up, lo = ggv.ax_upper(k * w, v), ggv.ax_lower(k * w, v)
        b = up - 0.5 * TOL * (up - lo) if forward else lo + 0.5 * TOL * (up - lo)
        return sgn * (w - w_ref) / two_l - b

    return residual


def compute_vmax(ggv: GGV, kappa, v_end, solver: str = "cpp"):
    """The lateral speed cap of every node, as C++ ``compute_Vmax`` (v_end caps the last).

    ``solver="cpp"`` runs the C++ root finder; ``"exact"`` the closed form.
    """
    top = jnp.minimum(ggv.v_max, V_TOP)
    small = jnp.abs(kappa) < K_SMALL
    k_safe = jnp.where(small, 1.0, kappa)
    if solver == "exact":
        v = _lateral_speed_root(ggv, jnp.abs(k_safe), TOL, 1.0)
        vmax = jnp.where(small | ~(v <= top), top, v)
        return set_index(vmax, -1, jnp.minimum(v_end, vmax[-1]), axis=0)

    def f(v, p):
        g, k = p
        # k v^2 - ay_max(v) + tol for k > 0;  k v^2 - ay_min(v) - tol for k < 0.
        return jnp.where(k > 0, k * v * v - g.ay_limit(v) + TOL, k * v * v + g.ay_limit(v) - TOL)

    zero = jnp.zeros((), dtype=kappa.dtype)
    ok, v = jax.vmap(lambda k: bracket_root(f, (ggv, k), zero, top + zero))(k_safe)
    vmax = jnp.where(small | ~ok, top, jnp.minimum(v, top))
    return set_index(vmax, -1, jnp.minimum(v_end, vmax[-1]), axis=0)
