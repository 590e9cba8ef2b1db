"""The plant: chassis + steering actuator + speed loop + sensors, one 150 Hz tick at a time.

Interface (gymnax-style, parameters as a pytree argument so one compile serves a vmap over
cars):

    state = init(params, pose, config)                   # pose = (x, y, psi[, v])
    state = step(params, state, command, key, config)    # command = Command(steer, speed)
    est   = observe(params, state, key, config)          # Estimate(x, y, psi, v, r, ax, ay)

Steering: the command enters a ring buffer of ``config.steer_delay_ticks`` (dead time; with
``config.steer_delay_traced`` the buffer's length and each car's own dead time
``params.steer_delay``, traced), then
an exact first-order lag ``delta += (1 - exp(-dt / steer_tau)) (delta_cmd - delta)`` whose
step is rate limited (``delta_rate_max dt``), then the angle limit. Speed loop (VESC-like):
``a_cmd = kp e + ki int(e)`` on the speed error, limited to ``[a_min, a_max]`` and to the power
limit ``a_max v_switch / v`` above ``v_switch`` (no drive past ``v_max``, no reverse from
braking), then a first-order lag ``accel_tau``. The chassis is integrated with RK4 sub-steps
holding both inputs. Sensors: mocap pose and speed, IMU yaw rate and accelerations, with
Gaussian noise from the explicit key, gyro/accelerometer biases, and a measurement delay of
``config.sensor_delay_ticks`` (a ring buffer in the state).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from rrjax.dynamics.vehicle import (VehicleConfig, VehicleParams, chassis_derivative, chassis_rates,
                                    rk4)
from rrjax.numerics import set_index, wrap_angle


class Command(NamedTuple):
    """Steering angle [rad] and speed [m/s] commands."""

    steer: jax.Array
    speed: jax.Array


class Estimate(NamedTuple):
    """What the stack sees: pose [m, rad], speed [m/s], yaw rate [rad/s], IMU accelerations
    (body frame) [m/s^2]."""

    x: jax.Array
    y: jax.Array
    psi: jax.Array
    v: jax.Array
    r: jax.Array
    ax: jax.Array
    ay: jax.Array


@struct.dataclass
class PlantState:
    q: jax.Array  # (6,) chassis [x, y, psi, vx, vy, r]
    delta: jax.Array  # steering angle [rad]
    steer_buffer: jax.Array  # (D,) delayed steering commands, oldest first
    accel: jax.Array  # delivered acceleration [m/s^2]
    speed_integral: jax.Array  # speed-loop integrator [m]
    imu: jax.Array  # (2,) body accelerations of the last tick [m/s^2]
    sensor_buffer: jax.Array  # (S, 7) delayed true measurements, oldest first
    t: jax.Array  # time [s]
    mj: jax.Array  # multibody car (model "mjx"): out-of-plane state (mjx_car.N_MJ,); else (0,)


def truth(state: PlantState):
    """The true measured quantities ``(7,)``: ``x, y, psi`` [m, m, rad], speed ``|v|`` [m/s],
    yaw rate [rad/s] and the IMU's ``ax, ay`` [m/s^2] (what the sensors see before noise)."""
    x, y, psi, vx, vy, r = (state.q[i] for i in range(6))
    return jnp.stack([x, y, psi, jnp.hypot(vx, vy), r, state.imu[0], state.imu[1]])


def init(params: VehicleParams, pose, config: VehicleConfig = VehicleConfig()) -> PlantState:
    """A car at rest (or at speed ``pose[3]``) at ``pose = (x, y, psi[, v])``."""
    pose = jnp.asarray(pose)
    if not jnp.issubdtype(pose.dtype, jnp.floating):
        pose = pose.astype(jnp.result_type(float))
    v = pose[3] if pose.shape[0] > 3 else 0.0 * pose[0]
    q = jnp.stack([pose[0], pose[1], pose[2], v, 0.0 * v, 0.0 * v])
    zero = 0.0 * v
    if config.model == "mjx":
        from rrjax.dynamics.mjx_car import init_mj

        mj = init_mj(params, q, zero, config.mjx)
    else:
        mj = jnp.zeros((0,), q.dtype)
    st = PlantState(q=q, delta=zero, steer_buffer=jnp.zeros((config.steer_delay_ticks,), q.dtype),
                    accel=zero, speed_integral=zero, imu=jnp.zeros((2,), q.dtype),
                    sensor_buffer=jnp.zeros((config.sensor_delay_ticks, 7), q.dtype), t=zero,
                    mj=mj)
    measured = truth(st)
    return st.replace(sensor_buffer=jnp.broadcast_to(measured, st.sensor_buffer.shape))


def with_steering(state: PlantState, delta, config: VehicleConfig = VehicleConfig()
                  ) -> PlantState:
    """The state with the steering already at ``delta`` (a flying start): the single-track
    angle, and for the multibody car its steering joints and servo filter states too."""
    delta = jnp.asarray(delta, state.q.dtype)
    st = state.replace(delta=delta)
    if config.model == "mjx":
        st = st.replace(mj=st.mj.at[14:16].set(delta).at[16:18].set(0.0).at[18:20].set(delta))
    return st


def _push(buffer, value):
    """Ring buffer (oldest first): returns (oldest, new buffer); empty buffer = no delay."""
    if buffer.shape[0] == 0:
        return value, buffer
    return buffer[0], jnp.concatenate([buffer[1:], value[None]], axis=0)


def _push_delayed(buffer, value, delay):
    """Ring buffer of the largest dead time ``D = len(buffer)`` (oldest first) read at a
    traced dead time ``delay`` [ticks] (rounded, clipped to ``[0, D]``; < 0: ``D``): returns
    (the value pushed ``delay`` ticks ago, new buffer). The read is a select, so at
    ``delay = D`` it returns exactly what :func:`_push` does."""
    D = buffer.shape[0]
    full = jnp.concatenate([buffer, value[None]], axis=0)
    d = jnp.where(delay < 0, D, jnp.clip(jnp.round(delay), 0, D))
    pick = jnp.arange(D + 1, dtype=full.dtype) == (D - d).astype(full.dtype)
    return jnp.sum(jnp.where(pick, full, 0.0)), full[1:]


def steering_actuator(params: VehicleParams, delta, delta_cmd, dt):
    """Exact first-order lag step, rate limit, angle limit."""
    alpha = 1.0 - jnp.exp(-dt / jnp.maximum(params.steer_tau, 1e-6))
    step = jnp.clip(alpha * (delta_cmd - delta), -params.delta_rate_max * dt,
                    params.delta_rate_max * dt)
    return jnp.clip(delta + step, -params.delta_max, params.delta_max)


def speed_loop(params: VehicleParams, vx, accel, integral, v_ref, dt):
    """PI speed loop with traction, power and brake limits, then the acceleration lag.

    Anti-windup by conditional integration: the integrator holds while the command is
    saturated and the error pushes further into the limit (a speed the car cannot reach, a
    straight at full power), so it never stores the error of a long saturated stretch and
    the car brakes when the reference drops (a VESC's speed PID clamps its integrator
    the same way)."""
    err = v_ref - vx
    fast = vx > params.v_switch
    a_hi = jnp.where(fast, params.a_max * params.v_switch / jnp.where(fast, vx, 1.0), params.a_max)
    a_hi = jnp.where(vx >= params.v_max, 0.0, a_hi)
    trial = integral + err * dt
    a_try = params.speed_kp * err + params.speed_ki * trial
    windup = ((a_try > a_hi) & (err > 0)) | ((a_try < params.a_min) & (err < 0))
    integral = jnp.where(windup, integral, trial)
    a_cmd = params.speed_kp * err + params.speed_ki * integral
    a_cmd = jnp.clip(a_cmd, params.a_min, a_hi)
    a_cmd = jnp.where((vx <= 0.0) & (a_cmd < 0.0), 0.0, a_cmd)  # braking does not reverse
    beta = 1.0 - jnp.exp(-dt / jnp.maximum(params.accel_tau, 1e-6))
    accel = accel + beta * (a_cmd - accel)
    return accel, integral


def _set_component(q, i: int, value):
    """``q`` with its component ``i`` (last axis) set. On a GPU one select
    (:func:`rrjax.numerics.set_index`: a scatter there is two kernel launches a tick); on the
    CPU the scatter, which ends the integrator's kernel: a car's state is the same to the bit
    in any batch (tests/dynamics/test_plant.py) only with that boundary, and a select fused
    into the integrator moved car 0 of a batch of 2 by one ulp."""
    if jax.default_backend() == "gpu":
        return set_index(q, i, value)
    return q.at[..., i].set(value)


def step(params: VehicleParams, state: PlantState, command: Command, key=None,
         config: VehicleConfig = VehicleConfig()) -> PlantState:
    """Advance one control tick ``config.dt``. ``key`` is unused (the plant is deterministic;
    noise enters in :func:`observe`); it is accepted for a uniform interface."""
    del key
    dt = config.dt
    steer = jnp.asarray(command.steer, state.q.dtype)
    if config.steer_delay_traced:
        delayed, steer_buffer = _push_delayed(state.steer_buffer, steer, params.steer_delay)
    else:
        delayed, steer_buffer = _push(state.steer_buffer, steer)
    accel, integral = speed_loop(params, state.q[3], state.accel, state.speed_integral,
                                 command.speed, dt)
    mj = state.mj
    if config.model == "mjx":
        from rrjax.dynamics.mjx_car import step_mjx

        q, mj, delta = step_mjx(params, state.q, state.mj, delayed, accel, config.mjx, dt)
    else:
        delta = steering_actuator(params, state.delta, delayed, dt)
        q = rk4(lambda z: chassis_derivative(params, config.model, z, delta, accel), state.q, dt,
                config.substeps)
    # Braking stops the car within the tick instead of reversing it.
    stopped = (accel < 0) & (state.q[3] >= 0) & (q[3] < 0)
    q = _set_component(q, 3, jnp.where(stopped, 0.0, q[3]))
    accel = jnp.where(stopped, 0.0, accel)
    if config.model == "mjx":
        # body-frame accelerations over the tick (heading frame, finite difference)
        dv = (q[3:5] - state.q[3:5]) / dt
        r_mid = 0.5 * (q[5] + state.q[5])
        imu = jnp.stack([dv[0] - 0.5 * (q[4] + state.q[4]) * r_mid,
                         dv[1] + 0.5 * (q[3] + state.q[3]) * r_mid])
    else:
        q = _set_component(q, 2, wrap_angle(q[..., 2]))
        qt = tuple(q[..., i] for i in range(6))
        dq = chassis_rates(params, config.model, qt, delta, accel)
        imu = jnp.stack([dq[3] - qt[4] * qt[5], dq[4] + qt[3] * qt[5]])  # body-frame accelerations
    # The buffer holds the measurements of the last D ticks before this one, oldest first.
    _, sensor_buffer = _push(state.sensor_buffer, truth(state))
    return state.replace(q=q, delta=delta, steer_buffer=steer_buffer, accel=accel,
                         speed_integral=integral, imu=imu, sensor_buffer=sensor_buffer,
                         t=state.t + dt, mj=mj)


def observe(params: VehicleParams, state: PlantState, key, config: VehicleConfig = VehicleConfig()
            ) -> Estimate:
    """The delayed, noisy estimate (mocap pose and speed, IMU yaw rate and accelerations)."""
    m = state.sensor_buffer[0] if config.sensor_delay_ticks > 0 else truth(state)
    noise = jax.random.normal(key, (7,), m.dtype)
    std = jnp.stack([params.pos_noise, params.pos_noise, params.yaw_noise, params.speed_noise,
                     params.gyro_noise, params.accel_noise, params.accel_noise])
    zero = jnp.zeros_like(params.gyro_bias)
    bias = jnp.stack([zero, zero, zero, zero, params.gyro_bias, params.accel_bias, params.accel_bias])
    z = m + std * noise + bias
    return Estimate(z[0], z[1], wrap_angle(z[2]), z[3], z[4], z[5], z[6])


def rollout(params: VehicleParams, state: PlantState, commands: Command,
            config: VehicleConfig = VehicleConfig()):
    """Open-loop rollout over a (T,) sequence of commands: returns (final state, (T, 6) q,
    (T,) delta, (T, 2) imu)."""

    def body(st, cmd):
        st = step(params, st, Command(*cmd), None, config)
        return st, (st.q, st.delta, st.imu)

    final, (qs, deltas, imus) = jax.lax.scan(body, state, (commands.steer, commands.speed))
    return final, qs, deltas, imus
