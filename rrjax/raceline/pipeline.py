"""From a track to a checked raceline: the OCP, re-based where the centre line folds, the line
exported and re-timed, and the export checked against the OCP.

Tight hairpins: where the centre line turns tighter than the track is wide, its curvilinear
coordinates fold over and :func:`~rrjax.raceline.ocp.fold_clipped_bounds` clips the inner bound
(the car keeps ``1 - n kappa >= fold_eps``). That is safe but throws away the inside of the
hairpin. When a clip is active at the optimum, the track is *re-based* on the solved line
(:func:`rrjax.track.rebase.rebase`: the track's tube measured along the line's normals, so the
bounds are the real ones and the line is smooth enough not to fold) and the OCP is solved again
there; on a track with a fold anywhere a coarse scout solve (``scout_every`` knots) finds that
line first, so the fine grid is solved once or twice.

The export check (:func:`check_export`): the exported line is a spline through the OCP's nodes,
re-timed by FBGA on its own curvature. It must agree with the OCP: the re-timed lap within
``lap_rtol`` (0.5 %) of the OCP's, no node with ``1 - n kappa <= 0``, the line's curvature
within ``kappa_atol + 25 %`` of the OCP's ``ay / v^2``. A disagreement is a
:class:`RacelineWarning` naming where, and the line is not called feasible.
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np

from rrjax.raceline.ocp import (FOLD_EPS, SAFETY_MARGIN, OCPResult, fold_clipped_bounds,
                                solve_min_time)
from rrjax.track.io import RacelineData


def raceline_from_ocp(track, result, ggv, ds: float = 0.05, n_knots: int | None = None,
                      smoothing_rms: float = 0.0, index: bool = True):
    """``(line, profile, data)``: the line as a :class:`~rrjax.track.Track` (bounds measured
    from the line), FBGA's cyclic profile on it, and the TUM-exportable :class:`RacelineData`."""
    from rrjax.fbga_jax import fbga_cyclic
    from rrjax.track import Track

    p = track.evaluate(result.s)
    psi = np.asarray(p.psi, dtype=float)
    x = np.asarray(p.x, dtype=float) - result.n * np.sin(psi)
    y = np.asarray(p.y, dtype=float) + result.n * np.cos(psi)
    wl = np.asarray(track.w_left, dtype=float) - result.n
    wr = np.asarray(track.w_right, dtype=float) + result.n
    line = Track.from_points(np.c_[x, y], np.maximum(wl, 1e-3), np.maximum(wr, 1e-3), ds=ds,
                             n_knots=n_knots, smoothing_rms=smoothing_rms, index=index,
                             name=f"{track.name} raceline")
    s = np.append(np.asarray(line.s, dtype=float), float(line.length))
    k = np.append(np.asarray(line.kappa, dtype=float), float(line.kappa[0]))
    prof = fbga_cyclic(s, k, ggv, solver="exact")
    return line, prof, line_data(line, prof)


def line_data(line, prof) -> RacelineData:
    """A line (Track) and its cyclic FBGA profile as exportable rows."""
    return RacelineData(s=np.asarray(line.s, dtype=float), x=np.asarray(line.x, dtype=float),
                        y=np.asarray(line.y, dtype=float), psi=np.asarray(line.psi, dtype=float),
                        kappa=np.asarray(line.kappa, dtype=float),
                        v=np.asarray(prof.v, dtype=float)[:-1],
                        ax=np.asarray(prof.ax, dtype=float), length=float(line.length))


class RacelineWarning(UserWarning):
    """The exported line disagrees with the OCP (see :func:`check_export`)."""


@dataclasses.dataclass
class Raceline:
    """A solved, exported and checked raceline.

    track: the track the OCP was solved on (its reference line and widths: the input track,
      or the input re-based on an earlier solution); result: the OCP's nodes on it; line, profile,
      data: the exported line (a Track whose widths are the distances to the bounds), its FBGA
      profile and rows; check: :func:`check_export`'s dict; passes: the OCP solves, in order
      ``(grid, lap_time_s, solve_time_s)``.
    """

    track: object
    result: OCPResult
    line: object
    profile: object
    data: object
    check: dict
    passes: list

    @property
    def feasible(self) -> bool:
        return bool(self.profile.feasible) and not self.check["problems"]


def steering_curvature_limit(vehicle_params, reserve: float = 0.9) -> float:
    """``reserve * tan(delta_max) / wheelbase`` [1/m]: the path curvature the OCP may use,
    the rest of the steering lock left to the tracker."""
    return float(reserve * np.tan(float(vehicle_params.delta_max))
                 / float(vehicle_params.wheelbase))


def footprint_coefficient(vehicle_params) -> float:
    """``length * lr / 2`` [m^2]: how far the car's rectangle reaches past its half-width per
    unit path curvature (the OCP's ``footprint_c``)."""
    return float(0.5 * float(vehicle_params.length) * float(vehicle_params.lr))


def vehicle_limits(vehicle_params) -> dict:
    """The OCP options that make a point-mass line drivable by this car: its width, its
    steering lock (``kappa_max``) and its footprint in turns (``footprint_c``)."""
    return {"car_width": float(vehicle_params.width),
            "kappa_max": steering_curvature_limit(vehicle_params),
            "footprint_c": footprint_coefficient(vehicle_params)}


def _clip_active(track, result, car_width, safety_margin, fold_eps, footprint_c=0.0,
                 tol=0.01):
    """Nodes where the fold clip binds: the bound was tightened and the line is at it (less
    the footprint's slip term)."""
    lo, hi, lo_clipped, hi_clipped = fold_clipped_bounds(track, car_width, safety_margin,
                                                         fold_eps)
    tol = tol + footprint_c * np.abs(result.ay) / np.maximum(result.v, 1e-6) ** 2
    return (hi_clipped & (result.n > hi - tol)) | (lo_clipped & (result.n < lo + tol))


def _has_fold_clip(track, car_width, safety_margin, fold_eps):
    _, _, lo_clipped, hi_clipped = fold_clipped_bounds(track, car_width, safety_margin,
                                                       fold_eps)
    return bool(lo_clipped.any() or hi_clipped.any())


def check_export(track, result: OCPResult, line, profile, *, lap_rtol: float = 0.005,
                 kappa_atol: float = 0.3) -> dict:
    """Compare the exported ``line`` (and its re-timed ``profile``) with the OCP ``result``
    on ``track``; returns the figures and a list of ``problems`` (empty: they agree)."""
    s = np.asarray(result.s, float)
    kappa = np.asarray(track.kappa, float)
    one = 1.0 - result.n * kappa
    problems = []
    i = int(np.argmin(one))
    if one[i] <= 0.0:
        problems.append(f"1 - n kappa = {one[i]:.3f} <= 0 at s = {s[i]:.2f} m "
                        f"({int(np.sum(one <= 0))} nodes): the line crosses a fold")
    lap_ocp = float(result.lap_time)
    lap_exp = float(profile.lap_time)
    rel = (lap_exp - lap_ocp) / lap_ocp
    if abs(rel) > lap_rtol:
        problems.append(f"re-timed lap {lap_exp:.3f} s differs from the OCP's {lap_ocp:.3f} s "
                        f"by {100 * rel:+.2f} % (limit {100 * lap_rtol:.1f} %)")
    # the line's curvature at each node's position against the OCP's path curvature ay / v^2
    p = track.evaluate(s)
    psi = np.asarray(p.psi, float)
    xy = np.c_[np.asarray(p.x, float) - result.n * np.sin(psi),
               np.asarray(p.y, float) + result.n * np.cos(psi)]
    seg = np.linalg.norm(np.diff(np.vstack([xy, xy[:1]]), axis=0), axis=1)
    s_line = np.r_[0.0, np.cumsum(seg)[:-1]] * float(line.length) / max(seg.sum(), 1e-12)
    k_line = np.asarray(line.curvature(s_line), float)
    k_ocp = result.ay / np.maximum(result.v, 1e-6) ** 2
    err = np.abs(k_line - k_ocp)
    tol = kappa_atol + 0.25 * np.abs(k_ocp)
    j = int(np.argmax(err - tol))
    if err[j] > tol[j]:
        problems.append(f"exported curvature {k_line[j]:.3f} 1/m differs from the OCP's "
                        f"{k_ocp[j]:.3f} 1/m at s = {s[j]:.2f} m "
                        f"({int(np.sum(err > tol))} nodes)")
    return {"ocp_lap_time_s": lap_ocp, "retimed_lap_time_s": lap_exp, "lap_rel_diff": rel,
            "min_one_minus_n_kappa": float(one[i]),
            "max_line_kappa_1pm": float(np.max(np.abs(np.asarray(line.kappa, float)))),
            "max_kappa_err_1pm": float(err.max()), "problems": problems}


def _warm(prev: Raceline, track) -> OCPResult:
    """The previous line as the initial guess on a track re-based on it (``n = chi = 0``,
    the exported speed and acceleration; read at the track's knots, periodic in arc length,
    where the OCP grid is not the export's)."""
    v = np.asarray(prev.data.v, float)
    ax = np.asarray(prev.data.ax, float)
    if track.n_knots != len(v):
        length = float(track.length)
        s_prev = np.asarray(prev.data.s, float) * (length / max(float(prev.data.length), 1e-12))
        s_new = np.asarray(track.s, float)
        v = np.interp(s_new, s_prev, v, period=length)
        ax = np.interp(s_new, s_prev, ax, period=length)
    z = np.zeros_like(v)
    return OCPResult(s=np.asarray(track.s, float), n=z, chi=z, v=v, ax=ax,
                     ay=v * v * np.asarray(track.kappa, float),
                     lap_time=0.0, solve_time_s=0.0, status="warm", iterations=0)


def _on_knots(track, n: int):
    """``track`` refitted on ``n`` evenly spaced knots (no projection index): a coarser OCP
    grid."""
    from rrjax.track import Track

    return Track.from_points(np.c_[np.asarray(track.x), np.asarray(track.y)],
                             np.asarray(track.w_left), np.asarray(track.w_right),
                             n_knots=n, name=track.name, index=False)


# The fine OCP grid's most nodes: at the tracks' 5-cm knots, a lab track (Tracks A, B,
# ForzaETH's maps: 40-150 m) keeps every knot, and a 450-m circuit is solved 11 cm apart
# (IPOPT's time grows faster than the node count: 31 s at 9273 nodes on Melbourne).
MAX_OCP_NODES = 4000


def solve_raceline(track, ggv, *, car_width: float = 0.31, safety_margin: float = SAFETY_MARGIN,
                   kappa_max: float | None = None, fold_eps: float = FOLD_EPS,
                   ds: float = 0.05, n_knots: int | None = None, max_rebase: int = 2,
                   scout_every: int = 4, lap_rtol: float = 0.005, warn: bool = True,
                   export_smoothing: float = 0.0, max_nodes: int | None = MAX_OCP_NODES,
                   progress=None, **ocp_kw) -> Raceline:
    """Solve, re-base where the fold clip binds, export and check (module docstring).

    ``max_nodes``: the most nodes the fine OCP grid has (None: the track's own knots); a
    longer track is solved on an evenly coarser grid and exported at ``ds`` as before.
    ``progress``: optional callable taking a one-line message per stage.
    """
    from rrjax.track.rebase import rebase

    say = progress or (lambda msg: None)
    ocp_ds = None                # the fine grid's spacing where the track's knots are too many
    if max_nodes is not None and track.n_knots > max_nodes:
        n = int(max_nodes)
        track = _on_knots(track, n)
        ocp_ds = float(track.ds)
        say(f"  OCP grid: {n} nodes ({ocp_ds * 100:.1f} cm apart; max_nodes)")
    kw = dict(car_width=car_width, safety_margin=safety_margin, kappa_max=kappa_max,
              fold_eps=fold_eps, **ocp_kw)
    passes = []

    def solve(tr, warm=None, label="fine"):
        r = solve_min_time(tr, ggv, warm_start=warm, **kw)
        passes.append((label, tr.n_knots, r.lap_time, r.solve_time_s))
        say(f"  OCP ({label}, {tr.n_knots} nodes): lap {r.lap_time:.3f} s in "
            f"{r.solve_time_s:.1f} s, {r.iterations} iterations")
        return r

    knots = [n_knots]

    def export(tr, r):
        # every pass exports on the first pass's knot count: one FBGA compile per pipeline
        line, prof, data = raceline_from_ocp(tr, r, ggv, ds=ds, n_knots=knots[0],
                                             smoothing_rms=export_smoothing, index=False)
        knots[0] = line.n_knots
        chk = check_export(tr, r, line, prof, lap_rtol=lap_rtol)
        return Raceline(tr, r, line, prof, data, chk, passes)

    current, warm = track, None
    best = None
    if max_rebase > 0 and scout_every > 1 and _has_fold_clip(track, car_width, safety_margin,
                                                             fold_eps):
        coarse = _on_knots(track, max(track.n_knots // scout_every, 64))
        rc = solve(coarse, label="scout")
        scout = export(coarse, rc)
        current = rebase(track, scout.line, index=False, ds=ocp_ds)
        warm = _warm(scout, current)
        say(f"  re-based on the scout line ({current.n_knots} knots)")
    for k in range(max_rebase + 1):
        r = solve(current, warm, label="fine" if k == 0 else f"re-based {k}")
        cand = export(current, r)
        if best is None or (not cand.check["problems"] and (best.check["problems"] or
                            cand.profile.lap_time < best.profile.lap_time)):
            best = cand
        clip = _clip_active(current, r, car_width, safety_margin, fold_eps,
                            ocp_kw.get("footprint_c", 0.0))
        if (not clip.any() and not cand.check["problems"]) or k == max_rebase:
            break
        current = rebase(track, cand.line, index=False, ds=ocp_ds)
        warm = _warm(cand, current)
        say(f"  re-based on the solved line ({int(clip.sum())} nodes at a fold clip)")
    best.passes = passes
    best.line = best.line.indexed()          # only the chosen line gets its projection index
    if warn and best.check["problems"]:
        warnings.warn(RacelineWarning(f"{track.name}: exported line disagrees with the OCP: "
                                      + "; ".join(best.check["problems"])), stacklevel=2)
    return best
