"""Vehicle models against published numbers and independent implementations: CommonRoad's
derivative test vectors (as in f1tenth_gym's DynamicsTest), its zero-initial-state cases,
f1tenth_gym's step (numpy re-implementation, float64), Magic-Formula force curves and
saturation, NaN-free gradients at low speed, parameter validation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rrjax.dynamics import Command, VehicleConfig, init, magic_formula, make_params, preset, rollout
from rrjax.dynamics.commonroad import CRParams, f1tenth_rollout, vehicle_dynamics_ks, vehicle_dynamics_st
from rrjax.dynamics.vehicle import rk4

G = 9.81
# CommonRoad's vehicle 1 (Ford Escort) in f1tenth_gym's DynamicsTest.
CR_TEST = CRParams(mu=1.0489, C_Sf=21.92 / 1.0489, C_Sr=21.92 / 1.0489, lf=0.3048 * 3.793293,
                   lr=0.3048 * 4.667707, h=0.3048 * 2.01355, m=4.4482216152605 / 0.3048 * 74.91452,
                   I=4.4482216152605 * 0.3048 * 1321.416, s_min=-1.066, s_max=1.066, sv_min=-0.4,
                   sv_max=0.4, v_min=-13.6, v_max=50.8, v_switch=7.319, a_max=11.5)
U = np.array([0.15, 0.63 * G])


def test_commonroad_derivative_test_vectors():
    f_ks_gt = [16.3475935934250209, 0.4819314886013121, 0.1500000000000000, 5.1464424102339752,
               0.2401426578627629]
    f_st_gt = [15.7213512030862397, 0.0925527979719355, 0.1500000000000000, 5.3536773276413925,
               0.0529001056654038, 0.6435589397748606, 0.0313297971641291]
    x_ks = np.array([3.9579422297936526, 0.0391650102771405, 0.0378491427211811,
                     16.3546957860883566, 0.0294717351052816])
    x_st = np.array([2.0233348142065677, 0.0041907137716636, 0.0197545248559617,
                     15.7216236334290116, 0.0025857914776859, 0.0529001056654038,
                     0.0033012170610298])
    np.testing.assert_allclose(np.asarray(vehicle_dynamics_ks(x_ks, U, CR_TEST)), f_ks_gt, atol=1e-14)
    np.testing.assert_allclose(np.asarray(vehicle_dynamics_st(x_st, U, CR_TEST)), f_st_gt, atol=1e-14)


def _integrate_cr(u, seconds=1.0, dt=1e-3):
    f = lambda x: vehicle_dynamics_st(x, jnp.asarray(u), CR_TEST)
    return jax.lax.fori_loop(0, int(round(seconds / dt)), lambda i, x: rk4(f, x, dt, 1), jnp.zeros(7))


@pytest.mark.parametrize("u, gt", [
    ([0.0, 0.0], [0.0] * 7),
    ([0.0, -0.7 * G], [-3.4335000000000013, 0, 0, -6.8670000000000018, 0, 0, 0]),
    ([0.15, 0.63 * G], [3.0731976046859715, 0.2869835398304389, 0.15, 6.1802999999999999,
                        0.1097747074946325, 0.3248268063223301, 0.0697547542798040]),
])
def test_commonroad_zero_initial_state_cases(u, gt):
    np.testing.assert_allclose(np.asarray(_integrate_cr(u)), gt, atol=1e-2)


def _numpy_f1tenth(p, x0, steer, speed, dt=0.01):
    """Independent float64 numpy transcription of f1tenth_gym's RaceCar.update_pose loop."""
    def st(x, u):
        sv, a = u
        if (x[2] <= p.s_min and sv <= 0) or (x[2] >= p.s_max and sv >= 0):
            sv = 0.0
        else:
            sv = min(max(sv, p.sv_min), p.sv_max)
        pos = p.a_max * p.v_switch / x[3] if x[3] > p.v_switch else p.a_max
        if (x[3] <= p.v_min and a <= 0) or (x[3] >= p.v_max and a >= 0):
            a = 0.0
        elif a <= -p.a_max:
            a = -p.a_max
        elif a >= pos:
            a = pos
        lf, lr, h, m, I, mu = p.lf, p.lr, p.h, p.m, p.I, p.mu
        L = lf + lr
        if abs(x[3]) < 0.5:
            return np.array([x[3] * np.cos(x[4]), x[3] * np.sin(x[4]), sv, a, x[3] / L * np.tan(x[2]),
                             a / L * np.tan(x[2]) + x[3] / (L * np.cos(x[2]) ** 2) * sv, 0.0])
        Ff, Fr = G * lr - a * h, G * lf + a * h
        return np.array([
            x[3] * np.cos(x[6] + x[4]), x[3] * np.sin(x[6] + x[4]), sv, a, x[5],
            -mu * m / (x[3] * I * L) * (lf**2 * p.C_Sf * Ff + lr**2 * p.C_Sr * Fr) * x[5]
            + mu * m / (I * L) * (lr * p.C_Sr * Fr - lf * p.C_Sf * Ff) * x[6]
            + mu * m / (I * L) * lf * p.C_Sf * Ff * x[2],
            (mu / (x[3] ** 2 * L) * (p.C_Sr * Fr * lr - p.C_Sf * Ff * lf) - 1) * x[5]
            - mu / (x[3] * L) * (p.C_Sr * Fr + p.C_Sf * Ff) * x[6]
            + mu / (x[3] * L) * (p.C_Sf * Ff) * x[2]])

    x, buf, out = np.array(x0, float), [], []
    for raw, spd in zip(steer, speed):
        if len(buf) < 2:
            s_app = 0.0
            buf = [raw] + buf
        else:
            s_app = buf[-1]
            buf = [raw] + buf[:-1]
        diff = s_app - x[2]
        sv = np.sign(diff) * p.sv_max if abs(diff) > 1e-4 else 0.0
        dv = spd - x[3]
        kp = 2.0 * p.a_max / p.v_max if dv > 0 else 2.0 * p.a_max / (-p.v_min)
        x = x + st(x, (sv, kp * dv)) * dt
        out.append(x.copy())
    return np.array(out)


def test_f1tenth_gym_step_parity_over_two_seconds():
    p = CRParams.f1tenth_gym()
    t = np.arange(200) * 0.01
    steer = 0.3 * np.sin(2.0 * t)
    speed = np.minimum(1.0 + 3.0 * t, 4.0)
    x0 = np.zeros(7)
    ref = _numpy_f1tenth(p, x0, steer, speed)
    got = np.asarray(f1tenth_rollout(p, x0, jnp.asarray(steer), jnp.asarray(speed)))
    np.testing.assert_allclose(got, ref, atol=1e-9)
    assert ref[-1, 3] > 3.0 and abs(ref[-1, 1]) > 0.1  # it really drove and turned


def test_magic_formula_curve_at_chosen_slips():
    B, C, D, E = 8.0, 1.6, 0.98, 0.3
    for a in (-0.3, -0.05, 0.0, 0.02, 0.1, 0.19, 0.5):
        ba = B * a
        expected = D * np.sin(C * np.arctan(ba - E * (ba - np.arctan(ba))))
        np.testing.assert_allclose(float(magic_formula(a, B, C, D, E)), expected, rtol=1e-12, atol=1e-15)
    # Peak D where C atan(B a) = pi/2 (E = 0).
    a_peak = np.tan(np.pi / (2 * C)) / B
    np.testing.assert_allclose(float(magic_formula(a_peak, B, C, D, 0.0)), D, rtol=1e-12)


def test_steady_cornering_saturates_near_mu_d_g():
    base, cfg = preset("paper")
    p = base.replace(a_max=jnp.asarray(30.0), v_switch=jnp.asarray(30.0), v_max=jnp.asarray(12.0))
    T = int(20.0 / cfg.dt)
    steers = jnp.linspace(0.1, 0.4, 4)
    st0 = jax.vmap(lambda _: init(p, jnp.array([0.0, 0.0, 0.0, 1.0]), cfg))(steers)
    cmd = Command(jnp.repeat(steers[:, None], T, 1), jnp.tile(jnp.linspace(1.0, 10.0, T), (4, 1)))
    _, _, _, imus = jax.jit(jax.vmap(lambda s, c: rollout(p, s, c, cfg)))(st0, cmd)
    ay = np.abs(np.asarray(imus[..., 1]))
    limit = float(p.mu * p.D_r * G)
    assert 0.85 * limit <= ay.max() <= 1.05 * limit


def test_gradients_are_finite_at_low_speed_in_reverse_mode():
    p, cfg = preset("paper")

    def loss(p, steer, v):
        st = init(p, jnp.stack([0.0, 0.0, 0.0, v]), cfg)
        cmds = Command(jnp.full(30, steer), jnp.full(30, v))
        final, qs, _, imu = rollout(p, st, cmds, cfg)
        return jnp.sum(qs ** 2) + jnp.sum(imu ** 2)

    grad = jax.vmap(jax.grad(loss, argnums=(0, 1, 2)), in_axes=(None, None, 0))
    grads = grad(p, 0.2, jnp.array([0.0, 0.3, 3.0]))  # at rest, in the blend, dynamic
    for leaf in jax.tree_util.tree_leaves(grads):
        assert np.all(np.isfinite(np.asarray(leaf)))


def test_kinematic_linear_and_mf_agree_at_low_lateral_acceleration():
    p, _ = preset("paper")
    outs = {}
    for model in ("kinematic", "linear", "mf"):
        cfg = VehicleConfig(model=model, steer_delay_ticks=0)
        st = init(p, jnp.array([0.0, 0.0, 0.0, 1.5]), cfg)
        _, qs, _, _ = rollout(p, st, Command(jnp.full(300, 0.05), jnp.full(300, 1.5)), cfg)
        outs[model] = np.asarray(qs[-1, :2])
    assert np.linalg.norm(outs["mf"] - outs["kinematic"]) < 0.05
    assert np.linalg.norm(outs["linear"] - outs["kinematic"]) < 0.1


@pytest.mark.parametrize("bad, match", [
    (dict(m=-1.0), "m must be > 0"),
    (dict(lf=0.0, lr=0.0), "wheelbase"),
    (dict(steer_tau=-0.1), "steer_tau"),
    (dict(a_min=1.0), "a_min"),
    (dict(mu=0.0), "mu must be > 0"),
])
def test_non_physical_parameters_are_rejected(bad, match):
    kw = dict(m=3.5, Iz=0.05, lf=0.16, lr=0.17)
    kw.update(bad)
    with pytest.raises(ValueError, match=match):
        make_params(**kw)
    with pytest.raises(ValueError, match="model"):
        VehicleConfig(model="bicycle")
