"""The G2 clothoid (CL) controller's curve in numpy: the 3-arc G2 Hermite interpolant of
Bertolazzi & Frego (2018), as ``rrjax.control.clothoid.g2`` computes it (same G1 guess, same
end-arc heuristic, same acceptance test; every Newton step here on the fine 24-node rule,
where rrjax takes its first steps on a coarse one), so both converge to the same curve and
the curvature horizon matches rrjax's to float64 rounding.

The generalised Fresnel integrals use rrjax's 24-node Gauss-Legendre rule; the 2x2 Newton's
Jacobian comes from a complex step (exact to rounding, one complex evaluation for both
columns) instead of JAX's forward mode.
"""

from __future__ import annotations

import math

import numpy as np

G1_NEWTON_STEPS = 7
G2_NEWTON_STEPS = 6
D_MAX = math.pi
d_MAX = math.pi / 8
SOLVE_TOL = 1e-8                      # rrjax's float64 acceptance of the G2 residual
_X, _W = np.polynomial.legendre.leggauss(24)
T, W = 0.5 * (_X + 1.0), 0.5 * _W     # nodes and weights on [0, 1]
T2 = T * T
H_STEP = 1e-30                        # complex-step size


def fresnel(a, b, c):
    """``X_0, Y_0 (a, b, c) = int_0^1 cos, sin (a t^2 / 2 + b t + c) dt`` (any broadcastable
    shapes, real or complex), on the last axis of the rule."""
    ph = (0.5 * np.asarray(a)[..., None] * T + np.asarray(b)[..., None]) * T + \
        np.asarray(c)[..., None]
    return np.cos(ph) @ W, np.sin(ph) @ W


def _range_symm(a):
    return a - 2.0 * math.pi * round(a / (2.0 * math.pi))


def _guess_a(phi0, phi1):
    cf = (2.989696028701907, 0.716228953608281, -0.458969738821509,
          -0.502821153340377, 0.261062141752652, -0.045854475238709)
    x, y = phi0 / math.pi, phi1 / math.pi
    xy, x2, y2 = x * y, x * x, y * y
    return (phi0 + phi1) * (cf[0] + xy * (cf[1] + xy * cf[2]) + (cf[3] + xy * cf[4]) * (x2 + y2)
                            + cf[5] * (x2 * x2 + y2 * y2))


def g1(x0, y0, th0, x1, y1, th1):
    """``(theta0, kappa0, dkappa, length, ok)`` of the G1 clothoid between two poses."""
    dx, dy = x1 - x0, y1 - y0
    r2 = dx * dx + dy * dy
    r_ok = r2 > 0
    r = math.sqrt(r2 if r_ok else 1.0)
    phi = math.atan2(dy if r_ok else 0.0, dx if r_ok else 1.0)
    phi0, phi1 = _range_symm(th0 - phi), _range_symm(th1 - phi)
    delta = phi1 - phi0
    a = _guess_a(phi0, phi1)
    for _ in range(G1_NEWTON_STEPS):
        ph = (a * T + (delta - a)) * T + phi0          # phase of Y_0(2a, delta - a, phi0)
        f = float(np.sin(ph) @ W)
        df = float((np.cos(ph) * (T2 - T)) @ W)
        a = a - (f / df if abs(df) > 0 else 0.0)
    ph = (a * T + (delta - a)) * T + phi0
    x_int, f = float(np.cos(ph) @ W), float(np.sin(ph) @ W)
    x_ok = x_int > 0
    length = r / (x_int if x_ok else 1.0)
    ok = r_ok and x_ok and abs(f) < SOLVE_TOL
    return phi + phi0, (delta - a) / length, 2.0 * a / (length * length), \
        (length if r_ok else 0.0), ok


def _coefficients(s0, s1, K0, K1, th0, th1):
    t0, t1, c0 = 2 * th0 + K0, 2 * th1 - K1, s0 * s1
    return (c0, 2 * s0, 0.25 * ((K1 - 6 * (K0 + th0) - 2 * th1) * s0 - 3 * K0 * s1),
            -c0 * (K0 + th0), 2 * s1, 0.25 * ((6 * (K1 - th1) - K0 - 2 * th0) * s1 + 3 * K1 * s0),
            c0 * (K1 - th1), -0.5 * (s0 + s1), th0 + th1 + 0.5 * (K0 - K1),
            0.25 * (t1 * s0 + t0 * s1), 0.5 * (s1 - s0), 0.5 * (th1 - th0) - 0.25 * (K0 + K1),
            0.25 * (t1 * s0 - t0 * s1), 0.5 * s0 * s1, 0.75 * (s0 + s1))


def _arc_params(c, K0, K1, sM, thM):
    """Sharpnesses and mid curvature (Python scalars, real or complex)."""
    den = c[13] + (c[14] + sM) * sM
    dsM = 1.0 / (den if den != 0 else 1.0)
    dK0 = dsM * (c[0] * thM + sM * (c[1] * thM - K0 * sM + c[2]) + c[3])
    dK1 = dsM * (c[0] * thM + sM * (c[4] * thM + K1 * sM + c[5]) + c[6])
    dKM = dsM * sM * (thM * (c[7] - 2 * sM) + c[8] * sM + c[9])
    KM = dsM * sM * (c[10] * thM + c[11] * sM + c[12])
    return dK0, dK1, dKM, KM


def _residuals(points, c, data):
    """The two position equations at each ``(sM, thM)`` of ``points`` (scalars, real or
    complex), with one vectorised Fresnel evaluation for all of them."""
    s0, s1, K0, K1, th0, th1 = data
    a, b, cc = [], [], []
    for sM, thM in points:
        dK0, dK1, dKM, KM = _arc_params(c, K0, K1, sM, thM)
        a += [dK0, dK1, dKM, dKM]
        b += [K0, -K1, KM, -KM]
        cc += [th0, th1, thM, thM]
    X, Y = fresnel(np.array(a), np.array(b), np.array(cc))
    out = []
    for j, (sM, _) in enumerate(points):
        X0, X1, Xp, Xm = X[4 * j: 4 * j + 4]
        Y0, Y1, Yp, Ym = Y[4 * j: 4 * j + 4]
        out.append((s0 * X0 + s1 * X1 + sM * (Xm + Xp) - 2.0, s0 * Y0 + s1 * Y1 + sM * (Ym + Yp)))
    return out


class G2:
    """Three arcs (start, middle, end): ``lengths``, ``kappa0``, ``dkappa``; ``ok``."""

    __slots__ = ("lengths", "kappa0", "dkappa", "ok")

    def __init__(self, lengths, kappa0, dkappa, ok):
        self.lengths, self.kappa0, self.dkappa, self.ok = lengths, kappa0, dkappa, ok

    @property
    def total_length(self):
        return self.lengths[0] + self.lengths[1] + self.lengths[2]

    def kappa(self, s):
        L0, L1, L2 = self.lengths
        b1, b2 = L0, L0 + L1
        s = np.clip(np.asarray(s, dtype=float), 0.0, b2 + L2)
        i = np.where(s < b1, 0, np.where(s < b2, 1, 2))
        start = np.where(i == 0, 0.0, np.where(i == 1, b1, b2))
        return np.asarray(self.kappa0)[i] + np.asarray(self.dkappa)[i] * (s - start)


def g2(x0, y0, th0_in, k0, x1, y1, th1_in, k1) -> G2:
    """The 3-arc G2 clothoid from ``[x0, y0, th0, k0]`` to ``[x1, y1, th1, k1]`` (floats)."""
    dx, dy = x1 - x0, y1 - y0
    r2 = dx * dx + dy * dy
    r_ok = r2 > 1e-24
    r = math.sqrt(r2 if r_ok else 1.0)
    phi = math.atan2(dy if r_ok else 0.0, dx if r_ok else 1.0)
    lscale = 2.0 / r
    th0, th1 = _range_symm(th0_in - phi), _range_symm(th1_in - phi)
    K0n, K1n = k0 / lscale, k1 / lscale

    g_th0, g_k0, g_dk, g_len, g_ok = g1(-1.0, 0.0, th0, 1.0, 0.0, th1)
    kA, kB = g_k0, g_k0 + g_dk * g_len
    dk, L3 = abs(g_dk), g_len / 3

    def end_length(K, kE):
        tmp = 0.5 * abs(K - kE) / d_MAX
        s = 1 / (tmp if tmp > 0 else 1.0) if tmp * L3 > 1 else L3
        tmp = (abs(K + kE) + s * dk) / (2 * D_MAX)
        return 1 / (tmp if tmp > 0 else 1.0) if tmp * s > 1 else s

    theta = lambda s: g_th0 + s * (g_k0 + 0.5 * g_dk * s)
    s0, s1 = end_length(K0n, kA), end_length(K1n, kB)
    dth = abs(th0 - th1) / (2 * math.pi)
    scale = math.cos(dth ** 4 * (math.pi / 2)) ** 3
    s0, s1 = s0 * scale, s1 * scale
    sM0 = (3 * L3 - s0 - s1) / 2
    thM0 = theta(s0 + sM0)
    th0s, th1s = g_th0, theta(g_len)
    K0, K1 = K0n * s0, K1n * s1
    data = (s0, s1, K0, K1, th0s, th1s)
    c = _coefficients(*data)

    sM, thM = sM0, thM0
    for _ in range(G2_NEWTON_STEPS):
        # both Jacobian columns from one complex evaluation; the real part is F itself
        (ax, ay), (bx, by) = _residuals([(sM + 1j * H_STEP, thM + 0j),
                                          (sM + 0j, thM + 1j * H_STEP)], c, data)
        f0, f1 = ax.real, ay.real
        j00, j01 = ax.imag / H_STEP, bx.imag / H_STEP
        j10, j11 = ay.imag / H_STEP, by.imag / H_STEP
        det = j00 * j11 - j01 * j10
        if abs(det) > 1e-300:
            sM, thM = sM - (j11 * f0 - j01 * f1) / det, thM - (-j10 * f0 + j00 * f1) / det
    ((Fx, Fy),) = _residuals([(sM, thM)], c, data)
    res = math.sqrt(float(Fx) ** 2 + float(Fy) ** 2)

    dK0, dK1, dKM, KM = (float(a) for a in _arc_params(c, K0, K1, sM, thM))
    ok = (r_ok and g_ok and sM > 0 and s0 > 0 and s1 > 0 and math.isfinite(res)
          and res < SOLVE_TOL)
    sM_safe = sM if sM > 0 else 1.0
    L0, L1, LM = s0 / lscale, s1 / lscale, sM / lscale
    dK0 = dK0 * (lscale / s0) ** 2 if s0 != 0 else math.inf
    dK1 = dK1 * (lscale / s1) ** 2 if s1 != 0 else math.inf
    dKM = dKM * (lscale / sM_safe) ** 2
    KM = KM * lscale / sM_safe
    fin = lambda a: a if (ok and math.isfinite(a)) else 0.0
    return G2(lengths=(fin(L0), fin(2 * LM), fin(L1)),
              kappa0=(fin(k0 + 0.0 * L0), fin(KM - dKM * LM), fin(k1 - dK1 * L1)),
              dkappa=(fin(dK0), fin(dKM), fin(dK1)), ok=ok)
