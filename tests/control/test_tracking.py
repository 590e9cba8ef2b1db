"""Pure Pursuit against the closed form on a circle, CL reproducing a circle, degenerate G2
inputs (coincident points, straight line, circle), float32, look-ahead schedule and steering."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rrjax.control import (
    LookaheadSchedule, cl_horizon, g2, kinematic_steering, lookahead_point, measured_curvature,
    pp_horizon, pure_pursuit,
)
from rrjax.track import Track


def _circle(r=2.0):
    th = np.linspace(0, 2 * np.pi, 240, endpoint=False)
    return Track.from_points(np.c_[r * np.cos(th), r * np.sin(th)], 0.5, 0.5)


def test_pure_pursuit_on_a_circle_returns_the_circles_curvature():
    r = 2.0
    line = _circle(r)
    for l_d in (0.5, 1.0, 2.0):
        f = line.project(r, 0.0)
        target = lookahead_point(line, f.s, l_d)
        rho, arc = pure_pursuit(r, 0.0, np.pi / 2, target)
        np.testing.assert_allclose(float(rho), 1 / r, rtol=1e-6)
        np.testing.assert_allclose(float(arc), l_d, rtol=1e-5)  # the PP arc is the circle's


def test_pure_pursuit_closed_form_off_the_path():
    # Car at the origin heading +x, point at (3, 4): lambda = atan2(4, 3), d = 5.
    from rrjax.control.tracking import TrackingTarget
    t = TrackingTarget(0.0, 3.0, 4.0, 0.0, 0.0)
    rho, _ = pure_pursuit(0.0, 0.0, 0.0, t)
    np.testing.assert_allclose(float(rho), 2 * 0.8 / 5.0, rtol=1e-12)


def test_clothoid_horizon_on_a_circle_is_the_circle_then_the_raceline():
    r = 2.0
    line = _circle(r)
    target = lookahead_point(line, line.project(r, 0.0).s, 1.2)
    h = cl_horizon(line, r, 0.0, np.pi / 2, 1 / r, target, jnp.linspace(0, 4, 21))
    np.testing.assert_allclose(np.asarray(h.kappa), 1 / r, rtol=1e-4)
    hp = pp_horizon(line, r, 0.0, np.pi / 2, target, jnp.linspace(0, 4, 21))
    np.testing.assert_allclose(np.asarray(hp.kappa), 1 / r, rtol=1e-4)


def test_degenerate_g2_inputs_are_finite_with_a_flag():
    straight = g2(0.0, 0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0)
    assert bool(straight.ok)
    np.testing.assert_allclose(float(straight.total_length), 2.0, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(straight.kappa(jnp.linspace(0, 2, 5))), 0.0, atol=1e-12)
    r = 1.5  # a quarter circle
    circ = g2(r, 0.0, np.pi / 2, 1 / r, 0.0, r, np.pi, 1 / r)
    assert bool(circ.ok)
    np.testing.assert_allclose(float(circ.total_length), np.pi / 2 * r, rtol=1e-10)
    same = g2(1.0, 1.0, 0.3, 0.2, 1.0, 1.0, 0.3, 0.2)  # coincident points
    assert not bool(same.ok)
    grads = jax.grad(lambda a: g2(*a).total_length)(jnp.array([1.0, 1.0, 0.3, 0.2, 1.0, 1.0, 0.3, 0.2]))
    assert np.all(np.isfinite(np.asarray(grads)))
    for c in (straight, circ, same):
        for leaf in jax.tree_util.tree_leaves(c):
            assert np.all(np.isfinite(np.asarray(leaf)))


def test_g2_in_float32_matches_float64():
    a = np.array([0.0, 0.0, 0.1, 0.2, 1.5, 0.3, 0.4, -0.5])
    c64 = g2(*a)
    c32 = g2(*a.astype(np.float32))
    assert c32.lengths.dtype == jnp.float32 and bool(c32.ok)
    np.testing.assert_allclose(np.asarray(c32.lengths), np.asarray(c64.lengths), rtol=1e-5)


def test_lookahead_schedule_is_linear_then_constant_time_and_differentiable():
    # 0.8 m up to 1 m/s, linear to 1.4 m at 4 m/s, then 1.4 / 4 = 0.35 s of look-ahead time
    ld = LookaheadSchedule.pp_paper()
    np.testing.assert_allclose([float(ld(v)) for v in (0.0, 1.0, 2.5, 4.0, 4.8, 9.0)],
                               [0.8, 0.8, 1.1, 1.4, 1.68, 3.15], rtol=1e-6)
    assert float(jax.grad(lambda s: s(4.8))(ld).l_max) == pytest.approx(4.8 / 4.0)
    g = jax.grad(lambda sch: sch(2.5))(ld)
    np.testing.assert_allclose([float(g.l_min), float(g.l_max)], [0.5, 0.5])


def test_kinematic_steering_and_guarded_measured_curvature():
    np.testing.assert_allclose(float(kinematic_steering(0.5, 0.33)), np.arctan(0.165))
    assert np.isfinite(float(measured_curvature(1.0, 0.0)))
    g = jax.grad(lambda v: measured_curvature(1.0, v))(0.0)
    assert np.isfinite(float(g))
