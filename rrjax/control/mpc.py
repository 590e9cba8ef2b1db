"""A nonlinear path-tracking MPC as a component: the kinematic single-track model in Frenet
coordinates along the raceline, steering lag and dead time, input and rate limits, solved
with a fixed iteration count (so it batches, compiles once and differentiates).

Model (time step ``t_step``, ``N_STEPS`` steps: 1 s by default), from the *preview* state (the
car ``preview`` seconds on at its measured yaw rate: where the steering's dead time puts it
when this command starts to act, as Stanley's preview pose)::

    n'     = n + dt v_k sin(mu + beta)                       lateral offset [m], > 0 left
    mu'    = mu + dt v_k (cos(beta) tan(d) / L - kappa_k cos(mu + beta) / (1 - kappa_k n))
    d'     = d + (1 - exp(-dt / tau)) (u_k - d)              the steering servo's lag

of the centre of gravity (the point the estimate and the deviation refer to), its slip angle
``beta = atan(lr tan(d) / L)``;
``u_k`` the steering commands (the decision variables), ``d`` the wheels' angle (starting at
``atan(L r / v)``, the measured yaw rate's), ``v_k`` the offline profile's speed along the
horizon (no faster than the measured speed plus ``a_up`` t), ``kappa_k`` the raceline's
curvature there. Cost::

    sum_k q_n n_k^2 + q_mu mu_k^2 + r_ff (u_k - atan(L kappa_k))^2 + r_rate ((u_k - u_k-1) / dt)^2

subject to ``|u_k| <= delta_max`` and ``|u_k - u_k-1| <= rate_max dt`` (``u_-1`` the wheels'
angle now).

Solver: ``SQP_ITERS`` Gauss-Newton (real-time-iteration style) linearisations of the
single-shooting rollout (its sensitivities propagated in closed form), each QP solved by
``ADMM_ITERS`` iterations of OSQP's ADMM (Stellato et al. 2020: over-relaxed, the scaled
dual) with a fixed step ``rho`` scaled to the Hessian. 30 iterations at rho 0.03 put the
command that is sent (the first, clipped to its limits) within 1e-5 rad of the exact QP's
(quadprog) with and without active limits in ``tests/control/test_mpc.py``, and within
1.3e-3 rad at worst over ``benchmarks/mpc_solvers.py``'s 64 random states (43 far off the
line, limits active); the rest of the plan converges more slowly where limits are active
(rho 0.01 / 0.03 / 0.1 / 0.3 were measured: the smaller favour the unconstrained case, the
usual one on a lap, the larger the constrained). Why this and not a library: the car's runtime (``rrdeploy``, numpy
only) must reproduce the command to 1e-6 tick by tick, so the solver has to be a few lines
that can be written twice; measured against qpax and jaxopt's OSQP in
``benchmarks/mpc_solvers.py`` (see ``benchmarks/RESULTS.md``).

The horizon handed to FBGA is the predicted path's curvature ``tan(d_k) / L`` (the wheels'
angle at the measured yaw rate over the preview distance first), then the raceline.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from rrjax.components.tracker import TrackContext, Tracker, TrackOut, f64
from rrjax.control.tracking import CurvatureHorizon, measured_curvature

N_STEPS = 20        # the horizon's steps (x t_step = 1 s by default)
SQP_ITERS = 2       # Gauss-Newton linearisations
ADMM_ITERS = 30     # ADMM iterations per QP
SIGMA = 1e-6        # OSQP's proximal term
ALPHA = 1.6         # OSQP's over-relaxation
V_FLOOR = 0.3       # [m/s] the model's least speed
DEN_FLOOR = 0.1     # 1 - kappa n is floored here (the Frenet frame's singularity)
# The tracking stage's mean compute time on the car's computer, as a multiple of PP's
# (VehicleParams.compute_track, the paper's 0.5 ms): rrdeploy's MPC tracking stage measured
# 2.15 ms mean on this project's 2-core CPU, where PP + FBGA take 0.85 ms per step against the
# paper's 1.9 ms on the car (its computer 2.2x slower): 2.2 x 2.15 / 0.5 = 9.6
# (benchmarks/RESULTS.md, "The MPC"). With FBGA's 1.4 ms that is 6.2 ms of the 6.67 ms tick:
# the numpy MPC only just fits 150 Hz on the paper's computer, with frequent overruns.
COST_RATIO = 9.6


@struct.dataclass
class MPCParams:
    q_n: jax.Array        # [1/m^2] lateral offset weight
    q_mu: jax.Array       # [1/rad^2] heading error weight
    r_ff: jax.Array       # [1/rad^2] command's distance from the curvature feed-forward
    r_rate: jax.Array     # [s^2/rad^2] steering rate weight
    preview: jax.Array    # [s] dead time carried before the horizon starts
    t_step: jax.Array     # [s] the model's step
    steer_tau: jax.Array  # [s] the servo's first-order lag
    delta_max: jax.Array  # [rad] steering limit
    rate_max: jax.Array   # [rad/s] steering rate limit
    a_up: jax.Array       # [m/s^2] the horizon's speed rises no faster than this
    rho: jax.Array        # [1] ADMM step, relative to the Hessian's mean diagonal
    lr: jax.Array         # [m] the centre of gravity's distance from the rear axle

    @classmethod
    def make(cls, *, steer_tau, delta_max, rate_max, preview, q_n=30.0, q_mu=3.0, r_ff=0.3,
             r_rate=0.01, t_step=0.05, a_up=5.0, rho=0.03, lr=0.17):
        if not (q_n >= 0 and q_mu >= 0 and r_ff >= 0 and r_rate >= 0 and r_ff + r_rate > 0):
            raise ValueError("MPC weights must be >= 0 with r_ff + r_rate > 0, got "
                             f"q_n={q_n} q_mu={q_mu} r_ff={r_ff} r_rate={r_rate}")
        if not (t_step > 0 and steer_tau > 0 and delta_max > 0 and rate_max > 0
                and preview >= 0 and a_up > 0 and rho > 0 and lr >= 0):
            raise ValueError("MPC needs t_step, steer_tau, delta_max, rate_max, a_up, rho > 0 "
                             "and preview >= 0")
        return cls(*(f64(a) for a in (q_n, q_mu, r_ff, r_rate, preview, t_step, steer_tau,
                                      delta_max, rate_max, a_up, rho, lr)))

    @classmethod
    def for_car(cls, vehicle, cfg, **kw):
        """The car's servo (lag, limits) and dead time: the steering buffer's and the
        estimate's delay (``VehicleConfig.steer_delay_ticks + sensor_delay_ticks`` ticks)."""
        vc = cfg.vehicle
        delay = (vc.steer_delay_ticks + vc.sensor_delay_ticks) * vc.dt
        kw = {"preview": delay, **kw}
        return cls.make(steer_tau=float(vehicle.steer_tau), delta_max=float(vehicle.delta_max),
                        rate_max=float(vehicle.delta_rate_max), lr=float(vehicle.lr), **kw)


def _slip(c: MPCParams, L, d):
    """The centre of gravity's slip angle ``beta = atan(lr tan(d) / L)``, its derivative, and
    the yaw rate per speed ``cos(beta) tan(d) / L`` with its derivative."""
    tan_d = jnp.tan(d)
    k = c.lr / L
    beta = jnp.arctan(k * tan_d)
    sec2 = 1.0 + tan_d * tan_d
    beta_d = k * sec2 / (1.0 + k * k * tan_d * tan_d)
    cb, sb = jnp.cos(beta), jnp.sin(beta)
    return beta, beta_d, cb * tan_d / L, (cb * sec2 - sb * beta_d * tan_d) / L


def _rollout(c: MPCParams, L, x0, u, v, kap):
    """States ``(N + 1, 3)`` of the model under commands ``u (N,)`` and their sensitivities
    ``S (N + 1, 3, N)`` (``d x_k / d u``)."""
    dt = c.t_step
    a = 1.0 - jnp.exp(-dt / c.steer_tau)
    n_u = u.shape[0]
    eye = jnp.eye(n_u, dtype=u.dtype)

    def step(carry, k):
        x, S = carry
        n, mu, d = x[0], x[1], x[2]
        vk, kk, uk = v[k], kap[k], u[k]
        den_raw = 1.0 - kk * n
        ok = den_raw > DEN_FLOOR
        den = jnp.where(ok, den_raw, DEN_FLOOR)
        beta, beta_d, w, w_d = _slip(c, L, d)
        ct, st = jnp.cos(mu + beta), jnp.sin(mu + beta)
        x_new = jnp.stack([n + dt * vk * st,
                           mu + dt * vk * (w - kk * ct / den),
                           d + a * (uk - d)])
        zero = jnp.zeros_like(n)
        A = jnp.stack([
            jnp.stack([jnp.ones_like(n), dt * vk * ct, dt * vk * ct * beta_d]),
            jnp.stack([jnp.where(ok, -dt * vk * kk * kk * ct / (den * den), 0.0),
                       1.0 + dt * vk * kk * st / den,
                       dt * vk * (w_d + kk * st * beta_d / den)]),
            jnp.stack([zero, zero, 1.0 - a])])
        S_new = A @ S
        S_new = S_new.at[2].add(a * eye[k])
        return (x_new, S_new), (x_new, S_new)

    S0 = jnp.zeros((3, n_u), u.dtype)
    _, (xs, Ss) = jax.lax.scan(step, (x0, S0), jnp.arange(n_u))
    return (jnp.concatenate([x0[None], xs]), jnp.concatenate([S0[None], Ss]))


def _qp(c: MPCParams, xs, Ss, u_bar, u_ff, d0):
    """The Gauss-Newton QP about ``u_bar`` solved by fixed-count ADMM: the new commands."""
    n_u = u_bar.shape[0]
    dt = c.t_step
    dtype = u_bar.dtype
    Jn, Jm = Ss[1:, 0, :], Ss[1:, 1, :]                 # (N, N)
    rn = xs[1:, 0] - Jn @ u_bar
    rm = xs[1:, 1] - Jm @ u_bar
    q_n, q_mu = jnp.maximum(c.q_n, 0.0), jnp.maximum(c.q_mu, 0.0)
    r_ff, w_rate = jnp.maximum(c.r_ff, 0.0), jnp.maximum(c.r_rate, 0.0) / (dt * dt)
    eye = jnp.eye(n_u, dtype=dtype)
    D = eye - jnp.eye(n_u, k=-1, dtype=dtype)           # (D u)_0 = u_0, then u_k - u_k-1
    e0 = eye[0]
    H = q_n * Jn.T @ Jn + q_mu * Jm.T @ Jm + r_ff * eye + w_rate * D.T @ D
    g = q_n * Jn.T @ rn + q_mu * Jm.T @ rm - r_ff * u_ff - w_rate * d0 * (D.T @ e0)
    rho = c.rho * jnp.maximum(jnp.trace(H) / n_u, 1e-9)
    Minv = jnp.linalg.inv(H + SIGMA * eye + rho * (eye + D.T @ D))
    step = c.rate_max * dt
    lo = jnp.concatenate([-c.delta_max * jnp.ones(n_u, dtype), -step * jnp.ones(n_u, dtype)])
    hi = jnp.concatenate([c.delta_max * jnp.ones(n_u, dtype), step * jnp.ones(n_u, dtype)])
    lo, hi = lo.at[n_u].add(d0), hi.at[n_u].add(d0)
    C = jnp.concatenate([eye, D])
    P, b, K = SIGMA * Minv, -(Minv @ g), rho * (Minv @ C.T)

    def it(_, carry):            # ADMM in the scaled form (the dual divided by rho)
        u, z, yy = carry
        u_t = P @ u + b + K @ (z - yy)
        t = ALPHA * (C @ u_t) + (1.0 - ALPHA) * z + yy
        z_new = jnp.clip(t, lo, hi)
        return ALPHA * u_t + (1.0 - ALPHA) * u, z_new, t - z_new

    z0 = jnp.clip(C @ u_bar, lo, hi)
    u, _, _ = jax.lax.fori_loop(0, ADMM_ITERS, it, (u_bar, z0, jnp.zeros(2 * n_u, dtype)))
    return u


class MPC(Tracker):
    name = "mpc"
    tunable = ("q_n", "q_mu", "r_ff", "r_rate", "preview")
    msnn = False        # it steers by its own optimisation

    def init_params(self, vehicle, cfg):
        return MPCParams.for_car(vehicle, cfg)

    def track(self, ctx: TrackContext) -> TrackOut:
        est, p, ref, c = ctx.est, ctx.p, ctx.ref, ctx.own
        dtype = ctx.s_grid.dtype
        v = jnp.maximum(est.v, 0.0)
        L = p.wheelbase
        d0 = jnp.clip(jnp.arctan(L * measured_curvature(est.r, est.v)), -c.delta_max,
                      c.delta_max)
        tp = c.preview
        psi_p = est.psi + est.r * tp
        psi_m = est.psi + 0.5 * est.r * tp
        slip0 = _slip(c, L, d0)           # (beta, beta', yaw rate per speed, ...) now
        beta0 = slip0[0]
        xp = est.x + v * tp * jnp.cos(psi_m + beta0)
        yp = est.y + v * tp * jnp.sin(psi_m + beta0)
        ahead = v * tp
        fp = ref.line.project_near(xp, yp, ctx.s_est + ahead, psi_p)
        dt = c.t_step

        def speed(dist, k):
            vk = jnp.minimum(p.speed_scale * ref.speed(fp.s + dist),
                             jnp.maximum(v, V_FLOOR) + c.a_up * dt * k)
            vk = jnp.maximum(vk, V_FLOOR)
            return dist + dt * vk, (dist, vk)

        dist_end, (dist, vs) = jax.lax.scan(speed, jnp.zeros((), dtype),
                                            jnp.arange(N_STEPS, dtype=dtype))
        kap = ref.line.curvature(fp.s + dist)
        u_ff = jnp.clip(jnp.arctan(L * kap), -c.delta_max, c.delta_max)
        x0 = jnp.stack([fp.n, fp.heading_error, d0])
        u = u_ff
        for _ in range(SQP_ITERS):
            xs, Ss = _rollout(c, L, x0, u, vs, kap)
            u = jnp.clip(_qp(c, xs, Ss, u, u_ff, d0), -c.delta_max, c.delta_max)
        xs, _ = _rollout(c, L, x0, u, vs, kap)
        step = c.rate_max * dt
        delta = jnp.clip(u[0], jnp.maximum(-c.delta_max, d0 - step),
                         jnp.minimum(c.delta_max, d0 + step))
        # the horizon: the wheels' angle now over the preview, the predicted path, the raceline
        length = ahead + dist_end
        rho_path = _slip(c, L, xs[1:, 2])[2]
        s_rel = ctx.s_grid - ahead
        on_path = jnp.interp(s_rel, dist, rho_path)
        beyond = ref.line.curvature(fp.s + dist_end + jnp.maximum(s_rel - dist_end, 0.0))
        kappa = jnp.where(s_rel < 0.0, slip0[2],
                          jnp.where(ctx.s_grid < length, on_path, beyond))
        return TrackOut(CurvatureHorizon(ctx.s_grid, kappa, _slip(c, L, delta)[2], length), delta)

    def compute_means(self, vehicle, own):
        return COST_RATIO * vehicle.compute_track, vehicle.compute_fbga_pp

    def bundle_arrays(self, own) -> dict:
        return {f"mpc_{k}": getattr(own, k) for k in MPC_FIELDS}


MPC_FIELDS = ("q_n", "q_mu", "r_ff", "r_rate", "preview", "t_step", "steer_tau", "delta_max",
              "rate_max", "a_up", "rho", "lr")
