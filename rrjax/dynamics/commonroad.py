"""The CommonRoad / f1tenth_gym single-track models, for parity (state layout as theirs).

State ``x = [x, y, delta, v, psi, r, beta]`` (ST) or its first five entries (KS); input
``u = [steering velocity, longitudinal acceleration]``. The input constraints
(``steering_constraint``, ``accl_constraints``) and the switch to the kinematic model below
``|v| < 0.5`` m/s are theirs, written branch-free (the unselected branch is guarded, so
values and gradients stay finite at ``v = 0``). Parameters are a :class:`CRParams` pytree
with CommonRoad's names.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

G = 9.81


@struct.dataclass
class CRParams:
    mu: float
    C_Sf: float
    C_Sr: float
    lf: float
    lr: float
    h: float
    m: float
    I: float
    s_min: float
    s_max: float
    sv_min: float
    sv_max: float
    v_switch: float
    a_max: float
    v_min: float
    v_max: float

    @classmethod
    def f1tenth_gym(cls):
        """f1tenth_gym's default car (its ``F110Env`` params)."""
        return cls(mu=1.0489, C_Sf=4.718, C_Sr=5.4562, lf=0.15875, lr=0.17145, h=0.074,
                   m=3.74, I=0.04712, s_min=-0.4189, s_max=0.4189, sv_min=-3.2, sv_max=3.2,
                   v_switch=7.319, a_max=9.51, v_min=-5.0, v_max=20.0)


def steering_constraint(delta, sv, p: CRParams):
    at_limit = ((delta <= p.s_min) & (sv <= 0)) | ((delta >= p.s_max) & (sv >= 0))
    return jnp.where(at_limit, 0.0, jnp.clip(sv, p.sv_min, p.sv_max))


def accl_constraints(v, a, p: CRParams):
    pos_ok = v > p.v_switch
    pos_limit = jnp.where(pos_ok, p.a_max * p.v_switch / jnp.where(pos_ok, v, 1.0), p.a_max)
    at_limit = ((v <= p.v_min) & (a <= 0)) | ((v >= p.v_max) & (a >= 0))
    return jnp.where(at_limit, 0.0, jnp.where(a <= -p.a_max, -p.a_max, jnp.minimum(a, pos_limit)))


def vehicle_dynamics_ks(x, u_init, p: CRParams):
    """Kinematic single track, ``x = [x, y, delta, v, psi]``."""
    u0 = steering_constraint(x[2], u_init[0], p)
    u1 = accl_constraints(x[3], u_init[1], p)
    lwb = p.lf + p.lr
    return jnp.stack([x[3] * jnp.cos(x[4]), x[3] * jnp.sin(x[4]), u0, u1,
                      x[3] / lwb * jnp.tan(x[2])])


def vehicle_dynamics_st(x, u_init, p: CRParams):
    """Dynamic single track with linear tyres, ``x = [x, y, delta, v, psi, r, beta]``."""
    u0 = steering_constraint(x[2], u_init[0], p)
    u1 = accl_constraints(x[3], u_init[1], p)
    lf, lr, h, m, I, mu = p.lf, p.lr, p.h, p.m, p.I, p.mu
    lwb = lf + lr
    kin = jnp.abs(x[3]) < 0.5
    v = jnp.where(kin, 1.0, x[3])  # guarded: the dynamic branch divides by v
    f_ks = vehicle_dynamics_ks(x[:5], jnp.stack([u0, u1]), p)
    f_kin = jnp.concatenate([f_ks, jnp.stack([
        u1 / lwb * jnp.tan(x[2]) + x[3] / (lwb * jnp.cos(x[2]) ** 2) * u0, 0.0 * u0])])
    Ff = G * lr - u1 * h
    Fr = G * lf + u1 * h
    f_dyn = jnp.stack([
        x[3] * jnp.cos(x[6] + x[4]),
        x[3] * jnp.sin(x[6] + x[4]),
        u0,
        u1,
        x[5],
        -mu * m / (v * I * lwb) * (lf**2 * p.C_Sf * Ff + lr**2 * p.C_Sr * Fr) * x[5]
        + mu * m / (I * lwb) * (lr * p.C_Sr * Fr - lf * p.C_Sf * Ff) * x[6]
        + mu * m / (I * lwb) * lf * p.C_Sf * Ff * x[2],
        (mu / (v**2 * lwb) * (p.C_Sr * Fr * lr - p.C_Sf * Ff * lf) - 1) * x[5]
        - mu / (v * lwb) * (p.C_Sr * Fr + p.C_Sf * Ff) * x[6]
        + mu / (v * lwb) * (p.C_Sf * Ff) * x[2],
    ])
    return jnp.where(kin, f_kin, f_dyn)


def f1tenth_pid(speed, steer, v, delta, p: CRParams):
    """f1tenth_gym's ``pid``: bang-bang steering velocity, P speed control (per direction)."""
    diff = steer - delta
    sv = jnp.where(jnp.abs(diff) > 1e-4, jnp.sign(diff) * p.sv_max, 0.0)
    dv = speed - v
    kp_fwd = jnp.where(dv > 0, 2.0 * p.a_max / p.v_max, 2.0 * p.a_max / -p.v_min)
    kp_bwd = jnp.where(dv > 0, 2.0 * p.a_max / p.v_max, 2.0 * p.a_max / -p.v_min)
    return jnp.where(v > 0, kp_fwd, kp_bwd) * dv, sv


def f1tenth_rollout(p: CRParams, x0, steer_cmd, speed_cmd, dt=0.01, buffer_size=2):
    """f1tenth_gym's ``RaceCar.update_pose`` loop: the steering command is applied
    ``buffer_size`` steps late (0 until the buffer fills), ``pid`` gives (accel, steering
    velocity), and the ST model is integrated by explicit Euler with step ``dt``.
    Returns the (T, 7) states after each step."""

    def body(carry, cmd):
        x, buf, n = carry
        raw_steer, speed = cmd
        full = n >= buffer_size
        steer = jnp.where(full, buf[-1], 0.0)
        buf = jnp.concatenate([raw_steer[None], buf[:-1]])  # newest first, as f1tenth_gym
        accl, sv = f1tenth_pid(speed, steer, x[3], x[2], p)
        x = x + vehicle_dynamics_st(x, jnp.stack([sv, accl]), p) * dt
        return (x, buf, n + 1), x

    buf0 = jnp.zeros((buffer_size,), jnp.asarray(x0).dtype)
    _, xs = jax.lax.scan(body, (jnp.asarray(x0), buf0, 0), (steer_cmd, speed_cmd))
    return xs
