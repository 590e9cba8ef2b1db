"""The plant interface: steering dead time, exact lag and limits, the speed loop's limits,
delayed noisy sensors from explicit keys, vmap over randomised cars, the plant report."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rrjax.dynamics import Command, VehicleConfig, init, observe, preset, rollout, step
from rrjax.dynamics.vehicle import make_params


def test_steering_dead_time_is_exactly_the_buffer_length_then_an_exact_first_order_lag():
    p, _ = preset("paper")
    p = p.replace(delta_rate_max=jnp.asarray(100.0))
    cfg = VehicleConfig(steer_delay_ticks=5)
    st = init(p, jnp.array([0.0, 0.0, 0.0, 1.0]), cfg)
    _, _, deltas, _ = rollout(p, st, Command(jnp.full(20, 0.1), jnp.full(20, 1.0)), cfg)
    d = np.asarray(deltas)
    assert np.all(d[:5] == 0.0) and d[5] > 0
    alpha = 1 - np.exp(-cfg.dt / float(p.steer_tau))
    expected = 0.1 * (1 - (1 - alpha) ** np.arange(1, 16))
    np.testing.assert_allclose(d[5:], expected, rtol=1e-10)


def test_traced_dead_times_in_one_batch_equal_each_static_buffer():
    """steer_delay_traced: cars of dead times 0-6 ticks share a buffer of 6, each reading its
    own, and each equals the static buffer of its length bit for bit (the read is a
    select); a negative steer_delay means the buffer's length, a larger one is clipped."""
    p, _ = preset("paper")
    traced = VehicleConfig(steer_delay_ticks=6, steer_delay_traced=True)
    st = init(p, jnp.array([0.0, 0.0, 0.0, 2.0]), traced)
    t = jnp.arange(60) / 150.0
    cmd = Command(0.1 + 0.2 * jnp.sin(9.0 * t), 2.0 + jnp.sin(3.0 * t))
    delays = jnp.array([0.0, 1.0, 3.0, 6.0, -1.0, 9.0])
    cars = jax.vmap(lambda d: p.replace(steer_delay=d))(delays)
    q_b, d_b = jax.vmap(lambda c: rollout(c, st, cmd, traced)[1:3])(cars)
    for i, ticks in enumerate([0, 1, 3, 6, 6, 6]):
        cfg = VehicleConfig(steer_delay_ticks=ticks)
        _, q, d, _ = rollout(p, init(p, jnp.array([0.0, 0.0, 0.0, 2.0]), cfg), cmd, cfg)
        np.testing.assert_array_equal(np.asarray(d_b[i]), np.asarray(d), err_msg=str(ticks))
        np.testing.assert_allclose(np.asarray(q_b[i]), np.asarray(q), rtol=1e-6, atol=1e-7)
    assert np.all(np.asarray(d_b[2])[:3] == 0.0) and np.asarray(d_b[2])[3] != 0.0
    with pytest.raises(ValueError, match="steer_delay"):
        make_params(m=3.5, Iz=0.05, lf=0.16, lr=0.17, steer_delay=float("nan"))


def test_steering_rate_and_angle_limits():
    p, cfg = preset("paper")
    p = p.replace(steer_tau=jnp.asarray(1e-6))
    st = init(p, jnp.zeros(3), VehicleConfig(steer_delay_ticks=0))
    _, _, d, _ = rollout(p, st, Command(jnp.full(100, 1.0), jnp.zeros(100)), VehicleConfig(steer_delay_ticks=0))
    d = np.asarray(d)
    assert np.all(np.diff(d) <= float(p.delta_rate_max) * cfg.dt + 1e-12)
    assert d.max() <= float(p.delta_max) + 1e-12


def test_speed_loop_respects_traction_power_and_brake_limits():
    p, cfg = preset("paper")
    p = p.replace(accel_tau=jnp.asarray(1e-6))  # limits on the command itself, no lag
    st = init(p, jnp.zeros(3), cfg)
    _, qs, _, imu = rollout(p, st, Command(jnp.zeros(900), jnp.full(900, 10.0)), cfg)
    v = np.asarray(qs[:, 3])
    a = np.asarray(imu[:, 0])
    assert a.max() <= float(p.a_max) + 1e-6
    # The limit applies at the speed where the tick starts (the previous tick's end).
    v_start, a_next = v[:-1], a[1:]
    fast = v_start > float(p.v_switch) + 0.1
    assert np.all(a_next[fast] <= float(p.a_max * p.v_switch) / v_start[fast] + 1e-6)
    assert v.max() <= float(p.v_max) * 1.05
    st = init(p, jnp.array([0.0, 0.0, 0.0, 4.0]), cfg)
    _, qs, _, imu = rollout(p, st, Command(jnp.zeros(600), jnp.zeros(600)), cfg)
    assert np.asarray(imu[:, 0]).min() >= float(p.a_min) - 1e-6
    assert np.asarray(qs[:, 3]).min() >= -1e-6  # braking does not reverse the car


def test_sensors_are_delayed_noisy_and_reproducible_from_keys():
    p, cfg = preset("paper")
    st = init(p, jnp.array([1.0, 2.0, 0.3, 2.0]), cfg)
    st2 = step(p, st, Command(0.1, 2.0), None, cfg)
    key = jax.random.PRNGKey(0)
    e1, e2 = observe(p, st2, key, cfg), observe(p, st2, key, cfg)
    assert all(float(a) == float(b) for a, b in zip(e1, e2))
    e3 = observe(p, st2, jax.random.PRNGKey(1), cfg)
    assert float(e3.x) != float(e1.x)
    quiet = p.replace(pos_noise=jnp.asarray(0.0), yaw_noise=jnp.asarray(0.0),
                      speed_noise=jnp.asarray(0.0), gyro_noise=jnp.asarray(0.0),
                      accel_noise=jnp.asarray(0.0))
    e = observe(quiet, st2, key, cfg)  # one tick of delay: the state before the step
    np.testing.assert_allclose([float(e.x), float(e.y)], [float(st2.sensor_buffer[0, 0]),
                                                          float(st2.sensor_buffer[0, 1])])
    assert abs(float(e.x) - float(st2.q[0])) > 1e-4


def test_vmap_over_randomised_cars_equals_one_at_a_time():
    p, cfg = preset("paper")
    grips = jnp.array([0.8, 1.0, 1.2])
    cars = jax.vmap(lambda g: p.replace(mu=g))(grips)
    st = init(p, jnp.array([0.0, 0.0, 0.0, 2.0]), cfg)
    cmd = Command(jnp.full(100, 0.3), jnp.full(100, 3.0))
    batched = jax.vmap(lambda c: rollout(c, st, cmd, cfg)[1][-1])(cars)
    for i, g in enumerate(grips):
        one = rollout(p.replace(mu=g), st, cmd, cfg)[1][-1]
        np.testing.assert_allclose(np.asarray(batched[i]), np.asarray(one), rtol=1e-10, atol=1e-12)


def test_plant_report_of_the_paper_preset(tmp_path):
    from rrjax import cli

    assert cli.main(["plant", "report", "--preset", "paper", "--out", str(tmp_path)]) == 0
    rep = json.loads((tmp_path / "plant_report.json").read_text())
    assert 8.0 <= rep["max_ay_mps2"] <= 11.0
    assert 0.08 <= rep["steer_step_t63_s"] <= 0.3
    assert 2.5 <= rep["max_ax_mps2"] <= 4.0 and -4.0 <= rep["min_ax_mps2"] <= -2.5
    from rrjax.track.io import read_ggv_csv
    table = read_ggv_csv(tmp_path / "ggv.csv")
    assert table.v[0] == 0.0 and np.all(table.ay_max > 0)
    assert (tmp_path / "gg.png").read_bytes()[:4] == b"\x89PNG"


def test_speed_loop_integrator_does_not_wind_up_on_an_unreachable_speed():
    # 10 s commanding 12 m/s to a 5 m/s car, then 2 m/s: without anti-windup the integrator
    # holds ~35 m/s*s of error (ki 0.5: +17 m/s^2 of command) and the car keeps full power
    # for seconds; with it, the car brakes at once and is near 2 m/s within 2 s.
    p, cfg = preset("paper")
    cfg = VehicleConfig(model="kinematic", steer_delay_ticks=0)
    st = init(p, jnp.array([0.0, 0.0, 0.0, 1.0]), cfg)
    n1, n2 = 1500, 300
    speed = jnp.concatenate([jnp.full(n1, 12.0), jnp.full(n2, 2.0)])
    final, qs, _, _ = rollout(p, st, Command(jnp.zeros(n1 + n2), speed), cfg)
    v = np.asarray(qs[:, 3])
    # held near the top speed (the drive cuts at v_max; its 80 ms lag overshoots a little)
    assert float(p.v_max) - 0.05 < v[n1 - 1] < 1.05 * float(p.v_max)
    assert v[n1 + 10] < v[n1 - 1]                                   # brakes straight away
    assert abs(v[-1] - 2.0) < 0.3
    assert float(final.speed_integral) < 5.0


def test_a_car_runs_the_same_to_the_bit_in_any_batch():
    """float32, randomised cars, noisy sensors, a weaving command: each car's state after 200
    ticks is the same bit for bit whether it runs among 64 cars or among 2, 7 or 33. (XLA's
    library arctangent and sine rounded otherwise by batch size, so with them 5 of 64 cars
    and most cars of small batches differed by 1-5 ulps; the plant's trigonometry is now
    ``rrjax.numerics``' polynomials.) A batch of one compiles as scalar code and may round
    otherwise; it is not part of the claim."""
    from rrjax.dynamics.randomize import sample_plants
    from rrjax.stack import cast_floats

    p, cfg = preset("paper")
    cars = cast_floats(sample_plants(p, jax.random.PRNGKey(0), 64), jnp.float32)
    keys = jax.random.split(jax.random.PRNGKey(1), 64)

    def roll(c, key):
        st = init(c, jnp.array([0.0, 0.0, 0.0, 2.0], jnp.float32), cfg)

        def body(st, k):
            est = observe(c, st, k, cfg)
            cmd = Command(0.3 * jnp.sin(3.0 * st.t) - 0.2 * est.psi, 2.5 + 0.0 * est.v)
            return step(c, st, cmd, None, cfg), None
        return jax.lax.scan(body, st, jax.random.split(key, 200))[0].q

    full = np.asarray(jax.jit(jax.vmap(roll))(cars, keys))
    assert np.isfinite(full).all() and np.ptp(full[:, 2]) > 0.1     # the cars do differ
    for n in (2, 7, 33):
        part = np.asarray(jax.jit(jax.vmap(roll))(*jax.tree_util.tree_map(lambda a: a[:n],
                                                                            (cars, keys))))
        np.testing.assert_array_equal(part, full[:n])
