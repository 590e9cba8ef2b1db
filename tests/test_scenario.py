"""The scenario vocabulary: envelopes always have a top speed, track specs resolve once, the
reference cache is keyed by values; the flying start and CL's look-ahead on a fast straight."""

import numpy as np
import pytest

import jax
import jax.numpy as jnp


def test_every_envelope_gets_the_cars_top_speed(tmp_path):
    from rrjax.fbga_jax import GGV
    from rrjax.scenario import envelope_top_speed, resolve_envelope

    assert envelope_top_speed("paper") == pytest.approx(0.96 * 5.0)
    for name in ("cautious", "nominal", "extended"):
        assert float(resolve_envelope(name).v_max) == pytest.approx(4.8)
    assert float(resolve_envelope("cautious", preset="forzaeth").v_max) == pytest.approx(9.6)
    assert float(resolve_envelope("cautious", v_max=3.0).v_max) == pytest.approx(3.0)
    # a TUM file has no top speed of its own: it gets the car's
    ggv = tmp_path / "ggv.csv"
    ggv.write_text("# v_mps,ax_max_mps2,ay_max_mps2\n0.0,2.0,4.0\n10.0,2.0,4.0\n")
    assert float(GGV.from_tum(ggv).v_max) > 100
    assert float(resolve_envelope(str(ggv)).v_max) == pytest.approx(4.8)
    with pytest.raises(ValueError, match="unknown envelope 'steep'"):
        resolve_envelope("steep")
    with pytest.raises(ValueError, match="top speed"):
        resolve_envelope("cautious", v_max=-1.0)


def test_track_specs_resolve_once_and_by_content(tmp_path):
    from rrjax.scenario import resolve_track
    from rrjax.track.io import track_to_csv

    jax.config.update("jax_enable_x64", True)
    a = resolve_track("a")
    assert a is resolve_track("A")
    f = tmp_path / "t.csv"
    track_to_csv(a, f)
    t1 = resolve_track(str(f))
    assert t1 is resolve_track(str(f))
    assert abs(float(t1.length) - float(a.length)) < 1e-3
    track_to_csv(resolve_track("B"), f)                # same path, new content: loaded anew
    assert abs(float(resolve_track(str(f)).length) - float(resolve_track("B").length)) < 1e-3
    with pytest.raises(ValueError, match="apply to map.yaml imports only"):
        resolve_track(str(f), direction="cw")
    with pytest.raises(ValueError, match="unknown track"):
        resolve_track("C")


def test_reference_cache_is_keyed_by_value_not_by_label():
    from rrjax.stack.reference import cached_reference
    from rrjax.stack.envelopes import load_envelope

    jax.config.update("jax_enable_x64", True)
    g = load_envelope("cautious")
    r1 = cached_reference("A", g, "one label")
    r2 = cached_reference("A", load_envelope("cautious"), "another label")
    assert r1 is r2
    r3 = cached_reference("A", g.scaled(ay_scale=1.1), "one label")
    assert r3 is not r1 and float(r3.lap_time) < float(r1.lap_time)


def _stadium(straight=40.0, radius=8.0, half_width=1.0):
    from rrjax.track import Track

    n = 400
    pts = []
    for k in range(n):
        u = k / n * (2 * straight + 2 * np.pi * radius)
        if u < straight:
            pts.append((u, -radius))
        elif u < straight + np.pi * radius:
            a = (u - straight) / radius - np.pi / 2
            pts.append((straight + radius * np.cos(a), radius * np.sin(a)))
        elif u < 2 * straight + np.pi * radius:
            pts.append((straight - (u - straight - np.pi * radius), radius))
        else:
            a = (u - 2 * straight - np.pi * radius) / radius + np.pi / 2
            pts.append((radius * np.cos(a), radius * np.sin(a)))
    return Track.from_points(np.array(pts), half_width, half_width, ds=0.05)


def test_cl_corrects_an_offset_on_a_fast_straight_and_the_start_is_capped():
    # 4.8 m/s on a straight, started 20 cm off the line: with the paper's 1.4 m look-ahead the
    # steering preview (0.72 m ahead) sits at the clothoid's mid-length, where an S-curve back
    # to the line has no curvature, and the offset stays; with the look-ahead extended so the
    # preview is in its first 40 % (StackConfig.cl_preview_share), it is gone within 3 s.
    from rrjax.control import LookaheadSchedule
    from rrjax.dynamics import preset
    from rrjax.fbga_jax import GGV
    from rrjax.stack import StackConfig, make_params, rollout
    from rrjax.stack import cast_floats, init_state
    from rrjax.stack.reference import reference_from_profile

    jax.config.update("jax_enable_x64", True)
    line = _stadium()
    ref = reference_from_profile(line, np.full(line.n_knots, 4.8), np.zeros(line.n_knots))
    ref = ref.astype(jnp.float32)
    vp, vc = preset("paper")
    vp = vp.replace(pos_noise=jnp.asarray(0.0), yaw_noise=jnp.asarray(0.0),
                    gyro_noise=jnp.asarray(0.0), speed_noise=jnp.asarray(0.0))
    dev = {}
    for share in (0.4, None):
        cfg = StackConfig(controller="cl", steering="kinematic", velocity="raceline",
                          vehicle=vc, n_laps=1, log_every=1, cl_preview_share=share)
        # the paper's 1.4 m held to 6 m/s: the look-ahead of the question
        la = LookaheadSchedule.make(1.4, 1.4, 1.0, 6.0)
        p = cast_floats(make_params(vp, GGV.cautious(), la, config=cfg), jnp.float32)
        _, log = rollout(ref, p, cfg, jax.random.PRNGKey(0), 450, s0=2.0, n0=0.2)
        dev[share] = np.abs(np.asarray(log.n))
    assert dev[0.4][-60:].max() < 0.02
    assert dev[None][-60:].mean() > 3 * dev[0.4][-60:].mean()
    # a profile faster than the car: the flying start is at the car's top speed
    fast = reference_from_profile(line, np.full(line.n_knots, 9.0), np.zeros(line.n_knots))
    st = init_state(fast, p, cfg, jax.random.PRNGKey(0))
    assert float(st.plant.q[3]) <= float(vp.v_max) + 1e-6



def test_build_one_setup_switch_stacks_and_clear_errors(tmp_path):
    """build: one switch config for several stacks whose params select each branch, the
    paper look-ahead per controller, the nominal wheelbase under a randomised plant, and
    errors that say what is missing before any solve."""
    from rrjax.dynamics.randomize import sample_plants
    from rrjax.scenario import Stack, build

    jax.config.update("jax_enable_x64", True)
    stacks = ["pp-kinematic-raceline", "cl-kinematic-fbga"]
    sc = build("A", stacks, "cautious", laps=1)
    assert (sc.config.controller, sc.config.steering, sc.config.velocity) == \
        ("switch", "kinematic", "switch")
    assert sc.ref.line.s.dtype == jnp.float32 and sc.ref64.line.s.dtype == jnp.float64
    p_pp, p_cl = sc.params_for("pp-kinematic-raceline"), sc.params_for(Stack("cl", "kinematic",
                                                                             "fbga"))
    assert (int(p_pp.controller_id), int(p_pp.velocity_id)) == (0, 0)
    assert (int(p_cl.controller_id), int(p_cl.velocity_id)) == (1, 1)
    assert float(p_pp.lookahead.l_min) == pytest.approx(0.8)     # the paper's PP schedule
    assert float(p_cl.lookahead.l_min) == pytest.approx(1.0)     # and CL's
    wide = sc.params_for(lookahead_scale=1.5)
    assert float(wide.lookahead.l_max) == pytest.approx(1.5 * float(p_pp.lookahead.l_max))
    car = jax.tree_util.tree_map(lambda a: a[1], sample_plants(sc.vehicle, jax.random.PRNGKey(3),
                                                               2))
    p_car = sc.params_for(vehicle=car)
    assert float(p_car.wheelbase) == pytest.approx(float(sc.vehicle.wheelbase))
    assert float(p_car.vehicle.mu) == pytest.approx(float(car.mu))
    # the same words give the same reference (solved once): a second build reuses it
    assert build("A", "pp-kinematic-raceline", "cautious").ref64 is sc.ref64
    with pytest.raises(ValueError, match="unknown stack 'lqr-kinematic-fbga'"):
        build("A", "lqr-kinematic-fbga")
    with pytest.raises(ValueError, match="MS-NN steering needs an MS-NN"):
        build("A", "pp-msnn-raceline")
    with pytest.raises(FileNotFoundError, match="no MS-NN parameter file"):
        build("A", "pp-msnn-raceline", msnn=tmp_path / "nothing")


def test_msnn_is_one_object_saved_and_loaded_by_msnn_io(tmp_path):
    from rrjax.msnn import MSNN, MSNNConfig, predict
    from rrjax.msnn.io import load, save

    m = MSNN.init(MSNNConfig("extended", 2, 4))
    m = m.with_weights(hd=np.arange(6) * 1e-3, taps=np.full((2, 5), 0.3))
    save(m, tmp_path / "m")
    back = load(tmp_path / "m")
    assert back.config == m.config
    np.testing.assert_allclose(back.params.taps, m.params.taps)
    x = jnp.linspace(0.1, 0.5, 5)
    assert float(back(x, 2.0 + x, x, 0 * x)) == pytest.approx(
        float(predict(m.params, m.config, x, 2.0 + x, x, 0 * x)), rel=1e-6)
    with pytest.raises(ValueError, match="taps has shape"):
        m.with_weights(taps=np.ones((1, 5)))
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "params.json").write_text('{"kind": "extended"}')
    with pytest.raises(ValueError, match="bad/params.json: not an MS-NN parameter file"):
        load(tmp_path / "bad")


def test_tunables_are_named_and_ravel_round_trips():
    from jax.flatten_util import ravel_pytree

    from rrjax.scenario import build
    from rrjax.train.tune import Tunables

    jax.config.update("jax_enable_x64", True)
    p = build("A", "pp-kinematic-fbga", "cautious").params
    t = Tunables.of(p, ("ggv", "lookahead"))
    vec, unravel = ravel_pytree(t)
    assert vec.shape == (4,) and t.names() == ["ggv.ax_scale", "ggv.ay_scale",
                                               "lookahead.l_max", "lookahead.l_min"]
    # a step in log space by name moves exactly that quantity
    moved = t.replace(lookahead={**t.lookahead, "l_max": t.lookahead["l_max"] + np.log(2.0)})
    q = unravel(ravel_pytree(moved)[0]).apply(p)
    assert float(q.lookahead.l_max) == pytest.approx(2 * float(p.lookahead.l_max), rel=1e-6)
    assert float(q.lookahead.l_min) == pytest.approx(float(p.lookahead.l_min), rel=1e-6)
    assert float(q.ggv.ax_scale) == pytest.approx(float(p.ggv.ax_scale), rel=1e-6)
    # the optimiser's unit steps: 1 for the logs
    assert np.all(np.asarray(ravel_pytree(t.step_scale())[0]) == 1.0)
