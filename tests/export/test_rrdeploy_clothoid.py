"""rrdeploy's numpy G2 clothoid (the CL controller's curve) against Bertolazzi's Clothoids
library (``G2solve3arc``) and rrjax's ``g2``, float64, on the controller domain and the
library's test hypercube."""

import sys
from pathlib import Path

import numpy as np
import pytest

Clothoids = pytest.importorskip("Clothoids")
sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "export"))

from rrdeploy.clothoid import g2  # noqa: E402

from tests.control.test_clothoid_parity import _cases  # noqa: E402


@pytest.mark.parametrize("domain", ["controller", "hypercube"])
def test_g2_matches_clothoids_and_rrjax(domain):
    from rrjax.control.clothoid import g2 as g2_jax

    for a in _cases(domain, 60, seed=11):
        c = g2(*map(float, a))
        assert c.ok
        peer = Clothoids.G2solve3arc()
        assert peer.build(*map(float, a), 0.0, 0.0) >= 0
        L = peer.total_length()
        np.testing.assert_allclose(c.total_length, L, rtol=1e-8)
        s = np.linspace(0, L, 9)[1:-1]
        np.testing.assert_allclose(c.kappa(s), [peer.theta_D(x) for x in s], rtol=1e-8,
                                   atol=1e-8)
        j = g2_jax(*a)
        np.testing.assert_allclose(c.kappa(s), np.asarray(j.kappa(s)), rtol=0, atol=1e-12)


def test_degenerate_input_is_flagged_not_nan():
    for a in [(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0),          # coincident end points
              (0.0, 0.0, 0.0, 0.0, 1e-13, 0.0, 0.0, 0.0),
              (0.0, 0.0, 0.0, 50.0, 1.0, 0.0, 3.1, -50.0)]:       # no valid 3-arc solution
        c = g2(*a)
        assert all(np.isfinite(c.lengths)) and all(np.isfinite(c.kappa0))
        assert all(np.isfinite(c.kappa(np.linspace(0, 2, 5))))
    assert not g2(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0).ok
