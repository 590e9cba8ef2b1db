"""G2 (and G1) clothoids against Bertolazzi's C++ library: PyPI ``clothoids==2.0.33``
(``Clothoids.G2solve3arc``) and ``pyclothoids==0.2.0`` (``SolveG2``, ``Clothoid.G1Hermite``),
float64, seeded random cases from a controller-like domain and the library's hypercube."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

Clothoids = pytest.importorskip("Clothoids")
pyclothoids = pytest.importorskip("pyclothoids")

from rrjax.control.clothoid import g1, g2  # noqa: E402

N_CASES = 150


def _cases(domain, n=N_CASES, seed=0):
    rng = np.random.default_rng(seed)
    if domain == "controller":  # l_d 0.5-3 m, bearing +-0.8 rad, |kappa| <= 2
        ld, bearing = rng.uniform(0.5, 3.0, n), rng.uniform(-0.8, 0.8, n)
        return np.stack([np.zeros(n), np.zeros(n), rng.uniform(-0.3, 0.3, n), rng.uniform(-2, 2, n),
                         ld * np.cos(bearing), ld * np.sin(bearing), rng.uniform(-1.2, 1.2, n),
                         rng.uniform(-2, 2, n)], axis=1)
    # The library's test hypercube: chord (-1, 0) -> (1, 0), angles up to +-0.999 pi.
    return np.stack([-np.ones(n), np.zeros(n), rng.uniform(-0.999, 0.999, n) * np.pi,
                     rng.uniform(-2, 2, n), np.ones(n), np.zeros(n),
                     rng.uniform(-0.999, 0.999, n) * np.pi, rng.uniform(-2, 2, n)], axis=1)


_batched = jax.jit(jax.vmap(lambda a: g2(*a)))


def _peer(a):
    g = Clothoids.G2solve3arc()
    it = g.build(*map(float, a), 0.0, 0.0)
    return it, g


@pytest.mark.parametrize("domain", ["controller", "hypercube"])
def test_g2_matches_clothoids_g2solve3arc(domain):
    cases = _cases(domain)
    curves = _batched(jnp.asarray(cases))
    assert bool(jnp.all(curves.ok)), "100 % convergence"
    for i, a in enumerate(cases):
        it, g = _peer(a)
        assert it >= 0
        one = jax.tree_util.tree_map(lambda x: x[i], curves)
        L = g.total_length()
        np.testing.assert_allclose(float(one.total_length), L, rtol=1e-8)
        s = np.linspace(0, L, 9)[1:-1]
        np.testing.assert_allclose(np.asarray(one.kappa(s)), [g.theta_D(x) for x in s],
                                   rtol=1e-8, atol=1e-8)


def test_g2_arcs_match_pyclothoids_solveg2():
    cases = _cases("controller", 40, seed=3)
    curves = _batched(jnp.asarray(cases))
    for i, a in enumerate(cases):
        arcs = pyclothoids.SolveG2(*map(float, a))
        np.testing.assert_allclose(np.asarray(curves.lengths[i]), [c.length for c in arcs], rtol=1e-8)
        np.testing.assert_allclose(np.asarray(curves.kappa0[i]), [c.KappaStart for c in arcs],
                                   rtol=1e-8, atol=1e-8)
        np.testing.assert_allclose(np.asarray(curves.dkappa[i]), [c.dk for c in arcs],
                                   rtol=1e-7, atol=1e-7)


@pytest.mark.parametrize("domain", ["controller", "hypercube"])
def test_reintegrating_the_three_arcs_lands_on_the_end_pose(domain):
    cases = _cases(domain, 60, seed=5)
    curves = _batched(jnp.asarray(cases))
    end = jax.vmap(lambda c: c.xy(c.total_length))(curves)
    th_end = jax.vmap(lambda c: c.theta(c.total_length))(curves)
    k_end = jax.vmap(lambda c: c.kappa(c.total_length))(curves)
    np.testing.assert_allclose(np.asarray(end[0]), cases[:, 4], atol=1e-12)
    np.testing.assert_allclose(np.asarray(end[1]), cases[:, 5], atol=1e-12)
    dth = np.angle(np.exp(1j * (np.asarray(th_end) - cases[:, 6])))
    assert np.abs(dth).max() < 1e-11
    np.testing.assert_allclose(np.asarray(k_end), cases[:, 7], atol=1e-10)


def test_g2_gradients_match_central_differences_of_the_peer():
    cases = _cases("controller", 6, seed=9)
    grad_len = jax.jit(jax.grad(lambda a: g2(*a).total_length))
    h = 1e-6
    for a in cases:
        g = np.asarray(grad_len(jnp.asarray(a)))
        for j in range(8):
            e = np.zeros(8)
            e[j] = h
            fd = (_peer(a + e)[1].total_length() - _peer(a - e)[1].total_length()) / (2 * h)
            assert abs(g[j] - fd) <= 1e-5 * max(1.0, abs(fd)), (j, g[j], fd)


def test_g1_matches_pyclothoids_g1hermite():
    rng = np.random.default_rng(2)
    for _ in range(30):
        x1, y1 = rng.uniform(0.5, 3), rng.uniform(-1, 1)
        t0, t1 = rng.uniform(-2, 2), rng.uniform(-2, 2)
        ref = pyclothoids.Clothoid.G1Hermite(0.0, 0.0, t0, x1, y1, t1)
        got = g1(0.0, 0.0, t0, x1, y1, t1)
        assert bool(got.ok)
        np.testing.assert_allclose(float(got.length), ref.length, rtol=1e-9)
        np.testing.assert_allclose(float(got.kappa0), ref.KappaStart, rtol=1e-8, atol=1e-9)
        np.testing.assert_allclose(float(got.dkappa), ref.dk, rtol=1e-8, atol=1e-9)
