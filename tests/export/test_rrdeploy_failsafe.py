"""rrdeploy fails safe: unusable estimates (missing, NaN, frozen, jumping, reversed) hold the
last command for at most the hold limit, then the car brakes to a stop with the steering held;
bundles are checked for sense, not only for corruption, and never end in a traceback."""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

EXPORT = Path(__file__).resolve().parents[2] / "export"
sys.path.insert(0, str(EXPORT))

import rrdeploy  # noqa: E402
from rrdeploy import ros2_node  # noqa: E402
from rrdeploy.bundle import BundleError, array_sha256, load_bundle  # noqa: E402
from rrdeploy.controller import HOLD_LIMIT_S  # noqa: E402

from rrjax.deploy.bundle import write_bundle  # noqa: E402
from rrjax.fbga_jax import GGV  # noqa: E402

from tests.export.test_rrdeploy import _stack  # noqa: E402

DT = 1.0 / 150.0
BRAKE = 4.0          # [m/s^2] the test envelope's braking limit


@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    """PP + kinematic + FBGA on Track A, an envelope braking at 4 m/s^2."""
    d = tmp_path_factory.mktemp("failsafe")
    ref, p, cfg = _stack("kinematic", "fbga", fbga_ggv=GGV.ellipse(2.0, -BRAKE, 3.0))
    write_bundle(d / "b", ref, p, cfg)
    return d / "b"


def _drive(ctrl, n, v=3.0, s0=1.0):
    """``n`` cycles of plausible estimates along the raceline at speed ``v`` (the last
    command and the estimates' end point)."""
    ctrl.reset(s0)
    cmd = None
    for i in range(n):
        s = s0 + v * DT * i
        x, y, psi, k = ctrl.line.point(s)
        cmd = ctrl.step((x + 0.01, y, psi, v, v * k, 0.0, v * v * k), t=i * DT)
    return cmd, n


def test_one_second_of_nan_after_a_drive_stops_the_car(bundle):
    ctrl = rrdeploy.load(bundle)
    assert ctrl.hold_limit_s == HOLD_LIMIT_S
    cmd, n = _drive(ctrl, 150)
    assert cmd.speed > 2.5 and ctrl.status["state"] == "ok"
    speeds, steers, states = [], [], []
    for i in range(150):                                 # 1 s of NaN at 150 Hz
        c = ctrl.step((math.nan,) * 7, t=(n + i) * DT)
        speeds.append(c.speed)
        steers.append(c.steer)
        states.append(ctrl.status["state"])
    speeds = np.array(speeds)
    assert speeds[-1] == 0.0
    assert ctrl.status["state"] == "stopped" and "non-finite" in ctrl.status["reason"]
    assert "stopped" in c.diagnostics["reason"]
    # held for the hold limit, then braking at the envelope's limit, steering held
    n_hold = int(round(HOLD_LIMIT_S / DT))
    assert np.all(speeds[:n_hold - 1] == cmd.speed) and states[0] == "held"
    assert "braking" in states
    dv = -np.diff(speeds[n_hold:])
    assert np.all(dv >= -1e-12) and dv.max() <= BRAKE * DT + 1e-9
    assert np.all(np.array(steers) == cmd.steer)
    # the car stays stopped while the input is bad, and goes on after RESUME_S of good input
    for i in range(10):
        assert ctrl.step(None, t=(n + 150 + i) * DT).speed == 0.0
    s = 1.0 + 3.0 * DT * (n + 160)
    resumed = []
    for i in range(40):
        x, y, psi, k = ctrl.line.point(s + 0.5 * DT * i)
        resumed.append(ctrl.step((x, y, psi, 0.5, 0.0, 0.0, 0.0), t=(n + 160 + i) * DT).speed)
    assert resumed[0] == 0.0 and resumed[-1] > 0.0 and ctrl.status["state"] == "ok"


def test_a_reversed_heading_is_not_driven(bundle):
    ctrl = rrdeploy.load(bundle)
    x, y, psi, k = ctrl.line.point(2.0)
    ctrl.reset(2.0)
    c = ctrl.step((x, y, psi + math.pi, 2.0, 0.0, 0.0, 0.0), t=0.0)
    assert c.speed == 0.0 and "reversed" in c.diagnostics["reason"]
    # after a good drive, a heading that flips is implausible: held, then braked to 0
    cmd, n = _drive(ctrl, 60)
    for i in range(200):
        s = 1.0 + 3.0 * DT * (n + i)
        x, y, psi, k = ctrl.line.point(s)
        c = ctrl.step((x, y, psi + math.pi, 3.0, 0.0, 0.0, 0.0), t=(n + i) * DT)
        assert c.speed <= cmd.speed
    assert c.speed == 0.0 and ctrl.status["state"] == "stopped"


def test_a_frozen_estimate_and_a_silent_input_stop_the_car(bundle):
    ctrl = rrdeploy.load(bundle)
    cmd, n = _drive(ctrl, 60)
    x, y, psi, k = ctrl.line.point(1.0 + 3.0 * DT * n)
    est = (x, y, psi, 3.0, 3.0 * k, 0.0, 9.0 * k)
    first = ctrl.step(est, t=n * DT)
    assert not first.diagnostics["held"]
    for i in range(1, 200):
        c = ctrl.step(est, t=(n + i) * DT)
    assert c.speed == 0.0 and "frozen" in ctrl.status["reason"]
    cmd, n = _drive(ctrl, 60)
    for i in range(200):                                  # the watchdog: no estimate at all
        c = ctrl.step(None, t=(n + i) * DT)
    assert c.speed == 0.0 and "no estimate" in ctrl.status["reason"]


def test_any_input_sequence_ends_stopped_within_the_limit(bundle):
    from hypothesis import given, settings, strategies as st

    ctrl = rrdeploy.load(bundle)
    anyf = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64),
                     st.floats(-50, 50))
    junk = st.one_of(
        st.none(), st.just((math.nan,) * 7), st.lists(anyf, min_size=7, max_size=7),
        st.lists(anyf, min_size=0, max_size=9), st.just("frozen"), st.just("reversed"),
        # a jump beyond the top speed's reach over the whole fault window (about 1.5 s): a
        # smaller, consistent jump is a relocalisation the runtime may accept and resume on
        # (test_a_consistent_relocalisation_is_held_then_resumed)
        st.tuples(st.floats(20, 40), st.floats(-math.pi, math.pi)).map(
            lambda d: ("jump", (d[0] * math.cos(d[1]), d[0] * math.sin(d[1])))))

    @settings(max_examples=60, deadline=None)
    @given(st.integers(5, 120), st.lists(junk, min_size=1, max_size=40))
    def check(n_good, pattern):
        cmd, n = _drive(ctrl, n_good)
        v_good = cmd.speed
        last = ctrl.last_raw                             # "frozen": the last good estimate
        # the faults, repeated until the hold limit and a full stop at the braking limit
        n_bad = int((HOLD_LIMIT_S + ctrl.v_top / ctrl.stop_decel(ctrl.v_top)) / DT) + 3
        for i in range(n_bad):
            kind = pattern[i % len(pattern)]
            s = 1.0 + 3.0 * DT * (n + i)
            x, y, psi, k = ctrl.line.point(s)
            if kind == "frozen":
                est = last
            elif kind == "reversed":
                est = (x, y, psi + math.pi, 3.0, 0.0, 0.0, 0.0)
            elif isinstance(kind, tuple) and kind and kind[0] == "jump":
                est = (x + kind[1][0], y + kind[1][1], psi, 3.0, 0.0, 0.0, 0.0)
            else:
                est = kind
            last = est if est is not None else last
            c = ctrl.step(est, t=(n + i) * DT)
            assert math.isfinite(c.steer) and math.isfinite(c.speed)
            assert abs(c.steer) <= ctrl.delta_max and 0.0 <= c.speed <= ctrl.v_top
            assert c.speed <= v_good + 1e-12              # faults never speed the car up
        assert c.speed == 0.0, ctrl.status

    check()


def test_a_consistent_relocalisation_is_held_then_resumed(bundle):
    """A 1.4 m jump of the estimate (a particle filter that re-converges): implausible at
    first (held), then the jumped estimates are within a car's reach of the last accepted
    one and consistent with each other: after RESUME_S of them the car drives again."""
    from rrdeploy.controller import RESUME_S

    ctrl = rrdeploy.load(bundle)
    cmd, n = _drive(ctrl, 150)
    states, speeds = [], []
    for i in range(150):
        s = 1.0 + 3.0 * DT * (n + i)
        x, y, psi, k = ctrl.line.point(s)
        c = ctrl.step((x + 1.0, y + 1.0, psi, 3.0, 3.0 * k, 0.0, 9.0 * k), t=(n + i) * DT)
        states.append(ctrl.status["state"])
        speeds.append(c.speed)
        if i == 0:
            assert "position jump" in c.diagnostics["reason"]
    assert states[0] == "held"
    first_ok = states.index("ok")
    assert "resuming" in states[:first_ok]
    assert states[first_ok:] == ["ok"] * (150 - first_ok)
    resumed_at = states.index("resuming")
    assert (first_ok - resumed_at) * DT >= RESUME_S - 1e-9
    assert max(speeds[resumed_at:first_ok]) <= speeds[resumed_at - 1]   # no speed-up while it waits


def test_ros2_node_publishes_the_stop_and_a_diagnostic(bundle):
    """The node's watchdog cycle (no odometry within a cycle) and its diagnostic, without ROS."""
    ctrl = rrdeploy.load(bundle, hold_limit_s=0.05)
    assert ctrl.hold_limit_s == 0.05
    cmd, n = _drive(ctrl, 60)
    level, message, values = ros2_node.diagnostic(cmd, ctrl)
    assert level == ros2_node.OK_LEVEL and values["state"] == "ok"
    out = [ros2_node.watchdog_command(ctrl, t_now=(n + i) * DT, t_last_estimate=(n - 1) * DT)
           for i in range(200)]
    assert out[0] is None                          # within a cycle of the last estimate: wait
    assert out[-1].speed == 0.0
    level, message, values = ros2_node.diagnostic(out[-1], ctrl)
    assert level == ros2_node.ERROR_LEVEL and "no estimate" in message
    assert values["state"] == "stopped"


# ------------------------------------------------------------------------------ bundles
def _edit(bundle, tmp_path, name, edit_manifest=None, edit_arrays=None, rehash=True):
    """A copy of ``bundle`` with its manifest and/or arrays edited (and, for the arrays,
    their hashes renewed, as a writer's bug or a hand edit would leave them)."""
    d = tmp_path / name
    d.mkdir()
    m = json.loads((bundle / "manifest.json").read_text())
    z = dict(np.load(bundle / "arrays.npz"))
    if edit_arrays:
        edit_arrays(z)
        for k, v in z.items():
            m["arrays"][k] = {"shape": list(v.shape), "dtype": str(v.dtype),
                              "sha256": array_sha256(v)}
    if edit_manifest:
        edit_manifest(m)
    if rehash:
        from rrdeploy.bundle import manifest_sha256

        m["manifest_sha256"] = manifest_sha256(m)
    np.savez(d / "arrays.npz", **z)
    (d / "manifest.json").write_text(json.dumps(m))
    return d


def _set(path, value):
    def edit(m):
        node = m
        for k in path[:-1]:
            node = node[k]
        if value is KeyError:
            del node[path[-1]]
        else:
            node[path[-1]] = value
    return edit


def test_the_manifest_is_under_the_hash(bundle, tmp_path):
    d = _edit(bundle, tmp_path, "dt", _set(("stack", "dt"), 10.0), rehash=False)
    with pytest.raises(BundleError, match="manifest.*sha256"):
        rrdeploy.load(d)
    d = _edit(bundle, tmp_path, "nohash", _set(("manifest_sha256",), KeyError), rehash=False)
    with pytest.raises(BundleError, match="manifest_sha256"):
        rrdeploy.load(d)


@pytest.mark.parametrize("path,value,match", [
    (("stack", "dt"), 10.0, "stack.dt"),
    (("stack", "dt"), 0.0, "stack.dt"),
    (("stack", "horizon_nodes"), 0, "stack.horizon_nodes"),
    (("stack", "horizon_nodes"), 1, "stack.horizon_nodes"),
    (("stack", "horizon_nodes"), 2.5, "stack.horizon_nodes"),
    (("stack", "horizon_m"), KeyError, "stack.horizon_m"),
    (("stack", "horizon_m"), "far", "stack.horizon_m"),
    (("stack", "horizon_m"), float("inf"), "stack.horizon_m"),
    (("stack", "hold_limit_s"), -1.0, "hold_limit_s"),
    (("stack",), "pp", "stack"),
    (("arrays", "line_kappa", "sha256"), KeyError, "line_kappa.*sha256"),
    (("arrays",), [], "arrays"),
])
def test_manifest_fields_are_checked(bundle, tmp_path, path, value, match):
    d = _edit(bundle, tmp_path, "m", _set(path, value))
    with pytest.raises(BundleError, match=match):
        rrdeploy.load(d)


@pytest.mark.parametrize("name,value,match", [
    ("delta_max", math.nan, "delta_max.*finite"),
    ("delta_max", -0.3, "delta_max.*> 0"),
    ("v_top", math.inf, "v_top.*finite"),
    ("wheelbase", 0.0, "wheelbase"),
    ("line_length", -1.0, "line_length"),
    ("lookahead_v_high", 0.5, "lookahead_v_high"),
    ("profile_v", "nan-one", "profile_v.*finite"),
    ("line_w_left", "neg-one", "line_w_left"),
    ("ggv_ax_min", "pos", "ggv_ax_min"),
])
def test_array_values_are_checked(bundle, tmp_path, name, value, match):
    def edit(z):
        a = np.array(z[name], dtype=float)
        if value == "nan-one":
            a[3] = np.nan
        elif value == "neg-one":
            a[3] = -0.1
        elif value == "pos":
            a = np.abs(a) + 1.0
        else:
            a = np.array(value)
        z[name] = a
    d = _edit(bundle, tmp_path, "a", edit_arrays=edit)
    with pytest.raises(BundleError, match=match):
        rrdeploy.load(d)


def test_older_bundles_without_the_manifest_hash_still_load(bundle, tmp_path):
    def v2(m):
        m["schema_version"] = 2
        m.pop("manifest_sha256", None)
        m["stack"].pop("hold_limit_s", None)
    d = _edit(bundle, tmp_path, "v2", v2, rehash=False)
    ctrl = rrdeploy.load(d)
    assert ctrl.hold_limit_s == HOLD_LIMIT_S
    assert load_bundle(d)[0]["schema_version"] == 2


def test_rrdeploy_bench_never_shows_a_traceback(bundle, tmp_path):
    cases = [_edit(bundle, tmp_path, "h0", _set(("stack", "horizon_nodes"), 0)),
             _edit(bundle, tmp_path, "hm", _set(("stack", "horizon_m"), KeyError)),
             _edit(bundle, tmp_path, "sh", _set(("arrays", "line_kappa", "sha256"), KeyError)),
             tmp_path / "missing"]
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "manifest.json").write_bytes(b"\x00\xff\xfe garbage")
    (tmp_path / "junk" / "arrays.npz").write_bytes(b"PK\x03\x04 not a zip")
    cases.append(tmp_path / "junk")
    for d in cases:
        r = subprocess.run([sys.executable, "-m", "rrdeploy.cli", "bench", str(d), "--steps",
                            "10"], capture_output=True, text=True,
                           env={"PYTHONPATH": str(EXPORT), "PATH": "/usr/bin:/bin"}, cwd="/")
        assert r.returncode == 2, (d, r.stdout, r.stderr)
        assert "Traceback" not in r.stderr and r.stderr.startswith("rrdeploy: error:"), r.stderr
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr
