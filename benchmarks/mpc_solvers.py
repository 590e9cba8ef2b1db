"""The MPC tracker's QP solver against the JAX QP libraries that could replace it.

    python benchmarks/mpc_solvers.py [--batch 1024] [--cases 64]

The QPs are the MPC's own Gauss-Newton QPs (rrjax.control.mpc: 20 steering commands, box and
rate limits, 40 inequality rows) at random states around a curved reference: a third near the
line (no limit active), the rest far off it (steering and rate limits active). Each solver is
timed jitted and vmapped at batch 1 and ``--batch`` (the closed loop's shape), and checked
against quadprog's exact solution (Goldfarb-Idnani active set) in the command that is sent (the
first, clipped to its limits) and in the whole plan.

- rrjax: ``mpc._qp``, OSQP's ADMM with a fixed 30 iterations (unrolled; a numpy twin in
  rrdeploy repeats it to 1e-6);
- qpax (``pip install qpax``): a primal-dual interior point method, differentiable by
  implicit differentiation (its own ``while`` loop to a tolerance);
- jaxopt BoxOSQP (``pip install jaxopt``): OSQP with adaptive rho and a termination test.

A peer that is not installed is reported as such.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import rrjax  # noqa: E402
rrjax.use_fast_cpu_reductions()  # the rrjax command's XLA setting (rrjax/_xla.py)
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

jax.config.update("jax_enable_x64", True)

from rrjax.control import mpc  # noqa: E402

L = 0.33
N = mpc.N_STEPS


def _params():
    return mpc.MPCParams.make(steer_tau=0.09, delta_max=0.4, rate_max=4.0, preview=0.06)


def _cases(n, seed=0):
    rng = np.random.default_rng(seed)
    near = np.arange(n) < n // 3
    n0 = np.where(near, rng.normal(0, 0.02, n), rng.uniform(-0.6, 0.6, n))
    mu0 = np.where(near, rng.normal(0, 0.02, n), rng.uniform(-0.4, 0.4, n))
    d0 = rng.uniform(-0.3, 0.3, n)
    v = np.linspace(2.0, 4.0, N)[None] * rng.uniform(0.7, 1.3, (n, 1))
    kap = 0.8 * np.sin(np.linspace(0, 3, N)[None] + rng.uniform(0, 6, (n, 1)))
    return (jnp.asarray(np.stack([n0, mu0, d0], 1)), jnp.asarray(v), jnp.asarray(kap),
            jnp.asarray(d0))


def _qp_data(c, x0, v, kap, d0):
    """One case's (xs, Ss, u_bar, u_ff) and its QP in the libraries' form."""
    u_ff = jnp.clip(jnp.arctan(L * kap), -c.delta_max, c.delta_max)
    xs, Ss = mpc._rollout(c, L, x0, u_ff, v, kap)
    dt = c.t_step
    Jn, Jm = Ss[1:, 0], Ss[1:, 1]
    rn, rm = xs[1:, 0] - Jn @ u_ff, xs[1:, 1] - Jm @ u_ff
    D = jnp.eye(N) - jnp.eye(N, k=-1)
    w = c.r_rate / dt ** 2
    H = c.q_n * Jn.T @ Jn + c.q_mu * Jm.T @ Jm + c.r_ff * jnp.eye(N) + w * D.T @ D
    g = c.q_n * Jn.T @ rn + c.q_mu * Jm.T @ rm - c.r_ff * u_ff - w * d0 * D[0]
    step = c.rate_max * dt
    lo = jnp.concatenate([-c.delta_max * jnp.ones(N), -step * jnp.ones(N)]).at[N].add(d0)
    hi = jnp.concatenate([c.delta_max * jnp.ones(N), step * jnp.ones(N)]).at[N].add(d0)
    Cm = jnp.concatenate([jnp.eye(N), D])
    return xs, Ss, u_ff, H, g, Cm, lo, hi


def _quadprog(H, g, Cm, lo, hi):
    import quadprog

    Cm, lo, hi = np.array(Cm), np.array(lo), np.array(hi)
    A = np.hstack([Cm.T, -Cm.T])
    b = np.concatenate([lo, -hi])
    return quadprog.solve_qp(np.array(H), -np.array(g), A, b, 0)[0]


def _solvers(c):
    out = {}

    def ours(x0, v, kap, d0):
        xs, Ss, u_ff, *_ = _qp_data(c, x0, v, kap, d0)
        return mpc._qp(c, xs, Ss, u_ff, u_ff, d0)

    out["rrjax ADMM x30 (fixed)"] = ours
    try:
        import qpax

        def qp_ip(x0, v, kap, d0):
            *_, H, g, Cm, lo, hi = _qp_data(c, x0, v, kap, d0)
            G = jnp.concatenate([Cm, -Cm])
            h = jnp.concatenate([hi, -lo])
            return qpax.solve_qp(H, g, jnp.zeros((0, N)), jnp.zeros(0), G, h)[0]

        out["qpax interior point"] = qp_ip
    except ImportError:
        print("qpax: not installed (pip install qpax)")
    try:
        from jaxopt import BoxOSQP

        solver = BoxOSQP(tol=1e-6, maxiter=4000)

        def qp_osqp(x0, v, kap, d0):
            *_, H, g, Cm, lo, hi = _qp_data(c, x0, v, kap, d0)
            return solver.run(params_obj=(H, g), params_eq=Cm,
                              params_ineq=(lo, hi)).params.primal[0]

        out["jaxopt BoxOSQP (tol 1e-6)"] = qp_osqp
    except ImportError:
        print("jaxopt: not installed (pip install jaxopt)")
    return out


def _time(f, args, reps=5):
    jax.block_until_ready(f(*args))
    best = np.inf
    for _ in range(reps):
        t = time.perf_counter()
        jax.block_until_ready(f(*args))
        best = min(best, time.perf_counter() - t)
    return best


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--cases", type=int, default=64)
    a = ap.parse_args(argv)
    c = _params()
    x0, v, kap, d0 = _cases(a.cases)
    exact = []
    for i in range(a.cases):
        *_, H, g, Cm, lo, hi = _qp_data(c, x0[i], v[i], kap[i], d0[i])
        exact.append(_quadprog(H, g, Cm, lo, hi))
    exact = np.array(exact)
    step = float(c.rate_max * c.t_step)
    lo0 = np.maximum(-0.4, np.asarray(d0) - step)
    hi0 = np.minimum(0.4, np.asarray(d0) + step)
    big = _cases(a.batch, seed=1)
    rows = []
    for name, f in _solvers(c).items():
        fb = jax.jit(jax.vmap(f))
        u = np.asarray(fb(x0, v, kap, d0))
        sent = np.clip(u[:, 0], lo0, hi0)
        e_sent = np.abs(sent - exact[:, 0]).max()
        e_plan = np.abs(u - exact).max()
        t1 = _time(fb, tuple(q[:1] for q in (x0, v, kap, d0)))
        tb = _time(fb, big)
        rows.append((name, e_sent, e_plan, t1, tb))
    base = rows[0]
    print(f"\nMPC QPs: {N} commands, {2 * N} inequality rows, float64, CPU "
          f"({jax.devices()[0].device_kind}); {a.cases} accuracy cases, batch {a.batch}\n")
    print("| solver | max err sent command [rad] | max err plan [rad] | batch 1 [ms] | "
          f"batch {a.batch} [ms] | batch {a.batch} vs rrjax |")
    print("|---|---:|---:|---:|---:|---:|")
    for name, es, ep, t1, tb in rows:
        print(f"| {name} | {es:.1e} | {ep:.1e} | {t1 * 1e3:.3f} | {tb * 1e3:.1f} | "
              f"{tb / base[4]:.2f}x |")


if __name__ == "__main__":
    main()
