"""A team's own path tracker, from this file alone: registered with rrjax (the jax component)
and rrdeploy (its numpy twin), then run in a sweep beside PP and driven from an exported
bundle by the car runtime with the same commands as rrjax's step.

The toy is "follow-the-carrot": steer at a point ``gain x v`` seconds ahead on the raceline,
``delta = atan(2 L sin(alpha) / d)`` with ``d`` the chord (Pure Pursuit's geometry with its
own look-ahead law and its own steering, so every part of the interface is used)."""

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

import jax
import jax.numpy as jnp
from flax import struct

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "export"))

import rrdeploy  # noqa: E402
from rrdeploy.trackers import TWINS, Twin, arc_horizon as np_arc, pursuit, register_twin  # noqa: E402

from rrjax.components import registry  # noqa: E402
from rrjax.components.tracker import Tracker, TrackOut, arc_horizon  # noqa: E402
from rrjax.control.tracking import lookahead_point, pure_pursuit  # noqa: E402


@struct.dataclass
class CarrotParams:
    time: jax.Array         # [s] the carrot is v * time ahead (at least 0.5 m)


class Carrot(Tracker):
    name = "carrot"
    tunable = ("time",)

    def init_params(self, vehicle, cfg):
        return CarrotParams(jnp.asarray(0.35))

    def track(self, ctx):
        est, ref = ctx.est, ctx.ref
        l_d = jnp.maximum(jnp.maximum(est.v, 0.0) * ctx.own.time, 0.5)
        target = lookahead_point(ref.line, ctx.s_est, l_d)
        rho, arc = pure_pursuit(est.x, est.y, est.psi, target)
        return TrackOut(arc_horizon(ref, ctx.s_grid, rho, arc, target.s),
                        jnp.arctan(rho * ctx.p.wheelbase))

    def bundle_arrays(self, own):
        return {"carrot_time": own.time}


class CarrotTwin(Twin):
    name = "carrot"
    arrays = {"carrot_time": ("s", "", "the carrot's look-ahead time")}
    ranges = {"carrot_time": "> 0"}

    def setup(self, ctrl, arrays):
        ctrl.carrot_time = float(arrays["carrot_time"])

    def track(self, ctrl, x, y, psi, v, r, s):
        l_d = max(max(v, 0.0) * ctrl.carrot_time, 0.5)
        s_t = float(np.mod(s + l_d, ctrl.line.length))
        tx, ty, _, _ = ctrl.line.point(s_t)
        rho, arc = pursuit(x, y, psi, tx, ty)
        return np_arc(ctrl, rho, arc, s_t), rho, math.atan(rho * ctrl.wheelbase), \
            {"lookahead_m": l_d}


@pytest.fixture(scope="module")
def carrot():
    registry.register("controller", "carrot", f"{__name__}:Carrot", label="Carrot")
    register_twin(CarrotTwin())
    yield
    registry.unregister("controller", "carrot")
    del TWINS["carrot"]


def test_own_tracker_in_a_sweep_beside_pp(carrot, tmp_path):
    from rrjax.experiments.sweep import load_spec, run_sweep

    cfg = tmp_path / "sweep.yaml"
    cfg.write_text("track: A\nlaps: 1\ngrid:\n  controller: [pp, carrot]\nplants: 2\nbatch: 4\n")
    rows = run_sweep(load_spec(cfg), tmp_path / "out", progress=False)
    by = {r["controller"]: r for r in rows}
    assert set(by) == {"pp", "carrot"}
    for r in rows:
        assert r["plants"] == 2 and r["crash_rate"] == 0.0 and 5 < r["lap_time_s"] < 9
    # not PP under another name: its own look-ahead gives another lap
    assert by["carrot"]["lap_time_s"] != by["pp"]["lap_time_s"]
    assert "carrot" in (tmp_path / "out" / "summary.md").read_text()


def test_own_tracker_exported_and_driven_by_rrdeploy(carrot, tmp_path):
    import dataclasses

    from rrjax.dynamics import preset
    from rrjax.deploy.bundle import replay, write_bundle
    from rrjax.fbga_jax import GGV
    from rrjax.stack import StackConfig, cast_floats, make_params, rollout, straight_start
    from rrjax.stack.reference import cached_reference

    jax.config.update("jax_enable_x64", True)
    ref = cached_reference("A", GGV.cautious(), "cautious").astype(jnp.float64)
    vp, vc = preset("paper")
    cfg = StackConfig(controller="carrot", velocity="fbga", fbga_newton_steps=0, n_laps=1,
                      log_every=1, vehicle=dataclasses.replace(vc, overruns=False))
    p = cast_floats(make_params(vp, GGV.cautious(), config=cfg), jnp.float64)
    assert float(p.components["carrot"].time) == 0.35
    write_bundle(tmp_path / "b", ref, p, cfg)
    manifest = json.loads((tmp_path / "b" / "manifest.json").read_text())
    assert manifest["stack"]["controller"] == "carrot" and "carrot_time" in manifest["arrays"]
    ctrl = rrdeploy.load(tmp_path / "b")
    s0 = straight_start(ref)
    n = 400
    _, log = jax.jit(rollout, static_argnums=(2, 4))(ref, p, cfg, jax.random.PRNGKey(0), n, s0)
    steer, speed, _ = replay(ctrl, log, s0)
    L = {k: np.asarray(v) for k, v in log._asdict().items()}
    np.testing.assert_allclose(steer, L["steer"], atol=1e-6, rtol=0)
    np.testing.assert_allclose(speed, L["v_cmd"], atol=1e-6, rtol=0)


def test_every_tracker_laps_track_b_in_one_compiled_switch():
    """PP, CL, Stanley, MAP and the MPC with kinematic steering and FBGA, the paper preset,
    Track B's nominal envelope: one program (a controller switch over the five), no crash."""
    from rrjax.scenario import build, offline_precision
    from rrjax.stack.batch import batched_runner, stack_params

    offline_precision()
    names = ("pp", "cl", "stanley", "map", "mpc")
    sc = build("B", [f"{c}-kinematic-fbga" for c in names], "nominal", "paper", laps=1)
    assert sc.config.controller == names
    ps = stack_params([sc.params_for(f"{c}-kinematic-fbga") for c in names])
    assert [int(i) for i in ps.controller_id] == [0, 1, 2, 3, 4]
    run = batched_runner(sc.config, sc.n_ticks())
    m, _ = run(sc.ref, ps, jax.random.split(jax.random.PRNGKey(0), 5), sc.s0)
    lap = np.asarray(m["lap_time_s"])[:, 0]
    assert not np.asarray(m["crashed"]).any(), dict(zip(names, np.asarray(m["crashed"])))
    assert np.all((lap > 0.95 * float(sc.ref64.lap_time)) & (lap < 1.15 * float(sc.ref64.lap_time)))
    assert len(set(np.round(lap, 4))) == 5       # five different trackers really ran
