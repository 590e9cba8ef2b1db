"""rrdeploy (export/): parity with rrjax's stack step, closed loop on the virtual car,
bundle verification, input fuzzing, and no jax on the car."""

import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import jax
import jax.numpy as jnp

EXPORT = Path(__file__).resolve().parents[2] / "export"
sys.path.insert(0, str(EXPORT))

import rrdeploy  # noqa: E402
from rrdeploy import schema  # noqa: E402
from rrdeploy.bundle import BundleError, array_sha256, load_bundle  # noqa: E402

from rrjax.dynamics import plant, preset  # noqa: E402
from rrjax.deploy.bundle import replay, write_bundle  # noqa: E402
from rrjax.fbga_jax import GGV  # noqa: E402
from rrjax.msnn import MSNNConfig, MSNNParams  # noqa: E402
from rrjax.stack import StackConfig, make_params, rollout  # noqa: E402
from rrjax.stack import cast_floats, straight_start  # noqa: E402
from rrjax.stack.reference import cached_reference  # noqa: E402


def _stack(steering, velocity="raceline", controller="pp", fbga_ggv=None, components=None):
    ref = cached_reference("A", GGV.cautious(), "cautious").astype(jnp.float64)
    vp, vc = preset("paper")
    # what each tick computes is compared: the simulated computer's overrun hold (which
    # delays some ticks' commands in rrjax's loop) is timing, not the controller
    vc = dataclasses.replace(vc, overruns=False)
    mc = MSNNConfig("extended", 2, 9, wheelbase=0.33)
    msnn = MSNNParams(jnp.array([0.01, 0.002, -0.003, 0.001, 0.0002, -0.0001]),
                      jnp.asarray(np.random.default_rng(0).normal(0.1, 0.02, (2, 10))),
                      jnp.array([2.0, 3.5]))
    cfg = StackConfig(controller=controller, steering=steering, velocity=velocity, vehicle=vc,
                      n_laps=1, log_every=1, msnn=mc,
                      fbga_newton_steps=0 if fbga_ggv is None else 8)
    p = cast_floats(make_params(vp, fbga_ggv or GGV.cautious(), config=cfg, msnn=msnn,
                                components=components), jnp.float64)
    return ref, p, cfg


# a speed table (as TUM's ggv.csv or a tuned ggv_knots): the cautious limits at 0 m/s,
# more lateral grip and less traction at speed
_TABLE = GGV.table([0.0, 1.5, 3.0], [1.0, 0.9, 0.7], [3.0, 3.4, 3.2], ax_min=[-1.0, -1.1, -0.9])


@pytest.mark.parametrize("controller,steering,velocity", [
    ("pp", "kinematic", "raceline"), ("pp", "msnn", "raceline"), ("pp", "msnn", "fbga"),
    ("cl", "kinematic", "raceline"), ("cl", "msnn", "fbga"), ("pp", "kinematic", "fbga-table")])
def test_commands_match_rrjax_step(tmp_path, controller, steering, velocity):
    table = velocity == "fbga-table"
    ref, p, cfg = _stack(steering, "fbga" if table else velocity, controller,
                         _TABLE if table else None)
    write_bundle(tmp_path / "b", ref, p, cfg)
    ctrl = rrdeploy.load(tmp_path / "b")
    if table:
        assert type(ctrl.env).__name__ == "SpeedEnvelope" and ctrl.env.newton_steps == 8
    s0 = straight_start(ref)
    _, log = jax.jit(rollout, static_argnums=(2, 4))(ref, p, cfg, jax.random.PRNGKey(0), 300, s0)
    L = {k: np.asarray(v) for k, v in log._asdict().items()}
    steer, speed, infos = replay(ctrl, log, s0)
    fallbacks = sum(bool(i.get("clothoid_failed")) for i in infos)
    np.testing.assert_allclose(steer, L["steer"], atol=1e-6, rtol=0)
    np.testing.assert_allclose(speed, L["v_cmd"], atol=1e-6, rtol=0)
    assert np.ptp(L["steer"]) > 0.01                 # the commands really vary
    if controller == "cl":                           # the clothoid really solved
        assert fallbacks == 0


@pytest.mark.parametrize("controller,steering,velocity", [
    ("stanley", "kinematic", "fbga"), ("stanley", "msnn", "raceline"),
    ("map", "kinematic", "fbga"), ("mpc", "kinematic", "fbga")])
def test_new_trackers_match_rrjax_step_over_two_laps(tmp_path, controller, steering, velocity):
    """Stanley, MAP and the MPC (components, rrjax.control.stanley / .map / .mpc) against
    their numpy twins
    (rrdeploy.trackers), tick by tick on the same estimates, for two laps of Track A."""
    own = None
    if controller == "map":
        # ForzaETH's L1 distances (>= 1.5 m) cut Track A's corners by 9 cm, onto this raceline's
        # bounds (solved without the car's footprint): a shorter L1 for the parity run
        from rrjax.control.map import MAP, MAPParams

        vp, vc = preset("paper")
        base = MAP().init_params(vp, StackConfig(vehicle=vc))
        own = {"map": MAPParams.make(base.lut, float(base.lut_a_max), float(base.lut_v_lo),
                                     float(base.lut_v_hi), q_l1=0.2, t_clip_min=0.8)}
    ref, p, cfg = _stack(steering, velocity, controller, components=own)
    write_bundle(tmp_path / "b", ref, p, cfg)
    ctrl = rrdeploy.load(tmp_path / "b")
    assert type(ctrl.tracker).__name__ == {"stanley": "Stanley", "map": "MAP",
                                       "mpc": "MPC"}[controller]
    n = int(2 * float(ref.lap_time) * 150)
    s0 = straight_start(ref)
    final, log = jax.jit(rollout, static_argnums=(2, 4))(ref, p, cfg, jax.random.PRNGKey(0),
                                                          n, s0)
    if steering == "kinematic":                  # (the MS-NN here is a random one)
        assert not bool(final.crashed)
    L = {k: np.asarray(v) for k, v in log._asdict().items()}
    steer, speed, _ = replay(ctrl, log, s0)
    np.testing.assert_allclose(steer, L["steer"], atol=1e-6, rtol=0)
    np.testing.assert_allclose(speed, L["v_cmd"], atol=1e-6, rtol=0)
    assert np.ptp(L["steer"]) > 0.1


def test_closed_loop_with_rrdeploy_reproduces_the_lap(tmp_path):
    ref, p, cfg = _stack("kinematic")
    write_bundle(tmp_path / "b", ref, p, cfg)
    ctrl = rrdeploy.load(tmp_path / "b")
    vp, vc = p.vehicle, cfg.vehicle
    from rrjax.stack import init_state, lap_metrics

    s0 = straight_start(ref)
    st = init_state(ref, p, cfg, jax.random.PRNGKey(0), s0)
    step = jax.jit(lambda ps, c, k: (plant.step(vp, ps, plant.Command(c[0], c[1]), None, vc),
                                     plant.observe(vp, ps, k, vc)))
    ps = st.plant
    key = jax.random.PRNGKey(5)
    ctrl.reset(s0)
    length = float(ref.line.length)
    progress, s_prev, t_lap = 0.0, s0, None
    for i in range(int(1.3 * float(ref.lap_time) * 150)):
        key, k = jax.random.split(key)
        est = plant.observe(vp, ps, k, vc)
        cmd = ctrl.step(tuple(float(a) for a in est))
        ps, _ = step(ps, jnp.array([cmd.steer, cmd.speed]), k)
        q = np.asarray(ps.q)
        s, n = ctrl.line.project_near(float(q[0]), float(q[1]), s_prev)
        progress += (s - s_prev + 0.5 * length) % length - 0.5 * length
        s_prev = s
        assert abs(n) < 0.2
        if progress >= length and t_lap is None:
            t_lap = (i + 1) / 150
    final, _ = rollout(ref, p, cfg.__class__(**{**cfg.__dict__, "log_every": 0}),
                       jax.random.PRNGKey(0), int(1.3 * float(ref.lap_time) * 150), s0)
    rr = float(lap_metrics(final, cfg)["lap_time_s"][0])
    assert t_lap is not None and abs(t_lap - rr) < 0.05 * rr


def test_bundle_arrays_are_the_schema_names(tmp_path):
    """The writer emits exactly the schema's arrays for each stack, and each array listed in
    the manifest with the unit-bearing name the reader looks up."""
    for steering, velocity in (("kinematic", "raceline"), ("msnn", "fbga")):
        ref, p, cfg = _stack(steering, velocity)
        m = write_bundle(tmp_path / f"{steering}{velocity}", ref, p, cfg)
        assert sorted(m["arrays"]) == sorted(schema.expected(m["stack"]))
        assert m["schema_version"] == schema.SCHEMA_VERSION
        _, arrays = load_bundle(tmp_path / f"{steering}{velocity}")
        assert float(arrays["lookahead_l_min"]) == pytest.approx(float(p.lookahead.l_min))
        assert float(arrays["v_top"]) == pytest.approx(float(p.vehicle.v_max))


def test_schema_1_bundles_still_load_and_drive_the_same(tmp_path):
    ref, p, cfg = _stack("msnn", "fbga")
    write_bundle(tmp_path / "v2", ref, p, cfg)
    m = json.loads((tmp_path / "v2" / "manifest.json").read_text())
    z = dict(np.load(tmp_path / "v2" / "arrays.npz"))
    old = {k: v for k, v in z.items() if k not in sum(schema._V1_PACKED.values(), ())}
    for packed, names in schema._V1_PACKED.items():
        old[packed] = np.array([float(z[n]) for n in names])
    (tmp_path / "v1").mkdir()
    np.savez(tmp_path / "v1" / "arrays.npz", **old)
    m["schema_version"] = 1
    m["arrays"] = {k: {"shape": list(v.shape), "dtype": str(v.dtype),
                       "sha256": array_sha256(v)} for k, v in old.items()}
    (tmp_path / "v1" / "manifest.json").write_text(json.dumps(m))
    a, b = rrdeploy.load(tmp_path / "v1"), rrdeploy.load(tmp_path / "v2")
    for c in (a, b):
        c.reset(float(straight_start(ref)))
    pt = ref.line.evaluate(jnp.asarray(straight_start(ref)))
    est = (float(pt.x), float(pt.y), float(pt.psi), 3.0, 0.5, 0.0, 1.0)
    assert a.compute(*est)[:2] == b.compute(*est)[:2]
    # a named array removed (its manifest entry too) is refused by name
    del old["ggv_v_grid"]
    del m["arrays"]["ggv_v_grid"]
    np.savez(tmp_path / "v1" / "arrays.npz", **old)
    (tmp_path / "v1" / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(BundleError, match="ggv_v_grid"):
        rrdeploy.load(tmp_path / "v1")


def test_tampering_refused(tmp_path):
    ref, p, cfg = _stack("kinematic")
    write_bundle(tmp_path / "b", ref, p, cfg)
    z = dict(np.load(tmp_path / "b" / "arrays.npz"))
    z["profile_v"] = z["profile_v"] * 1.01
    np.savez(tmp_path / "b" / "arrays.npz", **z)
    with pytest.raises(BundleError, match="profile_v.*sha256"):
        rrdeploy.load(tmp_path / "b")
    write_bundle(tmp_path / "c", ref, p, cfg)
    m = json.loads((tmp_path / "c" / "manifest.json").read_text())
    m["schema_version"] = 99
    (tmp_path / "c" / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(BundleError, match="schema_version"):
        rrdeploy.load(tmp_path / "c")
    # a stack this runtime does not implement (its manifest hash renewed, as another
    # writer's would be) is refused by name
    from rrdeploy.bundle import manifest_sha256

    m["schema_version"] = schema.SCHEMA_VERSION
    m["stack"]["controller"] = "lqr"
    m["manifest_sha256"] = manifest_sha256(m)
    (tmp_path / "c" / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(BundleError, match="not supported"):
        rrdeploy.load(tmp_path / "c")
    # a detail this runtime does not implement is refused by name
    m["stack"]["controller"] = "pp"
    m["stack"]["msnn_curvature"] = "tracker"
    m["manifest_sha256"] = manifest_sha256(m)
    (tmp_path / "c" / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(BundleError, match="msnn_curvature 'tracker' is not supported"):
        rrdeploy.load(tmp_path / "c")
    with pytest.raises(BundleError, match="not a bundle"):
        rrdeploy.load(tmp_path / "nothing")


@pytest.fixture(scope="module")
def msnn_bundle(tmp_path_factory):
    d = tmp_path_factory.mktemp("bundle")
    ref, p, cfg = _stack("msnn", "fbga")
    write_bundle(d, ref, p, cfg)
    return d


@pytest.fixture(scope="module")
def cl_bundle(tmp_path_factory):
    d = tmp_path_factory.mktemp("cl_bundle")
    ref, p, cfg = _stack("msnn", "fbga", "cl")
    write_bundle(d, ref, p, cfg)
    return d


@pytest.mark.parametrize("which", ["msnn_bundle", "cl_bundle"])
def test_step_never_nan_or_out_of_limits(which, request):
    from hypothesis import given, settings, strategies as st

    ctrl = rrdeploy.load(request.getfixturevalue(which))
    anyf = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64),
                     st.floats(-50, 50))

    @settings(max_examples=300, deadline=None)
    @given(st.lists(anyf, min_size=7, max_size=7), st.booleans())
    def check(est, fresh):
        if fresh:
            ctrl.reset()
        cmd = ctrl.step(est)
        assert math.isfinite(cmd.steer) and math.isfinite(cmd.speed)
        assert abs(cmd.steer) <= ctrl.delta_max + 1e-12
        assert 0.0 <= cmd.speed <= ctrl.v_top + 1e-12

    check()
    cmd = ctrl.step((float("nan"),) * 7)
    assert cmd.diagnostics["held"]


def test_no_jax_on_the_car(msnn_bundle):
    code = ("import sys, rrdeploy; c = rrdeploy.load(sys.argv[1]); "
            "x, y, psi, k = c.line.evaluate(1.0); c.step((float(x), float(y), float(psi), 2.0, "
            "0.0, 0.0, 0.0)); assert 'jax' not in sys.modules and 'rrjax' not in sys.modules; "
            "print('ok')")
    r = subprocess.run([sys.executable, "-c", code, str(msnn_bundle)], capture_output=True,
                       text=True, env={"PYTHONPATH": str(EXPORT), "PATH": "/usr/bin:/bin"},
                       cwd="/")
    assert r.returncode == 0 and "ok" in r.stdout, r.stderr
    r = subprocess.run([sys.executable, "-m", "rrdeploy.cli", "bench", str(msnn_bundle),
                        "--steps", "300"], capture_output=True, text=True,
                       env={"PYTHONPATH": str(EXPORT), "PATH": "/usr/bin:/bin"}, cwd="/")
    assert r.returncode == 0 and "p99" in r.stdout, r.stderr


def test_ros2_node_conversion_without_ros(msnn_bundle):
    """The ROS 2 node's message-to-estimate logic, with no ROS installed: a pose given as a
    quaternion and a body twist gives the same command as the estimate itself."""
    from rrdeploy import ros2_node

    assert "rclpy" not in sys.modules
    rng = np.random.default_rng(2)
    for psi in rng.uniform(-math.pi, math.pi, 20):
        q = (0.0, 0.0, math.sin(psi / 2), math.cos(psi / 2))
        assert abs(math.remainder(ros2_node.yaw_from_quaternion(*q) - psi, 2 * math.pi)) < 1e-12
    assert math.isnan(ros2_node.yaw_from_quaternion(0.0, 0.0, 0.0, 0.0))
    a, b = rrdeploy.load(msnn_bundle), rrdeploy.load(msnn_bundle)
    x, y, psi, k = a.line.point(3.0)
    est = ros2_node.estimate_from_odometry(x + 0.03, y, 0.0, 0.0, math.sin(psi / 2),
                                           math.cos(psi / 2), 2.0, 0.1, 2.0 * k, 0.2, 0.5)
    assert est[3] == pytest.approx(math.hypot(2.0, 0.1))
    c1, c2 = a.step(est), b.step((x + 0.03, y, psi, math.hypot(2.0, 0.1), 2.0 * k, 0.2, 0.5))
    assert (c1.steer, c1.speed) == pytest.approx((c2.steer, c2.speed), abs=1e-12)
    assert ros2_node.estimate_from_odometry(0, 0, 0, 0, 0, 1, -1.0, 0, 0)[3] == -1.0
