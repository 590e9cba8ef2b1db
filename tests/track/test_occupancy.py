"""Tracks from ROS / f1tenth occupancy maps (map.yaml + image): a synthetic ring whose centre
line, widths, length and direction are known, and clear errors for bad maps."""

import numpy as np
import pytest

from rrjax.track.io import FileFormatError
from rrjax.track.occupancy import track_from_map

pytest.importorskip("skimage")


def _ring_map(tmp_path, r_in=2.0, r_out=3.0, res=0.02, name="ring", **yaml_extra):
    from PIL import Image

    n = int(2 * (r_out + 0.5) / res)
    origin = (-(r_out + 0.5), -(r_out + 0.5))
    c = origin[0] + (np.arange(n) + 0.5) * res                # pixel centres, x
    X, Y = np.meshgrid(c, c[::-1])                            # row 0 is the top
    R = np.hypot(X, Y)
    img = np.full((n, n), 205, np.uint8)                      # unknown
    img[(R > r_in) & (R < r_out)] = 254                       # free
    img[(np.abs(R - r_in) < 2 * res) | (np.abs(R - r_out) < 2 * res)] = 0   # walls
    Image.fromarray(img).save(tmp_path / f"{name}.pgm")
    fields = {"image": f"{name}.pgm", "resolution": res,
              "origin": f"[{origin[0]}, {origin[1]}, 0.0]", "negate": 0,
              "occupied_thresh": 0.65, "free_thresh": 0.196, **yaml_extra}
    (tmp_path / f"{name}.yaml").write_text("".join(f"{k}: {v}\n" for k, v in fields.items()))
    return tmp_path / f"{name}.yaml"


def test_ring_centre_line_widths_and_direction(tmp_path):
    y = _ring_map(tmp_path)
    for direction in ("ccw", "cw"):
        t = track_from_map(y, start=(2.5, 0.0), direction=direction)
        r = np.hypot(np.asarray(t.x), np.asarray(t.y))
        np.testing.assert_allclose(r, 2.5, atol=0.03)
        w_true = 0.5 - 2 * 0.02                               # the walls are 2 pixels thick
        np.testing.assert_allclose(np.asarray(t.w_left), w_true, atol=0.03)
        np.testing.assert_allclose(np.asarray(t.w_right), w_true, atol=0.03)
        assert float(t.length) == pytest.approx(2 * np.pi * 2.5, rel=0.01)
        assert float(np.mean(t.kappa)) == pytest.approx((1 if direction == "ccw" else -1) / 2.5,
                                                        rel=0.03)
        assert np.hypot(float(t.x[0]) - 2.5, float(t.y[0])) < 0.1    # starts at the start


def test_bad_maps_are_clear_errors(tmp_path):
    y = _ring_map(tmp_path)
    text = y.read_text()
    (tmp_path / "a.yaml").write_text(text.replace("resolution: 0.02\n", ""))
    with pytest.raises(FileFormatError, match="missing field 'resolution'"):
        track_from_map(tmp_path / "a.yaml")
    (tmp_path / "b.yaml").write_text(text.replace("ring.pgm", "nothere.pgm"))
    with pytest.raises(FileNotFoundError, match="nothere.pgm"):
        track_from_map(tmp_path / "b.yaml")
    (tmp_path / "c.yaml").write_text(text.replace(", 0.0]", ", 0.5]"))
    with pytest.raises(FileFormatError, match="yaw"):
        track_from_map(tmp_path / "c.yaml")
    # a filled disc has no corridor loop
    disc = _ring_map(tmp_path, r_in=-1.0, r_out=1.0, name="disc")
    with pytest.raises(FileFormatError, match="no closed corridor|not a single loop"):
        track_from_map(disc, start=(0.5, 0.0))
