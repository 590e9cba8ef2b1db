"""Frenet projection against a brute-force nearest-point search (1 mm), its gradients
(finite everywhere, seam included; dn/dp is the unit left normal) and its batching."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rrjax.track import builtin


def _np_position(track, s):
    """The track's spline in plain numpy (an evaluation independent of the JAX code path)."""
    L, n = float(track.length), track.n_knots
    s = np.mod(s, L)
    i = np.minimum((s / (L / n)).astype(int), n - 1)
    u = s - i * (L / n)
    cx, cy = np.asarray(track.coef_x)[i], np.asarray(track.coef_y)[i]
    ev = lambda c: ((c[..., 0] * u + c[..., 1]) * u + c[..., 2]) * u + c[..., 3]
    return ev(cx), ev(cy)


def _brute_force(track, px, py):
    """Nearest point on a 0.5 mm sampling of the same spline, then a golden-section refine."""
    L = float(track.length)
    s_dense = np.arange(0, L, 5e-4)
    xd, yd = _np_position(track, s_dense)
    j = np.array([np.argmin((xd - x) ** 2 + (yd - y) ** 2) for x, y in zip(px, py)])
    lo, hi = s_dense[j] - 5e-4, s_dense[j] + 5e-4
    dist = lambda s: np.hypot(*(c - q for c, q in zip(_np_position(track, s), (px, py))))
    for _ in range(40):
        a, b = hi - 0.618 * (hi - lo), lo + 0.618 * (hi - lo)
        closer = dist(a) < dist(b)
        lo, hi = np.where(closer, lo, a), np.where(closer, b, hi)
    s = np.mod(0.5 * (lo + hi), L)
    xs, ys = _np_position(track, s)
    xe, ye = _np_position(track, s + 1e-6)
    psi = np.arctan2(ye - ys, xe - xs)
    n = -(px - xs) * np.sin(psi) + (py - ys) * np.cos(psi)
    return s, n


def _points_near(track, rng, count, margin=0.0):
    s = rng.uniform(0, float(track.length), count)
    p = track.evaluate(s)
    wl, wr = (np.asarray(w) for w in track.bounds_width(s))
    u = rng.uniform(0, 1, count)
    n = -wr - margin + u * (wl + wr + 2 * margin)
    x = np.asarray(p.x) - n * np.sin(np.asarray(p.psi))
    y = np.asarray(p.y) + n * np.cos(np.asarray(p.psi))
    return x, y


@pytest.mark.parametrize("name", ["A", "B"])
def test_projection_matches_brute_force_nearest_point_to_1_mm(name):
    track = builtin(name)
    x, y = _points_near(track, np.random.default_rng(42), 400, margin=0.1)
    got = jax.jit(lambda t, x, y: t.project(x, y))(track, x, y)
    s_ref, n_ref = _brute_force(track, x, y)
    L = float(track.length)
    ds = np.abs((np.asarray(got.s) - s_ref + L / 2) % L - L / 2)
    assert ds.max() < 1e-3
    assert np.abs(np.asarray(got.n) - n_ref).max() < 1e-3


def test_projection_of_points_on_the_seam_wraps_arc_length():
    track = builtin("A")
    L = float(track.length)
    s = np.array([L - 1e-4, 0.0, 1e-4, L - 0.03, 0.03])
    p = track.evaluate(s)
    got = track.project(p.x, p.y)
    err = np.abs((np.asarray(got.s) - s + L / 2) % L - L / 2)
    assert err.max() < 1e-7
    assert np.all((np.asarray(got.s) >= 0) & (np.asarray(got.s) < L))


@pytest.mark.parametrize("name", ["A", "B"])
def test_grad_of_n_is_the_unit_left_normal_and_finite_on_the_seam(name):
    track = builtin(name)
    L = float(track.length)
    rng = np.random.default_rng(3)
    s = np.concatenate([[0.0, L - 1e-9, 1e-9, L - 0.01, 0.01], rng.uniform(0, L, 40)])
    x, y = _points_near(track, rng, len(s))
    p = track.evaluate(s)
    # Points at offsets within the bounds around those arc lengths (seam included).
    off = rng.uniform(-0.7, 0.7, len(s))
    x = np.asarray(p.x) - off * np.sin(np.asarray(p.psi))
    y = np.asarray(p.y) + off * np.cos(np.asarray(p.psi))
    n_of = lambda x, y: track.project(x, y).n
    gx, gy = jax.vmap(jax.grad(n_of, argnums=(0, 1)))(jnp.asarray(x), jnp.asarray(y))
    assert np.all(np.isfinite(gx)) and np.all(np.isfinite(gy))
    psi = np.asarray(track.evaluate(track.project(x, y).s).psi)
    np.testing.assert_allclose(gx, -np.sin(psi), atol=1e-9)
    np.testing.assert_allclose(gy, np.cos(psi), atol=1e-9)


def test_grad_of_s_is_tangent_over_one_minus_kappa_n():
    track = builtin("B")
    f = track.project(3.0, 0.2)
    p = track.evaluate(f.s)
    gx, gy = jax.grad(lambda x, y: track.project(x, y).s, argnums=(0, 1))(3.0, 0.2)
    scale = 1.0 / (1.0 - float(p.kappa) * float(f.n))
    np.testing.assert_allclose([gx, gy], [np.cos(p.psi) * scale, np.sin(p.psi) * scale],
                               rtol=1e-6)


def test_project_accepts_any_matching_shape_and_vmaps():
    track = builtin("A")
    x = jnp.full((3, 4, 5), 1.0)
    y = jnp.linspace(-0.3, 0.3, 60).reshape(3, 4, 5)
    out = track.project(x, y)
    assert out.s.shape == out.n.shape == out.heading_error.shape == (3, 4, 5)
    v = jax.vmap(lambda a, b: track.project(a, b))(x.reshape(-1), y.reshape(-1))
    np.testing.assert_allclose(np.asarray(v.n).reshape(3, 4, 5), np.asarray(out.n), atol=1e-12)


def test_heading_error_is_relative_to_the_reference_heading_and_wrapped():
    track = builtin("A")
    L = float(track.length)
    s = L * 0.5
    p = track.evaluate(s)
    f = track.project(p.x, p.y, p.psi + 0.3)
    assert abs(float(f.heading_error) - 0.3) < 1e-9
    f = track.project(p.x, p.y, p.psi + 2 * np.pi - 0.2)
    assert abs(float(f.heading_error) + 0.2) < 1e-9


def test_projection_in_float32():
    track = builtin("B").astype(jnp.float32)
    x, y = _points_near(builtin("B"), np.random.default_rng(5), 50)
    got = track.project(x.astype(np.float32), y.astype(np.float32))
    assert got.n.dtype == jnp.float32
    ref = builtin("B").project(x, y)
    assert np.abs(np.asarray(got.n) - np.asarray(ref.n)).max() < 1e-4
