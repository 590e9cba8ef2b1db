"""The MuJoCo MJX multibody car (``VehicleConfig(model="mjx")``): the generated MJCF against the
vehicle parameters, static loads, steady-state load transfer against the analytic
``m a h / t`` and ``m a h / L``, steady cornering against the single-track car, and a closed-
loop lap of the stack behind the unchanged plant interface."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")
pytest.importorskip("mujoco.mjx")

from rrjax.dynamics import mjx_car, plant, preset  # noqa: E402
from rrjax.dynamics.vehicle import G, MJXCar, VehicleConfig, make_params  # noqa: E402

VP, VC = preset("paper")
CFG = dataclasses.replace(VC, model="mjx", sensor_delay_ticks=0)
ROLL = jax.jit(lambda st, c: plant.rollout(VP, st, c, CFG))
ROLL_MF = jax.jit(lambda st, c: plant.rollout(VP, st, c, dataclasses.replace(CFG, model="mf")))


def _loads(ps):
    """Wheel loads [N] fl, fr, rl, rr: suspension force + unsprung weight."""
    _, _, _, _, (_, _, k, c, ref) = mjx_car._car_model(VP, CFG.mjx, CFG.dt, jnp.float64)
    return np.asarray(k * (ps.mj[6:10] - ref) + c * ps.mj[10:14] + CFG.mjx.wheel_mass * G)


def _drive(v, steer, speed, n, model="mjx"):
    st = plant.init(VP, jnp.array([0.0, 0.0, 0.0, v]), CFG if model == "mjx" else
                    dataclasses.replace(CFG, model=model))
    cmd = plant.Command(jnp.full((n,), steer), jnp.full((n,), speed))
    return (ROLL if model == "mjx" else ROLL_MF)(st, cmd)


def test_mjcf_carries_the_vehicle_parameters():
    m = mujoco.MjModel.from_xml_string(mjx_car.car_mjcf(VP, MJXCar()))
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    chassis = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "chassis")
    assert m.body_subtreemass[chassis] == pytest.approx(float(VP.m))
    np.testing.assert_allclose(d.subtree_com[chassis], [0.0, 0.0, float(VP.h)], atol=1e-9)
    assert m.body_inertia[chassis][2] == pytest.approx(float(VP.Iz))
    wheels = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"wheel_{w}") for w in "fl fr rl rr".split()]
    xs = d.xpos[wheels]
    assert xs[0, 0] - xs[2, 0] == pytest.approx(float(VP.wheelbase))
    np.testing.assert_allclose(xs[:, 2], MJXCar().wheel_radius, atol=1e-12)  # on the ground
    j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "steer_fl")
    np.testing.assert_allclose(m.jnt_range[j], [-float(VP.delta_max), float(VP.delta_max)])
    a = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, "servo_fl")
    assert m.actuator_dynprm[a][0] == pytest.approx(float(VP.steer_tau))   # the filter lag
    with pytest.raises(ValueError, match="exceed the four wheels"):
        mjx_car.car_mjcf(make_params(m=0.3, Iz=0.01, lf=0.1, lr=0.1), MJXCar())
    with pytest.raises(ValueError, match="MJXCar.track"):
        MJXCar(track=-1.0)
    with pytest.raises(ValueError, match="model must be one of"):
        VehicleConfig(model="mujoco")


def test_static_loads_ride_height_and_steering_servo():
    fin, qs, ds, _ = _drive(0.0, 0.15, 0.0, 200)
    F = _loads(fin)
    L = float(VP.wheelbase)
    assert F.sum() == pytest.approx(float(VP.m) * G, rel=1e-3)
    assert (F[0] + F[1]) / F.sum() == pytest.approx(float(VP.lr) / L, rel=1e-3)
    assert abs(float(fin.mj[1])) < 1e-4 and abs(float(fin.mj[2])) < 1e-3      # level
    np.testing.assert_allclose(np.asarray(qs)[-1, :2], 0.0, atol=1e-3)         # stays put
    # the servo follows the delayed command through the first-order filter (tau = 90 ms)
    assert float(ds[-1]) == pytest.approx(0.15, abs=2e-3)
    k = CFG.steer_delay_ticks + 14                                   # 14 ticks after the delay
    lag = 0.15 * (1 - np.exp(-14 * CFG.dt / float(VP.steer_tau)))
    assert float(ds[k]) == pytest.approx(lag, rel=0.15)


def test_steady_cornering_load_transfer_and_single_track_agreement():
    fin, qs, ds, imu = _drive(3.0, 0.1, 3.0, 600)
    F, ay = _loads(fin), float(np.mean(np.asarray(imu)[-60:, 1]))
    t, h, m = CFG.mjx.track, float(VP.h), float(VP.m)
    roll = float(fin.mj[1])
    # moments about the outer contact line: lateral inertia m ay h plus the rolled sprung CoM
    ms, hs = m - 4 * CFG.mjx.wheel_mass, float(mjx_car._sprung_height(VP, CFG.mjx))
    expected = (m * ay * h + ms * G * hs * np.sin(abs(roll))) / t
    transfer = 0.5 * ((F[1] + F[3]) - (F[0] + F[2]))          # left turn: right is outer
    assert transfer == pytest.approx(expected, rel=0.02)
    assert roll > 0                                           # rolls towards the outside
    _, q_mf, _, imu_mf = _drive(3.0, 0.1, 3.0, 600, "mf")
    assert float(np.asarray(qs)[-1, 5]) == pytest.approx(float(np.asarray(q_mf)[-1, 5]), rel=0.03)
    assert ay == pytest.approx(float(np.mean(np.asarray(imu_mf)[-60:, 1])), rel=0.03)


def test_longitudinal_load_transfer_under_acceleration():
    fin, _, _, imu = _drive(1.0, 0.0, 5.0, 60)
    F, ax = _loads(fin), float(np.asarray(imu)[-1, 0])
    L, h, m = float(VP.wheelbase), float(VP.h), float(VP.m)
    assert ax > 2.0
    front_change = (F[0] + F[1]) - m * G * float(VP.lr) / L
    assert front_change == pytest.approx(-m * ax * h / L, rel=0.05)


def test_stack_laps_the_mjx_car_through_the_unchanged_loop():
    from rrjax.experiments.simulate import run_scenario
    from rrjax.scenario import build

    res = {}
    for model in ("mf", "mjx"):
        r = run_scenario(build("B", "pp-kinematic-raceline", "cautious", plant=model, laps=1))
        assert not r.crashed
        res[model] = r.laps[0]
    assert res["mjx"]["lap_time_s"] == pytest.approx(res["mf"]["lap_time_s"], rel=0.02)
    assert res["mjx"]["max_dev_cm"] < 2 * res["mf"]["max_dev_cm"] + 2.0
