"""Minimum-time raceline (point-mass OCP): the analytic circle, better than driving the centre
line, and an exported file that respects its own envelope and the track."""

import json

import numpy as np
import pytest

from rrjax.fbga_jax import GGV, fbga_cyclic
from rrjax.raceline import RacelineError, solve_min_time
from rrjax.raceline.export import raceline_from_ocp
from rrjax.track import Track, builtin
from rrjax.track.io import read_raceline_csv


def _circle_track(radius, half_width, ds=0.1):
    th = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    return Track.from_points(np.c_[radius * np.cos(th), radius * np.sin(th)], half_width,
                             half_width, ds=ds)


def test_circle_lap_time_is_two_pi_r_over_sqrt_ay_r():
    # Driving counter-clockwise, the fastest line is the innermost circle R_in (the ellipse
    # gives v = sqrt(ay R) on a circle and the lap 2 pi R / v grows with R).
    R, w, car, margin, ay = 3.0, 0.5, 0.3, 0.05, 3.0
    track = _circle_track(R, w)
    res = solve_min_time(track, GGV.ellipse(1.0, -1.0, ay), car_width=car, safety_margin=margin)
    r_in = R - (w - car / 2 - margin)
    expected = 2 * np.pi * r_in / np.sqrt(ay * r_in)
    assert abs(res.lap_time - expected) / expected < 2e-3
    np.testing.assert_allclose(res.n, w - car / 2 - margin, atol=2e-3)
    # envelope theorem: T = 2 pi sqrt(r / (s ay)) in the lateral scale s, so dT/ds = -T / 2;
    # the longitudinal scale and the top speed are inactive
    g = res.dT_dparams
    assert g["ay_scale"] == pytest.approx(-res.lap_time / 2, rel=1e-4)
    assert abs(g["ax_scale"]) < 1e-5 and abs(g["v_max"]) < 1e-5


@pytest.fixture(scope="module")
def track_a_solution():
    track = builtin("A")
    return track, solve_min_time(track, GGV.cautious())


def test_ocp_line_is_faster_than_the_centre_line_with_fbga(track_a_solution):
    track, res = track_a_solution
    s = np.append(np.asarray(track.s), float(track.length))
    k = np.append(np.asarray(track.kappa), float(track.kappa[0]))
    centre = float(fbga_cyclic(s, k, GGV.cautious()).lap_time)
    assert res.status == "Solve_Succeeded"
    assert res.lap_time < 0.95 * centre


def test_lap_time_gradient_matches_finite_differences(track_a_solution):
    track, res = track_a_solution
    g = GGV.cautious()
    for name in ("ax_scale", "ay_scale"):
        h = 1e-3 * float(getattr(g, name))
        t = [solve_min_time(track, g.replace(**{name: getattr(g, name) + d}),
                            warm_start=res).lap_time for d in (h, -h)]
        fd = (t[0] - t[1]) / (2 * h)
        assert res.dT_dparams[name] == pytest.approx(fd, rel=1e-3), name
    assert res.dT_dparams["ay_scale"] < res.dT_dparams["ax_scale"] < 0   # lateral grip matters most
    # a top speed below the line's own binds, and its multiplier is the gradient
    capped = solve_min_time(track, g.replace(v_max=2.0), warm_start=res)
    t2 = solve_min_time(track, g.replace(v_max=2.0 + 1e-3), warm_start=capped).lap_time
    assert capped.dT_dparams["v_max"] == pytest.approx((t2 - capped.lap_time) / 1e-3, rel=2e-2)


def test_exported_line_respects_its_envelope_and_the_track(track_a_solution, tmp_path):
    from rrjax.raceline.export import write_raceline

    track, res = track_a_solution
    info = write_raceline(tmp_path, track, res, GGV.cautious(), "cautious")
    data = read_raceline_csv(tmp_path / "raceline.csv")
    v, k, ax = data.v, data.kappa, data.ax
    assert np.all(v**2 * np.abs(k) <= 3.0 * (1 + 1e-3))
    ay_seg = np.minimum(np.abs(k) * v**2, np.abs(np.roll(k, -1)) * np.roll(v, -1) ** 2)
    r = np.clip(ay_seg / 3.0, 0, 1)
    assert np.all(np.abs(ax) <= np.sqrt(1 - r**2) * (1 + 1e-3) + 1e-6)
    f = track.project(data.x, data.y)
    wl, wr = (np.asarray(a) for a in track.bounds_width(f.s))
    n = np.asarray(f.n)
    assert np.all(n <= wl - 0.15 + 1e-3) and np.all(n >= -wr + 0.15 - 1e-3)
    # The file's own lap time (trapezoidal on its rows) is the reported one.
    seg = np.diff(np.append(data.s, data.length))
    own = np.sum(2 * seg / (v + np.roll(v, -1)))
    assert abs(own - info["lap_time_s"]) / info["lap_time_s"] < 5e-3
    doc = json.loads((tmp_path / "raceline.json").read_text())
    assert doc["feasible"] is True and doc["dT_dparams"]["ay_scale"] < 0
    # the same line for f1tenth_gym (its loader: np.loadtxt, ';', 3 rows skipped) and for
    # the ForzaETH stack (global_waypoints.json), and the ForzaETH file read back as a track
    from rrjax.track.io import read_forzaeth_json, track_from_forzaeth

    gym = np.loadtxt(tmp_path / "raceline_f1tenth_gym.csv", delimiter=";", skiprows=3)
    tum = np.loadtxt(tmp_path / "raceline.csv", delimiter=";")[:-1]     # TUM: closed
    np.testing.assert_array_equal(gym, tum)
    fz = read_forzaeth_json(tmp_path / "global_waypoints.json", "global_traj_wpnts_iqp")
    np.testing.assert_allclose(np.c_[fz["x_m"], fz["y_m"], fz["vx_mps"]],
                               np.c_[data.x, data.y, data.v], atol=1e-12)
    width = np.asarray(track.bounds_width(track.project(data.x, data.y).s)).sum(0)
    np.testing.assert_allclose(fz["d_left"] + fz["d_right"], width, atol=1e-6)
    np.testing.assert_allclose(np.cos(fz["psi_rad"] - data.psi), 1.0, atol=1e-12)  # 0 = +x
    sp = read_forzaeth_json(tmp_path / "global_waypoints.json", "global_traj_wpnts_sp")
    assert np.sum(np.hypot(np.diff(sp["x_m"]), np.diff(sp["y_m"]))) < float(track.length)
    back = track_from_forzaeth(tmp_path / "global_waypoints.json")
    assert float(back.length) == pytest.approx(float(track.length), rel=1e-4)


def test_bad_forzaeth_files_name_the_key(tmp_path):
    from rrjax.track.io import FileFormatError, read_forzaeth_json

    p = tmp_path / "w.json"
    p.write_text("{\"centerline_waypoints\": {\"wpnts\": 3}}")
    with pytest.raises(FileFormatError, match="list 'wpnts'"):
        read_forzaeth_json(p)
    wp = [{"x_m": float(i), "y_m": 0.0, "d_left": 0.5, "d_right": 0.5} for i in range(5)]
    wp[3]["d_left"] = -0.1
    p.write_text(json.dumps({"centerline_waypoints": {"wpnts": wp}}))
    with pytest.raises(FileFormatError, match=r"wpnts\[3\].d_left must be > 0"):
        read_forzaeth_json(p)
    wp[3]["d_left"], wp[2]["x_m"] = 0.5, "a"
    p.write_text(json.dumps({"centerline_waypoints": {"wpnts": wp}}))
    with pytest.raises(FileFormatError, match=r"wpnts\[2\].x_m: expected a number"):
        read_forzaeth_json(p)
    p.write_text("{not json")
    with pytest.raises(FileFormatError, match="w.json:1: not valid JSON"):
        read_forzaeth_json(p)


def test_too_narrow_track_is_a_clear_error():
    with pytest.raises(RacelineError, match="too narrow"):
        solve_min_time(_circle_track(3.0, 0.1), GGV.cautious(), car_width=0.31, safety_margin=0.05)


@pytest.mark.parametrize("make", [
    lambda: GGV.diamond(1.5, -2.0, 5.0),
    lambda: GGV.superellipse(1.5, -2.0, 5.0, 3.0, 2.5),
    lambda: GGV.table(np.array([0.0, 2.0, 4.0, 6.0]), np.array([2.0, 1.8, 1.6, 1.4]),
                      np.array([6.0, 5.6, 5.2, 4.8])),
], ids=["diamond", "superellipse", "table"])
def test_other_envelope_kinds_solve_and_beat_the_centre_line(make):
    ggv = make()
    track = builtin("A", ds=0.1)
    res = solve_min_time(track, ggv)
    s = np.append(np.asarray(track.s), float(track.length))
    k = np.append(np.asarray(track.kappa), float(track.kappa[0]))
    assert res.lap_time < float(fbga_cyclic(s, k, ggv, solver="exact").lap_time)


def test_shortest_path_on_an_annulus_is_the_inner_circle():
    from rrjax.raceline.qp import shortest_path

    R, w, car, margin = 3.0, 0.5, 0.3, 0.05
    a, pts = shortest_path(_circle_track(R, w), car_width=car, safety_margin=margin)
    r_in = R - (w - car / 2 - margin)
    np.testing.assert_allclose(np.hypot(pts[:, 0], pts[:, 1]), r_in, atol=1e-6)


@pytest.mark.parametrize("name", ["A", "B"])
def test_ocp_line_beats_the_min_curvature_and_shortest_path_pipelines(name, track_a_solution):
    """The TUM recipe (its own minimum-curvature QP, then the forward-backward speed profile)
    and the shortest path, both with FBGA on the same envelope, are slower than the OCP."""
    pytest.importorskip("trajectory_planning_helpers")
    from rrjax.raceline.qp import qp_line

    g = GGV.cautious()
    track, res = track_a_solution if name == "A" else (builtin("B"), None)
    res = res if res is not None else solve_min_time(track, g)
    _, prof, _ = raceline_from_ocp(track, res, g)
    ocp = float(prof.lap_time)
    mc_line, mc = qp_line(track, g, "min_curvature")
    sp_line, sp = qp_line(track, g, "shortest_path")
    assert ocp < float(mc.lap_time) < float(sp.lap_time)
    assert ocp < 0.99 * float(mc.lap_time)            # the target: >= 1 % faster
    assert float(sp_line.length) < float(mc_line.length) < float(track.length)


def test_envelope_without_a_feasible_speed_is_refused_with_the_reason():
    # top speed below the OCP's minimum speed: no feasible lap, said before IPOPT runs
    with pytest.raises(RacelineError, match="v_max"):
        solve_min_time(_circle_track(3.0, 0.5), GGV.ellipse(1.0, -1.0, 3.0, v_max=0.1))


def test_jerk_limit_holds_between_nodes_and_costs_time(track_a_solution):
    track, free = track_a_solution
    j = 5.0
    res = solve_min_time(track, GGV.cautious(), jerk_max=j, warm_start=free)
    ds = float(track.length) / len(res.s)
    dt = (1 - res.n * np.asarray(track.kappa)) / (res.v * np.cos(res.chi))   # s per metre
    t_seg = 0.5 * ds * (dt + np.roll(dt, -1))
    for a in (res.ax, res.ay):
        assert np.max(np.abs(np.roll(a, -1) - a) / t_seg) <= j * (1 + 1e-6)
    rate_free = np.max(np.abs(np.roll(free.ax, -1) - free.ax) / t_seg)
    assert rate_free > 3 * j                                  # the limit is active
    assert free.lap_time < res.lap_time < 1.01 * free.lap_time
    with pytest.raises(RacelineError, match="jerk_max"):
        solve_min_time(track, GGV.cautious(), jerk_max=0.0)
