"""Real tracks (ForzaETH's MIT-licensed lab tracks in tests/data/forzaeth): hairpins tighter than
the track is wide, the raceline pipeline end to end, and a closed lap on the result."""

from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).resolve().parents[1] / "data" / "forzaeth"
JFR = DATA / "JFR_racingv6" / "global_waypoints.json"
HANGAR = DATA / "hangar" / "global_waypoints.json"


def _retime(points, ggv):
    """FBGA's cyclic lap on a closed line through ``points``: how any line is timed here."""
    from rrjax.fbga_jax import fbga_cyclic
    from rrjax.track import Track

    line = Track.from_points(points, 1.0, 1.0)
    s = np.append(np.asarray(line.s), float(line.length))
    k = np.append(np.asarray(line.kappa), float(line.kappa[0]))
    return float(fbga_cyclic(s, k, ggv, solver="exact").lap_time)


@pytest.fixture(scope="module")
def jfr():
    """JFR: the track, the paper car's envelope and steering limit, the checked raceline."""
    from rrjax.dynamics import preset
    from rrjax.raceline.pipeline import solve_raceline, steering_curvature_limit
    from rrjax.scenario import resolve_envelope, resolve_track

    track = resolve_track(str(JFR))
    ggv = resolve_envelope("cautious")
    kmax = steering_curvature_limit(preset("paper")[0])
    return track, ggv, kmax, solve_raceline(track, ggv, kappa_max=kmax)


def test_the_hairpins_fold_the_centre_lines_coordinates():
    # the data really has the problem: the inner width exceeds the centre line's radius
    from rrjax.raceline.ocp import lateral_bounds
    from rrjax.track.io import track_from_forzaeth

    for path in (JFR, HANGAR):
        t = track_from_forzaeth(path)
        k, wl, wr = (np.asarray(a) for a in (t.kappa, t.w_left, t.w_right))
        inner = np.where(k > 0, wl, wr)
        assert np.any(inner * np.abs(k) > 1.0), path
        lo, hi = lateral_bounds(t)
        # the clipped bounds keep the car's inner side off the fold
        for n, side in ((hi, 0.155), (lo, -0.155)):
            assert np.all(1.0 - (n + side) * k >= 0.05 - 1e-9)


def test_jfr_raceline_is_consistent_unfolded_and_beats_forzaeth_own(jfr):
    from rrjax.track.io import read_forzaeth_json

    track, ggv, kmax, rl = jfr
    assert rl.check["problems"] == [] and rl.feasible
    assert rl.track is not track                       # re-based past the folds
    one = 1.0 - rl.result.n * np.asarray(rl.track.kappa)
    assert one.min() > 0.05
    # the exported line, re-timed by FBGA on its own curvature, is the OCP's lap
    assert abs(rl.profile.lap_time - rl.result.lap_time) / rl.result.lap_time < 0.005
    # the line's curvature stays within the car's steering (OCP limit kmax, spline at 10 %)
    assert np.max(np.abs(np.asarray(rl.line.kappa))) <= 1.1 * kmax
    # the line is inside the real track (the tube of the centre line): the car's side keeps
    # at least 3 of its 5 cm margin (the spline between the OCP's nodes cuts a few mm)
    from rrjax.track.rebase import tube_widths

    wl, wr = tube_widths(track, rl.line.x, rl.line.y, rl.line.psi)
    assert np.all(wl >= 0.155 + 0.03) and np.all(wr >= 0.155 + 0.03)
    # faster than ForzaETH's own (IQP) raceline timed the same way under the same envelope
    w = read_forzaeth_json(JFR, "global_traj_wpnts_iqp")
    theirs = _retime(np.c_[w["x_m"], w["y_m"]], ggv)
    assert rl.profile.lap_time < theirs


def test_without_the_fold_clip_the_ocp_crosses_the_fold():
    # the failure the clip prevents: bounds from the widths alone let the line pass the centre
    # of curvature, where dt/ds < 0 (a "faster" lap that is no lap)
    from rrjax.raceline import solve_min_time
    from rrjax.scenario import resolve_envelope
    from rrjax.track.io import track_from_forzaeth

    t = track_from_forzaeth(HANGAR)
    g = resolve_envelope("cautious")
    bad = solve_min_time(t, g, fold_eps=-1e9, max_iter=300)     # no clip
    good = solve_min_time(t, g)
    assert np.min(1 - bad.n * np.asarray(t.kappa)) < 0.05
    assert np.min(1 - good.n * np.asarray(t.kappa)) >= 0.05 - 1e-6


def test_pp_laps_the_jfr_raceline(jfr):
    import jax.numpy as jnp

    from rrjax.experiments.simulate import run
    from rrjax.scenario import build
    from rrjax.stack.reference import Reference

    track, ggv, kmax, rl = jfr
    sc = build(track, "pp-kinematic-raceline", "cautious", laps=2, log_every=1)
    ref, p, cfg = sc.ref, sc.params, sc.config
    # the closed loop's reference is this pipeline's line with the wider closed-loop margin
    # (10 cm instead of 5): a little slower, never faster
    assert rl.profile.lap_time <= float(ref.lap_time) <= 1.1 * rl.profile.lap_time
    assert isinstance(ref, Reference) and ref.line.s.dtype == jnp.float32
    res = run(ref, p, cfg)
    assert not res.crashed
    assert all(lap["lap_time_s"] is not None for lap in res.laps)
    assert max(lap["mean_dev_cm"] for lap in res.laps) < 10.0


def test_a_long_track_is_solved_on_a_capped_grid_and_exported_as_before(jfr):
    """``max_nodes`` (default :data:`MAX_OCP_NODES`, which a lab track never reaches): a
    track with more knots is solved on an evenly coarser grid (scout, fine and re-based
    passes alike), exported at the usual 5 cm, and laps within a fraction of a percent of
    the full grid's line. JFR's own 1700 knots, capped at 900, stand in for a 450-m circuit's
    9000 capped at 4000."""
    from rrjax.raceline.pipeline import MAX_OCP_NODES, solve_raceline

    track, ggv, kmax, full = jfr
    assert track.n_knots < MAX_OCP_NODES             # the default leaves a lab track alone
    cap = track.n_knots // 2
    rl = solve_raceline(track, ggv, kappa_max=kmax, max_nodes=cap)
    assert all(n <= cap + 16 for _, n, *_ in rl.passes), rl.passes
    assert max(n for _, n, *_ in full.passes) > cap + 16
    assert abs(float(rl.line.ds) - float(full.line.ds)) < 1e-3          # exported at 5 cm
    assert rl.feasible and not rl.check["problems"]
    rel = float(rl.profile.lap_time) / float(full.profile.lap_time) - 1.0
    assert abs(rel) < 0.01, rel
