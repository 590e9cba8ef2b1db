"""rrdeploy's numpy FBGA against the authors' C++ FBGA (``fbga_py``) and rrjax's exact solver
on open horizons, for the envelopes it supports (ellipse and box halves, speed-independent or
tabulated at speed knots), and its refusals of the others."""

import sys
import zlib
from pathlib import Path

import numpy as np
import pytest

fbga_py = pytest.importorskip("fbga_py")
sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "export"))

from rrdeploy.fbga import Envelope, plan  # noqa: E402

import jax  # noqa: E402

from rrjax.fbga_jax import GGV, fbga  # noqa: E402

jax.config.update("jax_enable_x64", True)


def _numpy_envelope(g):
    f = lambda a: np.asarray(a, dtype=float)
    return Envelope(f(g.v_grid), f(g.ax_max), f(g.ax_min), f(g.ay_max),
                    f([g.p_acc, g.p_brk, g.grip, g.ax_scale, g.ay_scale, g.v_max]))


def _peer(g, s, k, v0, v_end):
    upper, lower, ay_min, ay_max = g.numpy_functions()
    rng = fbga_py.GgRangeMaxMin()
    rng.min, rng.max = ay_min, ay_max
    fb = fbga_py.Fb2d(upper, lower, rng)
    fb.compute(list(s), list(k), float(v0), float(v_end))
    return np.array([fb.evalV(x) for x in s])


def _horizon(rng, n=41):
    s = np.linspace(0.0, rng.uniform(3.0, 12.0), n)
    k = 0.8 * np.sin(s * rng.uniform(0.2, 1.5) + rng.uniform(0, 6)) * rng.uniform(0, 1.5)
    k[rng.uniform(size=n) < 0.1] = 0.0
    return s, k


@pytest.mark.parametrize("kind", ["ellipse", "box"])
def test_horizon_speeds_match_fbga_py(kind):
    rng = np.random.default_rng(zlib.crc32(kind.encode()))
    types, worst, close, total = set(), 0.0, 0, 0
    for case in range(40):
        ax, axm, ay = rng.uniform(1, 5), -rng.uniform(1, 8), rng.uniform(2, 10)
        g = (GGV.ellipse if kind == "ellipse" else GGV.box)(ax, axm, ay)
        s, k = _horizon(rng)
        v0 = rng.uniform(0.0, 9.0)
        v_end = 130.0 if case % 2 else rng.uniform(0.5, 6.0)
        v, a, t = plan(_numpy_envelope(g), s, k, v0, v_end)
        # the contract: rrjax's exact solver, to float64 rounding
        ref = fbga(s, k, v0, g, v_end=v_end, solver="exact")
        np.testing.assert_allclose(v, np.asarray(ref.v), rtol=0, atol=1e-12)
        # the authors' C++: the same except where its root finder stops at |f| < 1e-10 on a
        # flat stretch of the boundary and the passes then take another branch (a few
        # horizons in 40, by < 1 %; see tests/fbga_jax/test_parity_fbga_py.py)
        v_cpp = _peer(g, s, k, v0, v_end)
        err = np.abs(v - v_cpp)
        worst = max(worst, float(np.max(err / np.maximum(v_cpp, 0.1))))
        close += int(np.sum(err <= 1e-6))
        total += len(s)
        assert np.all(np.isfinite(v)) and np.all(np.isfinite(a))
        types |= set(t.tolist())
    if kind == "box":                  # closed-form roots, no root finder: every node agrees
        assert close == total, (close / total, worst)
    assert close / total > 0.95 and worst < 0.01, (close / total, worst)
    assert {1, 2, 3} <= types          # forward, backward and transition segments all met


def _speed_table(rng, kind):
    """Limits at 2-5 evenly spaced speed knots up to 4-10 m/s, each column a base value that
    drifts by -30..+10 % over the speeds with +-5 % between knots: the shape of TUM's
    ``ggv.csv`` and of rrjax's tuned ``ggv_knots``."""
    n = int(rng.integers(2, 6))
    grid = np.linspace(0.0, rng.uniform(4.0, 10.0), n)
    col = lambda lo, hi: rng.uniform(lo, hi) * (1.0 + rng.uniform(-0.3, 0.1) * grid / grid[-1]
                                                + rng.uniform(-0.05, 0.05, n))
    g = GGV.table(grid, col(1, 5), col(2, 10), ax_min=-col(1, 8),
                  p_acc=np.inf if kind == "box" else 2.0)
    return g.scaled(*rng.uniform(0.8, 1.2, 3))


@pytest.mark.parametrize("kind", ["ellipse", "box"])
def test_speed_tables_match_rrjax_and_fbga_py(kind):
    """Speed-dependent envelopes: rrjax's exact solver (its 8 Newton steps) to 1e-9 m/s and
    segment type for type, and the authors' C++ (fed the same tabulated functions) as closely
    as on the constant envelopes above. (On tables whose limits jump between knots a few
    m/s^2 apart, the boundary equations have several roots; rrjax's exact solver, and so
    rrdeploy, takes the first one reached, the C++ root finder whichever its bracket holds.)"""
    rng = np.random.default_rng(zlib.crc32(b"table" + kind.encode()))
    types, worst, close, total = set(), 0.0, 0, 0
    for case in range(30):
        g = _speed_table(rng, kind)
        s, k = _horizon(rng)
        v0 = rng.uniform(0.0, 9.0)
        v_end = 130.0 if case % 2 else rng.uniform(0.5, 6.0)
        env = _numpy_envelope(g)
        assert env.newton_steps == 8
        v, a, t = plan(env, s, k, v0, v_end)
        ref = fbga(s, k, v0, g, v_end=v_end, solver="exact")
        np.testing.assert_allclose(v, np.asarray(ref.v), rtol=0, atol=1e-9)
        np.testing.assert_array_equal(t, np.asarray(ref.segment_type))
        v_cpp = _peer(g, s, k, v0, v_end)
        err = np.abs(v - v_cpp)
        worst = max(worst, float(np.max(err / np.maximum(v_cpp, 0.1))))
        close += int(np.sum(err <= 1e-6))
        total += len(s)
        types |= set(t.tolist())
    assert close / total > 0.97 and worst < 0.01, (close / total, worst)
    assert {1, 2, 3} <= types


def test_unsupported_envelopes_refused():
    with pytest.raises(ValueError, match="ellipse and box"):
        _numpy_envelope(GGV.diamond(3.0, -4.0, 5.0))
    v = np.array([0.0, 2.0, 4.0])
    g = GGV.table(v, 3 - 0.1 * v, 8 - 0.3 * v, ax_min=-(5 - 0.1 * v))
    f = lambda a: np.asarray(a, dtype=float)
    scalars = f([2.0, 2.0, 1.0, 1.0, 1.0, 130.0])
    with pytest.raises(ValueError, match="increasing"):
        Envelope(f([0.0, 2.0, 2.0]), f(g.ax_max), f(g.ax_min), f(g.ay_max), scalars)
    with pytest.raises(ValueError, match="ggv_ay_max has 2 values for 3 speed knots"):
        Envelope(f(v), f(g.ax_max), f(g.ax_min), f([8.0, 7.0]), scalars)
