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
Gradients come from the implicit function theorem at the solution (one Newton step with a
stopped Jacobian), not from the unrolled iterations. Degenerate input (coincident end points,
or a solve that did not converge) gives finite values and ``ok = False``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from rrjax.control.fresnel import fresnel_cs
from rrjax.numerics import implicit_newton, newton

G1_NEWTON_STEPS = 6
G2_NEWTON_STEPS = 5  # the C++ needs <= 4 from the same guess (2000-case check)
COARSE_NODES = 10    # Gauss-Legendre nodes of all but the last Newton step (the last and the
                     # outputs use fresnel.N_NODES): the iterate only has to land in the fine
                     # rule's quadratic basin
D_MAX = jnp.pi  # Clothoids' default Dmax
d_MAX = jnp.pi / 8  # Clothoids' default dmax


def _solve_tol(x):
    """Residual accepted as converged (normalised units): 1e-8 in float64, 1e-4 in float32."""
    return 1e-8 if jnp.finfo(jnp.result_type(x)).eps < 1e-10 else 1e-4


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
    f = lambda a: fresnel_cs(2 * a, delta - a, phi0)[1]
    f_coarse = lambda a: fresnel_cs(2 * a, delta - a, phi0, n=COARSE_NODES)[1]
    a0 = jax.lax.stop_gradient(_guess_a(phi0, phi1))
    a_star = newton(f, newton(f_coarse, a0, G1_NEWTON_STEPS - 1), 1)
    a = implicit_newton(f, a_star)
    x_int = fresnel_cs(2 * a, delta - a, phi0)[0]
    x_ok = x_int > 0
    length = r / jnp.where(x_ok, x_int, 1.0)
    kappa = (delta - a) / length
    dk = 2 * a / (length * length)
    ok = r_ok & x_ok & (jnp.abs(f(a)) < _solve_tol(a))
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
    i = jnp.where(s < b1, 0, jnp.where(s < b2, 1, 2))
    start = jnp.where(i == 0, 0.0, jnp.where(i == 1, b1, b2))
    u = s - start
    k0, dk, th0 = curve.kappa0[i], curve.dkappa[i], curve.theta0[i]
    if what == "kappa":
        return k0 + dk * u
    if what == "theta":
        return th0 + u * (k0 + 0.5 * dk * u)
    X, Y = fresnel_cs(dk * u * u, k0 * u, th0)
    return curve.x0[i] + u * X, curve.y0[i] + u * Y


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


def _residual(x, data, n=None):
    sM, thM = x[0], x[1]
    s0, s1, K0, K1, th0, th1 = data
    c = _g2_coefficients(s0, s1, K0, K1, th0, th1)
    dK0, dK1, dKM, KM = _arc_params(c, K0, K1, sM, thM)
    kw = {} if n is None else {"n": n}
    X0, Y0 = fresnel_cs(dK0, K0, th0, **kw)
    X1, Y1 = fresnel_cs(dK1, -K1, th1, **kw)
    Xp, Yp = fresnel_cs(dKM, KM, thM, **kw)
    Xm, Ym = fresnel_cs(dKM, -KM, thM, **kw)
    return jnp.stack([s0 * X0 + s1 * X1 + sM * (Xm + Xp) - 2.0,
                      s0 * Y0 + s1 * Y1 + sM * (Ym + Yp)])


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
    F = lambda x, d: _residual(x, d)

    def newton_with(Fn):
        def newton(x, _):
            # residual and Jacobian from one forward-mode pass (the residual as aux)
            J, Fx = jax.jacfwd(lambda z: (Fn(z, data_sg),) * 2, has_aux=True)(x)
            return x - _solve2(J, Fx), None
        return newton

    F_coarse = lambda x, d: _residual(x, d, COARSE_NODES)
    x_c, _ = jax.lax.scan(newton_with(F_coarse), jax.lax.stop_gradient(jnp.stack([sM0, thM0])),
                          None, length=G2_NEWTON_STEPS - 1)
    x_star, _ = newton_with(F)(x_c, None)
    # Implicit function theorem: one Newton step with the Jacobian stopped.
    J = jax.lax.stop_gradient(jax.jacfwd(F)(x_star, data_sg))
    Fx = F(x_star, data)
    step = _solve2(J, Fx)
    x = x_star - (step - jax.lax.stop_gradient(step))
    sM, thM = x[0], x[1]
    res = jnp.sqrt(jnp.sum(F(x_star, data_sg) ** 2))

    c = _g2_coefficients(*data)
    dK0, dK1, dKM, KM = _arc_params(c, K0, K1, sM, thM)
    ok = r_ok & sg.ok & (sM > 0) & (s0 > 0) & (s1 > 0) & jnp.isfinite(res) & (res < _solve_tol(res))
    sM_safe = jnp.where(sM > 0, sM, 1.0)
    L0, L1, LM = s0 / lscale, s1 / lscale, sM / lscale
    dK0 = dK0 * (lscale / s0) ** 2
    dK1 = dK1 * (lscale / s1) ** 2
    dKM = dKM * (lscale / sM_safe) ** 2
    KM = KM * lscale / sM_safe
    # Start of each arc: the middle arc is centred at M (curvature KM), the end arc ends at 1.
    X0, Y0 = fresnel_cs(dK0 * L0 * L0, k0 * L0, phi + th0s)
    xa, ya = x0 + L0 * X0, y0 + L0 * Y0
    kM0 = KM - dKM * LM
    thM_start = phi + thM - LM * KM + 0.5 * dKM * LM * LM
    XM, YM = fresnel_cs(dKM * 4 * LM * LM, kM0 * 2 * LM, thM_start)
    xb, yb = xa + 2 * LM * XM, ya + 2 * LM * YM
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
