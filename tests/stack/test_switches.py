"""The stack's named details (what the paper leaves open): each switch changes exactly what it
says, and the defaults are what the stack did before they were switches."""

import dataclasses

import numpy as np
import pytest

import jax
import jax.numpy as jnp

from rrjax.control.tracking import CurvatureHorizon
from rrjax.scenario import build
from rrjax.stack import Plan, StackConfig, init_state, tick
from rrjax.components.speed import plan_times as _times
from rrjax.stack.loop import _plan


@pytest.fixture(scope="module")
def sc():
    jax.config.update("jax_enable_x64", True)
    return build("A", "pp-kinematic-fbga", "cautious", laps=1, dtype=jnp.float64)


def _log(sc, n):
    """The tick log of an ``n``-tick rollout of scenario ``sc`` (seed 0, from its start)."""
    from rrjax.stack import rollout

    s0 = sc.s0
    return jax.jit(lambda p: rollout(sc.ref, p, sc.config, jax.random.PRNGKey(0), n,
                                     s0)[1])(sc.params)


def _est(v):
    from rrjax.dynamics.plant import Estimate

    z = jnp.zeros(())
    return Estimate(z, z, z, jnp.asarray(v), z, z, z)


def test_bad_switch_values_are_refused():
    with pytest.raises(ValueError, match="fbga_curvature must be one of"):
        StackConfig(fbga_curvature="clothoid")
    with pytest.raises(ValueError, match="msnn_curvature must be one of"):
        StackConfig(msnn_curvature="raceline")       # FBGA's choice only: no feedback
    with pytest.raises(ValueError, match="speed_command must be one of"):
        StackConfig(speed_command="bangbang")


def test_fbga_curvature_tracker_holds_the_curve_beyond_its_end(sc):
    """A straight tracking curve of 2 m into a tight raceline corner: with the raceline
    beyond, FBGA brakes for the corner; with the tracker's curve alone it does not."""
    cfg = sc.config
    s = jnp.linspace(0.0, cfg.horizon_m, cfg.horizon_nodes)
    hor = CurvatureHorizon(s, jnp.where(s < 2.0, 0.0, 1.5), jnp.asarray(0.0), jnp.asarray(2.0))
    p = sc.params
    both = _plan(sc.ref, p, cfg, _est(3.5), 0.0, hor)
    alone = _plan(sc.ref, p, dataclasses.replace(cfg, fbga_curvature="tracker"), _est(3.5),
                  0.0, hor)
    v_corner = np.sqrt(float(p.ggv.ay_max[0] * p.ggv.ay_scale) / 1.5)
    assert float(both.v[-1]) <= v_corner + 1e-6
    assert float(alone.v[-1]) > 1.2 * v_corner
    assert np.allclose(np.asarray(both.kappa), np.asarray(alone.kappa))   # the steering's input


def test_fbga_curvature_raceline_plans_over_the_raceline_from_the_foot_point(sc):
    """``raceline``: FBGA ignores the tracking curve (here a tight 1.5 1/m one) and plans over
    the raceline's curvature from the car's foot point on, exactly as if the tracker had fed
    it that curvature; the steering's input stays the tracker's."""
    cfg = sc.config
    s = jnp.linspace(0.0, cfg.horizon_m, cfg.horizon_nodes)
    tight = CurvatureHorizon(s, jnp.full_like(s, 1.5), jnp.asarray(1.5), jnp.asarray(2.0))
    p = sc.params
    s_est = float(sc.s0)
    line_k = sc.ref.line.curvature(s_est + s)
    as_fed = _plan(sc.ref, p, cfg, _est(2.5), s_est, tight._replace(kappa=line_k))
    own = _plan(sc.ref, p, dataclasses.replace(cfg, fbga_curvature="raceline"), _est(2.5),
                s_est, tight)
    default = _plan(sc.ref, p, cfg, _est(2.5), s_est, tight)
    assert np.allclose(np.asarray(own.v), np.asarray(as_fed.v), rtol=0, atol=1e-12)
    assert np.allclose(np.asarray(own.kappa), 1.5)                        # the steering's input
    v_tight = np.sqrt(float(p.ggv.ay_max[0] * p.ggv.ay_scale) / 1.5)
    assert float(default.v.max()) <= v_tight + 1e-6
    assert float(own.v.max()) > 1.3 * v_tight
    # rrdeploy runs the default: the export refuses the experiment
    from rrjax.deploy.bundle import write_bundle

    rl = sc.with_config(fbga_curvature="raceline")
    with pytest.raises(ValueError, match="rrdeploy runs fbga_curvature = 'tracker.raceline'"):
        write_bundle("/nonexistent/never-written", rl.ref, rl.params, rl.config)


def test_msnn_curvature_tracker_feeds_the_msnn_the_curve_alone(sc):
    """The same horizon (a straight 1 m curve into a 1.5 1/m raceline corner): the MS-NN's
    windows read the corner with the raceline beyond, the straight held with the tracker's
    curve alone; the kinematic steering does not change."""
    from rrjax.stack.loop import _steer, _windows

    cfg = sc.config
    s = jnp.linspace(0.0, cfg.horizon_m, cfg.horizon_nodes)
    hor = CurvatureHorizon(s, jnp.where(s < 1.0, 0.0, 1.5), jnp.asarray(0.0), jnp.asarray(1.0))
    p = sc.params
    plan = _plan(sc.ref, p, cfg, _est(3.5), 0.0, hor)
    plan = plan._replace(v=jnp.full_like(plan.v, 3.5), t=_times(plan.s, jnp.full_like(plan.v,
                                                                                   3.5)))
    # windows 0.05 s apart for w + 1 samples at 3.5 m/s reach 0.175 w m > 1 m
    rho_both = _windows(plan, dataclasses.replace(cfg, steering="msnn"), 0.0)[0]
    assert float(rho_both[-1]) == pytest.approx(1.5)
    seen = {}

    def spy(params, config, rho, v, ay, ax):
        seen["rho"] = rho
        return jnp.zeros(())
    import rrjax.stack.steering as L            # the MS-NN steering law's model call

    orig = L.predict
    L.predict = spy
    try:
        for mode in ("tracker+raceline", "tracker"):
            c = dataclasses.replace(cfg, steering="msnn", msnn_curvature=mode)
            _steer(p, c, plan, hor, 0.0, jnp.asarray(3.5))
            seen[mode] = np.asarray(seen["rho"])
    finally:
        L.predict = orig
    assert seen["tracker+raceline"][-1] == pytest.approx(1.5)
    assert np.allclose(seen["tracker"][1:], 0.0)          # the straight curve, held
    kin = dataclasses.replace(cfg, steering="kinematic", msnn_curvature="tracker")
    assert float(_steer(p, kin, plan, hor, 0.0, jnp.asarray(3.5))) == \
        float(_steer(p, dataclasses.replace(kin, msnn_curvature="tracker+raceline"), plan,
                     hor, 0.0, jnp.asarray(3.5)))


def test_fbga_start_plan_starts_from_the_previous_plan(sc):
    cfg = sc.config
    st = init_state(sc.ref, sc.params, cfg, jax.random.PRNGKey(0), sc.s0)
    s = jnp.linspace(0.0, cfg.horizon_m, cfg.horizon_nodes)
    v_prev = jnp.full_like(s, 1.7)
    st = st.replace(plan=Plan(s, 0 * s, v_prev, 0 * s, _times(s, v_prev)),
                    plan_age=jnp.asarray(0, jnp.int32))
    measured, _ = tick(sc.ref, sc.params, cfg, st)
    from_plan, _ = tick(sc.ref, sc.params, dataclasses.replace(cfg, fbga_start="plan"), st)
    assert float(from_plan.plan.v[0]) == pytest.approx(1.7, abs=1e-6)
    assert abs(float(measured.plan.v[0]) - 1.7) > 0.5          # the flying start's speed


def test_fbga_end_raceline_caps_the_horizon_end_at_the_profile(sc):
    cfg = dataclasses.replace(sc.config, fbga_end="raceline")
    s = jnp.linspace(0.0, cfg.horizon_m, cfg.horizon_nodes)
    hor = CurvatureHorizon(s, 0 * s, jnp.asarray(0.0), jnp.asarray(8.0))
    for s0 in np.linspace(0.0, float(sc.ref.length), 7)[:-1]:
        capped = _plan(sc.ref, sc.params, cfg, _est(2.0), s0, hor)
        target = float(sc.ref.speed(s0 + cfg.horizon_m))
        assert float(capped.v[-1]) <= target + 1e-6
    free = _plan(sc.ref, sc.params, sc.config, _est(2.0), s0, hor)
    assert float(free.v[-1]) > float(capped.v[-1]) - 1e-9


def test_speed_command_feed_forward_adds_the_plans_acceleration():
    jax.config.update("jax_enable_x64", True)
    base = build("A", "pp-kinematic-raceline", "cautious", laps=1, dtype=jnp.float64)
    ff = base.with_config(speed_command="preview+ff")
    run = lambda s: _log(s, 300)
    a, b = run(base.with_config(log_every=1)), run(ff.with_config(log_every=1))
    d = np.asarray(b.v_cmd) - np.asarray(a.v_cmd)
    # the first tick, same state: the difference is speed_ff times the plan's acceleration at
    # the preview point, about the offline profile's there (the raceline velocity's plan)
    s_prev = base.s0 + float(a.v[0]) * float(base.params.speed_preview)
    ax_ref = float(base.ref.accel(s_prev))
    assert abs(ax_ref) > 0.5
    assert d[0] == pytest.approx(float(base.params.speed_ff) * ax_ref, rel=0.15)
    # and it is speed_ff times the plan's acceleration: zero feed-forward time, no change
    c = run(dataclasses.replace(ff, params=ff.params.replace(speed_ff=jnp.asarray(0.0)))
            .with_config(log_every=1))
    np.testing.assert_allclose(np.asarray(c.v_cmd)[:50], np.asarray(a.v_cmd)[:50], atol=1e-9)


def test_msnn_target_measured_learns_the_servo_angle():
    from rrjax.msnn import make_windows
    from rrjax.msnn.synthetic import synthetic_log

    log = synthetic_log(np.random.default_rng(0), T=3.0)
    with pytest.raises(ValueError, match="no steer_meas column"):
        make_windows(log, 9, target="measured")
    log.steer_meas = log.steer_cmd + 0.1
    cmd = make_windows(log, 9)
    meas = make_windows(log, 9, target="measured")
    np.testing.assert_allclose(meas.target - cmd.target, 0.1, atol=1e-12)
    with pytest.raises(ValueError, match="target must be one of"):
        make_windows(log, 9, target="desired")


def test_raceline_speed_position_reads_the_offline_speed_at_the_car():
    """Without replanning, ``raceline_speed="position"`` commands the offline speed where the
    car is, ``"preview"`` the speed ``speed_preview`` seconds on; the FBGA stacks ignore it,
    and rrdeploy (which runs ``preview``) refuses a bundle that asks for it."""
    jax.config.update("jax_enable_x64", True)
    base = build("A", "pp-kinematic-raceline", "cautious", laps=1, dtype=jnp.float64)
    run = lambda s, n=3: _log(s, n)
    a = run(base.with_config(log_every=1))
    b = run(base.with_config(log_every=1, raceline_speed="position"))
    s0 = float(base.s0)
    v_here = float(base.ref.speed(s0))
    v_ahead = float(base.ref.speed(s0 + float(a.v[0]) * float(base.params.speed_preview)))
    assert abs(v_ahead - v_here) > 0.05                 # the profile changes over the preview
    assert float(b.v_cmd[0]) == pytest.approx(v_here, abs=0.01)
    assert float(a.v_cmd[0]) == pytest.approx(v_ahead, abs=0.01)
    fb = build("A", "pp-kinematic-fbga", "cautious", laps=1, dtype=jnp.float64)
    c = run(fb.with_config(log_every=1), 20)
    d = run(fb.with_config(log_every=1, raceline_speed="position"), 20)
    np.testing.assert_array_equal(np.asarray(c.v_cmd), np.asarray(d.v_cmd))
    with pytest.raises(ValueError, match="raceline_speed must be one of"):
        StackConfig(raceline_speed="ahead")
    from rrjax.deploy.bundle import write_bundle

    pos = base.with_config(raceline_speed="position")
    with pytest.raises(ValueError, match="rrdeploy runs raceline_speed = 'preview' only"):
        write_bundle("/nonexistent/never-written", pos.ref, pos.params, pos.config)


def test_switched_details_run_each_element_exactly_as_its_static_config():
    """A config with the details at "switch" runs, per batch element, what that element's
    static config runs: the tick logs of a batched rollout equal (to rounding) those of the
    static configs over the same batch (the sensitivity study's variants share one compiled
    rollout this way)."""
    from rrjax.stack import rollout
    from rrjax.stack.batch import stack_params
    from rrjax.stack.config import SWITCHED_DETAILS, make_params

    jax.config.update("jax_enable_x64", True)
    from rrjax.msnn import MSNN

    sc = build("A", "pp-msnn-fbga", "cautious", msnn=MSNN.init(), laps=1, dtype=jnp.float64,
               log_every=1)
    # every value of every detail in one of three cases
    cases = [{}, {"fbga_curvature": "tracker", "msnn_curvature": "tracker"},
             {"fbga_curvature": "raceline", "fbga_start": "plan"}]
    n, s0 = 90, sc.s0
    run = lambda cfg, p: rollout(sc.ref, p, cfg, jax.random.PRNGKey(3), n, s0)[1]
    sw = dataclasses.replace(sc.config, **{k: "switch" for k in SWITCHED_DETAILS})
    full = lambda case: {k: case.get(k, getattr(sc.config, k)) for k in SWITCHED_DETAILS}
    ps = stack_params([sc.params_for(details=full(case)) for case in cases])
    batched = jax.jit(jax.vmap(lambda p: run(sw, p)))(ps)
    # each static config over the same batch (a vmapped and a single rollout may round apart)
    static = [jax.jit(jax.vmap(lambda p, c=dataclasses.replace(sc.config, **case): run(c, p)))(ps)
              for case in cases]
    # Equal to rounding: two compiled programs may contract and fuse floating-point
    # operations apart (1 ulp here after ~40 ticks in float64, as between batches of
    # different sizes), so not to the bit.
    for i, one in enumerate(static):
        for name, a, b in zip(one._fields, one, batched):
            np.testing.assert_allclose(np.asarray(b)[i], np.asarray(a)[i], rtol=1e-10,
                                       atol=1e-12, err_msg=f"case {i}, {name}")
    static = [jax.tree_util.tree_map(lambda a, i=i: a[i], one) for i, one in enumerate(static)]
    # the cases differ (else the test could not fail)
    assert not np.array_equal(np.asarray(static[0].v_cmd), np.asarray(static[2].v_cmd))
    assert not np.array_equal(np.asarray(static[0].v_cmd), np.asarray(static[1].v_cmd))
    # a switched detail needs each run's value; "switch" is no user choice
    with pytest.raises(ValueError, match="switches fbga_curvature per run"):
        make_params(sc.vehicle, sc.envelope, config=sw, details={"msnn_curvature": "tracker"})
    from rrjax.stack.config import parse_details
    with pytest.raises(ValueError, match="internal to batched runs"):
        parse_details(["fbga_start=switch"])


def test_the_raceline_speed_detail_switches_per_run_as_its_static_values():
    """``raceline_speed`` (where a stack without replanning reads the offline speed) may be
    switched per run (the execution-error experiment of ``rrjax reproduce``): each run's
    speed lead equals its static config's, and FBGA stacks keep their preview."""
    from rrjax.stack.config import make_params
    from rrjax.stack.loop import _speed_lead

    sc = build("A", "pp-kinematic-raceline", "cautious", laps=1)
    for velocity in ("raceline", "fbga", "switch"):
        sw = dataclasses.replace(sc.config, velocity=velocity, raceline_speed="switch")
        for value in ("preview", "position"):
            static = dataclasses.replace(sc.config, velocity=velocity, raceline_speed=value)
            for vid in ((0, 1) if velocity == "switch" else (None,)):
                p = make_params(sc.vehicle, sc.envelope, config=sw,
                                details={"raceline_speed": value})
                if vid is not None:
                    p = p.replace(velocity_id=jnp.asarray(vid, p.velocity_id.dtype))
                got, want = float(_speed_lead(p, sw)), float(_speed_lead(p, static))
                assert got == want, (velocity, value, vid)
                fbga = velocity == "fbga" or vid == 1
                assert want == (float(p.speed_preview) if fbga or value == "preview" else 0.0)
