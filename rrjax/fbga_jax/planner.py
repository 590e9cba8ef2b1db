"""FBGA: the forward-backward velocity planner under generic g-g-v limits, in JAX.

Same semantics as the authors' C++ library (Piazza et al., RA-L 2026; PyPI ``fbga-py``,
``fbga_py.Fb2d``):

* nodes ``s_i`` with curvature ``kappa_i``; each segment ``[s_i, s_{i+1}]`` (length ``L_i``)
  has a constant ``ax_i`` and ``v(s)^2 = v_i^2 + 2 ax_i (s - s_i)``; ``ay = kappa v^2``.
* **lateral cap** ``vmax_i``: the smallest root of ``|kappa_i| v^2 = ay_lim(v) - tol`` (top
  speed where ``|kappa_i| < 1e-4`` or no root), the last one capped by the end speed.
* **forward pass** from ``v0 = min(v_start, vmax_0)``: the largest ``ax`` allowed at the start
  node (or the one reaching ``vmax_{i+1}`` exactly, if allowed) is taken if the end node is
  inside the envelope; otherwise the end node is put on the envelope's boundary (the root of
  the C++ signed distance ``+ tol``); a segment with no feasible ``ax`` is ``FORWARD_NAN`` and
  keeps its speed.
* **backward pass** from the end: a forward segment that already lands on the next speed is
  kept (FORWARD); else the mean acceleration is used when feasible at both ends (TRANSITION);
  else the start node is put on the braking boundary (BACKWARD); ``BACKWARD_NAN`` otherwise.
* ``fbga_cyclic``: ``compute_cyclic``'s two passes (a run from top speed, then one whose start
  and end speed are ``min(v_start, v_end)`` of the first). ``mode="fixed_point"`` repeats the
  second pass until ``v(start) = v(end)`` (a true periodic profile; documented improvement).

Everything is ``lax.scan`` with fixed iteration counts; branches are ``jnp.where``. Root
solves are closed forms (ellipse, box, piecewise-linear lateral limit) refined by a fixed
number of Newton steps where the shape needs them; their gradients come from the implicit
function theorem at the active constraint (one Newton step with a stopped derivative on the
converged root), never from differentiating the iterations.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rrjax.fbga_jax.ggv import GGV

TOL = 1e-10  # the C++ solver tolerance (STD_TOL); it also offsets the boundary roots
V_TOP = 130.0  # the C++ VMAX_SPEED [m/s]
K_SMALL = 1e-4  # curvature below which the lateral cap is the top speed (as in C++)

UNKNOWN, FORWARD, BACKWARD, TRANSITION, FORWARD_NAN, BACKWARD_NAN = 0, 1, 2, 3, 4, 5
SEGMENT_TYPES = {0: "UNKNOWN", 1: "FORWARD", 2: "BACKWARD", 3: "TRANSITION",
                 4: "FORWARD_NAN", 5: "BACKWARD_NAN"}


class Profile(NamedTuple):
    """A velocity profile on the nodes of the horizon.

    Attributes:
      v: (N,) node speeds [m/s] (as ``Fb2d.evalV(s_i)``).
      ax: (N-1,) constant longitudinal acceleration per segment [m/s^2].
      ay: (N,) lateral acceleration at the nodes ``kappa v^2`` [m/s^2].
      t: (N,) arrival time at each node [s], ``t[0] = 0``.
      lap_time: total time [s] (``compute``'s return value).
      segment_type: (N-1,) int, FORWARD=1, BACKWARD=2, TRANSITION=3, FORWARD_NAN=4,
        BACKWARD_NAN=5 (the C++ ``SegmentType`` codes).
      vmax: (N,) lateral speed cap [m/s].
      feasible: True when no segment is a NAN type and the profile is finite.
    """

    v: jax.Array
    ax: jax.Array
    ay: jax.Array
    t: jax.Array
    lap_time: jax.Array
    segment_type: jax.Array
    vmax: jax.Array
    feasible: jax.Array


# ---------------------------------------------------------------------- helpers
def _sqrt0(x):
    """sqrt with value 0 and finite gradient for x <= 0 (double-where)."""
    pos = x > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


def _cmp_tol(x):
    """The C++ comparison tolerance, widened to a few ulps where the dtype cannot hold 1e-10
    (float32); exactly ``TOL`` in float64."""
    return max(TOL, 16.0 * float(jnp.finfo(jnp.result_type(x)).eps))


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


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _implicit(residual, w_star, params):
    """The root ``w_star`` of ``residual(w, params) = 0`` as a function of ``params``.

    Value: ``w_star`` as found by the solver (its iterations are never differentiated).
    Tangent, by the implicit function theorem at the active constraint:
    ``dw = -(dr/dparams . dparams) / (dr/dw)`` (0 where ``dr/dw`` vanishes). A
    ``custom_jvp``, so the forward pass pays nothing for it and reverse mode transposes it.
    """
    return jax.lax.stop_gradient(w_star)


@_implicit.defjvp
def _implicit_jvp(residual, primals, tangents):
    w_star, params = primals
    _, d_params = tangents
    w = jax.lax.stop_gradient(w_star)
    _, r_w = jax.jvp(lambda z: residual(z, params), (w,), (jnp.ones_like(w),))
    _, r_dot = jax.jvp(lambda p: residual(w, p), (params,), (d_params,))
    ok = jnp.abs(r_w) > 1e-300
    return w, jnp.where(ok, -r_dot / jnp.where(ok, r_w, 1.0), 0.0)


def cpp_root(f, a, b, active=True, max_iter: int = 200):
    """The C++ library's bracketing root finder (``BrentDekker::solve``), step for step.

    Inverse quadratic interpolation with a bisection fallback; stops when ``|f(x)| < tol``,
    when the bracket is smaller than ``tol``, or when a step is smaller than ``tol``. The
    last test can stop away from a root where ``f`` is flat; FBGA's results depend on that
    behaviour, so parity needs the same iteration. Returns ``(ok, x)``; ``ok`` is False when
    ``[a, b]`` does not bracket a sign change. ``lax.while_loop`` (vmap runs it until every
    element has stopped; ``active=False`` elements stop at once); use it on stopped-gradient
    inputs and differentiate with :func:`_implicit`.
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


def _root(f_of, params, a, b, active=True):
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
    return ok, _implicit(f_of, x, params)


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


def _lateral_speed_implicit(ggv: GGV, abs_k, offset, factor):
    """:func:`_lateral_speed` with its gradient from the implicit function theorem."""
    v = jax.lax.stop_gradient(_lateral_speed(ggv, abs_k, offset, factor))
    finite = jnp.isfinite(v)
    v_safe = jnp.where(finite, v, 1.0)
    res = _lateral_residual(factor)
    return jnp.where(finite, _implicit(res, v_safe, (ggv, abs_k, offset)), jnp.inf)


@functools.lru_cache(maxsize=None)
def _lateral_residual(factor: float):
    """``abs_k v^2 - factor ay_lim(v) + offset`` (one function object per factor, so the
    implicit-differentiation rule is traced once)."""

    def res(v, p):
        ggv, abs_k, offset = p
        return abs_k * v * v - factor * ggv.ay_limit(v) + offset

    return res


def _boundary_root(ggv: GGV, w_ref, two_l, k, forward: bool, newton_steps: int):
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
    v_b = _lateral_speed_implicit(ggv, jnp.where(abs_k > 0, abs_k, 1.0), 0.0, 1.0 - TOL)
    has_b = (abs_k > 0) & jnp.isfinite(v_b)
    w_b = jnp.where(has_b, jnp.where(has_b, v_b, 0.0) ** 2, jnp.inf)
    sgn = 1.0 if forward else -1.0

    residual_p = _boundary_residual(forward)
    residual = lambda w: residual_p(w, (ggv, w_ref, two_l, k))

    v_ref = _sqrt0(w_ref)
    lim = ggv.ay_limit(v_ref)
    up0, lo0 = ggv.ax_upper(0.0 * v_ref, v_ref), ggv.ax_lower(0.0 * v_ref, v_ref)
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
        w_a, _ = jax.lax.scan(newton, jnp.clip(w_a, lo0, hi0), None, length=newton_steps)
    w_a = _implicit(residual_p, w_a, (ggv, w_ref, two_l, k))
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
        v = _lateral_speed_implicit(ggv, jnp.abs(k_safe), TOL, 1.0)
        vmax = jnp.where(small | ~(v <= top), top, v)
        return vmax.at[-1].set(jnp.minimum(v_end, vmax[-1]))

    def f(v, p):
        g, k = p
        # k v^2 - ay_max(v) + tol for k > 0;  k v^2 - ay_min(v) - tol for k < 0.
        return jnp.where(k > 0, k * v * v - g.ay_limit(v) + TOL, k * v * v + g.ay_limit(v) - TOL)

    zero = jnp.zeros((), dtype=kappa.dtype)
    ok, v = jax.vmap(lambda k: _root(f, (ggv, k), zero, top + zero))(k_safe)
    vmax = jnp.where(small | ~ok, top, jnp.minimum(v, top))
    return vmax.at[-1].set(jnp.minimum(v_end, vmax[-1]))


def _sqrt_cpp(x):
    """``sqrt`` as the C++ code uses it (NaN below 0), with a NaN-free gradient."""
    pos = x > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), jnp.where(x == 0, 0.0, jnp.nan))


def _bracket_end(f, a_solver, lo, hi, active):
    """C++ BW: if ``f(a_solver) > 0``, the first of 100 points from ``lo`` towards ``hi`` with
    ``f < 0`` replaces it (a while loop: it only runs where needed)."""
    a_solver, lo, hi = (jax.lax.stop_gradient(x) for x in (a_solver, lo, hi))

    def cond(st):
        i, found, _ = st
        return ~found & (i < 100)

    def body(st):
        i, _, a = st
        x = lo + i.astype(lo.dtype) / 100.0 * (hi - lo)
        hit = f(x) < 0.0
        return i + 1, hit, jnp.where(hit, x, a)

    need = active & (f(a_solver) > 0)
    _, _, a = jax.lax.while_loop(cond, body, (jnp.zeros((), jnp.int32), ~need, a_solver))
    return a


def _solver_start(ggv: GGV, v, k):
    """C++ ``a_solver``: mid-point of the ax range at the lateral limit on the side of ``k``."""
    lim = jnp.where(k >= 0, ggv.ay_limit(v), -ggv.ay_limit(v))
    return 0.5 * (ggv.ax_lower(lim, v) + ggv.ax_upper(lim, v))


# ---------------------------------------------------------------------- passes
def _forward_pass(ggv: GGV, L, k, vmax, v_start, solver="cpp", newton_steps=4):
    """C++ ``Fb2d::FW``; returns per-segment (v0, a, type) and the updated caps."""
    v0_init = jnp.minimum(v_start, vmax[0])

    def step(v0, seg):
        Li, k0, k1, v1t = seg
        two_l = 2.0 * Li
        w0 = v0 * v0
        lim0 = ggv.ay_limit(v0)
        ay0c = jnp.clip(k0 * w0, -lim0, lim0)
        up0, lo0 = ggv.ax_upper(ay0c, v0), ggv.ax_lower(ay0c, v0)
        a_reach = (v1t * v1t - w0) / two_l
        reach = (a_reach >= lo0) & (a_reach <= up0)
        axmax0 = jnp.where(reach, a_reach, up0)
        va = lambda a: _sqrt_cpp(2.0 * a * Li + w0)

        def f(a, p):  # signed distance of the end node + tol (C++ operation order)
            g, v0_, k1_, L_ = p
            v_end = _sqrt_cpp(2.0 * a * L_ + v0_ * v0_)
            return signed_distance(g, a, k1_ * (v_end * v_end), v_end) + TOL

        tol = _cmp_tol(v0)
        direct = f(axmax0, (ggv, v0, k1, Li)) - TOL <= tol
        a_solver = _solver_start(ggv, v0, k0)
        if solver == "cpp":
            found, ax_root = _root(f, (ggv, v0, k1, Li), a_solver, axmax0, active=~direct)
        else:
            found = f(a_solver, (ggv, v0, k1, Li)) <= 0.0
            ax_root = _boundary_root(ggv, w0, two_l, k1, True, newton_steps)
            ax_root = jnp.clip(ax_root, a_solver, axmax0)
        ax0 = jnp.where(direct, axmax0, ax_root)
        # Reaching the cap directly ends at v1t exactly: its recomputed sqrt may round one ulp
        # above v1t (compiled arithmetic differs from the C++'s), which must not turn the
        # segment into FORWARD_NAN.
        v_end = jnp.where(direct & reach, v1t, va(ax0))
        ok = (direct | found) & (v_end <= v1t)
        v_next = jnp.where(ok, jnp.maximum(0.0, jnp.minimum(v1t, v_end)),
                           jnp.maximum(0.0, jnp.minimum(v1t, v0)))
        seg_type = jnp.where(ok, FORWARD, FORWARD_NAN)
        return v_next, (v0, jnp.where(ok, ax0, 0.0), seg_type, v_next)

    _, (v0s, a, types, v_next) = jax.lax.scan(step, v0_init, (L, k[:-1], k[1:], vmax[1:]))
    vmax_fw = jnp.concatenate([v0_init[None], v_next])
    return v0s, a, types, vmax_fw


def _backward_pass(ggv: GGV, L, k, v0s, a_fw, types_fw, vmax_fw, solver="cpp", newton_steps=4):
    """C++ ``Fb2d::BW``; returns per-segment (v0, a, type)."""
    vf_last = _sqrt0(v0s[-1] ** 2 + 2.0 * a_fw[-1] * L[-1])
    v1_init = jnp.where(types_fw[-1] == FORWARD, vf_last, vmax_fw[-1])

    def step(v1, seg):
        Li, k0, k1, v0, a_f, t_f, vm0, vm1 = seg
        two_l = 2.0 * Li
        w1 = v1 * v1
        lim1 = ggv.ay_limit(v1)
        ayfc = jnp.clip(k1 * w1, -lim1, lim1)
        upf, lof = ggv.ax_upper(ayfc, v1), ggv.ax_lower(ayfc, v1)
        amean = (w1 - v0 * v0) / two_l
        vb_rad = lambda b: -2.0 * b * Li + w1
        vb = lambda b: _sqrt0(vb_rad(b))
        reach_max = jnp.minimum(vm0, vb(lof))
        reach_min = jnp.where(vb_rad(upf) >= 0, jnp.maximum(0.0, vb(upf)), 0.0)
        reachable = (v0 >= reach_min) & (v0 <= reach_max)
        candidate = (amean >= lof) & (amean <= upf)
        def f(b, p):  # signed distance of the start node + tol (C++ operation order)
            g, v1_, k0_, L_ = p
            v_start = _sqrt_cpp(-2.0 * b * L_ + v1_ * v1_)
            return signed_distance(g, b, k0_ * (v_start * v_start), v_start) + TOL

        params = (ggv, v1, k0, Li)
        sd_b = lambda b: f(b, params) - TOL
        tol = _cmp_tol(v1)
        valid = (vb_rad(amean) >= 0) & (sd_b(amean) <= tol)
        vf_fw = _sqrt0(v0 * v0 + two_l * a_f)
        rel = jnp.maximum(1.0, v1) if tol > TOL else 1.0  # float64: the C++ absolute test
        keep_forward = (t_f == FORWARD) & (jnp.abs(vf_fw - v1) <= tol * rel)
        transition = ~keep_forward & candidate & reachable & valid
        # BACKWARD: braking boundary at the start node.
        direct = sd_b(lof) <= tol
        need_root = ~keep_forward & ~transition & ~direct
        if solver == "cpp":
            a_solver = _bracket_end(lambda b: f(b, jax.lax.stop_gradient(params)),
                                    _solver_start(ggv, v1, k1), lof, upf, need_root)
            found, ax_root = _root(f, params, lof, a_solver, active=need_root)
        else:
            # The C++ 100-point scan for a bracket, by its most feasible candidate.
            a_solver = _solver_start(ggv, v1, k1)
            probe = lof + 0.99 * (upf - lof)
            at_solver = f(a_solver, params) <= 0.0
            found = at_solver | (f(probe, params) < 0.0)
            ax_root = _boundary_root(ggv, w1, two_l, k0, False, newton_steps)
            ax_root = jnp.clip(ax_root, lof, jnp.where(at_solver, a_solver, probe))
        ax_b = jnp.where(direct, lof, ax_root)
        ok_b = direct | found
        v_tmp = jnp.maximum(0.0, jnp.minimum(jnp.minimum(vm0, vm1), jnp.minimum(v1, v0)))
        a_nan = (w1 - v_tmp * v_tmp) / two_l

        a = jnp.where(keep_forward, a_f, jnp.where(transition, amean, jnp.where(ok_b, ax_b, a_nan)))
        v0_new = jnp.where(keep_forward | transition, v0, jnp.where(ok_b, vb(ax_b), v_tmp))
        v1_new = jnp.where(keep_forward, v0,
                           jnp.where(transition, vb(amean), jnp.where(ok_b, vb(ax_b), v_tmp)))
        seg_type = jnp.where(keep_forward, t_f, jnp.where(
            transition, TRANSITION, jnp.where(ok_b, BACKWARD, BACKWARD_NAN)))
        return v1_new, (v0_new, a, seg_type)

    seq = (L, k[:-1], k[1:], v0s, a_fw, types_fw, vmax_fw[:-1], vmax_fw[1:])
    _, (v0_out, a_out, types_out) = jax.lax.scan(step, v1_init, seq, reverse=True)
    return v0_out, a_out, types_out


def solve_profile(s, kappa, v_start, v_end, ggv: GGV, solver="cpp", newton_steps=4) -> Profile:
    """FBGA's traced core: the profile over nodes ``s (N,)`` with curvature ``kappa (N,)`` from
    ``v_start`` with the end speed capped at ``v_end`` [m/s]. No input checks and static
    ``solver`` / ``newton_steps``: the function to call inside ``jit``, ``vmap``, ``scan``
    (the closed loop); :func:`fbga` is the checked entry point."""
    if solver not in ("cpp", "exact"):
        raise ValueError(f"solver must be 'cpp' or 'exact', got {solver!r}")
    L = jnp.diff(s)
    vmax = compute_vmax(ggv, kappa, v_end, solver)
    v0s, a_fw, t_fw, vmax_fw = _forward_pass(ggv, L, kappa, vmax, v_start, solver, newton_steps)
    v0s, a, types = _backward_pass(ggv, L, kappa, v0s, a_fw, t_fw, vmax_fw, solver, newton_steps)
    vf = _sqrt0(v0s * v0s + 2.0 * a * L)
    v = jnp.concatenate([v0s[:1], vf])
    denom = v0s + vf
    ok_t = denom > 0
    dt = jnp.where(ok_t, 2.0 * L / jnp.where(ok_t, denom, 1.0), jnp.inf)
    t = jnp.concatenate([jnp.zeros_like(dt[:1]), jnp.cumsum(dt)])
    feasible = jnp.all((types == FORWARD) | (types == BACKWARD) | (types == TRANSITION))
    feasible = feasible & jnp.all(ok_t) & jnp.all(jnp.isfinite(v))
    return Profile(v=v, ax=a, ay=kappa * v * v, t=t, lap_time=t[-1], segment_type=types,
                   vmax=vmax, feasible=feasible)


# ---------------------------------------------------------------------- public API
def _check_inputs(s, kappa, v0, ggv):
    """Python-boundary checks (skipped under tracing, where infeasibility is a flag)."""
    if not isinstance(ggv, GGV):
        raise TypeError(f"ggv must be a rrjax.fbga_jax.GGV, got {type(ggv).__name__}")
    for name, a in (("s", s), ("kappa", kappa), ("v0", v0)):
        if isinstance(a, jax.core.Tracer):
            return
    s_np, k_np = np.asarray(s), np.asarray(kappa)
    if s_np.ndim < 1 or s_np.shape[-1] < 2:
        raise ValueError(f"s must have at least 2 nodes, got shape {s_np.shape}")
    if k_np.shape != s_np.shape:
        raise ValueError(f"kappa must have the shape of s {s_np.shape}, got {k_np.shape}")
    if not np.all(np.isfinite(s_np)) or not np.all(np.isfinite(k_np)):
        raise ValueError("s and kappa must be finite (found NaN or inf)")
    bad = np.argwhere(np.diff(s_np, axis=-1) <= 0)
    if bad.size:
        i = tuple(bad[0])
        raise ValueError(f"s must increase strictly: s[{i[-1] + 1}] <= s[{i[-1]}] at batch index {i[:-1]}")
    v0_np = np.asarray(v0)
    if not np.all(np.isfinite(v0_np)) or np.any(v0_np < 0):
        raise ValueError(f"v0 must be a finite speed >= 0 m/s, got {v0_np}")


@functools.partial(jax.jit, static_argnames=("solver", "newton_steps"))
def _fbga_jit(s, kappa, v0, v_end, ggv, solver, newton_steps):
    return solve_profile(s, kappa, v0, v_end, ggv, solver, newton_steps)


def auto_newton_steps(ggv: GGV, newton_steps=None) -> int:
    """``newton_steps`` if given, else the count the envelope's static shape needs: 0 where
    the closed form is exact (a constant-limit ellipse or box, at any scale), else 8. Decide
    it on a concrete envelope, outside traced code."""
    if newton_steps is not None:
        return int(newton_steps)
    try:
        shapes = {float(ggv.p_acc), float(ggv.p_brk)}
    except jax.errors.ConcretizationTypeError:
        return 8
    exact = ggv.v_grid.shape[-1] == 1 and shapes <= {2.0, float("inf")}
    return 0 if exact else 8


def _pick_solver(solver, dtype):
    """``None`` -> ``"cpp"`` in float64, ``"exact"`` otherwise; ``"cpp"`` needs float64 (its
    1e-10 stopping tests and early stops are the C++'s; in float32 they stop far from roots)."""
    is64 = jnp.dtype(dtype) == jnp.float64
    if solver is None:
        return "cpp" if is64 else "exact"
    if solver == "cpp" and not is64:
        raise ValueError("solver='cpp' reproduces the C++ library in float64 only; enable "
                         "jax_enable_x64 or use solver='exact' for float32")
    if solver not in ("cpp", "exact"):
        raise ValueError(f"solver must be 'cpp' or 'exact', got {solver!r}")
    return solver


def fbga(s, kappa, v0, ggv: GGV, v_end=None, *, solver: str | None = None,
         newton_steps: int | None = None) -> Profile:
    """Time-optimal speed profile over an open horizon (C++ ``Fb2d::compute``).

    Args:
      s: (N,) strictly increasing arc lengths [m] (non-uniform grids allowed).
      kappa: (N,) curvature at the nodes [1/m].
      v0: start speed [m/s] (capped by the lateral limit at s[0]).
      ggv: the envelope.
      v_end: cap on the end speed [m/s]; default the envelope's ``v_max`` (C++ ``vfmax``).
      solver: ``"cpp"`` (the default in float64) runs the C++ library's root finder step for
        step, so node speeds match ``fbga_py`` to ~1e-10 m/s, including the places where that
        finder stops early on a flat stretch (float64 only); ``"exact"`` solves the same boundary equations in closed
        form (plus ``newton_steps`` Newton refinements; default 0 for constant-limit ellipses
        and boxes, where the closed form is exact, else 8): no inner loops, ~20x faster in batch, and identical to ``"cpp"`` except
        where the C++ finder stops early; the default in float32. Use ``"exact"`` for batched
        rollouts and tuning.

    Returns:
      :class:`Profile`. Batch with ``jax.vmap`` (``in_axes`` over any of the arguments).
    """
    _check_inputs(s, kappa, v0, ggv)
    s = jnp.asarray(s)
    dtype = s.dtype if jnp.issubdtype(s.dtype, jnp.floating) else jnp.result_type(float)
    s = s.astype(dtype)
    v_end = ggv.v_max if v_end is None else v_end
    solver = _pick_solver(solver, dtype)
    return _fbga_jit(s, jnp.asarray(kappa, dtype), jnp.asarray(v0, dtype),
                     jnp.asarray(v_end, dtype), ggv, solver, auto_newton_steps(ggv, newton_steps))


def _cyclic(s, kappa, ggv, mode, passes, solver, newton_steps):
    top = jnp.minimum(ggv.v_max, V_TOP)
    solve = lambda v_c: solve_profile(s, kappa, v_c, v_c, ggv, solver, newton_steps)
    prof = solve(top)
    prof = solve(jnp.minimum(prof.v[0], prof.v[-1]))
    if mode == "paper":
        return prof

    def again(prof, _):
        return solve(jnp.minimum(prof.v[0], prof.v[-1])), None

    prof, _ = jax.lax.scan(again, prof, None, length=passes - 1)
    closed = jnp.abs(prof.v[0] - prof.v[-1]) <= 1e-9 * jnp.maximum(1.0, prof.v[0])
    return prof._replace(feasible=prof.feasible & closed)


_cyclic_jit = jax.jit(_cyclic, static_argnums=(3, 4, 5, 6))


def fbga_cyclic(s, kappa, ggv: GGV, mode: str = "paper", passes: int = 4, *,
                solver: str | None = None, newton_steps: int | None = None) -> Profile:
    """Speed profile of a closed lap; ``s[-1]`` is the lap length, node N-1 is node 0 again.

    Args:
      s, kappa: (N,) nodes of the closed lap, including the closing node (``kappa[-1]`` should
        equal ``kappa[0]``).
      mode: ``"paper"`` — the C++ ``compute_cyclic``: one run from top speed, then one whose
        start and end speeds are ``min(v_start, v_end)`` of the first (what the authors
        ship; through the Python binding, two calls of ``compute``); ``"fixed_point"`` —
        repeat that second pass up to ``passes`` times in all, so that ``v(start) = v(end)``
        (a periodic profile; ``feasible`` is False if it did not close).
      solver, newton_steps: as in :func:`fbga`.
    """
    _check_inputs(s, kappa, 0.0, ggv)
    if mode not in ("paper", "fixed_point"):
        raise ValueError(f"mode must be 'paper' or 'fixed_point', got {mode!r}")
    s = jnp.asarray(s, dtype=jnp.result_type(float))
    kappa = jnp.asarray(kappa, dtype=s.dtype)
    solver = _pick_solver(solver, s.dtype)
    return _cyclic_jit(s, kappa, ggv, mode, max(int(passes), 1), solver,
                       auto_newton_steps(ggv, newton_steps))
