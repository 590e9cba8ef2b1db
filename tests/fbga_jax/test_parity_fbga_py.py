"""Parity with the authors' C++ FBGA (PyPI ``fbga-py``, ``fbga_py.Fb2d``) in float64: seeded
random curvature profiles on non-uniform grids, envelopes of every kind, open and cyclic
(the binding has no ``compute_cyclic``: its two passes are run through ``compute``); node
speeds read with ``evalV``."""

import zlib

import numpy as np
import pytest

fbga_py = pytest.importorskip("fbga_py")

from rrjax.fbga_jax import GGV, fbga, fbga_cyclic  # noqa: E402


def _peer(ggv, s, k, v0, v_end=130.0):
    upper, lower, ay_min, ay_max = ggv.numpy_functions()
    rng = fbga_py.GgRangeMaxMin()
    rng.min, rng.max = ay_min, ay_max
    fb = fbga_py.Fb2d(upper, lower, rng)
    lap_time = fb.compute(list(s), list(k), float(v0), float(v_end))
    return np.array([fb.evalV(x) for x in s]), lap_time


def _peer_cyclic(ggv, s, k):
    first, _ = _peer(ggv, s, k, 130.0, 130.0)
    v_c = min(first[0], first[-1])
    return _peer(ggv, s, k, v_c, v_c)


def _envelope(kind, rng):
    ax, axm, ay = rng.uniform(1, 5), -rng.uniform(1, 8), rng.uniform(2, 10)
    if kind == "ellipse":
        return GGV.ellipse(ax, axm, ay)
    if kind == "box":
        return GGV.box(ax, axm, ay)
    if kind == "diamond":
        return GGV.diamond(ax, axm, ay)
    if kind == "superellipse":
        return GGV.superellipse(ax, axm, ay, rng.uniform(1.3, 3.5), rng.uniform(1.3, 3.5))
    v = np.array([0.0, 2.0, 4.0, 6.0, 10.0])
    return GGV.table(v, 3 - 0.1 * v, 8 - 0.3 * v, ax_min=-(5 - 0.1 * v),
                     ax_max_machines=(np.array([0.0, 3.0, 10.0]), np.array([4.0, 3.0, 1.5])))


def _profile(rng, n=None):
    # Two grid sizes only, so the jitted planner is compiled twice, not once per case.
    n = int(rng.choice([40, 160])) if n is None else n
    s = np.cumsum(np.r_[0.0, rng.uniform(0.02, 0.4, n - 1)])  # non-uniform grid
    k = 0.6 * np.sin(s * rng.uniform(0.2, 1.5)) + 0.3 * rng.standard_normal() * np.cos(2 * s)
    k[rng.uniform(size=n) < 0.1] = 0.0  # straight pieces (|k| < 1e-4: top-speed cap)
    return s, k


# Shapes whose boundary needs pow() agree to ~1e-9 (ulp differences between numpy's and
# XLA's pow move the C++ root finder's iterates); the others to 1e-9 or better.
_TOL = {"ellipse": 1e-9, "box": 1e-9, "diamond": 1e-9, "table": 1e-9, "superellipse": 1e-8}


@pytest.mark.parametrize("kind", list(_TOL))
def test_open_horizon_node_speeds_match_fbga_py(kind):
    rng = np.random.default_rng(zlib.crc32(kind.encode()))  # str hash() is salted per run
    for _ in range(6):
        s, k = _profile(rng)
        ggv = _envelope(kind, rng)
        v0 = rng.uniform(0, 6)
        v_end = 130.0 if rng.uniform() < 0.5 else rng.uniform(0.5, 5)
        v_ref, t_ref = _peer(ggv, s, k, v0, v_end)
        got = fbga(s, k, v0, ggv, v_end=v_end)
        np.testing.assert_allclose(np.asarray(got.v), v_ref, rtol=0, atol=_TOL[kind])
        assert abs(float(got.lap_time) - t_ref) <= 1e-8 * max(1.0, t_ref)


@pytest.mark.parametrize("kind", list(_TOL))
def test_cyclic_node_speeds_match_fbga_py_two_passes(kind):
    rng = np.random.default_rng(7 + zlib.crc32(kind.encode()))
    for _ in range(4):
        s, k = _profile(rng)
        k[-1] = k[0]
        ggv = _envelope(kind, rng)
        v_ref, t_ref = _peer_cyclic(ggv, s, k)
        got = fbga_cyclic(s, k, ggv)
        np.testing.assert_allclose(np.asarray(got.v), v_ref, rtol=0, atol=_TOL[kind])
        assert abs(float(got.lap_time) - t_ref) <= 1e-8 * max(1.0, t_ref)


def test_exact_solver_agrees_with_fbga_py_where_its_root_finder_converges():
    """``solver='exact'`` solves the same boundary equations in closed form; it differs from
    the C++ only where the C++ root finder stops early on a flat stretch, so the bulk of the
    nodes agree to 1e-6 (the C++ stops at |f| < 1e-10) and the lap time to 0.1 %."""
    rng = np.random.default_rng(11)
    for _ in range(8):
        s, k = _profile(rng)
        ggv = _envelope("ellipse", rng)
        v_ref, t_ref = _peer(ggv, s, k, 1.0)
        got = np.asarray(fbga(s, k, 1.0, ggv, solver="exact").v)
        assert np.mean(np.abs(got - v_ref) <= 1e-6) > 0.9
        assert abs(float(fbga(s, k, 1.0, ggv, solver="exact").lap_time) - t_ref) < 1e-3 * t_ref


@pytest.mark.parametrize("solver", ["cpp", "exact"])
def test_box_segments_reaching_the_cap_exactly_stay_forward(solver):
    """Under the box the forward pass often reaches the next node's lateral cap exactly;
    compiled arithmetic can round that end speed one ulp above the cap, which once turned
    the segment into FORWARD_NAN (a held speed, up to 0.3 m/s off on 14 of 300 horizons).
    The stack's 41-node horizons, compared with the C++ on every node."""
    rng = np.random.default_rng(3)
    for case in range(60):
        ggv = GGV.box(rng.uniform(1, 5), -rng.uniform(1, 8), rng.uniform(2, 10))
        s = np.linspace(0.0, rng.uniform(3.0, 12.0), 41)
        k = 0.8 * np.sin(s * rng.uniform(0.2, 1.5) + rng.uniform(0, 6)) * rng.uniform(0, 1.5)
        k[rng.uniform(size=41) < 0.1] = 0.0
        v0, v_end = rng.uniform(0.0, 9.0), (130.0 if case % 2 else rng.uniform(0.5, 6.0))
        v_ref, _ = _peer(ggv, s, k, v0, v_end)
        got = fbga(s, k, v0, ggv, v_end=v_end, solver=solver)
        np.testing.assert_allclose(np.asarray(got.v), v_ref, rtol=0, atol=1e-9)
