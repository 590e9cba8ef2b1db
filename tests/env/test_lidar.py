"""The simulated LiDAR against Shapely's ray/line intersection (GEOS) on a real lab map, the
whole bound polylines (no window), and the geometry of a straight look at the bounds."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rrjax.env import LidarConfig, scan, walls
from rrjax.track.load import resolve_track

shapely = pytest.importorskip("shapely")
from shapely.geometry import LineString, Point  # noqa: E402

MAP = "tests/data/forzaeth/JFR_racingv5/global_waypoints.json"   # ForzaETH's race_stack


@pytest.fixture(scope="module")
def track():
    return resolve_track(MAP)


def _reference_ranges(track, cfg, x, y, psi):
    """Shapely: each ray against the full closed bound polylines (the points :func:`walls`
    samples, every one of them)."""
    w = walls(track, cfg, jnp.float64)
    rings = [LineString(np.vstack([b[w.back:w.back + w.n], b[w.back:w.back + 1]]))
             for b in (np.asarray(w.left), np.asarray(w.right))]
    o = np.array([x + cfg.x_offset * math.cos(psi), y + cfg.x_offset * math.sin(psi)])
    out = []
    for a in psi + cfg.angles():
        ray = LineString([o, o + cfg.range_max * np.array([math.cos(a), math.sin(a)])])
        d = cfg.range_max
        for ring in rings:
            hit = ray.intersection(ring)
            if not hit.is_empty:
                d = min(d, Point(o).distance(hit))
        out.append(d)
    return np.clip(np.array(out), cfg.range_min, cfg.range_max)


def test_scan_matches_shapely_on_a_real_map(track):
    cfg = LidarConfig(beams=181, noise=0.0, x_offset=0.1)
    w = walls(track, cfg, jnp.float64)
    f = jax.jit(lambda x, y, psi, s: scan(w, x, y, psi, s, None, cfg))
    rng = np.random.default_rng(0)
    length = float(track.length)
    # poses inside the track, across the start/finish seam too
    for s in list(rng.uniform(0, length, 5)) + [0.05, length - 0.05]:
        p = track.evaluate(jnp.asarray(s))
        wl, wr = (float(v) for v in track.bounds_width(jnp.asarray(s)))
        n = rng.uniform(-0.5 * wr, 0.5 * wl)
        psi = float(p.psi) + rng.uniform(-0.4, 0.4)
        x = float(p.x) - n * math.sin(float(p.psi))
        y = float(p.y) + n * math.cos(float(p.psi))
        got = np.asarray(f(x, y, psi, s))
        want = _reference_ranges(track, cfg, x, y, psi)
        assert got.shape == (cfg.beams,)
        np.testing.assert_allclose(got, want, atol=1e-6, err_msg=f"pose at s={s:.2f} m")
        assert (want < cfg.range_max).sum() > cfg.beams // 2   # the walls are in view


def test_side_beams_see_the_bounds_at_their_widths():
    """On Track B's centre line, heading along it: the beams at -90 and +90 degrees measure
    the right and left widths, to the polyline's chord error (bounds parallel to the line
    there; on the lab map the bound's own curvature moves the hit point by up to 0.14 m)."""
    track = resolve_track("B")
    cfg = LidarConfig(beams=5, fov=math.pi, noise=0.0)     # -90, -45, 0, 45, 90 degrees
    w = walls(track, cfg, jnp.float64)
    for f in np.linspace(0.03, 0.97, 12):
        s = jnp.asarray(float(track.length) * f)
        p = track.evaluate(s)
        wl, wr = track.bounds_width(s)
        r = scan(w, p.x, p.y, p.psi, s, None, cfg)
        assert abs(float(r[0]) - float(wr)) < 0.01 and abs(float(r[-1]) - float(wl)) < 0.01


def test_noise_and_limits(track):
    cfg = LidarConfig(beams=360, noise=0.05)
    w = walls(track, cfg)
    p = track.evaluate(jnp.asarray(1.0))
    clean = scan(w, p.x, p.y, p.psi, 1.0, None, LidarConfig(beams=360, noise=0.0))
    noisy = scan(w, p.x, p.y, p.psi, 1.0, jax.random.PRNGKey(0), cfg)
    inside = (clean > 0.5) & (clean < 9.5)
    err = np.asarray(noisy - clean)[np.asarray(inside)]
    assert 0.04 < err.std() < 0.06 and abs(err.mean()) < 0.01
    assert float(noisy.min()) >= cfg.range_min and float(noisy.max()) <= cfg.range_max
    with pytest.raises(ValueError, match="beams"):
        LidarConfig(beams=0)
    with pytest.raises(ValueError, match="range_max"):
        LidarConfig(range_max=0.01)
    a = LidarConfig().angles()
    assert a.shape == (1080,) and math.isclose(a[-1] - a[0], 1.5 * math.pi)
