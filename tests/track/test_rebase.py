"""Track index on real data and the tube bounds of a new reference line."""

from pathlib import Path

import numpy as np
import pytest

from rrjax.track import Track

HANGAR = Path(__file__).resolve().parents[1] / "data" / "forzaeth" / "hangar" / \
    "global_waypoints.json"


def _circle(radius, w_left, w_right, ds=0.05):
    th = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    return Track.from_points(np.c_[radius * np.cos(th), radius * np.sin(th)], w_left, w_right,
                             ds=ds)


def test_tube_widths_of_a_concentric_line_are_the_annulus_gaps():
    # annulus between radii 2.5 and 4 (centre line r = 3, counter-clockwise: left = inside);
    # from the circle r = 3.4 the walls are 0.9 m inside (left) and 0.6 m outside (right)
    from rrjax.track.rebase import rebase, tube_widths

    track = _circle(3.0, 0.5, 1.0)
    th = np.linspace(0, 2 * np.pi, 50, endpoint=False)
    wl, wr = tube_widths(track, 3.4 * np.cos(th), 3.4 * np.sin(th), th + np.pi / 2)
    np.testing.assert_allclose(wl, 0.9, atol=2e-3)
    np.testing.assert_allclose(wr, 0.6, atol=2e-3)
    line = _circle(3.4, 0.1, 0.1)
    new = rebase(track, line, smoothing_rms=0.0)
    np.testing.assert_allclose(np.asarray(new.w_left), 0.9, atol=2e-3)
    np.testing.assert_allclose(np.asarray(new.w_right), 0.6, atol=2e-3)
    with pytest.raises(ValueError, match="outside the track"):
        tube_widths(track, np.array([5.0]), np.array([0.0]), np.array([0.0]))


def test_tube_of_a_hairpin_has_no_fold():
    # a turn of centre-line radius 0.4 m whose inner width (1.0 m) exceeds its radius: the
    # inner offset curve folds through the centre of curvature, the tube does not. From the
    # circle r = 0.6 the inward ray crosses the centre and leaves the tube at the far side's
    # outer wall (radius 0.4 + 0.3): 0.6 + 0.7 = 1.3 m; outward the wall is 0.1 m away.
    from rrjax.track.rebase import tube_widths

    track = _circle(0.4, 1.0, 0.3, ds=0.02)
    th = np.linspace(0, 2 * np.pi, 20, endpoint=False)
    r = 0.6
    wl, wr = tube_widths(track, r * np.cos(th), r * np.sin(th), th + np.pi / 2)
    np.testing.assert_allclose(wl, 1.3, atol=2e-3)
    np.testing.assert_allclose(wr, 0.1, atol=2e-3)


def test_fast_index_projects_like_brute_force_on_a_real_track():
    import jax

    jax.config.update("jax_enable_x64", True)
    from rrjax.track.io import track_from_forzaeth

    tr = track_from_forzaeth(HANGAR)
    rng = np.random.default_rng(0)
    s = rng.uniform(0, float(tr.length), 3000)
    wl, wr = (np.asarray(a) for a in tr.bounds_width(s))
    k = np.asarray(tr.curvature(s))
    n = rng.uniform(-0.9, 0.9, len(s)) * np.where(rng.uniform(size=len(s)) > 0.5, wl, wr)
    p = tr.evaluate(s)
    x = np.asarray(p.x) - n * np.sin(np.asarray(p.psi))
    y = np.asarray(p.y) + n * np.cos(np.asarray(p.psi))
    # brute force: the nearest of 20 samples per knot
    sd = np.arange(tr.n_knots * 20) * float(tr.ds) / 20
    pd = tr.evaluate(sd)
    d2 = (x[:, None] - np.asarray(pd.x)[None]) ** 2 + (y[:, None] - np.asarray(pd.y)[None]) ** 2
    s_bf = sd[np.argmin(d2, axis=1)]
    f = tr.project(x, y)
    L = float(tr.length)
    gap = np.abs((np.asarray(f.s) - s_bf + L / 2) % L - L / 2)
    ok = (1 - n * k) > 0.3              # the foot point is unique away from the folds
    assert ok.mean() > 0.8
    assert np.max(gap[ok]) < 0.01
