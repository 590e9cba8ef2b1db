"""rrjax as a functional environment (the gymnax / brax style): pure ``reset`` and ``step``
that ``jit`` and ``vmap``, with auto-reset inside batches.

One environment step is one 150 Hz tick of the closed loop (:func:`rrjax.stack.loop.tick`):
the plant with its actuators, the delayed and noisy sensors, the onboard computer's timing
where the car's config models it, and a base stack (any registered tracker, steering law and
speed source; default Pure Pursuit, kinematic steering, the raceline's speeds) whose commands
the action changes:

- ``action="steer_residual"`` (default): ``(a,)`` in [-1, 1], ``a * residual_max[0]`` [rad]
  added to the stack's steering;
- ``action="residual"``: ``(a, b)`` in [-1, 1]: ``a * residual_max[0]`` [rad] and
  ``b * residual_max[1]`` [m/s] added to both commands;
- ``action="full"``: ``(steer [rad], speed [m/s])`` replace them (f1tenth_gym's action
  layout; the base stack then only runs for the observation).

Each episode starts at a random point of the raceline (``random_start``) on a randomised car
(``randomize``: :func:`rrjax.dynamics.randomize.randomize`, the sweeps' spreads), at the
raceline's speed there. It ends on a crash (terminated: the car's footprint left the track)
or after ``max_steps`` steps (truncated). ``repeat``: ticks per step, the action held over
them (a policy at ``150 / repeat`` Hz; rewards summed).

Observations (``observation=``):

- ``"frenet"`` (default, for learning): :data:`FRENET_FIELDS`, a float vector of what the
  car's own sensors give (the estimate the next tick's stack sees): lateral offset and
  heading error to the raceline, speed, yaw rate, accelerations, the last commands, the
  raceline's curvature at :data:`PREVIEW_M` ahead, its speed here and 2 m ahead, and the
  distances to both bounds;
- ``"f1tenth"``: f1tenth_gym's dictionary from the true state (``scans`` from the simulated
  LiDAR, :mod:`rrjax.env.lidar`; ``poses_x``, ``poses_y``, ``poses_theta``,
  ``linear_vels_x``, ``linear_vels_y``, ``ang_vels_z``, ``collisions``, ``lap_times``,
  ``lap_counts``, each ``(1,)``; ``ego_idx``), plus ``frenet``.

Reward per step: ``progress - crash_penalty * crashed - rate_weight * steer_rate^2 * dt``:
the metres gained along the raceline, a penalty once on a crash, and the squared steering
rate [rad/s] of the commands sent, integrated over the tick.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from rrjax.dynamics import plant
from rrjax.dynamics.randomize import randomize as randomize_car
from rrjax.dynamics.vehicle import VehicleParams
from rrjax.env import lidar as lidar_mod
from rrjax.stack.config import StackParams
from rrjax.stack.loop import LoopState, init_state, tick
from rrjax.stack.metrics import lap_metrics

PREVIEW_M = (0.0, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0)
FRENET_FIELDS = (("n", "heading_error", "v", "yaw_rate", "ax", "ay", "steer_prev",
                  "speed_prev")
                 + tuple(f"kappa_{d:g}m" for d in PREVIEW_M)
                 + ("v_ref", "v_ref_2m", "margin_left", "margin_right"))
ACTIONS = ("steer_residual", "residual", "full")
OBSERVATIONS = ("frenet", "f1tenth")
F1TENTH_KEYS = ("scans", "poses_x", "poses_y", "poses_theta", "linear_vels_x",
                "linear_vels_y", "ang_vels_z", "collisions", "lap_times", "lap_counts")


class Box:
    """A box of ``shape`` between ``low`` and ``high`` (the gymnax / Gymnasium ``Box``:
    ``shape``, ``dtype``, ``low``, ``high``, ``sample(key)``, ``contains(x)``)."""

    def __init__(self, low, high, shape, dtype=jnp.float32):
        self.shape = tuple(shape)
        self.dtype = dtype
        self.low = np.broadcast_to(np.asarray(low, np.float32), self.shape).copy()
        self.high = np.broadcast_to(np.asarray(high, np.float32), self.shape).copy()

    def sample(self, key):
        lo = jnp.where(np.isfinite(self.low), self.low, -1.0)
        hi = jnp.where(np.isfinite(self.high), self.high, 1.0)
        return jax.random.uniform(key, self.shape, self.dtype, lo, hi)

    def contains(self, x) -> bool:
        x = jnp.asarray(x)
        return bool(x.shape == self.shape and jnp.all((x >= self.low) & (x <= self.high)))

    def __repr__(self):
        return f"Box({self.low.min()}, {self.high.max()}, {self.shape})"


@struct.dataclass
class EnvParams:
    """What a step reads that may change without recompiling: the base stack's parameters
    (its car is the nominal one; each episode randomises it), the reward weights."""

    stack: StackParams
    crash_penalty: jax.Array
    rate_weight: jax.Array
    max_steps_in_episode: int = struct.field(pytree_node=False, default=4500)


@struct.dataclass
class EnvState:
    loop: LoopState             # the closed loop (plant, stack state, laps, crash)
    vehicle: VehicleParams      # this episode's car
    steps: jax.Array            # ticks since the episode's start


class RoboRacerEnv:
    """The functional environment (see the module docstring). Build it from the user's words
    like :func:`rrjax.scenario.build` (``track``, ``stack``, ``ggv``, ``preset``, ...) or
    from a built ``scenario``; the reference is solved once (cached)."""

    def __init__(self, track="B", stack="pp-kinematic-raceline", *, ggv="nominal",
                 preset="paper", action="steer_residual", observation="frenet",
                 residual_max=(0.2, 1.0), repeat: int = 1, randomize=True, spreads=None,
                 random_start=True,
                 lidar: lidar_mod.LidarConfig | None = lidar_mod.LidarConfig(),
                 max_steps: int | None = None, laps: int = 2, crash_penalty: float = 10.0,
                 rate_weight: float = 0.02, scenario=None, **build_kw):
        if action not in ACTIONS:
            raise ValueError(f"RoboRacerEnv: action {action!r}: expected one of {ACTIONS}")
        if observation not in OBSERVATIONS:
            raise ValueError(f"RoboRacerEnv: observation {observation!r}: expected one of "
                             f"{OBSERVATIONS}")
        if observation == "f1tenth" and lidar is None:
            raise ValueError("RoboRacerEnv: the f1tenth observation needs a lidar "
                             "(LidarConfig)")
        if scenario is None:
            from rrjax.scenario import build, offline_precision

            offline_precision()
            scenario = build(track, stack, ggv, preset, laps=laps, **build_kw)
        self.scenario = scenario
        self.ref = scenario.ref
        self.cfg = scenario.config
        self.dtype = scenario.ref.line.s.dtype
        self.action_mode = action
        self.observation_mode = observation
        self.residual_max = tuple(float(x) for x in residual_max)
        need = {"steer_residual": 1, "residual": 2}.get(action, 0)
        if len(self.residual_max) < need:
            raise ValueError(f"RoboRacerEnv: residual_max {residual_max!r}: action {action!r} "
                             f"needs {need} bound(s) (steering [rad], speed [m/s])")
        if int(repeat) < 1:
            raise ValueError(f"RoboRacerEnv: repeat {repeat}: expected >= 1 tick per step")
        self.repeat = int(repeat)
        self.randomize = bool(randomize)
        self.spreads = spreads
        self.random_start = bool(random_start)
        self.lidar = lidar
        self.walls = None if lidar is None else lidar_mod.walls(self.ref.line, lidar, self.dtype)
        self.s_start = float(scenario.s0)
        self.max_steps = int(-(-scenario.n_ticks() // self.repeat) if max_steps is None
                             else max_steps)
        self._crash_penalty = crash_penalty
        self._rate_weight = rate_weight
        veh = scenario.vehicle
        self.steer_max = float(veh.delta_max)
        self.speed_max = float(veh.v_max)

    # ---------------------------------------------------------------- gymnax protocol
    @property
    def name(self) -> str:
        return "rrjax/RoboRacer-v0"

    @property
    def default_params(self) -> EnvParams:
        d = self.dtype
        return EnvParams(stack=self.scenario.params, crash_penalty=jnp.asarray(
            self._crash_penalty, d), rate_weight=jnp.asarray(self._rate_weight, d),
            max_steps_in_episode=self.max_steps)

    @property
    def num_actions(self) -> int:
        return self.action_space().shape[0]

    def action_space(self, params: EnvParams | None = None) -> Box:
        if self.action_mode == "full":
            return Box([-self.steer_max, 0.0], [self.steer_max, self.speed_max], (2,))
        n = 1 if self.action_mode == "steer_residual" else 2
        return Box(-1.0, 1.0, (n,))

    def observation_space(self, params: EnvParams | None = None):
        frenet = Box(-np.inf, np.inf, (len(FRENET_FIELDS),))
        if self.observation_mode == "frenet":
            return frenet
        one = lambda lo=-np.inf, hi=np.inf: Box(lo, hi, (1,))
        return {"scans": Box(self.lidar.range_min, self.lidar.range_max,
                             (1, self.lidar.beams)),
                "poses_x": one(), "poses_y": one(), "poses_theta": one(),
                "linear_vels_x": one(), "linear_vels_y": one(), "ang_vels_z": one(),
                "collisions": one(0.0, 1.0), "lap_times": one(0.0), "lap_counts": one(0.0),
                "frenet": frenet}

    def reset(self, key, params: EnvParams | None = None):
        """``(obs, state)`` of a new episode."""
        params = self.default_params if params is None else params
        state = self.reset_state(key, params)
        return self.observation(state, params), state

    def step(self, key, state: EnvState, action, params: EnvParams | None = None):
        """``(obs, state, reward, done, info)``; a done episode is reset in the same call
        (the returned ``obs`` and ``state`` are the new episode's; ``info`` and ``reward``
        the finished step's)."""
        params = self.default_params if params is None else params
        k_step, k_reset = jax.random.split(key)
        st, reward, done, info = self.step_state(k_step, state, action, params)
        fresh = self.reset_state(k_reset, params)
        st = jax.tree_util.tree_map(lambda a, b: jnp.where(done, a, b), fresh, st)
        return self.observation(st, params), st, reward, done, info

    # ---------------------------------------------------------------- the pieces
    def reset_state(self, key, params: EnvParams, s0=None) -> EnvState:
        """A new episode's state (random car and start where configured; ``s0``: this
        start [m] instead)."""
        k_car, k_s, k_loop = jax.random.split(key, 3)
        veh = params.stack.vehicle
        if self.randomize:
            veh = randomize_car(veh, k_car, self.spreads)
        if s0 is not None:
            s0 = jnp.asarray(s0, self.dtype)
        elif self.random_start:
            s0 = jax.random.uniform(k_s, (), self.dtype) * self.ref.line.length
        else:
            s0 = jnp.asarray(self.s_start, self.dtype)
        loop = init_state(self.ref, params.stack.replace(vehicle=veh), self.cfg, k_loop, s0)
        return EnvState(loop=loop, vehicle=veh, steps=jnp.asarray(0, jnp.int32))

    def _command(self, action):
        a = jnp.asarray(action, self.dtype).reshape(self.action_space().shape)
        a = jnp.clip(a, self.action_space().low, self.action_space().high)
        r = self.residual_max
        if self.action_mode == "steer_residual":
            return lambda steer, v: (steer + r[0] * a[0], v)
        if self.action_mode == "residual":
            return lambda steer, v: (steer + r[0] * a[0], v + r[1] * a[1])
        return lambda steer, v: (a[0] + 0.0 * steer, a[1] + 0.0 * v)

    def step_state(self, key, state: EnvState, action, params: EnvParams):
        """One step (``repeat`` ticks) without reset: ``(state, reward, done, info)``."""
        d = self.dtype
        p = params.stack.replace(vehicle=state.vehicle)
        command = self._command(action)
        dt = self.cfg.dt

        def one(carry, _):
            loop, reward = carry
            new, log = tick(self.ref, p, self.cfg, loop, replan=True, command=command)
            rate = (log.steer - loop.steer_prev) / dt
            crashed_now = new.crashed & ~loop.crashed
            reward = reward + ((new.progress - loop.progress)
                               - params.crash_penalty * crashed_now.astype(d)
                               - params.rate_weight * rate * rate * dt).astype(d)
            return (new, reward), (log, rate.astype(d))

        if self.repeat == 1:
            (new, reward), (log, rate) = one((state.loop, jnp.zeros((), d)), None)
        else:
            (new, reward), (logs, rates) = jax.lax.scan(one, (state.loop, jnp.zeros((), d)),
                                                        None, length=self.repeat)
            log = jax.tree_util.tree_map(lambda a: a[-1], logs)
            rate = jnp.sqrt(jnp.mean(rates * rates))
        steps = state.steps + 1
        terminated = new.crashed
        truncated = (steps >= params.max_steps_in_episode) & ~terminated
        done = terminated | truncated
        info = {"terminated": terminated, "truncated": truncated,
                "discount": 1.0 - terminated.astype(d), "progress": new.progress,
                "lap_count": self.lap_count(new), "deviation": log.n, "steer": log.steer,
                "speed_command": log.v_cmd, "speed": log.v, "steer_rate": rate,
                "crash_reason": new.crash_reason}
        return EnvState(loop=new, vehicle=state.vehicle, steps=steps), reward, done, info

    def drive(self, act=None, n_cars: int = 64, seed: int = 0, params: EnvParams | None = None
              ) -> dict:
        """Evaluate a policy: ``n_cars`` randomised cars (seed ``seed``; the nominal one alone
        without ``randomize``) from the standard start for the scenario's laps
        (``max_steps`` steps), ``act(obs) -> action`` (None: the base stack alone, a zero
        residual). Returns the crash rate, the share that completed every lap, and over
        those the last lap's time, mean deviation and RMS steering rate."""
        prm = self.default_params if params is None else params
        zero = jnp.zeros(self.action_space().shape, self.dtype)

        def one(key):
            st = self.reset_state(key, prm, self.s_start)

            def body(st, _):
                a = zero if act is None else act(self.observation(st, prm))
                return self.step_state(key, st, a, prm)[0], None
            st, _ = jax.lax.scan(body, st, None, length=self.max_steps)
            return lap_metrics(st.loop, self.cfg)

        m = jax.jit(jax.vmap(one))(jax.random.split(jax.random.PRNGKey(seed), n_cars))
        done = np.asarray(m["completed"]).all(-1)
        pick = lambda k: (float(np.asarray(m[k])[done][:, -1].mean()) if done.any() else None)
        return {"cars": n_cars, "crash_rate": float(np.asarray(m["crashed"]).any(-1).mean()),
                "completed": float(done.mean()), "lap_time_s": pick("lap_time_s"),
                "mean_dev_cm": pick("mean_dev_cm"), "rms_steer_rate": pick("rms_steer_rate")}

    def lap_count(self, loop: LoopState):
        """Laps completed since the episode's start."""
        return jnp.maximum(jnp.floor(loop.progress / self.ref.line.length), 0.0
                           ).astype(jnp.int32)

    def observation(self, state: EnvState, params: EnvParams | None = None):
        """The observation of ``state`` (:data:`FRENET_FIELDS`, or the f1tenth dict)."""
        params = self.default_params if params is None else params
        frenet = self.frenet(state, params)
        if self.observation_mode == "frenet":
            return frenet
        loop = state.loop
        q = loop.plant.q
        d = self.dtype
        one = lambda x: jnp.reshape(jnp.asarray(x, d), (1,))
        scan = lidar_mod.scan(self.walls, q[0], q[1], q[2], loop.s_true,
                              jax.random.fold_in(loop.key, 7), self.lidar)
        return {"scans": scan[None].astype(d), "poses_x": one(q[0]), "poses_y": one(q[1]),
                "poses_theta": one(q[2]), "linear_vels_x": one(q[3]),
                "linear_vels_y": one(q[4]), "ang_vels_z": one(q[5]),
                "collisions": one(loop.crashed.astype(d)),
                "lap_times": one(loop.tick.astype(d) * self.cfg.dt),
                "lap_counts": one(self.lap_count(loop).astype(d)), "frenet": frenet}

    def frenet(self, state: EnvState, params: EnvParams):
        """The compact observation (:data:`FRENET_FIELDS`) from the estimate the next
        tick's stack sees (the same sensor draw)."""
        loop, veh, d = state.loop, state.vehicle, self.dtype
        _, k_obs = jax.random.split(loop.key)
        est = plant.observe(veh, loop.plant, k_obs, self.cfg.vehicle)
        v = jnp.maximum(est.v, 0.0)
        line = self.ref.line
        fe = line.project_near(est.x, est.y, loop.s_est + v * self.cfg.dt, est.psi)
        kap = line.curvature(fe.s + jnp.asarray(PREVIEW_M, d))
        v_ref = params.stack.speed_scale * self.ref.speed(fe.s + jnp.asarray([0.0, 2.0], d))
        wl, wr = line.bounds_width(fe.s)
        head = jnp.stack([fe.n, fe.heading_error, est.v, est.r, est.ax, est.ay,
                          loop.steer_prev, loop.speed_prev])
        out = jnp.concatenate([head, kap, v_ref, jnp.stack([wl - fe.n, wr + fe.n])])
        return out.astype(d)
