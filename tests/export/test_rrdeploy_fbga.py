"""rrdeploy's numpy FBGA against the authors' C++ FBGA (``fbga_py``) on open horizons, for the
envelopes it supports (speed-independent ellipse and box), and its refusals of the others."""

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


@pytest.mark.parametrize("kind", ["ellipse", "box"])
def test_horizon_speeds_match_fbga_py(kind):
    rng = np.random.default_rng(zlib.crc32(kind.encode()))
    types, worst, close, total = set(), 0.0, 0, 0
    for case in range(40):
        ax, axm, ay = rng.uniform(1, 5), -rng.uniform(1, 8), rng.uniform(2, 10)
        g = (GGV.ellipse if kind == "ellipse" else GGV.box)(ax, axm, ay)
        n = 41
        s = np.linspace(0.0, rng.uniform(3.0, 12.0), n)
        k = 0.8 * np.sin(s * rng.uniform(0.2, 1.5) + rng.uniform(0, 6)) * rng.uniform(0, 1.5)
        k[rng.uniform(size=n) < 0.1] = 0.0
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
        total += n
        assert np.all(np.isfinite(v)) and np.all(np.isfinite(a))
        types |= set(t.tolist())
    if kind == "box":                  # closed-form roots, no root finder: every node agrees
        assert close == total, (close / total, worst)
    assert close / total > 0.95 and worst < 0.01, (close / total, worst)
    assert {1, 2, 3} <= types          # forward, backward and transition segments all met


def test_unsupported_envelopes_refused():
    with pytest.raises(ValueError, match="ellipse and box"):
        _numpy_envelope(GGV.diamond(3.0, -4.0, 5.0))
    v = np.array([0.0, 2.0, 4.0])
    with pytest.raises(ValueError, match="speed-independent"):
        _numpy_envelope(GGV.table(v, 3 - 0.1 * v, 8 - 0.3 * v, ax_min=-(5 - 0.1 * v)))
