"""Built-in Tracks A and B against the paper's description (Sec. IV): A ~18 m, 1.6-2.1 m wide;
B extends A with a turn (longer, more curvature sign changes)."""

import numpy as np
import pytest

from rrjax.track import builtin


def _sign_changes(k):
    k = np.asarray(k)
    return int(np.sum(np.sign(k) != np.sign(np.roll(k, 1))))


def test_track_a_is_about_18_m_long_and_1_6_to_2_1_m_wide():
    a = builtin("A")
    assert 17.0 <= float(a.length) <= 19.0
    w = np.asarray(a.width)
    assert w.min() >= 1.6 - 1e-9 and w.max() <= 2.1 + 1e-9
    assert w.max() - w.min() > 0.4  # the width really varies (widened corners)


def test_track_a_is_a_near_oval_with_one_sign_of_curvature():
    k = np.asarray(builtin("A").kappa)
    assert k.min() > 0 and _sign_changes(k) == 0


def test_track_b_is_longer_and_has_more_curvature_sign_changes_than_a():
    a, b = builtin("A"), builtin("B")
    assert float(b.length) > float(a.length)
    assert _sign_changes(b.kappa) > _sign_changes(a.kappa)
    assert np.asarray(b.kappa).min() < -0.5  # the additional (right-hand) turn


@pytest.mark.parametrize("name", ["A", "B"])
def test_reference_line_is_c2_across_the_seam(name):
    t = builtin(name)
    L = float(t.length)
    eps = 1e-7
    before, after = t.evaluate(L - eps), t.evaluate(eps)
    assert abs(float(before.x - after.x)) < 1e-6 and abs(float(before.y - after.y)) < 1e-6
    assert abs(float(before.psi - after.psi)) < 1e-6
    assert abs(float(before.kappa - after.kappa)) < 1e-4


@pytest.mark.parametrize("name", ["A", "B"])
def test_curvature_is_continuous_everywhere(name):
    t = builtin(name)
    s = np.linspace(0, float(t.length), 20001)
    k = np.asarray(t.evaluate(s).kappa)
    # Largest jump between samples 1 mm apart: a C2 spline has none beyond its slope.
    assert np.abs(np.diff(k)).max() < 5e-3


@pytest.mark.parametrize("name", ["A", "B"])
def test_knots_are_arc_length_parametrised(name):
    t = builtin(name)
    seg = np.hypot(np.diff(np.append(t.x, t.x[0])), np.diff(np.append(t.y, t.y[0])))
    np.testing.assert_allclose(seg, float(t.ds), rtol=1e-4)


def test_unknown_track_name_is_rejected_with_the_valid_names():
    with pytest.raises(ValueError, match="expected one of"):
        builtin("C")
