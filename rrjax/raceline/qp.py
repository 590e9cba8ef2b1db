"""Shortest-path and minimum-curvature lines (QPs), as TUM's global_racetrajectory_optimization
offers them for comparison with the minimum-time line.

Both move the reference line's knots ``c_i`` along their left normals ``n_i`` by ``alpha_i``
within the track minus the margin ``m = car_width / 2 + safety``:
``p_i = c_i + alpha_i n_i``, ``-(w_right_i - m) <= alpha_i <= w_left_i - m``.

* shortest path (ours): minimise ``sum |p_{i+1} - p_i|^2`` (convex; its minimiser is the taut
  line), a bounded linear least-squares problem (a QP with the sparse, cyclic tridiagonal
  Hessian ``2 A^T A``) solved by IPOPT on its sparse structure;
* minimum curvature: TUM's own spline QP (``trajectory_planning_helpers.opt_min_curv``,
  iterated), the line the paper's pipeline starts from. (A second-difference curvature QP of
  our own on the 5 cm knots was tried: its linearisation in the knot spacing lets it trade
  spacing for curvature, and it needed damped re-linearisation and 13 s to beat the centre
  line; TUM's spline formulation is the better tool and is the reference anyway.)

The speed on the resulting path is FBGA's cyclic profile, as in TUM's recipe.
"""

from __future__ import annotations

import numpy as np

from rrjax.raceline.ocp import RacelineError, lateral_bounds


def _setup(track, car_width, safety_margin):
    c = np.c_[np.asarray(track.x, float), np.asarray(track.y, float)]
    psi = np.asarray(track.psi, float)
    nrm = np.c_[-np.sin(psi), np.cos(psi)]
    # the track less the margin, clipped where the normals fold over (as the OCP's bounds)
    lo, hi = lateral_bounds(track, car_width, safety_margin)
    return c, nrm, lo, hi


def _solve_lsq(A, b, lo, hi, what):
    """``min |A a - b|^2`` subject to ``lo <= a <= hi``: the QP with the sparse Hessian
    ``2 A^T A``, solved by IPOPT through CasADi (sparse: O(N) per iteration for the banded
    Hessians of lines on knots; the dense bounded least squares took 16 s at N = 1000)."""
    from rrjax.raceline.ocp import casadi_module

    ca = casadi_module()
    import scipy.sparse as sp

    A = sp.csr_matrix(A)
    n = A.shape[1]
    H = (2.0 * (A.T @ A)).tocsc()
    H.sort_indices()
    g = -2.0 * (A.T @ b)
    Hc = ca.DM(ca.Sparsity(n, n, H.indptr.tolist(), H.indices.tolist()), H.data.tolist())
    x = ca.MX.sym("a", n)
    f = 0.5 * ca.dot(x, ca.mtimes(Hc, x)) + ca.dot(ca.DM(g), x)
    solver = ca.nlpsol("lsq", "ipopt", {"x": x, "f": f},
                       {"print_time": False, "ipopt": {"print_level": 0, "sb": "yes",
                                                       "tol": 1e-10, "max_iter": 500,
                                                       "hessian_constant": "yes",
                                                       "jac_c_constant": "yes"}})
    r = solver(x0=np.clip(0.0, lo, hi), lbx=lo, ubx=hi)
    status = solver.stats().get("return_status", "?")
    if not solver.stats().get("success", False):
        raise RacelineError(f"{what} QP failed: IPOPT {status}")
    return np.asarray(r["x"]).ravel()


def shortest_path(track, car_width: float = 0.31, safety_margin: float = 0.05):
    """``(alpha (N,), points (N, 2))`` of the shortest closed path inside the track."""
    c, nrm, lo, hi = _setup(track, car_width, safety_margin)
    # |p_{i+1} - p_i|^2 = |dc_i + a_{i+1} n_{i+1} - a_i n_i|^2
    dc = np.roll(c, -1, 0) - c
    # the difference vector's x and y components as affine maps of alpha
    # sparse and banded (two entries a row, cyclic): O(N) memory, fast at thousands of knots
    import scipy.sparse as sp

    N = len(c)
    rows = np.r_[np.arange(N), np.arange(N)]
    cols = np.r_[(np.arange(N) + 1) % N, np.arange(N)]          # (i, i+1) = n_{i+1}
    A = sp.vstack([sp.csr_matrix((np.r_[nrm[(np.arange(N) + 1) % N, d], -nrm[:, d]],
                                  (rows, cols)), shape=(N, N)) for d in (0, 1)]).tocsr()
    a = _solve_lsq(A, -np.concatenate([dc[:, 0], dc[:, 1]]), lo, hi, "shortest-path")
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
