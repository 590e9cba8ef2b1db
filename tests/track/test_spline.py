"""The periodic C2 fit against analytic curves: circle length and curvature, and smoothing
measured in metres (RMS deviation), independent of the track's scale."""

import numpy as np
import pytest

from rrjax.track import Track
from rrjax.track.spline import fit_periodic


def test_interpolated_circle_has_length_2_pi_r_and_curvature_1_over_r():
    r = 2.5
    th = np.linspace(0, 2 * np.pi, 180, endpoint=False)
    t = Track.from_points(np.c_[r * np.cos(th), r * np.sin(th)], 0.5, 0.5)
    assert abs(float(t.length) - 2 * np.pi * r) < 1e-6
    np.testing.assert_allclose(np.asarray(t.kappa), 1 / r, rtol=1e-4)


def _noisy_ellipse(scale, rng, sigma):
    th = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    pts = scale * np.c_[3 * np.cos(th), 2 * np.sin(th)]
    return pts + sigma * scale * rng.standard_normal(pts.shape), pts


def _rms_to_points(spline, pts):
    x, y = spline.evaluate(spline.s_input)
    return np.sqrt(np.mean((x - pts[:, 0]) ** 2 + (y - pts[:, 1]) ** 2))


@pytest.mark.parametrize("scale", [1.0, 10.0])
def test_smoothing_is_an_rms_distance_in_metres(scale):
    rng = np.random.default_rng(0)
    noisy, _ = _noisy_ellipse(scale, rng, 0.01)
    target = 0.01 * scale * np.sqrt(2)  # the noise's own RMS distance
    sp = fit_periodic(noisy, smoothing_rms=target, ds=0.05 * scale)
    rms = _rms_to_points(sp, noisy)
    assert 0.8 * target <= rms <= 1.05 * target


def test_smoothing_removes_noise_from_the_curvature():
    rng = np.random.default_rng(1)
    noisy, clean = _noisy_ellipse(1.0, rng, 0.005)
    rough = fit_periodic(noisy, smoothing_rms=0.0)
    smooth = fit_periodic(noisy, smoothing_rms=0.007)
    def kappa_err(sp):
        s = np.linspace(0, sp.length, 2000, endpoint=False)
        dx, dy = sp.evaluate(s, 1)
        ddx, ddy = sp.evaluate(s, 2)
        k = (dx * ddy - dy * ddx) / np.hypot(dx, dy) ** 3
        x, y = sp.evaluate(s)
        # exact curvature of the ellipse at the nearest parameter angle
        th = np.arctan2(y / 2, x / 3)
        k_true = 6 / (9 * np.sin(th) ** 2 + 4 * np.cos(th) ** 2) ** 1.5
        return np.sqrt(np.mean((k - k_true) ** 2))
    assert kappa_err(smooth) < 0.2 * kappa_err(rough)


def test_bad_points_are_rejected():
    with pytest.raises(ValueError, match="shape"):
        fit_periodic(np.zeros((10, 3)))
    with pytest.raises(ValueError, match="NaN"):
        fit_periodic(np.array([[0, 0], [1, 0], [np.nan, 1], [0, 1]]))
    with pytest.raises(ValueError, match="at least 4"):
        fit_periodic(np.array([[0, 0], [1, 0], [1, 1]]))
    with pytest.raises(ValueError, match="w_left"):
        Track.from_points(np.c_[np.cos(np.arange(8)), np.sin(np.arange(8))], -1.0, 1.0)
