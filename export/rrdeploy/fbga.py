"""FBGA velocity re-planning in numpy: rrjax's ``exact`` solver (the authors' C++ semantics:
constant ax per segment, forward pass bounded at the start node, backward pass at the end
node, FORWARD / BACKWARD / TRANSITION segments, lateral cap ``kappa v^2 = ay_max(v)``) for
ellipse and box envelopes: speed-independent ones, where its boundary roots are closed forms,
and limits tabulated at speed knots (rrjax's speed-dependent ``GGV``, TUM's ``ggv.csv``),
where the traction and braking roots take rrjax's Newton steps. Float64, mirroring
``rrjax.fbga_jax.planner`` operation for operation."""

from __future__ import annotations

import math
from bisect import bisect_right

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
    """A g-g-v envelope whose two halves are ellipses (p = 2) or boxes (p = inf), with its
    scales. A one-point speed grid is speed-independent: every boundary root is a closed form
    (this class). A longer grid (limits linear in speed between the knots, constant beyond, as
    rrjax's ``GGV`` and TUM's ``ggv.csv``) makes an :class:`SpeedEnvelope`, whose roots take
    Newton steps as rrjax's ``exact`` solver does."""

    newton_steps = 0

    def __new__(cls, v_grid, *args, **kwargs):
        if cls is Envelope and np.asarray(v_grid).size > 1:
            cls = SpeedEnvelope
        return super().__new__(cls)

    def __init__(self, v_grid, ax_max, ax_min, ay_max, scalars):
        for name, a in (("v_grid", v_grid), ("ax_max", ax_max), ("ax_min", ax_min),
                        ("ay_max", ay_max)):
            if np.asarray(a).size == 0:
                raise ValueError(f"ggv_{name} is empty")
        p_acc, p_brk, grip, sx, sy, v_max = (float(a) for a in scalars)
        tag = lambda p: "ellipse" if p == 2.0 else ("box" if math.isinf(p) else None)
        self.acc, self.brk = tag(p_acc), tag(p_brk)
        if self.acc is None or self.brk is None:
            raise ValueError(f"rrdeploy FBGA supports ellipse and box envelopes, got exponents "
                             f"{p_acc}, {p_brk}")
        self.gx, self.gy = grip * sx, grip * sy
        self.ay = self.gy * float(np.ravel(ay_max)[0])
        self.axp = self.gx * float(np.ravel(ax_max)[0])
        self.axm = self.gx * float(np.ravel(ax_min)[0])
        self.v_max = v_max
        self._start = {}
        for side in (True, False):
            up, lo = Envelope.bounds(self, self.ay if side else -self.ay, 0.0)
            self._start[side] = 0.5 * (lo + up)

    def ay_limit(self, v):
        """``ay_lim(v)`` [m/s^2]."""
        return self.ay

    def bounds(self, ay, v):
        """``(ax_upper(ay, v), ax_lower(ay, v))``: the traction and braking limits."""
        lim = self.ay if self.ay > 0 else 1.0
        r = abs(ay) / lim
        r = r if r != r else (1.0 if r > 1.0 else r)
        b = 1.0 - r * r
        e = math.sqrt(b) if b > 0 else 0.0
        return (self.axp * (1.0 if self.acc == "box" else e),
                self.axm * (1.0 if self.brk == "box" else e))

    def signed_distance(self, ax, ay, v):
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
        return _distance(ax, ay, lo, hi, lim)

    def lateral_speed(self, abs_k, offset, factor):
        a_ = factor * self.ay - offset
        disc = 4.0 * abs_k * a_
        if not (abs_k > 0 and disc >= 0):
            return math.inf
        return _sqrt0(disc) / (2.0 * abs_k)

    def _solver_start(self, k, v):
        up, lo = self.bounds(self.ay_limit(v) if k >= 0 else -self.ay_limit(v), v)
        return 0.5 * (lo + up)

    def solver_start(self, k, v):
        """C++ ``a_solver``: the middle of the ax range at the lateral limit on ``k``'s side."""
        return self._start[k >= 0]

    def _closed_form(self, w_ref, two_l, k, forward, lim, up0, lo0):
        """The constrained node's speed^2 where ``ax`` meets the (tol-shrunk) traction or
        braking boundary, the limits taken at the reference node: exact for a constant
        ellipse or box."""
        c = abs(up0 - 0.5 * TOL * (up0 - lo0) if forward else lo0 + 0.5 * TOL * (up0 - lo0))
        q = 1.0 / two_l
        m = (c * k / (lim if lim > 0 else 1.0)) ** 2
        disc = c * c * (q * q + m) - m * q * q * w_ref * w_ref
        w_ell = (q * q * w_ref + _sqrt0(disc)) / (q * q + m)
        box = (self.acc if forward else self.brk) == "box"
        return w_ref + two_l * c if box else w_ell

    def _w_lateral(self, k):
        abs_k = abs(k)
        v_b = self.lateral_speed(abs_k if abs_k > 0 else 1.0, 0.0, 1.0 - TOL)
        return v_b * v_b if (abs_k > 0 and math.isfinite(v_b)) else math.inf

    def boundary_root(self, w_ref, two_l, k, forward):
        """The boundary acceleration of a segment (rrjax ``_boundary_root``): the node's
        speed^2 is the first of the traction / braking root and the lateral one."""
        w_a = self._closed_form(w_ref, two_l, k, forward, self.ay, self.axp, self.axm)
        w = min(w_a, self._w_lateral(k))
        return (1.0 if forward else -1.0) * (w - w_ref) / two_l


def _distance(ax, ay, lo, hi, lim):
    x = 2.0 * (ax - lo) / max(hi - lo, 1e-6) - 1.0
    x = -10.0 if x < -10.0 else (10.0 if x > 10.0 else x)
    y = 2.0 * (ay + lim) / max(2.0 * lim, 1e-6) - 1.0
    y = -10.0 if y < -10.0 else (10.0 if y > 10.0 else y)
    return max(x - 1.0, -1.0 - x, y - 1.0, -1.0 - y)


class SpeedEnvelope(Envelope):
    """An envelope with limits at K >= 2 speed knots (linear in between, constant beyond):
    rrjax's speed-dependent ``GGV`` operation for operation (``jnp.interp``'s arithmetic, the
    piecewise closed form of the lateral cap, and the traction / braking roots refined by 8
    Newton steps, as rrjax's ``exact`` solver with its default ``newton_steps``)."""

    newton_steps = 8

    def __init__(self, v_grid, ax_max, ax_min, ay_max, scalars):
        vg = np.ravel(np.asarray(v_grid, dtype=float))
        k = vg.size
        cols = {}
        for name, a in (("ax_max", ax_max), ("ax_min", ax_min), ("ay_max", ay_max)):
            a = np.ravel(np.asarray(a, dtype=float))
            if a.size not in (1, k):
                raise ValueError(f"ggv_{name} has {a.size} values for {k} speed knots")
            cols[name] = np.broadcast_to(a, (k,)).astype(float)
        if not (np.all(np.isfinite(vg)) and np.all(np.diff(vg) > 0)):
            raise ValueError(f"ggv_v_grid must be finite and strictly increasing, got {vg}")
        super().__init__(vg[:1], cols["ax_max"][:1], cols["ax_min"][:1], cols["ay_max"][:1],
                         scalars)
        self.vg = [float(x) for x in vg]
        self.axM, self.axm_k, self.ayM = ([float(x) for x in cols[n]]
                                         for n in ("ax_max", "ax_min", "ay_max"))
        # the lateral limit's pieces alpha + beta v on [lo, hi] (rrjax ay_limit_pieces)
        a = [x * self.gy for x in self.ayM]
        beta_in = [(a[j + 1] - a[j]) / (self.vg[j + 1] - self.vg[j]) for j in range(k - 1)]
        alpha_in = [a[j] - beta_in[j] * self.vg[j] for j in range(k - 1)]
        self.pieces = list(zip([a[0]] + alpha_in + [a[-1]], [0.0] + beta_in + [0.0],
                               [-math.inf] + self.vg, self.vg + [math.inf]))
        self._start = None

    def _at(self, v):
        """``(ay_lim, ax_upper at ay = 0, ax_lower at ay = 0, piece)`` at ``v``: one search
        of the grid for the three columns, each as ``jnp.interp`` computes it (``piece`` is
        the knot interval's index, None beyond the ends and for NaN, where the slopes are 0)."""
        vg = self.vg
        if not v >= vg[0]:
            if v != v:
                return v, v, v, None
            return self.gy * self.ayM[0], self.gx * self.axM[0], self.gx * self.axm_k[0], None
        if v > vg[-1]:
            return self.gy * self.ayM[-1], self.gx * self.axM[-1], self.gx * self.axm_k[-1], None
        i = bisect_right(vg, v)
        i = i if i < len(vg) else len(vg) - 1
        t = (v - vg[i - 1]) / (vg[i] - vg[i - 1])
        ay, ap, am = self.ayM, self.axM, self.axm_k
        return (self.gy * (ay[i - 1] + t * (ay[i] - ay[i - 1])),
                self.gx * (ap[i - 1] + t * (ap[i] - ap[i - 1])),
                self.gx * (am[i - 1] + t * (am[i] - am[i - 1])), i)

    def _slopes(self, i):
        """``d/dv`` of the three columns of :meth:`_at` on knot interval ``i``."""
        if i is None:
            return 0.0, 0.0, 0.0
        dx = self.vg[i] - self.vg[i - 1]
        ay, ap, am = self.ayM, self.axM, self.axm_k
        return (self.gy * ((ay[i] - ay[i - 1]) / dx), self.gx * ((ap[i] - ap[i - 1]) / dx),
                self.gx * ((am[i] - am[i - 1]) / dx))

    def ay_limit(self, v):
        return self._at(v)[0]

    def _shaped(self, ay, lim, up, lo):
        """``(ax_upper, ax_lower)`` at ``ay`` from the limits at zero ``ay`` and ``ay_lim``."""
        r = abs(ay) / (lim if lim > 0 else 1.0)
        r = r if r != r else (1.0 if r > 1.0 else r)
        b = 1.0 - r * r
        e = math.sqrt(b) if b > 0 else 0.0
        return (up if self.acc == "box" else up * e), (lo if self.brk == "box" else lo * e)

    def bounds(self, ay, v):
        lim, up, lo, _ = self._at(v)
        return self._shaped(ay, lim, up, lo)

    def signed_distance(self, ax, ay, v):
        if ax != ax or ay != ay:
            return math.nan
        lim, up, lo, _ = self._at(v)
        hi, lo = self._shaped(-lim if ay < -lim else (lim if ay > lim else ay), lim, up, lo)
        return _distance(ax, ay, lo, hi, lim)

    def lateral_speed(self, abs_k, offset, factor):
        """Smallest ``v >= 0`` with ``abs_k v^2 = factor ay_lim(v) - offset``, per piece."""
        best = math.inf
        if not abs_k > 0:
            return best
        for alpha, beta, lo, hi in self.pieces:
            a_, b_ = factor * alpha - offset, factor * beta
            disc = b_ * b_ + 4.0 * abs_k * a_
            if disc >= 0:
                root = (b_ + _sqrt0(disc)) / (2.0 * abs_k)
                if max(lo, 0.0) <= root <= hi and root < best:
                    best = root
        return best

    solver_start = Envelope._solver_start      # at the node's speed, not precomputed

    def boundary_root(self, w_ref, two_l, k, forward):
        w_b = self._w_lateral(k)
        v_ref = _sqrt0(w_ref)
        lim0, up0, lo0, _ = self._at(v_ref)
        w_a = self._closed_form(w_ref, two_l, k, forward, lim0, up0, lo0)
        lo_w = w_ref
        hi_w = max(w_b, w_ref) if math.isfinite(w_b) else math.inf
        w_a = _clip(w_a, lo_w, hi_w)
        sgn = 1.0 if forward else -1.0
        abs_k = abs(k)
        box_a, box_b = self.acc == "box", self.brk == "box"
        for _ in range(self.newton_steps):
            # the residual +-(w - w_ref)/2L - B(k w, sqrt w) and its derivative in w, as
            # rrjax's jax.jvp of it
            v = _sqrt0(w_a)
            dv = 0.5 / v if w_a > 0 else 0.0
            lim, up, lo, i = self._at(v)
            dlim, dup, dlo = self._slopes(i)
            lim_s = lim if lim > 0 else 1.0
            r = abs(k * w_a) / lim_s
            inside = 0.0 < r < 1.0
            r = r if r != r else (1.0 if r > 1.0 else r)
            base = 1.0 - r * r
            e = math.sqrt(base) if base > 0 else 0.0
            dr = (abs_k / lim_s - (r / lim_s * dlim * dv if lim > 0 else 0.0)) if inside else 0.0
            de = -r / e * dr if base > 0 else 0.0
            u, d_u = (up, dup * dv) if box_a else (up * e, dup * dv * e + up * de)
            lw, d_lw = (lo, dlo * dv) if box_b else (lo * e, dlo * dv * e + lo * de)
            if forward:
                b, db = u - 0.5 * TOL * (u - lw), d_u - 0.5 * TOL * (d_u - d_lw)
            else:
                b, db = lw + 0.5 * TOL * (u - lw), d_lw + 0.5 * TOL * (d_u - d_lw)
            res = sgn * (w_a - w_ref) / two_l - b
            d_res = sgn / two_l - db
            w_new = _clip(w_a - (res / d_res if abs(d_res) > 1e-12 else 0.0), lo_w, hi_w)
            if w_new == w_a:                # converged: the remaining steps change nothing
                break
            w_a = w_new
        w = min(w_a, w_b)
        return sgn * (w - w_ref) / two_l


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
    bounds, sd, ay_limit, solver_start = (env.bounds, env.signed_distance, env.ay_limit,
                                          env.solver_start)

    # forward pass
    v0 = min(v_start, vmax[0])
    v0s, a_fw, t_fw, vnext = [0.0] * (n - 1), [0.0] * (n - 1), [0] * (n - 1), [0.0] * (n - 1)
    for i in range(n - 1):
        Li, k0, k1, v1t = L[i], kappa[i], kappa[i + 1], vmax[i + 1]
        two_l, w0 = 2.0 * Li, v0 * v0
        ay0 = k0 * w0
        ay_lim = ay_limit(v0)
        ay0c = ay0 if ay0 != ay0 else (-ay_lim if ay0 < -ay_lim else
                                       (ay_lim if ay0 > ay_lim else ay0))
        up0, lo0 = bounds(ay0c, v0)
        a_reach = (v1t * v1t - w0) / two_l
        reach = lo0 <= a_reach <= up0
        axmax0 = a_reach if reach else up0
        ve = _sqrt_cpp(2.0 * axmax0 * Li + w0)
        direct = sd(axmax0, k1 * (ve * ve), ve) + TOL - TOL <= TOL
        if direct:
            ax0, ok = axmax0, True
        else:
            a_solver = solver_start(k0, v0)
            ve = _sqrt_cpp(2.0 * a_solver * Li + w0)
            ok = sd(a_solver, k1 * (ve * ve), ve) + TOL <= 0.0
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
        ay_lim = ay_limit(v1)
        ayfc = ayf if ayf != ayf else (-ay_lim if ayf < -ay_lim else
                                       (ay_lim if ayf > ay_lim else ayf))
        upf, lof = bounds(ayfc, v1)

        def fb(b):
            vs = _sqrt_cpp(-2.0 * b * Li + w1)
            return sd(b, k0 * (vs * vs), vs) + TOL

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
            a_solver = solver_start(k1, v1)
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
