"""Which JAX PPO for rrjax.env: rejax's and brax's, the same budget on the same task (a
steering residual on Pure Pursuit, Track B, randomised cars; examples/ppo_residual.py's set-up),
timed end to end (compile included) and their deterministic policies driven on the same
held-out cars, beside PP alone.

    pip install -e ".[rl]" brax     # brax pulls mujoco, orbax, flask ...: a venv of its own
    python benchmarks/rl_libraries.py [--timesteps 3000000] [--libs rejax,brax]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
p.add_argument("--timesteps", type=float, default=3e6, help="policy steps per library")
p.add_argument("--libs", default="rejax,brax")
p.add_argument("--eval-cars", type=int, default=64)
ARGS = p.parse_args()

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import rrjax  # noqa: E402
rrjax.use_fast_cpu_reductions()
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from rrjax.env import RoboRacerEnv  # noqa: E402
from rrjax.scenario import build, offline_precision  # noqa: E402

offline_precision()
SC = build("B", "pp-kinematic-raceline", "nominal", "paper", laps=2)
ENV = RoboRacerEnv(scenario=SC, action="steer_residual", residual_max=(0.1,), repeat=3)
jax.config.update("jax_enable_x64", False)
T = int(ARGS.timesteps)


def train_rejax():
    import rejax

    algo = rejax.PPO.create(
        env=ENV, env_params=ENV.default_params, total_timesteps=T, eval_freq=T,
        skip_initial_evaluation=True, num_envs=64, num_steps=128, num_epochs=4,
        num_minibatches=8, learning_rate=3e-4, gamma=0.99, gae_lambda=0.95, clip_eps=0.2,
        ent_coef=0.0, vf_coef=0.5, max_grad_norm=0.5, normalize_observations=True,
        agent_kwargs={"hidden_layer_sizes": (64, 64), "activation": "tanh"})
    ts, _ = jax.jit(algo.train)(jax.random.PRNGKey(0))
    rms = ts.obs_rms_state

    def act(obs):
        x = (obs - rms.mean) / jnp.sqrt(rms.var + 1e-8)
        d = algo.actor.apply(ts.actor_ts.params, x[None], method="_action_dist")
        return jnp.clip(d.mean()[0], -1.0, 1.0)
    return act, int(ts.global_step)


def _jax_shims():
    """brax 0.14.2 still calls ``jax.device_put_replicated``, gone from the JAX pinned here:
    the documented drop-in (``device_put`` of the leaves stacked once per device)."""
    try:
        jax.device_put_replicated
    except AttributeError:
        jax.device_put_replicated = lambda x, devices: jax.tree_util.tree_map(
            lambda a: jax.device_put(jnp.stack([jnp.asarray(a)] * len(devices))), x)


def train_brax():
    _jax_shims()
    from brax.envs.base import Env, State
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo

    prm = ENV.default_params

    class BraxRoboRacer(Env):
        """rrjax.env in brax's Env protocol (the state rides in ``pipeline_state``)."""

        def reset(self, rng):
            obs, st = ENV.reset(rng, prm)
            z = jnp.zeros((), jnp.float32)
            return State(pipeline_state=st, obs=obs, reward=z, done=z, metrics={}, info={})

        def step(self, state, action):
            st, r, done, _ = ENV.step_state(None, state.pipeline_state, action, prm)
            return state.replace(pipeline_state=st, obs=ENV.observation(st, prm), reward=r,
                                 done=done.astype(jnp.float32))

        @property
        def observation_size(self):
            return ENV.observation_space().shape[0]

        @property
        def action_size(self):
            return 1

        @property
        def backend(self):
            return "rrjax"

    factory = lambda *a, **k: ppo_networks.make_ppo_networks(
        *a, **k, policy_hidden_layer_sizes=(64, 64), value_hidden_layer_sizes=(64, 64))
    make_inference, params, _ = ppo.train(
        environment=BraxRoboRacer(), num_timesteps=T, episode_length=ENV.max_steps,
        num_envs=64, unroll_length=16, batch_size=64, num_minibatches=8,
        num_updates_per_batch=4, learning_rate=3e-4, entropy_cost=1e-3, discounting=0.99,
        gae_lambda=0.95, clipping_epsilon=0.2, normalize_observations=True, max_grad_norm=0.5,
        network_factory=factory, num_evals=2, num_eval_envs=16, seed=0)
    policy = make_inference(params, deterministic=True)
    return (lambda obs: policy(obs, jax.random.PRNGKey(0))[0]), T


rows = [("PP alone", None, 0.0, 0)]
for lib in ARGS.libs.split(","):
    t0 = time.perf_counter()
    try:
        act, steps = {"rejax": train_rejax, "brax": train_brax}[lib]()
    except ImportError as e:
        print(f"  {lib}: not installed ({e})")
        continue
    except Exception as e:          # a library that does not run on this JAX: say so
        print(f"  {lib}: failed on jax {jax.__version__}: {type(e).__name__}: {e}")
        rows.append((f"{lib} PPO (failed: {type(e).__name__})", None, None, 0))
        continue
    rows.append((f"{lib} PPO", act, time.perf_counter() - t0, steps))
    print(f"  {lib}: {steps} steps in {rows[-1][2]:.0f} s", flush=True)

print(f"\njax {jax.__version__} on {jax.devices()[0].platform}; {T} policy steps "
      f"({3 * T} ticks); evaluation: {ARGS.eval_cars} held-out cars, Track B, 2 laps\n")
print("| policy | train wall [s] | steps/s | crash rate | lap time [s] | mean dev [cm] | "
      "RMS steer rate [rad/s] |")
print("|---|---:|---:|---:|---:|---:|---:|")
fmt = lambda v, f: "-" if v is None else format(v, f)
for name, act, wall, steps in rows:
    if wall is None:
        print(f"| {name} | - | - | - | - | - | - |")
        continue
    r = ENV.drive(act, ARGS.eval_cars, 10_000)
    print(f"| {name} | {wall:.0f} | {fmt(steps / wall if wall else None, '.3g')} | "
          f"{r['crash_rate']:.3f} | {fmt(r['lap_time_s'], '.3f')} | "
          f"{fmt(r['mean_dev_cm'], '.2f')} | {fmt(r['rms_steer_rate'], '.3f')} |")
