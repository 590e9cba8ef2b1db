"""FBGA against analytic solutions: the lateral cap on constant curvature, straight-line
acceleration/braking with box limits, the friction-ellipse solution on a circle (first-order
convergence in ds), a speed-dependent lateral limit, and a closed stadium's lap time."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rrjax.fbga_jax import GGV, fbga, fbga_cyclic
from rrjax.fbga_jax.ggv import ConstantGGV

SOLVERS = ["cpp", "exact"]


@pytest.mark.parametrize("solver", SOLVERS)
def test_constant_curvature_cruises_at_sqrt_ay_over_kappa(solver):
    s = np.linspace(0, 10, 101)
    for kappa in (0.5, -1.25):
        k = np.full_like(s, kappa)
        v_cap = np.sqrt(3.0 / abs(kappa))
        p = fbga(s, k, 10.0, GGV.ellipse(1.0, -1.0, 3.0), solver=solver)
        np.testing.assert_allclose(np.asarray(p.v), v_cap, rtol=1e-9)
        np.testing.assert_allclose(np.asarray(p.ay), np.sign(kappa) * 3.0, rtol=1e-8)


@pytest.mark.parametrize("solver", SOLVERS)
def test_straight_line_with_box_limits_is_the_two_parabolas(solver):
    s = np.linspace(0, 20, 201)
    ax_max, ax_min, v0, v_end = 2.0, -4.0, 1.0, 0.5
    p = fbga(s, np.zeros_like(s), v0, GGV.box(ax_max, ax_min, 5.0, v_max=8.0), v_end=v_end,
             solver=solver)
    expected = np.minimum.reduce([np.sqrt(v0**2 + 2 * ax_max * s),
                                  np.sqrt(v_end**2 + 2 * -ax_min * (s[-1] - s)),
                                  np.full_like(s, 8.0)])
    np.testing.assert_allclose(np.asarray(p.v), expected, rtol=1e-9, atol=1e-9)


def _circle_error(ds):
    """Accelerating from rest on a circle under the ellipse: the exact solution is
    k v^2 / ay_max = sin(2 k ax_max s / ay_max) until the lateral limit."""
    k, ax_max, ay_max = 0.5, 2.0, 6.0
    s_end = np.pi / 2 * ay_max / (2 * k * ax_max) * 0.9
    s = np.linspace(0, s_end, int(round(s_end / ds)) + 1)
    p = fbga(s, np.full_like(s, k), 0.0, GGV.ellipse(ax_max, -ax_max, ay_max), solver="exact")
    exact = np.sqrt(ay_max / k * np.sin(2 * k * ax_max * s / ay_max))
    return np.abs(np.asarray(p.v) - exact)[1:].max()


def test_friction_ellipse_on_a_circle_converges_first_order_in_ds():
    e1, e2, e3 = _circle_error(0.1), _circle_error(0.05), _circle_error(0.025)
    assert e3 < e2 < e1
    for ratio in (e1 / e2, e2 / e3):
        assert 1.6 < ratio < 2.6  # first order: halving ds halves the error


@pytest.mark.parametrize("solver", SOLVERS)
def test_speed_dependent_lateral_limit_sets_the_cap(solver):
    # ay_max(v) = 8 - 0.5 v on [0, 10]: the cap solves k v^2 = 8 - 0.5 v.
    v = np.linspace(0, 10, 11)
    ggv = GGV.table(v, np.full_like(v, 3.0), 8.0 - 0.5 * v)
    s = np.linspace(0, 8, 81)
    k = 0.8
    p = fbga(s, np.full_like(s, k), 10.0, ggv, solver=solver)
    cap = (-0.5 + np.sqrt(0.25 + 4 * k * 8.0)) / (2 * k)
    np.testing.assert_allclose(np.asarray(p.v), cap, rtol=1e-8)


def _stadium(n_per_metre, straight=6.0, radius=2.0):
    length = 2 * straight + 2 * np.pi * radius
    s = np.linspace(0, length, int(length * n_per_metre) + 1)
    u = np.mod(s, straight + np.pi * radius)
    k = np.where(u < straight, 0.0, 1.0 / radius)
    return s, k


def test_closed_stadium_lap_time_converges_with_n():
    ggv = GGV.ellipse(2.0, -3.0, 6.0)
    times = [float(fbga_cyclic(*_stadium(n), ggv, solver="exact").lap_time) for n in (5, 10, 20, 40)]
    diffs = np.abs(np.diff(times))
    assert np.all(diffs[1:] < diffs[:-1])
    assert diffs[-1] < 0.02 * times[-1] * 0.1
    # Lower bound: the corners alone at the lateral cap, the straights no faster than v_max.
    corner = 2 * np.pi * 2.0 / np.sqrt(6.0 * 2.0)
    assert times[-1] > corner


def test_fixed_point_cyclic_mode_closes_the_lap():
    s, k = _stadium(10)
    p = fbga_cyclic(s, k, GGV.ellipse(2.0, -3.0, 6.0), mode="fixed_point", solver="exact")
    assert bool(p.feasible)
    assert abs(float(p.v[0]) - float(p.v[-1])) < 1e-9


def test_profile_respects_its_envelope_and_reports_segment_types():
    s, k = _stadium(10)
    ggv = GGV.ellipse(2.0, -3.0, 6.0)
    p = fbga_cyclic(s, k, ggv)
    v = np.asarray(p.v)
    assert bool(p.feasible)
    assert np.all(np.abs(k) * v**2 <= 6.0 * (1 + 1e-9))
    a = np.asarray(p.ax)
    ay_seg = np.maximum(np.abs(k[:-1]) * v[:-1] ** 2, np.abs(k[1:]) * v[1:] ** 2)
    inside = np.asarray(ggv.contains(a, ay_seg * 0.0, v[:-1]))
    assert inside.all()
    assert set(np.unique(np.asarray(p.segment_type))) <= {1, 2, 3}


def test_vmap_over_envelopes_equals_one_at_a_time():
    s, k = _stadium(5)
    envs = [GGV.ellipse(a, -a, 3 * a) for a in (1.0, 1.5, 2.0)]
    stacked = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *envs)
    batched = jax.vmap(lambda g: fbga(s, k, 1.0, g, solver="exact").lap_time)(stacked)
    single = [float(fbga(s, k, 1.0, g, solver="exact").lap_time) for g in envs]
    np.testing.assert_allclose(np.asarray(batched), single, rtol=1e-12)


def test_float32_matches_float64():
    s, k = _stadium(10)
    ggv = GGV.ellipse(2.0, -3.0, 6.0)
    p64 = fbga(s, k, 1.0, ggv, solver="exact")
    g32 = jax.tree_util.tree_map(lambda x: x.astype(jnp.float32), ggv)
    s32, k32 = s.astype(np.float32), k.astype(np.float32)
    for solver in (None, "exact"):  # float32 defaults to the exact solver
        p32 = fbga(s32, k32, np.float32(1.0), g32, solver=solver)
        assert p32.v.dtype == jnp.float32
        np.testing.assert_allclose(np.asarray(p32.v), np.asarray(p64.v), rtol=2e-4, atol=1e-4)
        c32 = fbga_cyclic(s32, k32, g32, solver=solver)
        c64 = fbga_cyclic(s, k, ggv, solver="exact")
        np.testing.assert_allclose(float(c32.lap_time), float(c64.lap_time), rtol=1e-4)
    with pytest.raises(ValueError, match="float64 only"):
        fbga(s32, k32, np.float32(1.0), g32, solver="cpp")


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_the_hoisted_envelope_reads_the_same_numbers_as_the_envelope(dtype):
    """FBGA reads a one-knot envelope through :meth:`GGV.hoisted` (its limits computed once,
    outside the scans): every read must equal the envelope's own, bit for bit."""
    ay = jnp.asarray(np.linspace(-9.0, 9.0, 37), dtype)
    v = jnp.asarray(np.linspace(0.0, 12.0, 37), dtype)
    envelopes = [GGV.ellipse(2.0, -3.0, 6.0), GGV.box(2.0, -3.0, 6.0, v_max=8.0),
                 GGV.superellipse(2.0, -3.0, 6.0, 1.5, 2.5),
                 GGV.ellipse(2.0, -3.0, 6.0).scaled(grip=0.8, ax_scale=1.1, ay_scale=0.9),
                 GGV.ellipse(2.0, -3.0, 6.0).scaled(grip=0.0)]     # lim 0: the guarded divisor
    for g in envelopes:
        g = jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype), g)
        h = g.hoisted(dtype)
        assert isinstance(h, ConstantGGV) and h.hoisted() is h
        same = lambda a, b: np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        same(jnp.broadcast_to(h.ay_limit(v), v.shape), g.ay_limit(v))
        same(h.ax_upper(ay, v), g.ax_upper(ay, v))
        same(h.ax_lower(ay, v), g.ax_lower(ay, v))
        for a, b in zip(h.ay_limit_pieces(), g.ay_limit_pieces()):
            same(a, b)
        k = jnp.asarray(np.linspace(-2.0, 2.0, 37), dtype)
        for a, b in zip(h.ax_range_at_zero_ay(v) + h.ax_range_at_lateral_limit(v, k),
                        g.ax_range_at_zero_ay(v) + g.ax_range_at_lateral_limit(v, k)):
            same(jnp.broadcast_to(a, v.shape), b)
    table = GGV.table([0.0, 5.0], [2.0, 1.5], [6.0, 5.0])
    assert table.hoisted() is table            # speed-dependent: read as it is


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_a_value_computed_once_is_the_same_value_bit_for_bit(dtype):
    """FBGA's segment steps route their decided case and its acceleration through
    ``numerics.once`` with the case as its ``like`` (a division by a 1 XLA cannot fold) so
    that XLA computes them once per step: that must be the identity for every float,
    infinities, NaN and -0 included, with gradient 1. Subnormals
    come out as any arithmetic on them does (XLA's CPU code flushes them to zero, so the
    values FBGA routes, all results of arithmetic, are never subnormal)."""
    from rrjax.fbga_jax.passes import _decided
    from rrjax.numerics import once

    tiny = float(jnp.finfo(dtype).smallest_subnormal)
    x = jnp.asarray([0.0, -0.0, 1.5, -tiny, 3 * tiny, float(jnp.finfo(dtype).max), np.inf,
                     -np.inf, np.nan, -2.75e-3], dtype)
    case = jnp.asarray([0, 1, 2, 3, 4, 5, 0, 1, 2, 3], jnp.int32)
    y = jax.jit(once)(x, case)
    times_one = jax.jit(jnp.multiply)(x, jnp.ones_like(x))     # the platform's x * 1
    bits = {jnp.float32: np.uint32, jnp.float64: np.uint64}[dtype]
    np.testing.assert_array_equal(np.asarray(y).view(bits), np.asarray(times_one).view(bits))
    normal = np.asarray(x)[[0, 1, 2, 5, 6, 7, 8, 9]]
    np.testing.assert_array_equal(np.asarray(y)[[0, 1, 2, 5, 6, 7, 8, 9]].view(bits),
                                  normal.view(bits))
    g = jax.jit(jax.vmap(jax.grad(once)))(x[:6], case[:6])
    np.testing.assert_array_equal(np.asarray(g), 1.0)
    np.testing.assert_array_equal(np.asarray(jax.jit(_decided)(jnp.arange(6))), np.arange(6))
