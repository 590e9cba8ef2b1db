"""A team's own speed source and steering law, from this file alone: registered with rrjax,
run as a stack of their own and inside one compiled switch beside the paper's, their own
parameters traced (vmap, grad) like every other component's.

The toys: ``cruise`` plans a constant speed ``v`` over the horizon (an offline source with
parameters of its own); ``damped`` sends the kinematic law's angle times a gain."""

import dataclasses

import numpy as np
import pytest

import jax
import jax.numpy as jnp
from flax import struct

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


@struct.dataclass
class DampedParams:
    gain: jax.Array


class Damped(SteeringLaw):
    name = "damped"

    def init_params(self, vehicle, cfg):
        return DampedParams(jnp.asarray(0.8))

    def steer(self, ctx):
        return ctx.own.gain * kinematic_angle(ctx.p, ctx.cfg, ctx.tracked.horizon, ctx.v_est)


@pytest.fixture(scope="module")
def own():
    registry.register("velocity", "cruise", f"{__name__}:Cruise", label="cruise")
    registry.register("steering", "damped", f"{__name__}:Damped", label="damped")
    yield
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

    g = jax.grad(progress)(jnp.asarray(1.5))
    # 1 s of driving from a flying start: the speed loop follows the cruise speed
    assert np.isfinite(float(g)) and 0.1 < float(g) < 1.5
    fast = jax.vmap(progress)(jnp.asarray([1.0, 2.0]))
    assert float(fast[1]) > float(fast[0]) + 0.25
