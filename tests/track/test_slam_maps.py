"""ForzaETH race_stack's SLAM maps (tests/data/forzaeth, MIT) load as they come: the corridor's
centre line lies on ForzaETH's own centre line, the widths stay inside the corridor at
hairpins tighter than the half-width, the extraction is deterministic; an image without walls
names the one beside it that has them; the CLI takes negative map coordinates and draws the
extraction for the user to check."""

import json
from pathlib import Path

import numpy as np
import pytest

from rrjax.track.io import FileFormatError
from rrjax.track.occupancy import track_from_map

pytest.importorskip("skimage")

DATA = Path(__file__).resolve().parents[1] / "data" / "forzaeth"
MAPS = ("JFR_racingv5", "JFR_racingv6", "f")


def _forzaeth_centre(folder):
    w = json.loads((folder / "global_waypoints.json").read_text())["centerline_waypoints"]
    a = np.array([[p["x_m"], p["y_m"], p["d_left"] + p["d_right"]] for p in w["wpnts"]])
    return a[:, :2], a[:, 2]


@pytest.mark.parametrize("name", MAPS)
def test_race_stack_map_follows_forzaeth_centre_line(name):
    import jax.numpy as jnp

    xy, width = _forzaeth_centre(DATA / name)
    area = 0.5 * np.sum(xy[:, 0] * np.roll(xy[:, 1], -1) - np.roll(xy[:, 0], -1) * xy[:, 1])
    direction = "ccw" if area > 0 else "cw"
    t = track_from_map(DATA / name / f"{name}.yaml", start=tuple(xy[0]), direction=direction)
    # ForzaETH's centre line points lie on ours (their own extraction, smoothed by them)
    n = np.abs(np.asarray(t.project(jnp.asarray(xy[:, 0]), jnp.asarray(xy[:, 1])).n))
    assert np.percentile(n, 95) < 0.25, name
    length = np.sum(np.hypot(*np.diff(np.r_[xy, xy[:1]], axis=0).T))
    assert float(t.length) == pytest.approx(length, rel=0.07), name
    ours = np.asarray(t.w_left) + np.asarray(t.w_right)
    assert np.mean(ours) == pytest.approx(np.mean(width), rel=0.15), name
    # widths are distances to the walls: never across the corridor (the old normals reached
    # 5-12 m at the F's hairpins)
    assert np.max(ours) < 1.1 * np.max(width) and np.min(ours) > 0.5 * np.min(width), name
    assert np.max(np.abs(np.asarray(t.kappa))) < 5.0
    assert np.hypot(float(t.x[0]) - xy[0, 0], float(t.y[0]) - xy[0, 1]) < 0.3


def test_extraction_is_deterministic():
    y = DATA / "f" / "f.yaml"
    a, b = track_from_map(y, start=(-5.0, -22.8)), track_from_map(y, start=(-5.0, -22.8))
    for f in ("x", "y", "kappa", "w_left", "w_right"):
        assert np.array_equal(np.asarray(getattr(a, f)), np.asarray(getattr(b, f))), f


def test_an_image_without_walls_names_the_one_that_has_them(tmp_path):
    y = DATA / "circle" / "circle.yaml"
    with pytest.raises(FileFormatError, match=r"circle\.png.*map_boundaries_map\.png"):
        track_from_map(y)
    # pointed at that image, as the message says, it loads: ForzaETH's circle
    y2 = tmp_path / "circle.yaml"
    y2.write_text(y.read_text().replace("image: circle.png", "image: " + str(
        DATA / "circle" / "map_boundaries_map.png")))
    xy, width = _forzaeth_centre(DATA / "circle")
    t = track_from_map(y2, start=tuple(xy[0]))
    c = xy.mean(axis=0)
    r = np.hypot(np.asarray(t.x) - c[0], np.asarray(t.y) - c[1])
    r_fz = np.hypot(xy[:, 0] - c[0], xy[:, 1] - c[1])
    assert np.mean(r) == pytest.approx(np.mean(r_fz), abs=0.1) and np.ptp(r) < 0.3
    assert np.mean(np.asarray(t.w_left) + np.asarray(t.w_right)) == pytest.approx(
        np.mean(width), rel=0.1)


def test_cli_takes_negative_coordinates_and_draws_the_extraction(tmp_path, capsys):
    from rrjax import cli

    png = tmp_path / "inspect.png"
    y = str(DATA / "JFR_racingv5" / "JFR_racingv5.yaml")
    assert cli.main(["track", "info", y, "--start", "-4.55,-2.69", "--inspect", str(png)]) == 0
    info = json.loads(capsys.readouterr().out)
    assert 50 < info["length_m"] < 65
    assert png.stat().st_size > 10_000
    # --inspect is for map imports
    assert cli.main(["track", "info", "A", "--inspect", str(png)]) == 2
