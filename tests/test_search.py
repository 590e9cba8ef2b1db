"""The derivative-free baselines of rrjax tune (CMA-ES from evosax, dense random search) on
an analytic problem: they find its minimum, keep to their wall clock and trace their best."""

import time

import numpy as np
import pytest

from rrjax.train import search

OPT = np.array([0.25, -0.15, 0.1, 0.2], np.float32)


def _sphere(U, gen):
    return np.sum((np.asarray(U) - OPT) ** 2, axis=1)


def test_cmaes_converges_on_a_sphere():
    r = search.run("cmaes", _sphere, 4, budget_s=60.0, seed=0, es_std=0.1, radius=0.3,
                   max_gens=60)
    assert r["generations"] == 60 and r["population"] == search.population_size(4) == 8
    assert r["evaluations"] == 60 * 8
    np.testing.assert_allclose(r["u_best"], OPT, atol=2e-2)
    # the trace's best objective never gets worse
    js = [t["objective"] for t in r["trace"]]
    assert all(b <= a for a, b in zip(js, js[1:]))


def test_random_dense_keeps_to_its_budget_and_its_box():
    seen = []

    def f(U, gen):
        seen.append(np.asarray(U))
        time.sleep(0.05)
        return _sphere(U, gen)

    t = time.perf_counter()
    r = search.run("random_dense", f, 4, budget_s=0.3, seed=1, es_std=0.1, radius=0.3)
    wall = time.perf_counter() - t
    assert 0.3 <= wall < 0.3 + 0.2                 # at most one generation past the budget
    U = np.concatenate(seen)
    assert U.shape[1] == 4 and np.all(np.abs(U) <= 0.3)
    assert np.all(seen[0][0] == 0.0)               # the start point is evaluated
    assert r["objective"] == pytest.approx(float(np.min(_sphere(U, 0))))
    # the best point at a wall time is the trace's best so far
    assert search.best_at(r["trace"], -1.0) is None
    assert search.best_at(r["trace"], 1e9) == r["u_best"]


def test_unknown_method_is_refused():
    with pytest.raises(ValueError, match="unknown method"):
        search.run("nelder_mead", _sphere, 2, 1.0, seed=0, es_std=0.1, radius=0.3)
