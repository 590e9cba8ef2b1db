"""FBGA's two passes over the horizon (forward from the start speed, backward from the
end), as ``lax.scan`` with fixed iteration counts, and :func:`solve_profile`, the traced core
that runs them."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from rrjax.fbga_jax.common import (BACKWARD, BACKWARD_NAN, FORWARD, FORWARD_NAN, TOL,
                                   TRANSITION, Profile, cmp_tol)
from rrjax.fbga_jax.ggv import GGV
from rrjax.fbga_jax.roots import boundary_root, bracket_root, compute_vmax, signed_distance
from rrjax.numerics import once, safe_div, sqrt0 as _sqrt0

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
    up, lo = ggv.ax_range_at_lateral_limit(v, k)
    return 0.5 * (lo + up)


def _decided(case):
    """A segment's outcome (a small int), computed once for every output of the step."""
    c = case.astype(jnp.float32)
    # computed once for every reader (numerics.once): the case is a chain of ~100 comparisons
    # and selects that each of the step's outputs would otherwise recompute
    return once(c, c).astype(jnp.int32)


# ---------------------------------------------------------------------- passes
def _forward_pass(ggv: GGV, L, k, vmax, v_start, solver="cpp", newton_steps=4, unroll=1):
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

        tol = cmp_tol(v0)
        direct = f(axmax0, (ggv, v0, k1, Li)) - TOL <= tol
        a_solver = _solver_start(ggv, v0, k0)
        if solver == "cpp":
            found, ax_root = bracket_root(f, (ggv, v0, k1, Li), a_solver, axmax0, active=~direct)
        else:
            found = f(a_solver, (ggv, v0, k1, Li)) <= 0.0
            ax_root = boundary_root(ggv, w0, two_l, k1, True, newton_steps, unroll)
            ax_root = jnp.clip(ax_root, a_solver, axmax0)
        ax0 = jnp.where(direct, axmax0, ax_root)
        # Reaching the cap directly ends at v1t exactly: its recomputed sqrt may round one ulp
        # above v1t (compiled arithmetic differs from the C++'s), which must not turn the
        # segment into FORWARD_NAN.
        hit_cap = direct & reach
        ok = (direct | found) & (jnp.where(hit_cap, v1t, va(ax0)) <= v1t)
        # 0 infeasible, 1 the cap reached directly, 2 the limit reached directly, 3 the root
        case = _decided(jnp.where(ok, jnp.where(hit_cap, 1, jnp.where(direct, 2, 3)), 0))
        ax0 = jnp.where(case == 3, ax_root, axmax0)
        v_end = jnp.where(case == 1, v1t, va(ax0))
        v_next = jnp.where(case == 0, jnp.maximum(0.0, jnp.minimum(v1t, v0)),
                           jnp.maximum(0.0, jnp.minimum(v1t, v_end)))
        seg_type = jnp.where(case == 0, FORWARD_NAN, FORWARD)
        return v_next, (v0, jnp.where(case == 0, 0.0, ax0), seg_type, v_next)

    _, (v0s, a, types, v_next) = jax.lax.scan(step, v0_init, (L, k[:-1], k[1:], vmax[1:]),
                                              unroll=unroll)
    vmax_fw = jnp.concatenate([v0_init[None], v_next])
    return v0s, a, types, vmax_fw


def _backward_pass(ggv: GGV, L, k, v0s, a_fw, types_fw, vmax_fw, solver="cpp", newton_steps=4,
                   unroll=1):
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
        tol = cmp_tol(v1)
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
            found, ax_root = bracket_root(f, params, lof, a_solver, active=need_root)
        else:
            # The C++ 100-point scan for a bracket, by its most feasible candidate.
            a_solver = _solver_start(ggv, v1, k1)
            probe = lof + 0.99 * (upf - lof)
            at_solver = f(a_solver, params) <= 0.0
            found = at_solver | (f(probe, params) < 0.0)
            root = boundary_root(ggv, w1, two_l, k0, False, newton_steps, unroll)
        ok_b = direct | found
        # 0 forward kept, 1 transition, 2 braking limit reached directly, 3 / 4 the root
        # (bracketed by the solver start / by the probe), 5 infeasible
        root_case = 3 if solver == "cpp" else jnp.where(at_solver, 3, 4)
        case = _decided(jnp.where(keep_forward, 0, jnp.where(transition, 1, jnp.where(
            ok_b, jnp.where(direct, 2, root_case), 5))))
        if solver != "cpp":
            ax_root = jnp.clip(root, lof, jnp.where(case == 3, a_solver, probe))
        v_tmp = jnp.maximum(0.0, jnp.minimum(jnp.minimum(vm0, vm1), jnp.minimum(v1, v0)))
        a_nan = (w1 - v_tmp * v_tmp) / two_l
        ax_b = once(jnp.where(case == 2, lof, ax_root), case)
        a = jax.lax.select_n(case, a_f, amean, ax_b, ax_b, ax_b, a_nan)
        # one square root per output, as before this became a case: with one shared, reverse
        # mode sums the two cotangents in another order (float32 gradients move by ~1e-6)
        v0_new = jax.lax.select_n(case, v0, v0, *(vb(ax_b),) * 3, v_tmp)
        v1_new = jax.lax.select_n(case, v0, vb(amean), *(vb(ax_b),) * 3, v_tmp)
        seg_type = jax.lax.select_n(case, t_f, *(jnp.full_like(t_f, c) for c in (
            TRANSITION, BACKWARD, BACKWARD, BACKWARD, BACKWARD_NAN)))
        return v1_new, (v0_new, a, seg_type)

    seq = (L, k[:-1], k[1:], v0s, a_fw, types_fw, vmax_fw[:-1], vmax_fw[1:])
    _, (v0_out, a_out, types_out) = jax.lax.scan(step, v1_init, seq, reverse=True, unroll=unroll)
    return v0_out, a_out, types_out


def solve_profile(s, kappa, v_start, v_end, ggv: GGV, solver="cpp", newton_steps=4,
                  unroll: int | bool = 1) -> Profile:
    """FBGA's traced core: the profile over nodes ``s (N,)`` with curvature ``kappa (N,)`` from
    ``v_start`` with the end speed capped at ``v_end`` [m/s]. No input checks and static
    ``solver`` / ``newton_steps``: the function to call inside ``jit``, ``vmap``, ``scan``
    (the closed loop); :func:`fbga` is the checked entry point. ``unroll=k`` unrolls the two
    passes and the Newton refinements by ``k`` (``lax.scan``'s ``unroll``; ``True`` all of
    them: straight-line code, for a GPU, where each loop iteration is a kernel launch; on a
    CPU it runs slower and compiles much longer)."""
    if solver not in ("cpp", "exact"):
        raise ValueError(f"solver must be 'cpp' or 'exact', got {solver!r}")
    # a one-knot envelope's limits read once, outside the scans
    ggv = ggv.hoisted(jnp.result_type(s, kappa, v_start))
    L = jnp.diff(s)
    vmax = compute_vmax(ggv, kappa, v_end, solver)
    v0s, a_fw, t_fw, vmax_fw = _forward_pass(ggv, L, kappa, vmax, v_start, solver, newton_steps,
                                             unroll)
    v0s, a, types = _backward_pass(ggv, L, kappa, v0s, a_fw, t_fw, vmax_fw, solver, newton_steps,
                                   unroll)
    vf = _sqrt0(v0s * v0s + 2.0 * a * L)
    v = jnp.concatenate([v0s[:1], vf])
    denom = v0s + vf
    ok_t = denom > 0
    dt = safe_div(2.0 * L, denom, ok_t, jnp.inf)
    t = jnp.concatenate([jnp.zeros_like(dt[:1]), jnp.cumsum(dt)])
    feasible = jnp.all((types == FORWARD) | (types == BACKWARD) | (types == TRANSITION))
    feasible = feasible & jnp.all(ok_t) & jnp.all(jnp.isfinite(v))
    return Profile(v=v, ax=a, ay=kappa * v * v, t=t, lap_time=t[-1], segment_type=types,
                   vmax=vmax, feasible=feasible)
