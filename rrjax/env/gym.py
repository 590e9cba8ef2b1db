"""The Gymnasium face of :class:`rrjax.env.RoboRacerEnv`: ``rrjax/RoboRacer-v0`` (one car,
f1tenth_gym's observation dictionary and action layout) and its vector env (a batch of cars
in one jit-compiled step, reset in the same step).

    import gymnasium, rrjax.env
    env = gymnasium.make("rrjax/RoboRacer-v0", track="B")            # action (1, 2): steer, speed
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    vec = gymnasium.make_vec("rrjax/RoboRacer-v0", num_envs=1024, track="B",
                             observation="frenet", action="steer_residual")

An agent written for f1tenth_gym reads the same keys (``scans``, ``poses_x``, ...,
``lap_counts``, ``ego_idx``; one agent, so arrays of length 1) and sends the same
``(num_agents, 2)`` array of (steering angle [rad], speed [m/s]); the loop around it is
Gymnasium's (``terminated`` and ``truncated`` instead of ``done``). The observation also
carries ``frenet`` (:data:`rrjax.env.FRENET_FIELDS`).
"""

from __future__ import annotations

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from gymnasium.vector.utils import batch_space

from rrjax.env.core import RoboRacerEnv


def _space(box) -> spaces.Box:
    return spaces.Box(box.low, box.high, box.shape, np.float32)


def _obs_space(env: RoboRacerEnv):
    space = env.observation_space()
    if isinstance(space, dict):
        out = {k: _space(b) for k, b in space.items()}
        out["ego_idx"] = spaces.Discrete(1)
        return spaces.Dict(out)
    return _space(space)


def _numpy(obs, index=None):
    if isinstance(obs, dict):
        out = {k: np.asarray(v, np.float32) for k, v in obs.items()}
        if index is not None:
            out["ego_idx"] = np.zeros(index, np.int64) if index else np.int64(0)
        return out
    return np.asarray(obs, np.float32)


def _info(info) -> dict:
    return {k: np.asarray(v) for k, v in info.items()}


def _checked_action(env, action, what: str, hint: str = ""):
    """``action`` as float32 of the env's action space's shape; a step before reset or
    another shape is refused, naming both shapes."""
    if env._state is None:
        raise RuntimeError(f"{type(env).__name__}.step before reset")
    a = np.asarray(action, np.float32)
    if a.shape != env.action_space.shape:
        raise ValueError(f"{type(env).__name__}.step: {what} of shape {a.shape}, expected "
                         f"{env.action_space.shape}{hint}")
    return a


def _seed_key(rng: np.random.Generator):
    return jax.random.PRNGKey(int(rng.integers(0, 2 ** 31 - 1)))


class RoboRacerGymEnv(gymnasium.Env):
    """``rrjax/RoboRacer-v0``: one car. Keywords go to :class:`RoboRacerEnv` (defaults here:
    ``action="full"``, ``observation="f1tenth"``, the f1tenth_gym interface)."""

    metadata = {"render_modes": []}

    def __init__(self, track="B", stack="pp-kinematic-raceline", *, action="full",
                 observation="f1tenth", **kw):
        self.env = RoboRacerEnv(track, stack, action=action, observation=observation, **kw)
        self.params = self.env.default_params
        self.observation_space = _obs_space(self.env)
        act = self.env.action_space()
        self.action_space = spaces.Box(act.low[None], act.high[None], (1,) + act.shape,
                                       np.float32)
        env = self.env
        self._reset = jax.jit(env.reset)
        self._step = jax.jit(lambda k, s, a, p: _step_obs(env, k, s, a, p))
        self._state = None
        self._key = None

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        k_reset, self._key = jax.random.split(_seed_key(self.np_random))
        obs, self._state = self._reset(k_reset, self.params)
        return _numpy(obs, 0), {}

    def step(self, action):
        a = _checked_action(self, action, "action", " (agents x (steer [rad], speed [m/s]) "
                            "for action='full')")
        self._key, k = jax.random.split(self._key)
        obs, self._state, reward, info = self._step(k, self._state, jnp.asarray(a[0]),
                                                    self.params)
        info = _info(info)
        return (_numpy(obs, 0), float(reward), bool(info["terminated"]),
                bool(info["truncated"]), info)


def _step_obs(env: RoboRacerEnv, key, state, action, params):
    """A step without reset and the observation after it (Gymnasium resets by call)."""
    st, reward, _, info = env.step_state(key, state, action, params)
    return env.observation(st, params), st, reward, info


class RoboRacerVectorEnv(gymnasium.vector.VectorEnv):
    """``num_envs`` cars in one jit-compiled, vmapped step; an episode that ends is reset in
    the same step (Gymnasium's ``SAME_STEP`` autoreset: the returned observation is the new
    episode's, ``info`` the finished step's). Keywords go to :class:`RoboRacerEnv`
    (defaults: ``action="steer_residual"``, ``observation="frenet"``)."""

    metadata = {"render_modes": [], "autoreset_mode": gymnasium.vector.AutoresetMode.SAME_STEP}

    def __init__(self, num_envs: int = 1, track="B", stack="pp-kinematic-raceline", *,
                 action="steer_residual", observation="frenet", **kw):
        self.env = RoboRacerEnv(track, stack, action=action, observation=observation, **kw)
        self.params = self.env.default_params
        self.num_envs = int(num_envs)
        self.single_observation_space = _obs_space(self.env)
        act = self.env.action_space()
        self.single_action_space = spaces.Box(act.low, act.high, act.shape, np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        env = self.env
        self._reset = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))
        self._step = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))
        self._state = None
        self._key = None

    def reset(self, *, seed=None, options=None):
        if seed is not None or self._key is None:
            self._np_random, _ = gymnasium.utils.seeding.np_random(seed)
        keys = jax.random.split(_seed_key(self._np_random), self.num_envs + 1)
        self._key = keys[0]
        obs, self._state = self._reset(keys[1:], self.params)
        return _numpy(obs, self.num_envs), {}

    def step(self, actions):
        a = _checked_action(self, actions, "actions")
        keys = jax.random.split(self._key, self.num_envs + 1)
        self._key = keys[0]
        obs, self._state, reward, done, info = self._step(keys[1:], self._state,
                                                          jnp.asarray(a), self.params)
        info = _info(info)
        return (_numpy(obs, self.num_envs), np.asarray(reward, np.float64),
                info["terminated"].astype(bool), info["truncated"].astype(bool), info)
