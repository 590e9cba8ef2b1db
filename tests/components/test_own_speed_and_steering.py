"""A team's own speed source and steering law, from this file alone: registered with rrjax
and rrdeploy (their numpy twins), run as a stack of their own and inside one compiled switch
beside the paper's, their own parameters traced (vmap, jvp; the tuning's gradient) like every
other component's, exported and driven by the car runtime with the same commands as rrjax's
step.

The toys: ``cruise`` plans a constant speed ``v`` over the horizon (an offline source with
parameters of its own); ``damped`` sends the kinematic law's angle times a gain."""

import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import pytest

import jax
import jax.numpy as jnp
from flax import struct

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "export"))

import rrdeploy  # noqa: E402
from rrdeploy.speed import SpeedTwin  # noqa: E402
from rrdeploy.steering import SteeringTwin, kinematic_angle as np_kinematic  # noqa: E402
from rrdeploy.twins import register_twin, unregister_twin  # noqa: E402

from rrjax.components import registry
from rrjax.components.speed import Plan, SpeedSource, plan_times
from rrjax.components.steering import SteeringLaw
from rrjax.scenario import build
from rrjax.stack import rollout
from rrjax.stack.steering import kinematic_angle


@struct.dataclass
class CruiseParams:
    v: jax.Array            # [m/s]


class Cruise(SpeedSource):
    name = "cruise"
    replans = False
    tunable = ("v",)

    def init_params(self, vehicle, cfg):
        return CruiseParams(jnp.asarray(1.5))

    def plan(self, ctx):
        s = ctx.horizon.s
        v = jnp.full_like(s, 1.0) * ctx.own.v
        return Plan(s, ctx.horizon.kappa, v, jnp.zeros_like(s), plan_times(s, v))

    def bundle_arrays(self, own):
        return {"cruise_v": own.v}


@struct.dataclass
class DampedParams:
    gain: jax.Array


class Damped(SteeringLaw):
    name = "damped"
    tunable = ("gain",)

    def init_params(self, vehicle, cfg):
        return DampedParams(jnp.asarray(0.8))

    def steer(self, ctx):
        return ctx.own.gain * kinematic_angle(ctx.p, ctx.cfg, ctx.tracked.horizon, ctx.v_est)

    def bundle_arrays(self, own):
        return {"damped_gain": own.gain}


class CruiseTwin(SpeedTwin):
    name = "cruise"
    arrays = {"cruise_v": ("m/s", "", "the cruise speed")}
    ranges = {"cruise_v": "> 0"}

    def setup(self, ctrl, arrays):
        ctrl.cruise_v = float(arrays["cruise_v"])

    def plan(self, ctrl, s, kappa, v_est):
        return np.full_like(ctrl.s_grid, ctrl.cruise_v), np.zeros_like(ctrl.s_grid)


class DampedTwin(SteeringTwin):
    name = "damped"
    arrays = {"damped_gain": ("1", "", "the kinematic angle's gain")}

    def setup(self, ctrl, arrays):
        ctrl.damped_gain = float(arrays["damped_gain"])

    def steer(self, ctrl, inp):
        return ctrl.damped_gain * np_kinematic(ctrl, inp)


@pytest.fixture(scope="module")
def own():
    registry.register("velocity", "cruise", f"{__name__}:Cruise", label="cruise")
    registry.register("steering", "damped", f"{__name__}:Damped", label="damped")
    register_twin(CruiseTwin())
    register_twin(DampedTwin())
    yield
    unregister_twin("velocity", "cruise")
    unregister_twin("steering", "damped")
    registry.unregister("velocity", "cruise")
    registry.unregister("steering", "damped")


_ROLLOUT = jax.jit(rollout, static_argnums=(2, 4))


def _run(sc, p, n=300):
    cfg = dataclasses.replace(sc.config, log_every=1)
    return _ROLLOUT(sc.ref, p, cfg, jax.random.PRNGKey(0), n, sc.s0)


def test_own_speed_source_and_steering_law_drive_and_switch(own):
    assert registry.index("velocity", "cruise") == 2          # after the paper's two
    sc = build("A", "pp-damped-cruise", "cautious", laps=1)
    assert set(sc.params.components) == {"velocity.cruise", "steering.damped"}
    _, logs = _run(sc, sc.params)
    v_cmd = np.asarray(logs.v_cmd)
    np.testing.assert_allclose(v_cmd, 1.5, rtol=1e-6)       # the plan's speed is sent
    assert not bool(np.asarray(logs.crashed)[-1])
    # the damped law's first command is 0.8 x the kinematic law's (same state at tick 0)
    kin = build("A", "pp-kinematic-cruise", "cautious", laps=1)
    _, kin_logs = _run(kin, kin.params, 2)
    assert float(logs.steer[0]) == pytest.approx(0.8 * float(kin_logs.steer[0]), rel=1e-6)
    assert abs(float(kin_logs.steer[0])) > 1e-3
    # one compiled switch over the paper's stack and the team's: each run equals its own
    sw = build("A", ["pp-kinematic-raceline", "pp-damped-cruise"], "cautious", laps=1)
    assert sw.config.steering == ("kinematic", "damped")
    assert sw.config.velocity == ("raceline", "cruise")
    paper = build("A", "pp-kinematic-raceline", "cautious", laps=1)
    for stack, alone in (("pp-damped-cruise", sc), ("pp-kinematic-raceline", paper)):
        _, a = _run(sw, sw.params_for(stack))
        _, b = _run(alone, alone.params)
        for f in ("x", "y", "steer", "v_cmd"):
            np.testing.assert_allclose(np.asarray(getattr(a, f)), np.asarray(getattr(b, f)),
                                       rtol=1e-6, atol=1e-7, err_msg=f"{stack} {f}")


def test_own_parameters_are_traced(own):
    sc = build("A", "pp-damped-cruise", "cautious", laps=1)
    cfg = dataclasses.replace(sc.config, log_every=0)

    dtype = sc.params.components["velocity.cruise"].v.dtype

    def progress(v):
        comps = {**sc.params.components, "velocity.cruise": CruiseParams(v.astype(dtype))}
        final, _ = rollout(sc.ref, sc.params.replace(components=comps), cfg,
                           jax.random.PRNGKey(0), 150, sc.s0)
        return final.progress

    # values and derivatives at three cruise speeds in one forward-mode program
    vs = jnp.asarray([1.0, 1.5, 2.0])
    prog, dprog = jax.vmap(lambda v: jax.jvp(progress, (v,), (jnp.ones_like(v),)))(vs)
    g = float(dprog[1])
    # 1 s of driving from a flying start: the speed loop follows the cruise speed
    assert np.isfinite(g) and 0.1 < g < 1.5
    assert float(prog[2]) > float(prog[0]) + 0.25
    assert float(prog[0]) < float(prog[1]) < float(prog[2])


def test_own_speed_source_and_steering_law_exported_and_driven_by_rrdeploy(own, tmp_path):
    from rrjax.deploy.bundle import replay, write_bundle
    from rrjax.stack import cast_floats

    sc = build("A", "pp-damped-cruise", "cautious", laps=1, dtype=jnp.float64)
    cfg = dataclasses.replace(sc.config, log_every=1, vehicle=dataclasses.replace(
        sc.config.vehicle, overruns=False))
    p = cast_floats(sc.params, jnp.float64)
    write_bundle(tmp_path / "b", sc.ref, p, cfg)
    manifest = json.loads((tmp_path / "b" / "manifest.json").read_text())
    assert (manifest["stack"]["velocity"], manifest["stack"]["steering"]) == \
        ("cruise", "damped")
    assert {"cruise_v", "damped_gain"} <= set(manifest["arrays"])
    ctrl = rrdeploy.load(tmp_path / "b")
    n = 300
    _, log = jax.jit(rollout, static_argnums=(2, 4))(sc.ref, p, cfg, jax.random.PRNGKey(0),
                                                     n, sc.s0)
    steer, speed, _ = replay(ctrl, log, sc.s0)
    L = {k: np.asarray(v) for k, v in log._asdict().items()}
    assert np.abs(L["steer"]).max() > 0.05                 # it steered through a corner
    np.testing.assert_allclose(steer, L["steer"], atol=1e-6, rtol=0)
    np.testing.assert_allclose(speed, L["v_cmd"], atol=1e-6, rtol=0)
    # without the twins the car runtime refuses the bundle, naming what it runs
    unregister_twin("steering", "damped")
    try:
        with pytest.raises(rrdeploy.BundleError, match="steering 'damped' is not supported"):
            rrdeploy.load(tmp_path / "b")
    finally:
        register_twin(DampedTwin())


def test_tune_reaches_own_speed_source_and_steering_law(own, tmp_path):
    """``rrjax tune --steering damped --velocity cruise --params damped,cruise.v``: the
    gradient through the closed loop reaches both components' own fields, and ``rrjax export
    --from`` writes the tuned values into the bundle the twins read."""
    from rrjax.deploy.bundle import export
    from rrjax.train.tune import TuneSettings, describe, ellipse_limits, problem_for, step_key

    st = TuneSettings(track="B", params=("damped", "cruise.v"), steering="damped",
                      velocity="cruise", steps=2, batch=2, held_out=2, horizon_s=1.5,
                      eval_laps=1, held_out_track="", mjx_seeds=0, baselines=())
    st.check()
    with pytest.raises(ValueError, match="ggv and ggv_knots are FBGA's envelope"):
        dataclasses.replace(st, params=("ggv",)).check()
    with pytest.raises(ValueError, match="cruise's tunable fields are"):
        dataclasses.replace(st, params=("cruise.nope",)).check()
    assert st.component_fields() == {"steering.damped": ("gain",), "velocity.cruise": ("v",)}
    prob = problem_for(st, None)
    assert prob.t0.names() == ["steering.damped.gain", "velocity.cruise.v"]
    th = jnp.asarray(prob.theta0) + jnp.asarray([0.05, -0.1], jnp.float32)
    _, _, g = prob.value_and_grad()(th, step_key(st, 0))
    g = np.asarray(g)
    assert np.all(np.isfinite(g)) and np.all(np.abs(g) > 0), g
    assert g[1] < 0                     # a faster cruise: more progress, a lower loss
    p = prob.unravel(th).apply(prob.base)
    final = describe(p, st.params, st.component_fields())
    assert final["velocity.cruise"]["v"] == pytest.approx(1.5 * np.exp(-0.1), rel=1e-6)
    doc = {"settings": {"track": "B", "ggv": "reproduce", "params": list(st.params),
                        "steering": "damped", "velocity": "cruise", "controller": "pp"},
           "raceline_envelope": ellipse_limits(prob.scenario_envelope()), "final": final}
    (tmp_path / "tune.json").write_text(json.dumps(doc))
    m = export(tmp_path / "bundle", "B", "pp-damped-cruise", from_dir=tmp_path, progress=False)
    assert m["tuned_stack"] == "pp-damped-cruise"
    with np.load(tmp_path / "bundle" / "arrays.npz") as a:
        assert float(a["cruise_v"]) == pytest.approx(final["velocity.cruise"]["v"], rel=1e-6)
        assert float(a["damped_gain"]) == pytest.approx(final["steering.damped"]["gain"],
                                                        rel=1e-6)
    rrdeploy.load(tmp_path / "bundle")              # the twins read it
