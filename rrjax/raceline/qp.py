"""Shortest-path and minimum-curvature lines (QPs), as TUM's global_racetrajectory_optimization
offers them for comparison with the minimum-time line.

Both move the reference line's knots ``c_i`` along their left normals ``n_i`` by ``alpha_i``
within the track minus the margin ``m = car_width / 2 + safety``:
``p_i = c_i + alpha_i n_i``, ``-(w_right_i - m) <= alpha_i <= w_left_i - m``.

* shortest path (ours): minimise ``sum |p_{i+1} - p_i|^2`` (convex; its minimiser is the taut
  line), a bounded linear least-squares problem (a QP with Hessian ``2 A^T A``) solved
  exactly by scipy's ``lsq_linear``;
* minimum curvature: TUM's own spline QP (``trajectory_planning_helpers.opt_min_curv``,
  iterated), the line the paper's pipeline starts from. (A second-difference curvature QP of
  our own on the 5 cm knots was tried: its linearisation in the knot spacing lets it trade
  spacing for curvature, and it needed damped re-linearisation and 13 s to beat the centre
  line; TUM's spline formulation is the better tool and is the reference anyway.)

The speed on the resulting path is FBGA's cyclic profile, as in TUM's recipe.
"""

from __future__ import annotations

import numpy as np

from rrjax.raceline.ocp import RacelineError


def _setup(track, car_width, safety_margin):
    c = np.c_[np.asarray(track.x, float), np.asarray(track.y, float)]
    psi = np.asarray(track.psi, float)
    nrm = np.c_[-np.sin(psi), np.cos(psi)]
    m = 0.5 * car_width + safety_margin
    lo = -(np.asarray(track.w_right, float) - m)
    hi = np.asarray(track.w_left, float) - m
    if np.any(hi < lo):
        i = int(np.argmax(lo - hi))
        raise RacelineError(f"track too narrow for the car at s = {float(track.s[i]):.2f} m")
    return c, nrm, lo, hi


def _solve_lsq(A, b, lo, hi, what):
    """``min |A a - b|^2`` subject to ``lo <= a <= hi`` (a bounded least-squares problem: the
    QP with Hessian ``2 A^T A``; scipy's bounded-variable least squares)."""
    from scipy.optimize import lsq_linear

    r = lsq_linear(A, b, bounds=(lo, hi), method="trf", tol=1e-10, lsmr_tol="auto",
                   max_iter=2000)
    if not r.success:
        raise RacelineError(f"{what} QP failed: {r.message}")
    return r.x


def shortest_path(track, car_width: float = 0.31, safety_margin: float = 0.05):
    """``(alpha (N,), points (N, 2))`` of the shortest closed path inside the track."""
    c, nrm, lo, hi = _setup(track, car_width, safety_margin)
    # |p_{i+1} - p_i|^2 = |dc_i + a_{i+1} n_{i+1} - a_i n_i|^2
    dc = np.roll(c, -1, 0) - c
    # the difference vector's x and y components as affine maps of alpha
    Ax = np.roll(np.diag(nrm[:, 0]), -1, axis=0) - np.diag(nrm[:, 0])   # (i, i+1) = n_{i+1}
    Ay = np.roll(np.diag(nrm[:, 1]), -1, axis=0) - np.diag(nrm[:, 1])
    a = _solve_lsq(np.vstack([Ax, Ay]), -np.concatenate([dc[:, 0], dc[:, 1]]), lo, hi,
                   "shortest-path")
    return a, c + a[:, None] * nrm


def min_curvature(track, car_width: float = 0.31, safety_margin: float = 0.05, every: int = 4,
                  iterations: int = 12):
    """``(alpha, points (M, 2))`` of the minimum-curvature line by TUM's own QP
    (``trajectory_planning_helpers.opt_min_curv``, the peer: ``pip install --no-deps
    trajectory-planning-helpers==0.79 quadprog==0.1.13``), re-linearised about the last line
    with half steps until its curvature error is < 0.01 1/m, as TUM's iterative QP does, on
    every ``every``-th knot of the reference line."""
    try:
        import trajectory_planning_helpers as tph
    except ImportError as e:
        raise ImportError("the minimum-curvature line uses TUM's QP: pip install --no-deps "
                          "trajectory-planning-helpers==0.79 quadprog==0.1.13") from e
    w_veh = car_width + 2 * safety_margin
    ref = np.c_[np.asarray(track.x), np.asarray(track.y), np.asarray(track.w_right),
                np.asarray(track.w_left)].astype(float)[::every]
    start = ref[:, :2].copy()
    for _ in range(iterations):
        closed = np.vstack([ref[:, :2], ref[:1, :2]])
        _, _, M, normvec = tph.calc_splines.calc_splines(path=closed)
        alpha, err = tph.opt_min_curv.opt_min_curv(
            reftrack=ref, normvectors=normvec, A=M, kappa_bound=3.0, w_veh=w_veh,
            print_debug=False, plot_debug=False, closed=True)
        alpha = 0.5 * alpha
        ref = np.c_[ref[:, :2] + normvec * alpha[:, None], ref[:, 2] - alpha, ref[:, 3] + alpha]
        if err < 0.01:
            break
    return np.linalg.norm(ref[:, :2] - start, axis=1), ref[:, :2], ref[:, 2:]


def qp_line(track, ggv, kind: str = "min_curvature", car_width: float = 0.31,
            safety_margin: float = 0.05, ds: float = 0.05):
    """The QP line as a :class:`~rrjax.track.Track` and FBGA's cyclic lap on it:
    ``(line, profile)``."""
    from rrjax.fbga_jax import fbga_cyclic
    from rrjax.track import Track

    if kind not in ("min_curvature", "shortest_path"):
        raise ValueError(f"kind must be 'min_curvature' or 'shortest_path', got {kind!r}")
    if kind == "min_curvature":
        _, pts, w = min_curvature(track, car_width, safety_margin)
        wr, wl = np.maximum(w[:, 0], 1e-3), np.maximum(w[:, 1], 1e-3)
    else:
        a, pts = shortest_path(track, car_width, safety_margin)
        wl = np.maximum(np.asarray(track.w_left, float) - a, 1e-3)
        wr = np.maximum(np.asarray(track.w_right, float) + a, 1e-3)
    line = Track.from_points(pts, wl, wr, ds=ds, name=f"{track.name} {kind.replace('_', ' ')}")
    s = np.append(np.asarray(line.s, float), float(line.length))
    k = np.append(np.asarray(line.kappa, float), float(line.kappa[0]))
    return line, fbga_cyclic(s, k, ggv, solver="exact")
