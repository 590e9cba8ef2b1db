"""The closed loop: laps on the cautious raceline, batch = alone, gradients vs finite
differences, lap metrics from the trajectory."""

import numpy as np
import pytest

import jax
import jax.numpy as jnp

from rrjax.dynamics import preset
from rrjax.fbga_jax import GGV
from rrjax.stack import StackConfig, lap_metrics, make_params, rollout, ticks_for
from rrjax.stack import cast_floats
from rrjax.stack.reference import cached_reference


@pytest.fixture(scope="module")
def ref_a():
    return cached_reference("A", GGV.cautious(), "cautious")


def test_pp_kinematic_cautious_track_a_laps(ref_a):
    vp, vc = preset("paper")
    cfg = StackConfig(controller="pp", steering="kinematic", velocity="raceline", vehicle=vc,
                      n_laps=3, log_every=1)
    p = cast_floats(make_params(vp, GGV.cautious(), config=cfg), jnp.float32)
    ref = ref_a.astype(jnp.float32)
    n = ticks_for(ref_a, cfg)
    final, log = jax.jit(lambda p, k: rollout(ref, p, cfg, k, n))(p, jax.random.PRNGKey(0))
    m = {k: np.asarray(v) for k, v in lap_metrics(final, cfg).items()}
    assert not bool(final.crashed)
    assert m["completed"].all()
    assert (m["mean_dev_cm"] < 15).all() and (m["max_dev_cm"] < 20).all()
    lap = float(ref_a.lap_time)
    assert np.all(np.abs(m["lap_time_s"] - lap) < 0.1 * lap)
    assert np.all(m["max_v"] < 1.1 * float(np.max(ref_a.v)))
    # the streamed per-lap metrics agree with the logged trajectory
    t, dev, v = (np.asarray(a) for a in (log.t, log.n, log.v))
    t_laps = np.cumsum(m["lap_time_s"])
    first = t <= t_laps[0]
    assert abs(100 * np.abs(dev[first]).max() - m["max_dev_cm"][0]) < 0.5
    second = (t > t_laps[0]) & (t <= t_laps[1])
    assert abs(100 * np.abs(dev[second]).mean() - m["mean_dev_cm"][1]) < 0.2
    assert abs(v[second].max() - m["max_v"][1]) < 1e-3
    # the first lap's maxima skip the spawn (the raceline's speed, the same for every stack)
    from rrjax.stack.metrics import SPAWN_SETTLE_S

    assert abs(v[first & (t > SPAWN_SETTLE_S)].max() - m["max_v"][0]) < 1e-3
    steer = np.asarray(log.steer)
    rate = np.diff(steer) / cfg.dt
    rms = np.sqrt(np.mean(rate[second[1:]] ** 2))
    assert abs(rms - m["rms_steer_rate"][1]) < 0.05 * rms + 1e-3
    # the 5 Hz rate: scipy's second-order Butterworth over the logged commands (started at
    # rest at the first one; by the second lap the start is forgotten)
    from scipy import signal

    b, a = signal.butter(2, 5.0, fs=1.0 / cfg.dt)
    lp, _ = signal.lfilter(b, a, steer, zi=signal.lfilter_zi(b, a) * steer[0])
    rms_lp = np.sqrt(np.mean((np.diff(lp) / cfg.dt)[second[1:]] ** 2))
    assert abs(rms_lp - m["rms_steer_rate_5hz"][1]) < 0.02 * rms_lp + 1e-4
    assert m["rms_steer_rate_5hz"][1] < 0.8 * m["rms_steer_rate"][1]   # noise filtered out


def test_batched_configurations_equal_single_runs(ref_a):
    vp, vc = preset("paper")
    cfg = StackConfig(controller="switch", steering="switch", velocity="raceline", vehicle=vc,
                      n_laps=1)
    ref = ref_a.astype(jnp.float32)
    combos = [(0, 0, 0.8), (1, 0, 1.0), (0, 1, 0.9), (1, 1, 1.1)]
    ps = [cast_floats(make_params(vp, GGV.cautious(), config=cfg, controller_id=c,
                                  steering_id=s, speed_scale=1.0,
                                  lookahead=__import__("rrjax").control.LookaheadSchedule.make(
                                      l, 1.4)), jnp.float32) for c, s, l in combos]
    n = 400
    run = jax.jit(lambda p, k: lap_metrics(rollout(ref, p, cfg, k, n)[0], cfg))
    batch = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *ps)
    keys = jax.random.split(jax.random.PRNGKey(3), len(ps))
    mb = jax.jit(jax.vmap(lambda p, k: lap_metrics(rollout(ref, p, cfg, k, n)[0], cfg)))(
        batch, keys)
    for i, p in enumerate(ps):
        mi = run(p, keys[i])
        for k in ("mean_dev_cm", "max_dev_cm", "rms_steer_rate", "max_v", "max_ay"):
            np.testing.assert_allclose(np.asarray(mb[k][i]), np.asarray(mi[k]), rtol=2e-4,
                                       atol=2e-4, err_msg=f"{k} of configuration {i}")
    # and the configurations really differ
    assert len({round(float(mb["rms_steer_rate"][i, 0]), 3) for i in range(4)}) == 4


def test_gradient_of_progress_matches_finite_differences(ref_a):
    """d(progress after 1.5 s)/d(look-ahead l_min, envelope ay scale), FBGA replanning."""
    vp, vc = preset("paper")
    quiet = vp.replace(pos_noise=0.0 * vp.pos_noise, yaw_noise=0.0 * vp.yaw_noise,
                       speed_noise=0.0 * vp.speed_noise, gyro_noise=0.0 * vp.gyro_noise,
                       accel_noise=0.0 * vp.accel_noise)
    cfg = StackConfig(controller="pp", steering="kinematic", velocity="fbga", vehicle=vc,
                      n_laps=1, horizon_nodes=21, horizon_m=5.0)
    p0 = cast_floats(make_params(quiet, GGV.cautious(), config=cfg), jnp.float64)
    ref = ref_a.astype(jnp.float64)
    n = 225

    def progress(theta):
        p = p0.replace(lookahead=p0.lookahead.replace(l_min=theta[0]),
                       ggv=p0.ggv.replace(ay_scale=theta[1]))
        final, _ = rollout(ref, p, cfg, jax.random.PRNGKey(0), n, v0=1.0)
        return final.progress

    theta = jnp.array([0.8, 1.0])
    f = jax.jit(progress)
    g = jax.jit(jax.grad(progress))(theta)
    eps = 1e-4
    fd = np.array([(f(theta.at[i].add(eps)) - f(theta.at[i].add(-eps))) / (2 * eps)
                   for i in range(2)])
    assert np.all(np.isfinite(np.asarray(g)))
    assert abs(g[1]) > 1e-3                      # a larger envelope really goes further
    np.testing.assert_allclose(np.asarray(g), fd, rtol=2e-2, atol=2e-4)


def test_a_non_finite_car_is_a_crash_from_the_tick_it_appears(ref_a):
    """NaN is a crash (reason non_finite) from its first tick, the car frozen at its last
    finite state: metrics stay finite; an off-track crash keeps its own reason."""
    from rrjax.stack import CRASH_REASONS

    vp, vc = preset("paper")
    cfg = StackConfig(controller="pp", steering="kinematic", velocity="raceline", vehicle=vc,
                      n_laps=1, log_every=1)
    p = cast_floats(make_params(vp, GGV.cautious(), config=cfg), jnp.float32)
    ref = ref_a.astype(jnp.float32)
    n = ticks_for(ref_a, cfg)
    run = jax.jit(lambda ref, p: rollout(ref, p, cfg, jax.random.PRNGKey(0), n))
    from rrjax.stack import init_state, tick

    # 300 ticks on the nominal car, then its grip turns NaN: the plant blows up on the way
    bad_p = p.replace(vehicle=p.vehicle.replace(mu=jnp.asarray(jnp.nan, jnp.float32)))

    @jax.jit
    def two_phase(p, bad_p):
        st = init_state(ref, p, cfg, jax.random.PRNGKey(0), 0.0)
        st, log1 = jax.lax.scan(lambda s, _: tick(ref, p, cfg, s), st, None, length=300)
        st, log2 = jax.lax.scan(lambda s, _: tick(ref, bad_p, cfg, s), st, None, length=300)
        return st, log1, log2

    final, log1, log2 = two_phase(p, bad_p)
    assert not np.asarray(log1.crashed).any()
    assert bool(final.crashed) and CRASH_REASONS[int(final.crash_reason)] == "non_finite"
    assert float(final.crash_time) == pytest.approx(301 * cfg.dt, abs=1e-4)
    assert np.asarray(log2.crashed).all()
    # frozen at its last finite state, which the log keeps showing
    np.testing.assert_array_equal(np.asarray(log2.x), float(log1.x[-1]))
    # frozen at the last finite state: every state leaf and metric is finite
    for leaf in jax.tree_util.tree_leaves(final.plant):
        assert np.isfinite(np.asarray(leaf)).all()
    m = lap_metrics(final, cfg)
    for k in ("mean_dev_cm", "max_dev_cm", "rms_steer_rate", "max_v", "mean_v_err"):
        assert np.isfinite(np.asarray(m[k])).all(), k
    assert bool(m["crashed"][0]) and not bool(m["completed"][0])
    # an unfinished car of finite numbers is not crashed; off the track is reason off_track
    ok, _ = run(ref, p)
    assert not bool(ok.crashed) and CRASH_REASONS[int(ok.crash_reason)] == "none"
    fast, _ = run(ref, p.replace(speed_scale=jnp.asarray(2.5, jnp.float32)))
    assert bool(fast.crashed) and CRASH_REASONS[int(fast.crash_reason)] == "off_track"
