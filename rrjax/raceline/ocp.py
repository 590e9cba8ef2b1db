"""Point-mass minimum-time raceline in curvilinear coordinates (CasADi + IPOPT).

Independent variable: the arc length ``s`` of the track's reference line (curvature
``kappa(s)``). States ``n`` (lateral offset, > 0 left), ``chi`` (heading relative to the
reference line), ``v`` (speed); controls ``ax``, ``ay`` (longitudinal and lateral
acceleration of the point mass). With ``sdot = v cos(chi) / (1 - n kappa)``:

    dn/ds   = (1 - n kappa) tan(chi)
    dchi/ds = ay (1 - n kappa) / (v^2 cos(chi)) - kappa
    dv/ds   = ax (1 - n kappa) / (v cos(chi))
    dt/ds   = (1 - n kappa) / (v cos(chi))

minimise the lap time ``int dt/ds ds`` subject to the periodic lap (state at the end = state
at the start), the track bounds ``-(w_right - m) <= n <= w_left - m`` with the margin
``m = car_width / 2 + safety``, and the g-g-v envelope of :class:`rrjax.fbga_jax.GGV`:
``ax = ax_pos + ax_neg``, ``ay = ay_pos + ay_neg`` with ``ax_pos, ay_pos >= 0 >= ax_neg, ay_neg``
and

    (ax_pos / ax_max(v))^p_acc + (ax_neg / ax_min(v))^p_brk
        + (ay_pos / ay_lim(v))^p + (-ay_neg / ay_lim(v))^p <= 1

(for the ellipse ``p = 2`` this is exactly the asymmetric friction ellipse, for ``p = 1`` the
diamond as linear constraints; every term is smooth on its domain, and the optimum never uses
both halves of a split at once, since that only wastes grip). ``p`` of the lateral term is the
larger of the two exponents. Known limitation: exponents strictly between 1 and 2 can stall
IPOPT (the terms' curvature blows up near 0); ellipse, diamond, exponents >= 2 and speed
tables solve. The gradient of the optimal lap time with respect to the envelope's scales and
top speed comes from the constraint multipliers (envelope theorem), ``OCPResult.dT_dparams``.
Optional jerk limit on both accelerations. Discretisation:
trapezoidal collocation on the reference line's knots. The initial guess is the centre line
with FBGA's speed profile, so IPOPT starts feasible in the dynamics. Deterministic.
"""

from __future__ import annotations

import contextlib
import dataclasses
import signal
import threading
import time

import numpy as np


@dataclasses.dataclass(frozen=True)
class OCPResult:
    """Nodes (N,) of the solution on the reference line's arc-length grid ``s``."""

    s: np.ndarray
    n: np.ndarray
    chi: np.ndarray
    v: np.ndarray
    ax: np.ndarray
    ay: np.ndarray
    lap_time: float
    solve_time_s: float
    status: str
    iterations: int
    # d lap_time / d parameter at the optimum (envelope theorem: the multipliers of the g-g-v
    # and top-speed constraints times the constraints' parameter derivatives)
    dT_dparams: dict | None = None


@contextlib.contextmanager
def _interrupts_noted():
    """A list that holds ``True`` once SIGINT arrived inside the block (CasADi catches the
    KeyboardInterrupt and reports a failed solve; this tells the two apart). The handler
    still raises, as Python's default does, so IPOPT stops at once."""
    seen: list = []
    if threading.current_thread() is not threading.main_thread():
        yield seen
        return

    def note(signum, frame):
        seen.append(True)
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGINT, note)
    try:
        yield seen
    finally:
        signal.signal(signal.SIGINT, old)


class RacelineError(RuntimeError):
    """The raceline could not be computed (bad track or envelope, or the solver failed)."""


class MissingCasadi(RuntimeError):
    """A raceline must be solved and CasADi (its NLP solver) is not installed."""


def casadi_module():
    """``casadi``, or :class:`MissingCasadi` saying how to get it (one line, no traceback)."""
    try:
        import casadi
    except ImportError:
        raise MissingCasadi("solving a raceline needs CasADi, which is not installed here: "
                            "pip install casadi") from None
    return casadi


def _ggv_casadi(ggv, ca, v, sx=None, sy=None):
    """Symbolic ``(ax_max(v), ax_min(v), ay_lim(v))`` of a GGV (piecewise-linear in v); the
    scales may be CasADi parameters."""
    g = float(ggv.grip)
    sx = float(ggv.ax_scale) if sx is None else sx
    sy = float(ggv.ay_scale) if sy is None else sy
    grid = np.asarray(ggv.v_grid, dtype=float)

    def interp(values):
        values = np.asarray(values, dtype=float)
        if len(grid) == 1:
            return float(values[0])
        vc = ca.fmin(ca.fmax(v, grid[0]), grid[-1])
        return ca.interpolant("ggv", "linear", [grid], values)(vc)

    return (g * sx * interp(ggv.ax_max), g * sx * interp(ggv.ax_min), g * sy * interp(ggv.ay_max))


def _power(ca, x, p):
    """``x^p`` of a non-negative variable (the OCP splits signed accelerations into
    non-negative parts, so every term is smooth on its domain for p >= 1)."""
    if p == 2.0:
        return x * x
    if p == 1.0:
        return x
    if np.isinf(p):
        raise RacelineError("box envelopes are not supported by the OCP (use a large exponent)")
    if p < 1.0:
        raise RacelineError(f"envelope exponents below 1 are not supported by the OCP, got {p}")
    # (x + e)^p - e^p: finite curvature at 0 (x^p has none for p < 2), never below x^p for
    # p >= 1, so the envelope is kept; it costs < 0.2 % of the grip at x = 1 (e = 1e-3).
    e = 1e-3
    return (ca.fmax(x, 0.0) + e) ** p - e**p


SAFETY_MARGIN = 0.05  # [m] the car's side kept from the bounds by default (rrjax raceline)
FOLD_EPS = 0.05  # the car's inner side keeps 1 - n kappa >= this (5 % of the local radius)


def lateral_bounds(track, car_width: float = 0.31, safety_margin: float = SAFETY_MARGIN,
                   fold_eps: float = FOLD_EPS):
    """``(lo, hi)`` (N,): the admissible lateral offsets of the car's centre at the knots
    (:func:`fold_clipped_bounds` without the masks)."""
    lo, hi, _, _ = fold_clipped_bounds(track, car_width, safety_margin, fold_eps)
    return lo, hi


def fold_clipped_bounds(track, car_width: float = 0.31, safety_margin: float = SAFETY_MARGIN,
                        fold_eps: float = FOLD_EPS):
    """``(lo, hi, lo_clipped, hi_clipped)`` (N,): the admissible lateral offsets of the car's
    centre at the knots and where the fold clip tightened each of them.

    The track's widths less the margin ``car_width / 2 + safety_margin``, clipped where the
    curvilinear coordinates fold over: on the inside of a turn tighter than the track is wide
    (a hairpin whose centre-line radius ``1 / |kappa|`` is below the inner width), offsets past
    the centre of curvature have ``1 - n kappa <= 0`` and the OCP's ``dt/ds`` turns negative.
    The car's inner side is kept at ``1 - (n +- car_width / 2) kappa >= fold_eps``. Where the
    clipped bounds leave no room (a turn tighter than half the car), :class:`RacelineError`
    names the place.
    """
    s = np.asarray(track.s, dtype=float)
    kappa = np.asarray(track.kappa, dtype=float)
    margin = 0.5 * car_width + safety_margin
    hi = np.asarray(track.w_left, dtype=float) - margin
    lo = -(np.asarray(track.w_right, dtype=float) - margin)
    narrow = np.flatnonzero(hi - lo <= 0.0)
    if narrow.size:
        raise RacelineError(
            f"track too narrow for the car: at s = {s[narrow[0]]:.2f} m the width "
            f"{float(track.w_left[narrow[0]] + track.w_right[narrow[0]]):.3f} m is below "
            f"car width + 2 x margin = {2 * margin:.3f} m")
    half = 0.5 * car_width
    with np.errstate(divide="ignore"):
        left_fold = np.where(kappa > 0, (1.0 - fold_eps) / np.where(kappa > 0, kappa, 1.0)
                             - half, np.inf)
        right_fold = np.where(kappa < 0, (1.0 - fold_eps) / np.where(kappa < 0, -kappa, 1.0)
                              - half, np.inf)
    hi_clipped, lo_clipped = left_fold < hi, -right_fold > lo
    hi = np.minimum(hi, left_fold)
    lo = np.maximum(lo, -right_fold)
    bad = np.flatnonzero(hi - lo <= 0.0)
    if bad.size:
        i = bad[0]
        raise RacelineError(
            f"turn too tight for the car: at s = {s[i]:.2f} m the centre line's radius "
            f"{1.0 / max(abs(kappa[i]), 1e-12):.3f} m leaves no room for the car's inner side "
            f"(1 - n kappa >= {fold_eps}); smooth the centre line (a larger smoothing_rms)")
    return lo, hi, lo_clipped, hi_clipped


def solve_min_time(track, ggv, *, car_width: float = 0.31, safety_margin: float = SAFETY_MARGIN,
                   v_min: float = 0.2, warm_start: OCPResult | None = None,
                   jerk_max: float | None = None, kappa_max: float | None = None,
                   footprint_c: float = 0.0, fold_eps: float = FOLD_EPS, max_iter: int = 1000,
                   print_level: int = 0) -> OCPResult:
    """Solve the minimum-time OCP on ``track`` (a :class:`rrjax.track.Track`) under ``ggv``.

    ``jerk_max`` [m/s^3]: optional limit on the rate of change of both accelerations between
    consecutive nodes, ``|a_{i+1} - a_i| <= jerk_max dt_i`` (``dt_i`` the time between them).
    ``kappa_max`` [1/m]: optional limit on the path's curvature ``|ay| / v^2`` (the car's
    steering lock, ``tan(delta_max) / wheelbase``, less a reserve for the tracker): without it
    a point mass turns on the spot at low speed, which a car cannot. The lateral bounds are
    :func:`lateral_bounds` (track widths less the margin, clipped where the coordinates fold).
    ``footprint_c`` [m^2]: the car's rectangle in a turn reaches ``footprint_c |kappa_path|``
    further out than its half-width (a kinematic car's body slip ``beta ~ lr kappa`` turns
    its length ``l`` across the path: ``footprint_c = l lr / 2``), so the bounds shrink by
    that much where the line curves (``|kappa_path| = |ay| / v^2``).

    Raises :class:`RacelineError` with IPOPT's status when the solve fails, and before solving
    when the track is narrower than the car plus margins.
    """
    ca = casadi_module()

    s = np.asarray(track.s, dtype=float)
    N = len(s)
    L = float(track.length)
    ds = L / N
    kappa = np.asarray(track.kappa, dtype=float)
    lo, hi = lateral_bounds(track, car_width, safety_margin, fold_eps)
    wl, wr = hi, -lo
    v_top = float(min(float(ggv.v_max), 130.0))
    if not v_top > v_min:
        raise RacelineError(f"envelope top speed v_max = {v_top} m/s is not above the OCP's "
                            f"minimum speed v_min = {v_min} m/s: no lap is feasible")
    p_acc, p_brk = float(ggv.p_acc), float(ggv.p_brk)
    p_lat = max(p_acc, p_brk) if np.isfinite(max(p_acc, p_brk)) else 2.0

    opti = ca.Opti()
    n = opti.variable(N)
    chi = opti.variable(N)
    v = opti.variable(N)
    axp = opti.variable(N)
    axn = opti.variable(N)
    ayp = opti.variable(N)
    ayn = opti.variable(N)
    ay = ayp + ayn
    k = ca.DM(kappa)

    # Vectorised trapezoidal collocation; node N is node 0 (periodic lap).
    one = 1 - n * k
    dt = one / (v * ca.cos(chi))
    f_n, f_chi, f_v = one * ca.tan(chi), ay * dt / v - k, (axp + axn) * dt
    nxt = lambda x: ca.vertcat(x[1:], x[:1])
    opti.subject_to(nxt(n) == n + 0.5 * ds * (f_n + nxt(f_n)))
    opti.subject_to(nxt(chi) == chi + 0.5 * ds * (f_chi + nxt(f_chi)))
    opti.subject_to(nxt(v) == v + 0.5 * ds * (f_v + nxt(f_v)))
    T = ds * ca.sum1(dt)  # trapezoidal on a closed uniform grid
    # the envelope's scales and top speed as parameters: their multipliers give dT/dparams
    par = opti.parameter(3)
    opti.set_value(par, [float(ggv.ax_scale), float(ggv.ay_scale), v_top])
    axM, axm, ayL = _ggv_casadi(ggv, ca, v, par[0], par[1])
    g_env = (_power(ca, axp / axM, p_acc) + _power(ca, axn / axm, p_brk)
             + _power(ca, ayp / ayL, p_lat) + _power(ca, -ayn / ayL, p_lat))
    c_env = g_env <= 1
    opti.subject_to(c_env)
    if footprint_c > 0.0:
        slip = footprint_c * (ayp - ayn) / (v * v)       # |ay| / v^2 = |path curvature|
        opti.subject_to(n + slip <= wl)
        opti.subject_to(n - slip >= -wr)
    else:
        opti.subject_to(opti.bounded(-wr, n, wl))
    opti.subject_to(v >= v_min)
    c_top = v - par[2] <= 0
    opti.subject_to(c_top)
    opti.subject_to(opti.bounded(-0.8, chi, 0.8))
    if kappa_max is not None:
        if not kappa_max > 0:
            raise RacelineError(f"kappa_max must be > 0 1/m, got {kappa_max}")
        opti.subject_to(ayp <= kappa_max * v * v)
        opti.subject_to(-ayn <= kappa_max * v * v)
    if jerk_max is not None:
        if not jerk_max > 0:
            raise RacelineError(f"jerk_max must be > 0 m/s^3, got {jerk_max}")
        dt_seg = 0.5 * ds * (dt + nxt(dt))                    # time between nodes i and i+1
        for a_ in (axp + axn, ay):
            opti.subject_to(opti.bounded(-jerk_max * dt_seg, nxt(a_) - a_, jerk_max * dt_seg))
    opti.subject_to(axp >= 0)
    opti.subject_to(axn <= 0)
    opti.subject_to(ayp >= 0)
    opti.subject_to(ayn <= 0)
    opti.minimize(T)

    if warm_start is not None:
        guess = warm_start
        opti.set_initial(n, guess.n)
        opti.set_initial(chi, guess.chi)
        opti.set_initial(v, guess.v)
        opti.set_initial(axp, np.maximum(guess.ax, 0))
        opti.set_initial(axn, np.minimum(guess.ax, 0))
        opti.set_initial(ayp, np.maximum(guess.ay, 0))
        opti.set_initial(ayn, np.minimum(guess.ay, 0))
    else:
        v0, ax0 = _centreline_speed(track, ggv, v_min)
        opti.set_initial(n, np.clip(0.0, -wr, wl))
        opti.set_initial(chi, 0.0)
        opti.set_initial(v, v0)
        opti.set_initial(axp, np.maximum(ax0, 0))
        opti.set_initial(axn, np.minimum(ax0, 0))
        opti.set_initial(ayp, np.maximum(kappa * v0**2, 0))
        opti.set_initial(ayn, np.minimum(kappa * v0**2, 0))
    # Bounds on single variables (the track's widths without a footprint, chi, v, the signs
    # of the acceleration parts) go to IPOPT as variable bounds, not constraint rows, and
    # MUMPS orders the KKT matrix by AMD: on Melbourne's 4000 nodes the same optimum (within
    # tol) in 40 iterations and 3-4 s instead of 42 and 8-10 s (benchmarks/RESULTS.md).
    opti.solver("ipopt", {"print_time": False, "detect_simple_bounds": True},
                {"print_level": print_level, "max_iter": max_iter, "tol": 1e-8,
                 "sb": "yes", "mu_strategy": "adaptive", "mumps_pivot_order": 0})
    t0 = time.perf_counter()
    try:
        with _interrupts_noted() as interrupted:
            sol = opti.solve()
        stats = sol.stats()
        val = sol.value
    except RuntimeError as e:
        if interrupted:             # Ctrl-C inside IPOPT: CasADi reports a failed solve
            raise KeyboardInterrupt("raceline solve interrupted") from None
        stats = opti.stats()
        raise RacelineError(f"IPOPT failed: {stats.get('return_status', str(e))}") from None
    elapsed = time.perf_counter() - t0
    ax = val(axp) + val(axn)
    # envelope theorem: dT*/dp = lambda^T dg/dp over the constraints that depend on p
    lam = np.concatenate([np.asarray(val(opti.dual(c_env))).ravel(),
                          np.asarray(val(opti.dual(c_top))).ravel()])
    jac_fn = ca.Function("ggv_param_jacobian", [opti.x, opti.p],
                         [ca.jacobian(ca.vertcat(g_env, v - par[2]), par)])
    jac = np.asarray(jac_fn(val(opti.x), val(opti.p)).full())
    grad = lam @ jac
    return OCPResult(s=s, n=np.asarray(val(n)).ravel(), chi=np.asarray(val(chi)).ravel(),
                     v=np.asarray(val(v)).ravel(), ax=np.asarray(ax).ravel(),
                     ay=np.asarray(val(ay)).ravel(), lap_time=float(val(T)),
                     solve_time_s=elapsed, status=stats.get("return_status", "?"),
                     iterations=int(stats.get("iter_count", -1)),
                     dT_dparams={"ax_scale": float(grad[0]), "ay_scale": float(grad[1]),
                                 "v_max": float(grad[2])})


def _centreline_speed(track, ggv, v_min):
    """FBGA's cyclic speed profile on the reference line (the OCP's initial guess)."""
    from rrjax.fbga_jax import fbga_cyclic

    s = np.append(np.asarray(track.s, dtype=float), float(track.length))
    k = np.append(np.asarray(track.kappa, dtype=float), float(track.kappa[0]))
    prof = fbga_cyclic(s, k, ggv, solver="exact")
    return np.maximum(np.asarray(prof.v[:-1], dtype=float), v_min), np.asarray(prof.ax, dtype=float)
