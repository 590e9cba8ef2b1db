"""A learnt steering residual in the deploy bundle: rrdeploy computes the env's Frenet
observation from the same estimate, its MLP gives flax's output, and the bundle laps the
virtual car with rrdeploy driving."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import linen as nn

from rrjax.env import FRENET_FIELDS, RoboRacerEnv
from rrjax.deploy.bundle import drive_bundle, residual_arrays, write_bundle
from rrjax.scenario import build

rrdeploy = pytest.importorskip("rrdeploy")
from rrdeploy.controller import residual_action, residual_observation  # noqa: E402


class Actor(nn.Module):
    """rejax's Gaussian policy's mean: two tanh layers, then the mean (flax's own Dense)."""

    @nn.compact
    def __call__(self, x):
        f = nn.tanh(nn.Dense(16, name="Dense_1")(nn.tanh(nn.Dense(16, name="Dense_0")(x))))
        return nn.Dense(1, name="action_mean")(f)


@pytest.fixture(scope="module")
def scenario():
    return build("B", "pp-kinematic-raceline", "nominal", "paper", laps=2)


@pytest.fixture(scope="module")
def policy():
    net = Actor()
    params = net.init(jax.random.PRNGKey(0), jnp.zeros((1, len(FRENET_FIELDS))))["params"]
    params = jax.tree_util.tree_map(lambda a: 0.3 * a, params)   # a gentle correction
    tree = {"params": {"features": {"Dense_0": params["Dense_0"], "Dense_1": params["Dense_1"]},
                       "action_mean": params["action_mean"]}}
    mean = np.linspace(-0.5, 0.5, len(FRENET_FIELDS))
    var = np.linspace(0.5, 2.0, len(FRENET_FIELDS))
    return net, params, tree, mean, var


def test_observation_and_mlp_match_the_env(scenario, policy, tmp_path):
    net, params, tree, mean, var = policy
    write_bundle(tmp_path / "b", scenario.ref64, scenario.params, scenario.config,
                 residual=residual_arrays(tree, mean, var, 0.05, repeat=3))
    ctrl = rrdeploy.load(tmp_path / "b")
    assert ctrl.residual is not None and ctrl.residual_repeat == 3
    env = RoboRacerEnv(scenario=scenario, randomize=False)
    p = env.default_params
    step = jax.jit(lambda k, s: env.step(k, s, jnp.asarray([0.3]), p))
    _, st = env.reset(jax.random.PRNGKey(2), p)
    from rrjax.dynamics import plant
    for i in range(60):
        obs, st, *_ = step(jax.random.PRNGKey(i), st)
        if i % 20 != 19:
            continue
        _, k_obs = jax.random.split(st.loop.key)
        est = plant.observe(st.vehicle, st.loop.plant, k_obs, env.cfg.vehicle)
        x, y, psi, v, r, ax, ay = (float(a) for a in est)
        s, n = ctrl.line.project_near(x, y, float(st.loop.s_est) + max(v, 0.0) / 150)
        got = residual_observation(ctrl.line, float(p.stack.speed_scale), s, n, psi, v, r, ax,
                                   ay, float(st.loop.steer_prev), float(st.loop.speed_prev))
        np.testing.assert_allclose(got, np.asarray(obs), atol=2e-4, rtol=1e-4)
        want = float(net.apply({"params": params},
                               ((np.asarray(obs) - mean) / np.sqrt(var + 1e-8))[None])[0, 0])
        assert residual_action(ctrl.residual, np.asarray(obs)) == pytest.approx(
            max(-1.0, min(1.0, want)), abs=1e-5)


def test_the_bundle_laps_with_rrdeploy_driving(scenario, policy, tmp_path):
    _, _, tree, mean, var = policy
    write_bundle(tmp_path / "b", scenario.ref64, scenario.params, scenario.config,
                 residual=residual_arrays(tree, mean, var, 0.02, repeat=3))
    lap = drive_bundle(tmp_path / "b", laps=1)
    assert lap["laps_done"] == 1 and not lap["crashed"]
    assert math.isfinite(lap["lap_time_s"])


def test_a_bad_residual_is_refused(scenario, policy, tmp_path):
    _, _, tree, mean, var = policy
    with pytest.raises(ValueError, match="residual_obs_var"):
        write_bundle(tmp_path / "b", scenario.ref64, scenario.params, scenario.config,
                     residual=residual_arrays(tree, mean, -var, 0.02))
