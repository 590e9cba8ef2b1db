"""Gradients (implicit function theorem at the active constraint) against central finite
differences, their finiteness at kinks, zero curvature and zero speed, and the clear errors
for bad input at the Python boundary."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rrjax.fbga_jax import GGV, fbga, fbga_cyclic


def _lap(s, k):
    def lap_time(params, solver="exact"):
        ax, axm, ay = params
        g = GGV.ellipse(2.0, -3.0, 6.0)
        g = g.replace(ax_max=g.ax_max * ax, ax_min=g.ax_min * axm, ay_max=g.ay_max * ay)
        return fbga(s, k, 1.0, g, solver=solver).lap_time
    return lap_time


def _smooth_profile():
    s = np.linspace(0, 20, 121)
    return s, 0.4 * np.sin(0.7 * s) + 0.2


@pytest.mark.parametrize("solver", ["exact", "cpp"])
def test_lap_time_gradient_matches_central_differences(solver):
    s, k = _smooth_profile()
    f = _lap(s, k)
    x = jnp.array([1.0, 1.0, 1.0])
    g = np.asarray(jax.grad(lambda p: f(p, solver))(x))
    h = 1e-6
    fd = [(float(f(x.at[i].add(h), solver)) - float(f(x.at[i].add(-h), solver))) / (2 * h)
          for i in range(3)]
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-9)


def test_speed_gradient_wrt_curvature_matches_central_differences():
    s, k = _smooth_profile()
    ggv = GGV.ellipse(2.0, -3.0, 6.0)
    obj = lambda kk: jnp.sum(fbga(s, kk, 1.0, ggv, solver="exact").v ** 2)
    g = np.asarray(jax.grad(obj)(jnp.asarray(k)))
    rng = np.random.default_rng(0)
    for i in rng.choice(len(s), 8, replace=False):
        e = np.zeros_like(k)
        e[i] = 1e-6
        fd = (float(obj(k + e)) - float(obj(k - e))) / 2e-6
        assert abs(g[i] - fd) <= 1e-5 * max(1.0, abs(fd))


def test_lap_time_decreases_in_every_envelope_scale():
    s, k = _smooth_profile()
    k = np.append(k[:-1], k[0])

    def lap(scales):
        g = GGV.ellipse(2.0, -3.0, 6.0).scaled(*scales)
        return fbga_cyclic(s, k, g, solver="exact").lap_time

    g = np.asarray(jax.grad(lap)(jnp.array([1.0, 1.0, 1.0])))
    assert np.all(g < 0)


def test_gradients_are_finite_at_kinks_zero_curvature_and_zero_speed():
    s = np.linspace(0, 5, 51)
    k = np.where(s < 2.5, 0.0, 1.0)  # a curvature step (a kink in v) and exact zeros
    for solver in ("exact", "cpp"):
        def obj(v0, kk, ay):
            g = GGV.ellipse(1.0, -1.0, 3.0)
            g = g.replace(ay_max=g.ay_max * ay)
            p = fbga(s, kk, v0, g, solver=solver)
            return p.lap_time + jnp.sum(p.v)
        grads = jax.grad(obj, argnums=(0, 1, 2))(0.0, jnp.asarray(k), 1.0)
        for gr in grads:
            assert np.all(np.isfinite(np.asarray(gr)))


@pytest.mark.parametrize("bad, match", [
    (dict(s=np.array([0.0, 1.0, 1.0, 2.0])), "increase strictly"),
    (dict(kappa=np.array([0.0, np.nan, 0.0, 0.0])), "finite"),
    (dict(v0=-1.0), "v0 must be"),
    (dict(kappa=np.zeros(3)), "shape"),
])
def test_bad_profiles_raise_clear_errors(bad, match):
    args = dict(s=np.array([0.0, 1.0, 2.0, 3.0]), kappa=np.zeros(4), v0=1.0)
    args.update(bad)
    with pytest.raises(ValueError, match=match):
        fbga(args["s"], args["kappa"], args["v0"], GGV.cautious())


@pytest.mark.parametrize("make, match", [
    (lambda: GGV.ellipse(1.0, 0.5, 3.0), "ax_min must be < 0"),
    (lambda: GGV.ellipse(1.0, -1.0, 0.0), "ay_max must be > 0"),
    (lambda: GGV.ellipse(-1.0, -1.0, 3.0), "ax_max must be > 0"),
    (lambda: GGV.table([0, 1, 1], [1, 1, 1], [3, 3, 3]), "increase strictly"),
    (lambda: GGV.superellipse(1.0, -1.0, 3.0, 0.0), "exponents"),
])
def test_bad_envelopes_raise_clear_errors(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_infeasible_inside_jit_is_a_flag_not_a_nan():
    s = jnp.linspace(0.0, 2.0, 21)
    k = jnp.full_like(s, 2.0)
    # Entering a tight turn far above its cap with a weak brake and a short horizon end cap.
    p = jax.jit(lambda v0: fbga(s, k, v0, GGV.ellipse(0.1, -0.1, 1.0), v_end=0.0))(5.0)
    assert np.all(np.isfinite(np.asarray(p.v)))
    assert np.isfinite(float(p.lap_time)) or not bool(p.feasible)


def test_tum_ggv_file_builds_a_table_envelope(tmp_path):
    (tmp_path / "ggv.csv").write_text("# v_mps,ax_max_mps2,ay_max_mps2\n0,3,8\n5,2.5,9\n10,2,9\n")
    (tmp_path / "ax_max_machines.csv").write_text("# v_mps,ax_max_mps2\n0,4\n10,1\n")
    g = GGV.from_tum(tmp_path / "ggv.csv", tmp_path / "ax_max_machines.csv")
    np.testing.assert_allclose(float(g.ax_upper(0.0, 10.0)), 1.0)
    np.testing.assert_allclose(float(g.ax_upper(0.0, 0.0)), 3.0)
    np.testing.assert_allclose(float(g.ay_limit(2.5)), 8.5)
    np.testing.assert_allclose(float(g.ax_lower(0.0, 5.0)), -2.5)


def test_unrolled_passes_give_the_looped_profile():
    """``solve_profile(..., unroll=k)`` (the passes as straight-line code, for a GPU) is the
    same function: the loops' profile (a knotted envelope, so the Newton steps run). Small:
    unrolled code compiles slowly on a CPU (4 segments: 11 s; with its gradient 57 s)."""
    from rrjax.fbga_jax.passes import solve_profile

    s = np.linspace(0.0, 6.0, 5)
    k = 0.5 * np.sin(1.1 * s) + 0.1
    g = GGV.table([0.0, 3.0, 6.0], [3.0, 2.5, 1.5], [5.0, 5.0, 4.0], ax_min=[-4.0, -4.0, -4.0])
    lap = jax.jit(lambda u: solve_profile(jnp.asarray(s), jnp.asarray(k), 1.0, 6.0, g, "exact",
                                          4, u), static_argnums=0)
    ref, got = lap(1), lap(4)
    np.testing.assert_allclose(np.asarray(got.v), np.asarray(ref.v), rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(np.asarray(got.segment_type), np.asarray(ref.segment_type))
    assert bool(ref.feasible) and np.ptp(np.asarray(ref.v)) > 0.1
