"""The MPC tracker (rrjax.control.mpc): its hand-written sensitivities against jax's autodiff,
its fixed-count ADMM against quadprog (Goldfarb-Idnani, a dense active-set QP solver nobody
here wrote) on QPs with active steering and rate limits, and a finite gradient of the command
in its weights."""

import numpy as np
import pytest

import jax
import jax.numpy as jnp

quadprog = pytest.importorskip("quadprog")

from rrjax.control import mpc  # noqa: E402

jax.config.update("jax_enable_x64", True)

L = 0.33


def _params(**kw):
    return mpc.MPCParams.make(steer_tau=0.09, delta_max=0.4, rate_max=4.0, preview=0.06, **kw)


def _problem(n0, mu0, d0, seed=0):
    rng = np.random.default_rng(seed)
    N = mpc.N_STEPS
    v = jnp.asarray(np.linspace(2.0, 4.0, N))
    kap = jnp.asarray(0.8 * np.sin(np.linspace(0, 3, N)) + 0.05 * rng.normal(size=N))
    u_ff = jnp.clip(jnp.arctan(L * kap), -0.4, 0.4)
    x0 = jnp.array([n0, mu0, d0])
    return x0, v, kap, u_ff


def test_sensitivities_match_autodiff():
    c = _params()
    x0, v, kap, u_ff = _problem(0.1, -0.2, 0.05)
    u = u_ff + 0.05 * jnp.cos(jnp.arange(mpc.N_STEPS))
    xs, Ss = mpc._rollout(c, L, x0, u, v, kap)
    J = jax.jacfwd(lambda w: mpc._rollout(c, L, x0, w, v, kap)[0])(u)    # (N+1, 3, N)
    np.testing.assert_allclose(np.asarray(Ss), np.asarray(J), rtol=1e-10, atol=1e-12)
    assert np.abs(np.asarray(Ss)[-1, 0]).max() > 1e-3          # the offset really responds


def _quadprog(c, xs, Ss, u_bar, u_ff, d0):
    """The same Gauss-Newton QP, solved exactly by quadprog."""
    N = mpc.N_STEPS
    dt = float(c.t_step)
    Jn, Jm = np.asarray(Ss)[1:, 0], np.asarray(Ss)[1:, 1]
    xs, u_bar, u_ff = np.asarray(xs), np.asarray(u_bar), np.asarray(u_ff)
    rn, rm = xs[1:, 0] - Jn @ u_bar, xs[1:, 1] - Jm @ u_bar
    D = np.eye(N) - np.eye(N, k=-1)
    w = float(c.r_rate) / dt ** 2
    H = float(c.q_n) * Jn.T @ Jn + float(c.q_mu) * Jm.T @ Jm + float(c.r_ff) * np.eye(N) \
        + w * D.T @ D
    g = float(c.q_n) * Jn.T @ rn + float(c.q_mu) * Jm.T @ rm - float(c.r_ff) * u_ff \
        - w * d0 * D[0]
    step = float(c.rate_max) * dt
    dmax = float(c.delta_max)
    e0 = np.zeros(N)
    e0[0] = d0
    # C^T x >= b: u >= -dmax, -u >= -dmax, D u >= e0 - step, -D u >= -(e0 + step)
    Cm = np.hstack([np.eye(N), -np.eye(N), D.T, -D.T])
    b = np.concatenate([-dmax * np.ones(N), -dmax * np.ones(N), e0 - step, -(e0 + step)])
    return quadprog.solve_qp(H, -g, Cm, b, 0)[0]


@pytest.mark.parametrize("n0,mu0,d0", [(0.02, 0.01, 0.1), (0.6, 0.3, 0.0), (-0.5, -0.4, 0.3)])
def test_admm_matches_quadprog(monkeypatch, n0, mu0, d0):
    """Far off the line the steering limit and the first step's rate limit are active. The
    fixed 30 iterations put the command that is sent (the first, clipped to its limits as
    ``MPC.track`` does) within 1e-5 rad of the exact QP's; the rest of the plan converges
    more slowly where limits are active, and more iterations reach the exact solution."""
    c = _params()
    x0, v, kap, u_ff = _problem(n0, mu0, d0)
    xs, Ss = mpc._rollout(c, L, x0, u_ff, v, kap)
    exact = _quadprog(c, xs, Ss, u_ff, u_ff, d0)
    u30 = np.asarray(mpc._qp(c, xs, Ss, u_ff, u_ff, jnp.asarray(d0)))
    active = np.isclose(np.abs(exact), 0.4, atol=1e-9).sum() + \
        np.isclose(np.abs(exact[0] - d0), 0.2, atol=1e-9)
    if n0 != 0.02:
        assert active > 0                  # the case really has limits active
    sent = np.clip(u30[0], max(-0.4, d0 - 0.2), min(0.4, d0 + 0.2))
    assert abs(sent - exact[0]) < 1e-5, (u30[0], exact[0])
    # the iteration itself converges to the exact solution (a larger step for speed)
    monkeypatch.setattr(mpc, "ADMM_ITERS", 3000)
    u_long = np.asarray(mpc._qp(c.replace(rho=jnp.asarray(0.3)), xs, Ss, u_ff, u_ff,
                                jnp.asarray(d0)))
    np.testing.assert_allclose(u_long, exact, atol=1e-6)


def test_first_command_has_a_finite_gradient_in_every_weight():
    x0, v, kap, u_ff = _problem(0.1, 0.05, 0.1)

    def first(w):
        c = _params().replace(q_n=w[0], q_mu=w[1], r_ff=w[2], r_rate=w[3])
        xs, Ss = mpc._rollout(c, L, x0, u_ff, v, kap)
        return mpc._qp(c, xs, Ss, u_ff, u_ff, jnp.asarray(0.1))[0]

    w = jnp.array([30.0, 3.0, 0.3, 0.01])
    g = np.asarray(jax.grad(first)(w))
    assert np.all(np.isfinite(g)) and np.all(g != 0)
    h = 1e-4 * np.asarray(w)
    fd = [(float(first(w.at[i].add(h[i]))) - float(first(w.at[i].add(-h[i])))) / (2 * h[i])
          for i in range(4)]
    np.testing.assert_allclose(g, fd, rtol=1e-3, atol=1e-9)
