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
    from rrjax.stack.loop import cast_floats, init_state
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

