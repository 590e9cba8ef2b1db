"""The functional env and its Gymnasium faces: Gymnasium's own checker, a 1024-car batch with
random actions (shapes, dtypes, auto-reset, a crash ends the episode), the zero residual is
the closed loop itself, and an agent written for f1tenth_gym's keys runs unchanged."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rrjax.env import F1TENTH_KEYS, FRENET_FIELDS, LidarConfig, RoboRacerEnv
from rrjax.scenario import build
from rrjax.stack.loop import rollout

gymnasium = pytest.importorskip("gymnasium")


@pytest.fixture(scope="module")
def scenario():
    return build("B", "pp-kinematic-raceline", "nominal", "paper", laps=2)


def test_gymnasium_check_env_and_make(scenario):
    from gymnasium.utils.env_checker import check_env

    import rrjax.env  # noqa: F401  (registers rrjax/RoboRacer-v0)

    env = gymnasium.make("rrjax/RoboRacer-v0", scenario=scenario,
                         lidar=LidarConfig(beams=270))
    check_env(env.unwrapped)
    obs, _ = env.reset(seed=3)
    assert set(F1TENTH_KEYS) <= set(obs) and obs["scans"].shape == (1, 270)
    assert env.action_space.shape == (1, 2)
    with pytest.raises(ValueError, match="expected \\(1, 2\\)"):
        env.step(np.zeros(2, np.float32))


def test_batch_of_1024_random_actions(scenario):
    env = RoboRacerEnv(scenario=scenario, action="residual", max_steps=40)
    p = env.default_params
    b = 1024
    reset = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))
    step = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))
    obs, st = reset(jax.random.split(jax.random.PRNGKey(0), b), p)
    assert obs.shape == (b, len(FRENET_FIELDS)) and obs.dtype == jnp.float32
    space = env.action_space()
    key = jax.random.PRNGKey(1)
    dones = 0
    for i in range(45):
        key, ka, ks = jax.random.split(key, 3)
        act = jax.vmap(space.sample)(jax.random.split(ka, b))
        obs, st, r, d, info = step(jax.random.split(ks, b), st, act, p)
        assert obs.shape == (b, len(FRENET_FIELDS)) and r.shape == (b,) and d.shape == (b,)
        assert obs.dtype == r.dtype == jnp.float32 and d.dtype == jnp.bool_
        assert bool(jnp.all(jnp.isfinite(obs))) and bool(jnp.all(jnp.isfinite(r)))
        # auto-reset: a done car starts again at step 0, not crashed
        assert bool(jnp.all(jnp.where(d, st.steps == 0, st.steps > 0)))
        assert not bool(jnp.any(d & st.loop.crashed))
        dones += int(d.sum())
        if i == 39:                       # the time limit truncates every car still running
            assert bool(jnp.all(d)) and bool(jnp.all(info["truncated"] | info["terminated"]))
    assert dones >= b


def test_a_crash_ends_the_episode(scenario):
    env = RoboRacerEnv(scenario=scenario, action="full", random_start=False)
    p = env.default_params
    obs, st = env.reset(jax.random.PRNGKey(0), p)
    step = jax.jit(env.step)
    hard_left = jnp.asarray([env.steer_max, env.speed_max])
    for i in range(600):
        obs, st, r, d, info = step(jax.random.PRNGKey(i), st, hard_left, p)
        if bool(d):
            break
    assert bool(info["terminated"]) and not bool(info["truncated"])
    assert float(info["discount"]) == 0.0 and float(r) < -5.0      # the crash penalty
    assert int(st.steps) == 0 and not bool(st.loop.crashed)        # reset in the same step
    assert 10 < i < 600


def test_zero_residual_is_the_closed_loop(scenario):
    """With the nominal car and start, stepping the env with a zero residual is the loop's
    own rollout, tick for tick."""
    env = RoboRacerEnv(scenario=scenario, randomize=False, random_start=False)
    p = env.default_params
    key = jax.random.PRNGKey(5)
    _, st = env.reset(key, p)
    n = 150
    step = jax.jit(lambda s: env.step_state(key, s, jnp.zeros(1), p)[0])
    total = 0.0
    for _ in range(n):
        prev = st.loop.progress
        st = step(st)
        total += float(st.loop.progress - prev)
    k_loop = jax.random.split(key, 3)[2]
    final, _ = jax.jit(lambda: rollout(env.ref, p.stack, env.cfg, k_loop, n,
                                       env.s_start))()
    assert float(final.progress) > 3.0
    np.testing.assert_allclose(float(st.loop.progress), float(final.progress), rtol=0, atol=1e-6)
    np.testing.assert_allclose(np.asarray(st.loop.plant.q), np.asarray(final.plant.q),
                               rtol=1e-5, atol=1e-7)


def centre_keeper(obs):
    """A tiny agent as written for f1tenth_gym: the ego car's scan in, one ``(steer, speed)``
    row per agent out; it steers towards the side with more room (beams 30-90 degrees left
    against right) at a speed that grows with the free range ahead."""
    ranges = obs["scans"][obs["ego_idx"]]
    angles = np.linspace(-0.75 * np.pi, 0.75 * np.pi, len(ranges))
    side = (np.abs(angles) > np.pi / 6) & (np.abs(angles) < np.pi / 2)
    left = ranges[side & (angles > 0)].mean()
    right = ranges[side & (angles < 0)].mean()
    ahead = ranges[np.abs(angles) < np.pi / 12].min()
    steer = np.clip(0.8 * (left - right), -0.4, 0.4)
    return np.array([[steer, 1.0 + 0.4 * min(ahead, 5.0)]], np.float32)


def test_an_f1tenth_gym_agent_runs_unchanged(scenario):
    from rrjax.env.gym import RoboRacerGymEnv

    env = RoboRacerGymEnv(scenario=scenario, random_start=False, randomize=False)
    obs, _ = env.reset(seed=0)
    x0, y0 = obs["poses_x"][0], obs["poses_y"][0]
    for i in range(300):
        obs, r, term, trunc, info = env.step(centre_keeper(obs))
        assert env.observation_space.contains(obs)
        assert obs["collisions"][0] == float(term)
        assert obs["lap_times"][0] == pytest.approx((i + 1) / 150, abs=1e-4)
        if term or trunc:
            break
    moved = np.hypot(obs["poses_x"][0] - x0, obs["poses_y"][0] - y0)
    assert i > 100 and moved > 0.5


def test_vector_env(scenario):
    vec = gymnasium.make_vec("rrjax/RoboRacer-v0", num_envs=4, scenario=scenario,
                             max_steps=5)
    obs, _ = vec.reset(seed=0)
    assert obs.shape == (4, len(FRENET_FIELDS))
    for _ in range(5):
        obs, r, term, trunc, info = vec.step(vec.action_space.sample())
    assert r.shape == (4,) and bool(np.all(term | trunc))


def test_bad_arguments(scenario):
    with pytest.raises(ValueError, match="action 'steer'"):
        RoboRacerEnv(scenario=scenario, action="steer")
    with pytest.raises(ValueError, match="needs 2 bound"):
        RoboRacerEnv(scenario=scenario, action="residual", residual_max=(0.1,))
    with pytest.raises(ValueError, match="needs a lidar"):
        RoboRacerEnv(scenario=scenario, observation="f1tenth", lidar=None)


def test_repeat_holds_the_action_over_ticks(scenario):
    env = RoboRacerEnv(scenario=scenario, repeat=3, randomize=False, random_start=False)
    one = RoboRacerEnv(scenario=scenario, randomize=False, random_start=False)
    p = env.default_params
    key = jax.random.PRNGKey(0)
    _, st3 = env.reset(key, p)
    _, st1 = one.reset(key, p)
    a = jnp.asarray([0.5])
    st3, r3, _, _ = jax.jit(lambda s: env.step_state(key, s, a, p))(st3)
    f1 = jax.jit(lambda s: one.step_state(key, s, a, p))
    total = 0.0
    for _ in range(3):
        st1, r1, _, _ = f1(st1)
        total += float(r1)
    assert int(st3.loop.tick) == 3 and int(st3.steps) == 1
    np.testing.assert_allclose(float(r3), total, rtol=1e-5)
    # the same ticks, fused differently: equal to the last bits (docs/ARCHITECTURE.md)
    np.testing.assert_allclose(np.asarray(st3.loop.plant.q), np.asarray(st1.loop.plant.q),
                               rtol=1e-5, atol=1e-7)
    with pytest.raises(ValueError, match="repeat 0"):
        RoboRacerEnv(scenario=scenario, repeat=0)
