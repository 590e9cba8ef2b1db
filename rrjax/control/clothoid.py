"""G1 and G2 clothoid interpolation in JAX (Bertolazzi & Frego 2015, 2018).

``g1(x0, y0, th0, x1, y1, th1)``: the single clothoid through two poses (Bertolazzi & Frego,
"G1 fitting with clothoids", 2015): with ``phi0, phi1`` the angles relative to the chord and
``delta = phi1 - phi0``, solve ``Y_0(2A, delta - A, phi0) = 0`` for ``A`` by Newton from the
paper's polynomial guess; then ``L = r / X_0(2A, delta - A, phi0)``, ``kappa = (delta - A)/L``,
``dkappa = 2A / L^2``.

``g2(x0, y0, th0, k0, x1, y1, th1, k1)``: the 3-arc G2 Hermite interpolant (Bertolazzi &
Frego, "On the G2 Hermite interpolation problem with clothoids", 2018), as the reference
implementation ``G2solve3arc`` of the Clothoids library does it: map the chord to
``(-1, 0) -> (1, 0)``; a G1 guess gives the end-arc lengths ``s0, s1`` by the paper's heuristic
(bounded curvature change ``dmax`` and total angle ``Dmax``, shrunk for large heading change);
the middle arc's half-length ``sM`` and mid angle ``thM`` solve two position equations by a 2x2
Newton with the sharpnesses and mid curvature in closed form; the result is scaled back.

Everything is branch-free with fixed Newton counts, vmaps and jits in float32 and float64.
All Newton steps but the last use a short Gauss-Legendre rule (:data:`COARSE_NODES`); the last,
on the fine rule, is also the implicit function theorem: its Jacobian (slope) is held fixed, so
the derivative of the solution is ``-J^-1 dF/d(inputs)`` and the iterations are never
differentiated. The Jacobians are analytic: the Fresnel integrals' derivatives are their own
higher moments, summed from the same sines and cosines (:func:`fresnel_cs`). Degenerate input
(coincident end points, or a solve that did not converge) gives finite values and
``ok = False``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from rrjax.control.fresnel import N_NODES, fresnel_cs
from rrjax.numerics import safe_div, sincos

G1_NEWTON_STEPS = 6
G2_NEWTON_STEPS = 5  # the C++ needs <= 4 from the same guess (2000-case check)
COARSE_NODES = {"float32": 8, "float64": 12}
# Gauss-Legendre nodes of all but the last Newton step (the last and the outputs use
# fresnel.N_NODES). The iterate has to land in the fine rule's quadratic basin, near enough
# that the one fine step leaves an error below the dtype's rounding: the rule's error squared.
# Multiples of the SIMD width (8 float32, 4 float64 lanes) run fastest. 8000 cases of both
# domains converge with 8 nodes in either dtype (with 6, 13 % of the float64 hypercube's
# fail); float64 takes 12 so that the fine step lands within 1e-15 (with 8: 1e-11).


def _precision(x) -> str:
    """``"float64"`` or ``"float32"``: the precision ``x`` computes in."""
    return "float64" if jnp.finfo(jnp.result_type(x)).eps < 1e-10 else "float32"


def _coarse_nodes(x) -> int:
    return COARSE_NODES[_precision(x)]


D_MAX = jnp.pi  # Clothoids' default Dmax
d_MAX = jnp.pi / 8  # Clothoids' default dmax


def _solve_tol(x):
    """Residual accepted as converged (normalised units): 1e-8 in float64, 1e-4 in float32."""
    return 1e-8 if _precision(x) == "float64" else 1e-4


def _range_symm(a):
    """Wrap to [-pi, pi] like Clothoids' ``rangeSymm``."""
    return a - 2 * jnp.pi * jnp.round(a / (2 * jnp.pi))


def _guess_a(phi0, phi1):
    """Bertolazzi-Frego 2015 polynomial guess for the G1 parameter A."""
    cf = (2.989696028701907, 0.716228953608281, -0.458969738821509,
          -0.502821153340377, 0.261062141752652, -0.045854475238709)
    x, y = phi0 / jnp.pi, phi1 / jnp.pi
    xy = x * y
    x2, y2 = x * x, y * y
    return (phi0 + phi1) * (cf[0] + xy * (cf[1] + xy * cf[2]) + (cf[3] + xy * cf[4]) * (x2 + y2)
                            + cf[5] * (x2 * x2 + y2 * y2))


class G1Curve(NamedTuple):
    """One clothoid: start pose, curvature, sharpness, length, and a convergence flag."""

    x0: jax.Array
    y0: jax.Array
    theta0: jax.Array
    kappa0: jax.Array
    dkappa: jax.Array
    length: jax.Array
    ok: jax.Array

    def theta(self, s):
        return self.theta0 + s * (self.kappa0 + 0.5 * self.dkappa * s)


def _g1_newton(a, delta, phi0, n):
    """One Newton step on ``Y_0(2A, delta - A, phi0) = 0``; its slope ``X_2 - X_1`` comes
    from the same nodes' sines and cosines (moments, see :func:`fresnel_cs`)."""
    X, Y = fresnel_cs(2 * a, delta - a, phi0, moments=3, n=n)
    slope = X[..., 2] - X[..., 1]
    return Y[..., 0], slope


def g1(x0, y0, th0, x1, y1, th1) -> G1Curve:
    """The G1 clothoid from ``(x0, y0, th0)`` to ``(x1, y1, th1)`` (scalars; vmap for batches)."""
    dx, dy = x1 - x0, y1 - y0
    r2 = dx * dx + dy * dy
    r_ok = r2 > 0
    r = jnp.sqrt(jnp.where(r_ok, r2, 1.0))
    phi = jnp.arctan2(jnp.where(r_ok, dy, 0.0), jnp.where(r_ok, dx, 1.0))
    phi0 = _range_symm(th0 - phi)
    phi1 = _range_symm(th1 - phi)
    delta = phi1 - phi0
    delta_sg, phi0_sg = jax.lax.stop_gradient(delta), jax.lax.stop_gradient(phi0)

    def coarse(a, _):
        f, slope = _g1_newton(a, delta_sg, phi0_sg, _coarse_nodes(a))
        return a - safe_div(f, slope, jnp.abs(slope) > 0), None

    a_c, _ = jax.lax.scan(coarse, jax.lax.stop_gradient(_guess_a(phi0, phi1)), None,
                          length=G1_NEWTON_STEPS - 1)
    # The last step on the fine rule is also the implicit function theorem: its slope is held
    # fixed, so the root's derivative is -(df / d inputs) / slope (at a_c, one step from the
    # root: the difference is below the coarse rule's error).
    f, slope = _g1_newton(a_c, delta, phi0, N_NODES)
    slope = jax.lax.stop_gradient(slope)
    a = a_c - safe_div(f, slope, jnp.abs(slope) > 0)
    x_int, y_int = fresnel_cs(2 * a, delta - a, phi0)
    x_ok = x_int > 0
    length = r / jnp.where(x_ok, x_int, 1.0)
    kappa = (delta - a) / length
    dk = 2 * a / (length * length)
    ok = r_ok & x_ok & (jnp.abs(y_int) < _solve_tol(a))
    return G1Curve(x0, y0, phi + phi0, kappa, dk, jnp.where(r_ok, length, 0.0), ok)


class G2Curve(NamedTuple):
    """Three clothoid arcs joined with continuous position, heading and curvature.

    ``lengths``, ``kappa0`` (start curvature), ``dkappa`` (sharpness), ``theta0`` (start
    heading), ``x0``, ``y0`` (start points): (..., 3) arrays, arc order start, middle, end.
    ``ok``: the Newton solve converged to a valid solution (positive middle length).
    """

    x0: jax.Array
    y0: jax.Array
    theta0: jax.Array
    kappa0: jax.Array
    dkappa: jax.Array
    lengths: jax.Array
    ok: jax.Array

    @property
    def total_length(self):
        return self.lengths.sum(-1)

    def kappa(self, s):
        """Curvature at arc lengths ``s`` (shape (M,) for one curve), piecewise linear."""
        return _eval_piecewise(self, s, "kappa")

    def theta(self, s):
        return _eval_piecewise(self, s, "theta")

    def xy(self, s):
        """Position at arc lengths ``s`` by Gauss-Legendre integration of the arc it lies on."""
        return _eval_piecewise(self, s, "xy")


def _eval_piecewise(curve: G2Curve, s, what):
    s = jnp.asarray(s)
    L = curve.lengths
    b1, b2 = L[0], L[0] + L[1]
    s = jnp.clip(s, 0.0, b2 + L[2])
    first, middle = s < b1, s < b2
    # the arc's values by selects: batched, indexing by arc would be a gather per sample
    pick = lambda a: jnp.where(first, a[0], jnp.where(middle, a[1], a[2]))
    u = s - jnp.where(first, 0.0, jnp.where(middle, b1, b2))
    k0, dk, th0 = pick(curve.kappa0), pick(curve.dkappa), pick(curve.theta0)
    if what == "kappa":
        return k0 + dk * u
    if what == "theta":
        return th0 + u * (k0 + 0.5 * dk * u)
    X, Y = fresnel_cs(dk * u * u, k0 * u, th0)
    return pick(curve.x0) + u * X, pick(curve.y0) + u * Y


def _g2_coefficients(s0, s1, K0, K1, th0, th1):
    """Coefficients of the closed-form sharpnesses and mid curvature (Bertolazzi-Frego 2018)."""
    t0 = 2 * th0 + K0
    t1 = 2 * th1 - K1
    c0 = s0 * s1
    return dict(
        c0=c0, c1=2 * s0,
        c2=0.25 * ((K1 - 6 * (K0 + th0) - 2 * th1) * s0 - 3 * K0 * s1),
        c3=-c0 * (K0 + th0), c4=2 * s1,
        c5=0.25 * ((6 * (K1 - th1) - K0 - 2 * th0) * s1 + 3 * K1 * s0),
        c6=c0 * (K1 - th1), c7=-0.5 * (s0 + s1), c8=th0 + th1 + 0.5 * (K0 - K1),
        c9=0.25 * (t1 * s0 + t0 * s1), c10=0.5 * (s1 - s0),
        c11=0.5 * (th1 - th0) - 0.25 * (K0 + K1), c12=0.25 * (t1 * s0 - t0 * s1),
        c13=0.5 * s0 * s1, c14=0.75 * (s0 + s1),
    )


def _arc_params(c, K0, K1, sM, thM):
    den = c["c13"] + (c["c14"] + sM) * sM
    dsM = 1.0 / jnp.where(den != 0, den, 1.0)
    dK0 = dsM * (c["c0"] * thM + sM * (c["c1"] * thM - K0 * sM + c["c2"]) + c["c3"])
    dK1 = dsM * (c["c0"] * thM + sM * (c["c4"] * thM + K1 * sM + c["c5"]) + c["c6"])
    dKM = dsM * sM * (thM * (c["c7"] - 2 * sM) + c["c8"] * sM + c["c9"])
    KM = dsM * sM * (c["c10"] * thM + c["c11"] * sM + c["c12"])
    return dK0, dK1, dKM, KM


def _arcs(x, data):
    """The residual's four Fresnel arguments ``(a, b, c)`` and weights (arcs: start, end, and
    the middle arc's halves backward and forward from its centre M), as (4,) arrays."""
    sM, thM = x[0], x[1]
    s0, s1, K0, K1, th0, th1 = data
    c = _g2_coefficients(s0, s1, K0, K1, th0, th1)
    dK0, dK1, dKM, KM = _arc_params(c, K0, K1, sM, thM)
    return (jnp.stack([dK0, dK1, dKM, dKM]), jnp.stack([K0, -K1, -KM, KM]),
            jnp.stack([th0, th1, thM, thM]), jnp.stack([s0, s1, sM, sM]))


def _closure(w, X, Y):
    """The two position equations: the arcs' chords add up to the unit chord (-1,0) -> (1,0)."""
    return jnp.stack([w @ X - 2.0, w @ Y])


def _residual_jacobian(x, data, n):
    """Residual and its 2x2 Jacobian in ``(sM, thM)``, from one pass over the nodes: the
    Fresnel derivatives are moments 1 and 2 of the same sines and cosines."""
    (da, db, dc, dw), (a, b, c, w) = jax.jacfwd(lambda z: (_arcs(z, data),) * 2,
                                                has_aux=True)(x)   # each (4, 2) and (4,)
    X, Y = fresnel_cs(a, b, c, moments=3, n=n)              # (4, 3)
    dX = -(0.5 * Y[:, 2:3] * da + Y[:, 1:2] * db + Y[:, 0:1] * dc)
    dY = 0.5 * X[:, 2:3] * da + X[:, 1:2] * db + X[:, 0:1] * dc
    F = _closure(w, X[:, 0], Y[:, 0])
    J = jnp.stack([w @ dX + X[:, 0] @ dw, w @ dY + Y[:, 0] @ dw])
    return F, J


def _solve2(J, F):
    det = J[0, 0] * J[1, 1] - J[0, 1] * J[1, 0]
    ok = jnp.abs(det) > 1e-300
    inv = 1.0 / jnp.where(ok, det, 1.0)
    d0 = (J[1, 1] * F[0] - J[0, 1] * F[1]) * inv
    d1 = (-J[1, 0] * F[0] + J[0, 0] * F[1]) * inv
    return jnp.where(ok, jnp.stack([d0, d1]), 0.0)


def _g2_single(x0, y0, th0_in, k0, x1, y1, th1_in, k1) -> G2Curve:
    dx, dy = x1 - x0, y1 - y0
    r2 = dx * dx + dy * dy
    r_ok = r2 > 1e-24
    r = jnp.sqrt(jnp.where(r_ok, r2, 1.0))
    phi = jnp.arctan2(jnp.where(r_ok, dy, 0.0), jnp.where(r_ok, dx, 1.0))  # NaN-free gradient
    lscale = 2.0 / r
    th0 = _range_symm(th0_in - phi)
    th1 = _range_symm(th1_in - phi)
    K0n, K1n = k0 / lscale, k1 / lscale

    sg = g1(-1.0, 0.0, th0, 1.0, 0.0, th1)
    kA = sg.kappa0
    kB = sg.kappa0 + sg.dkappa * sg.length
    dk = jnp.abs(sg.dkappa)
    L3 = sg.length / 3

    def end_length(K, kE):
        tmp = 0.5 * jnp.abs(K - kE) / d_MAX
        s = jnp.where(tmp * L3 > 1, 1 / jnp.where(tmp > 0, tmp, 1.0), L3)
        tmp = (jnp.abs(K + kE) + s * dk) / (2 * D_MAX)
        return jnp.where(tmp * s > 1, 1 / jnp.where(tmp > 0, tmp, 1.0), s)

    s0, s1 = end_length(K0n, kA), end_length(K1n, kB)
    dth = jnp.abs(th0 - th1) / (2 * jnp.pi)
    scale = jnp.cos(dth**4 * (jnp.pi / 2)) ** 3
    s0, s1 = s0 * scale, s1 * scale
    sM0 = (3 * L3 - s0 - s1) / 2
    thM0 = sg.theta(s0 + sM0)
    th0s = sg.theta0
    th1s = sg.theta(sg.length)
    K0, K1 = K0n * s0, K1n * s1

    data = (s0, s1, K0, K1, th0s, th1s)
    data_sg = jax.tree_util.tree_map(jax.lax.stop_gradient, data)

    def coarse(x, _):
        F, J = _residual_jacobian(x, data_sg, _coarse_nodes(x))
        return x - _solve2(J, F), None

    x_c, _ = jax.lax.scan(coarse, jax.lax.stop_gradient(jnp.stack([sM0, thM0])), None,
                          length=G2_NEWTON_STEPS - 1)
    # The last step, on the fine rule, is also the implicit function theorem: its Jacobian is
    # held fixed, so the solution's derivative is -J^-1 dF/d(inputs) (J at x_c, one step from
    # the solution: the difference is below the coarse rule's error).
    F, J = _residual_jacobian(x_c, data, N_NODES)
    x = x_c - _solve2(jax.lax.stop_gradient(J), F)
    sM, thM = x[0], x[1]
    # The arcs at the solution: the residual (the convergence check) and the arcs' chords.
    a_fin, b_fin, c_fin, w_fin = _arcs(x, data)
    Xf, Yf = fresnel_cs(a_fin, b_fin, c_fin)
    res = jnp.sqrt(jnp.sum(_closure(w_fin, Xf, Yf) ** 2))

    dK0, dK1, dKM, KM = a_fin[0], a_fin[1], a_fin[2], b_fin[3]   # the arcs' parameters
    ok = r_ok & sg.ok & (sM > 0) & (s0 > 0) & (s1 > 0) & jnp.isfinite(res) & (res < _solve_tol(res))
    sM_safe = jnp.where(sM > 0, sM, 1.0)
    L0, L1, LM = s0 / lscale, s1 / lscale, sM / lscale
    dK0 = dK0 * (lscale / s0) ** 2
    dK1 = dK1 * (lscale / s1) ** 2
    dKM = dKM * (lscale / sM_safe) ** 2
    KM = KM * lscale / sM_safe
    # Start of each arc: the middle arc is centred at M (curvature KM), the end arc ends at 1.
    # The chords are the residual's, rotated back by phi and scaled: start arc s0 (X, Y)_0,
    # middle arc sM ((X, Y)_back + (X, Y)_fwd), in units of the half chord 1 / lscale.
    sphi, cphi = sincos(phi)
    rot = lambda u, v: (cphi * u - sphi * v, sphi * u + cphi * v)
    X0, Y0 = rot(Xf[0], Yf[0])
    xa, ya = x0 + L0 * X0, y0 + L0 * Y0
    kM0 = KM - dKM * LM
    thM_start = phi + thM - LM * KM + 0.5 * dKM * LM * LM
    XM, YM = rot(Xf[2] + Xf[3], Yf[2] + Yf[3])
    xb, yb = xa + LM * XM, ya + LM * YM
    k1_0 = k1 - dK1 * L1
    th1_start = phi + th1s - L1 * k1 + 0.5 * dK1 * L1 * L1
    lengths = jnp.stack([L0, 2 * LM, L1])
    fin = lambda a: jnp.where(jnp.isfinite(a) & ok, a, 0.0)
    return G2Curve(
        x0=fin(jnp.stack([x0 + 0.0 * L0, xa, xb])), y0=fin(jnp.stack([y0 + 0.0 * L0, ya, yb])),
        theta0=fin(jnp.stack([phi + th0s, thM_start, th1_start])),
        kappa0=fin(jnp.stack([k0 + 0.0 * L0, kM0, k1_0])),
        dkappa=fin(jnp.stack([dK0, dKM, dK1])), lengths=fin(lengths), ok=ok,
    )


def g2(x0, y0, th0, k0, x1, y1, th1, k1) -> G2Curve:
    """The 3-arc G2 clothoid from ``[x0, y0, th0, k0]`` to ``[x1, y1, th1, k1]``.

    Arguments are scalars or arrays of one common shape (batched with ``vmap``); lengths in
    metres, angles in radians, curvatures in 1/m. Returns a :class:`G2Curve` with
    ``total_length``, ``kappa(s)`` (for one curve, ``s`` of any shape), the three arcs'
    ``lengths``, start curvatures ``kappa0`` and sharpness ``dkappa``, and ``ok``.
    """
    args = jnp.broadcast_arrays(*(jnp.asarray(a, dtype=jnp.result_type(float, a))
                                  for a in (x0, y0, th0, k0, x1, y1, th1, k1)))
    fn = _g2_single
    for _ in range(args[0].ndim):
        fn = jax.vmap(fn)
    return _g2_jit(fn, *args) if args[0].ndim == 0 else fn(*args)


_g2_jit = jax.jit(lambda fn, *a: fn(*a), static_argnums=0)
