"""FBGA velocity re-planning in numpy: rrjax's ``exact`` solver (the authors' C++ semantics:
constant ax per segment, forward pass bounded at the start node, backward pass at the end
node, FORWARD / BACKWARD / TRANSITION segments, lateral cap ``kappa v^2 = ay_max``) for
speed-independent ellipse and box envelopes, where its boundary roots are closed forms.
Float64, mirroring ``rrjax.fbga_jax.planner`` operation for operation."""

from __future__ import annotations

import math

import numpy as np

TOL = 1e-10
V_TOP = 130.0
K_SMALL = 1e-4
FORWARD, BACKWARD, TRANSITION, FORWARD_NAN, BACKWARD_NAN = 1, 2, 3, 4, 5


def _sqrt0(x):
    return math.sqrt(x) if x > 0 else 0.0


def _sqrt_cpp(x):
    if x > 0:
        return math.sqrt(x)
    return 0.0 if x == 0 else math.nan


def _clip(x, lo, hi):
    """``jnp.clip`` on floats: NaN stays NaN."""
    if x != x:
        return x
    return lo if x < lo else (hi if x > hi else x)


class Envelope:
    """A speed-independent ellipse (p = 2) or box (p = inf) envelope, with its scales."""

    def __init__(self, v_grid, ax_max, ax_min, ay_max, scalars):
        p_acc, p_brk, grip, sx, sy, v_max = (float(a) for a in scalars)
        if np.asarray(v_grid).size != 1:
            raise ValueError("rrdeploy FBGA supports speed-independent envelopes only")
        tag = lambda p: "ellipse" if p == 2.0 else ("box" if math.isinf(p) else None)
        self.acc, self.brk = tag(p_acc), tag(p_brk)
        if self.acc is None or self.brk is None:
            raise ValueError(f"rrdeploy FBGA supports ellipse and box envelopes, got exponents "
                             f"{p_acc}, {p_brk}")
        self.ay = grip * sy * float(np.ravel(ay_max)[0])
        self.axp = grip * sx * float(np.ravel(ax_max)[0])
        self.axm = grip * sx * float(np.ravel(ax_min)[0])
        self.v_max = v_max

    def bounds(self, ay):
        """``(ax_upper(ay), ax_lower(ay))``: the traction and braking limits at ``ay``."""
        lim = self.ay if self.ay > 0 else 1.0
        r = abs(ay) / lim
        r = r if r != r else (1.0 if r > 1.0 else r)
        b = 1.0 - r * r
        e = math.sqrt(b) if b > 0 else 0.0
        return (self.axp * (1.0 if self.acc == "box" else e),
                self.axm * (1.0 if self.brk == "box" else e))

    def signed_distance(self, ax, ay):
        """C++ ``signed_distance`` (< 0 inside), inlined: the hot function of the passes."""
        if ax != ax or ay != ay:                  # NaN propagates, as in jnp
            return math.nan
        lim = self.ay
        ay_c = -lim if ay < -lim else (lim if ay > lim else ay)
        r = abs(ay_c) / (lim if lim > 0 else 1.0)
        r = 1.0 if r > 1.0 else r
        b = 1.0 - r * r
        e = math.sqrt(b) if b > 0 else 0.0
        hi = self.axp * (1.0 if self.acc == "box" else e)
        lo = self.axm * (1.0 if self.brk == "box" else e)
        x = 2.0 * (ax - lo) / max(hi - lo, 1e-6) - 1.0
        x = -10.0 if x < -10.0 else (10.0 if x > 10.0 else x)
        y = 2.0 * (ay + lim) / max(2.0 * lim, 1e-6) - 1.0
        y = -10.0 if y < -10.0 else (10.0 if y > 10.0 else y)
        return max(x - 1.0, -1.0 - x, y - 1.0, -1.0 - y)

    def lateral_speed(self, abs_k, offset, factor):
        a_ = factor * self.ay - offset
        disc = 4.0 * abs_k * a_
        if not (abs_k > 0 and disc >= 0):
            return math.inf
        return _sqrt0(disc) / (2.0 * abs_k)

    def solver_start(self, k):
        up, lo = self.bounds(self.ay if k >= 0 else -self.ay)
        return 0.5 * (lo + up)

    def boundary_root(self, w_ref, two_l, k, forward):
        abs_k = abs(k)
        v_b = self.lateral_speed(abs_k if abs_k > 0 else 1.0, 0.0, 1.0 - TOL)
        w_b = v_b * v_b if (abs_k > 0 and math.isfinite(v_b)) else math.inf
        up0, lo0 = self.axp, self.axm
        c = abs(up0 - 0.5 * TOL * (up0 - lo0) if forward else lo0 + 0.5 * TOL * (up0 - lo0))
        q = 1.0 / two_l
        lim = self.ay
        m = (c * k / (lim if lim > 0 else 1.0)) ** 2
        disc = c * c * (q * q + m) - m * q * q * w_ref * w_ref
        w_ell = (q * q * w_ref + _sqrt0(disc)) / (q * q + m)
        box = (self.acc if forward else self.brk) == "box"
        w_a = w_ref + two_l * c if box else w_ell
        w = min(w_a, w_b)
        return (1.0 if forward else -1.0) * (w - w_ref) / two_l


def plan(env: Envelope, s, kappa, v_start, v_end):
    """``(v (N,), ax (N-1,), types (N-1,))`` over the horizon nodes ``s``.

    The same selections as rrjax's branch-free passes, evaluated lazily: a quantity is only
    computed when the branch that uses it is taken (a segment kept from the forward pass, or
    reached directly, never solves for its boundary root), which is what makes the step fast.
    """
    n = len(s)
    s = [float(a) for a in s]
    kappa = [float(a) for a in kappa]
    L = [s[i + 1] - s[i] for i in range(n - 1)]
    top = min(env.v_max, V_TOP)
    vmax = []
    for k in kappa:
        if abs(k) < K_SMALL:
            vmax.append(top)
        else:
            v = env.lateral_speed(abs(k), TOL, 1.0)
            vmax.append(top if not (v <= top) else v)
    vmax[-1] = min(v_end, vmax[-1])
    bounds, sd = env.bounds, env.signed_distance
    ay_lim = env.ay
    start_pos, start_neg = env.solver_start(1.0), env.solver_start(-1.0)

    # forward pass
    v0 = min(v_start, vmax[0])
    v0s, a_fw, t_fw, vnext = [0.0] * (n - 1), [0.0] * (n - 1), [0] * (n - 1), [0.0] * (n - 1)
    for i in range(n - 1):
        Li, k0, k1, v1t = L[i], kappa[i], kappa[i + 1], vmax[i + 1]
        two_l, w0 = 2.0 * Li, v0 * v0
        ay0 = k0 * w0
        ay0c = ay0 if ay0 != ay0 else (-ay_lim if ay0 < -ay_lim else
                                       (ay_lim if ay0 > ay_lim else ay0))
        up0, lo0 = bounds(ay0c)
        a_reach = (v1t * v1t - w0) / two_l
        reach = lo0 <= a_reach <= up0
        axmax0 = a_reach if reach else up0
        ve = _sqrt_cpp(2.0 * axmax0 * Li + w0)
        direct = sd(axmax0, k1 * (ve * ve)) + TOL - TOL <= TOL
        if direct:
            ax0, ok = axmax0, True
        else:
            a_solver = start_pos if k0 >= 0 else start_neg
            ve = _sqrt_cpp(2.0 * a_solver * Li + w0)
            ok = sd(a_solver, k1 * (ve * ve)) + TOL <= 0.0
            ax0 = _clip(env.boundary_root(w0, two_l, k1, True), a_solver, axmax0)
        va = v1t if (direct and reach) else _sqrt_cpp(2.0 * ax0 * Li + w0)   # as rrjax
        ok = ok and (va <= v1t)
        v_next = max(0.0, min(v1t, va)) if ok else max(0.0, min(v1t, v0))
        v0s[i], a_fw[i], t_fw[i], vnext[i] = v0, (ax0 if ok else 0.0), \
            (FORWARD if ok else FORWARD_NAN), v_next
        v0 = v_next
    vmax_fw = [v0s[0]] + vnext

    # backward pass
    vf_last = _sqrt0(v0s[-1] ** 2 + 2.0 * a_fw[-1] * L[-1])
    v1 = vf_last if t_fw[-1] == FORWARD else vmax_fw[-1]
    v0o, ao, to = [0.0] * (n - 1), [0.0] * (n - 1), [0] * (n - 1)
    for i in range(n - 2, -1, -1):
        Li, v0, a_f, t_f = L[i], v0s[i], a_fw[i], t_fw[i]
        two_l, w1 = 2.0 * Li, v1 * v1
        if t_f == FORWARD and abs(_sqrt0(v0 * v0 + two_l * a_f) - v1) <= TOL:
            v0o[i], ao[i], to[i] = v0, a_f, t_f           # kept from the forward pass
            v1 = v0
            continue
        k0, k1 = kappa[i], kappa[i + 1]
        vm0, vm1 = vmax_fw[i], vmax_fw[i + 1]
        ayf = k1 * w1
        ayfc = ayf if ayf != ayf else (-ay_lim if ayf < -ay_lim else
                                       (ay_lim if ayf > ay_lim else ayf))
        upf, lof = bounds(ayfc)

        def fb(b):
            vs = _sqrt_cpp(-2.0 * b * Li + w1)
            return sd(b, k0 * (vs * vs)) + TOL

        amean = (w1 - v0 * v0) / two_l
        if lof <= amean <= upf:                            # a transition candidate
            rad = -2.0 * amean * Li + w1
            reach_max = min(vm0, _sqrt0(-2.0 * lof * Li + w1))
            rad_up = -2.0 * upf * Li + w1
            reach_min = max(0.0, _sqrt0(rad_up)) if rad_up >= 0 else 0.0
            if reach_min <= v0 <= reach_max and rad >= 0 and fb(amean) - TOL <= TOL:
                v0o[i], ao[i], to[i] = v0, amean, TRANSITION
                v1 = _sqrt0(rad)
                continue
        if fb(lof) - TOL <= TOL:                           # reached directly
            ax_b, ok_b = lof, True
        else:
            a_solver = start_pos if k1 >= 0 else start_neg
            probe = lof + 0.99 * (upf - lof)
            at_solver = fb(a_solver) <= 0.0
            ok_b = at_solver or fb(probe) < 0.0
            ax_b = _clip(env.boundary_root(w1, two_l, k0, False), lof,
                         a_solver if at_solver else probe)
        if ok_b:
            vb = _sqrt0(-2.0 * ax_b * Li + w1)
            v0o[i], ao[i], to[i] = vb, ax_b, BACKWARD
            v1 = vb
        else:
            v_tmp = max(0.0, min(min(vm0, vm1), min(v1, v0)))
            v0o[i], ao[i], to[i] = v_tmp, (w1 - v_tmp * v_tmp) / two_l, BACKWARD_NAN
            v1 = v_tmp
    v0o, ao, L = np.asarray(v0o), np.asarray(ao), np.asarray(L)
    vf = np.sqrt(np.maximum(v0o * v0o + 2.0 * ao * L, 0.0))
    return np.concatenate([v0o[:1], vf]), ao, np.asarray(to)
