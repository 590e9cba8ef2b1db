"""TUM file formats: exact round trips, the heading convention at the boundary, and errors that
name the file, the line and what was expected."""

import numpy as np
import pytest

from rrjax.track import builtin
from rrjax.track import io


def test_centerline_csv_round_trip_is_exact(tmp_path):
    t = builtin("B")
    path = tmp_path / "b.csv"
    io.track_to_csv(t, path)
    back = io.read_centerline_csv(path)
    for got, want in ((back.x, t.x), (back.y, t.y), (back.w_right, t.w_right),
                      (back.w_left, t.w_left)):
        np.testing.assert_allclose(got, np.asarray(want), rtol=0, atol=1e-9)
    assert path.read_text().startswith("# x_m,y_m,w_tr_right_m,w_tr_left_m\n")


def test_track_refitted_from_its_own_csv_is_the_same_line(tmp_path):
    t = builtin("A")
    path = tmp_path / "a.csv"
    io.track_to_csv(t, path)
    t2 = io.track_from_csv(path)
    assert abs(float(t2.length) - float(t.length)) < 1e-4
    f = t2.project(t.x, t.y)
    assert np.abs(np.asarray(f.n)).max() < 1e-5


def test_three_and_five_column_centerline_variants(tmp_path):
    p3 = tmp_path / "c3.csv"
    p3.write_text("# x_m,y_m,w_tr_m\n0,0,2\n1,0,2\n1,1,2\n0,1,2\n")
    c = io.read_centerline_csv(p3)
    np.testing.assert_array_equal(c.w_left, 1.0)
    np.testing.assert_array_equal(c.w_right, 1.0)
    p5 = tmp_path / "c5.csv"
    p5.write_text("# x_m,y_m,z_m,w_tr_right_m,w_tr_left_m\n0,0,9,0.5,0.7\n1,0,9,0.5,0.7\n"
                  "1,1,9,0.5,0.7\n0,1,9,0.5,0.7\n")
    c = io.read_centerline_csv(p5)
    np.testing.assert_array_equal(c.w_right, 0.5)
    np.testing.assert_array_equal(c.w_left, 0.7)


def test_missing_column_names_file_and_line(tmp_path):
    p = tmp_path / "bad.csv"
    p.write_text("# x_m,y_m,w_tr_right_m,w_tr_left_m\n0,0,1,1\n1,0,1,1\n1,1,1\n0,1,1,1\n")
    with pytest.raises(io.FileFormatError, match=r"bad\.csv:4: expected 4 columns"):
        io.read_centerline_csv(p)


def test_non_numeric_field_names_file_line_and_column(tmp_path):
    p = tmp_path / "bad.csv"
    p.write_text("# x_m,y_m,w_tr_right_m,w_tr_left_m\n0,0,1,1\n1,zero,1,1\n")
    with pytest.raises(io.FileFormatError, match=r"bad\.csv:3: column 2 \(y_m\) is not a number"):
        io.read_centerline_csv(p)


def test_non_positive_width_and_nan_are_rejected(tmp_path):
    p = tmp_path / "w.csv"
    p.write_text("0,0,1,1\n1,0,1,-1\n1,1,1,1\n0,1,1,1\n")
    with pytest.raises(io.FileFormatError, match=r"w\.csv:2: w_tr_left_m must be > 0"):
        io.read_centerline_csv(p)
    p.write_text("0,0,1,1\n1,0,nan,1\n1,1,1,1\n0,1,1,1\n")
    with pytest.raises(io.FileFormatError, match=r"w\.csv:2: column 3 is not finite"):
        io.read_centerline_csv(p)


def test_raceline_csv_round_trip_and_north_zero_heading(tmp_path):
    t = builtin("A")
    n = t.n_knots
    line = io.RacelineData(
        s=np.asarray(t.s), x=np.asarray(t.x), y=np.asarray(t.y), psi=np.asarray(t.psi),
        kappa=np.asarray(t.kappa), v=np.linspace(1, 3, n), ax=np.linspace(-1, 1, n),
        length=float(t.length),
    )
    path = tmp_path / "rl.csv"
    io.write_raceline_csv(path, line)
    text = path.read_text().splitlines()
    assert text[0] == "# s_m; x_m; y_m; psi_rad; kappa_radpm; vx_mps; ax_mps2"
    assert len(text) == n + 2  # header + rows + closing row
    # At s = 0 Track A heads (almost) east: TUM's north-zero heading is about -pi/2.
    psi_tum = float(text[1].split(";")[3])
    assert abs(psi_tum - (float(t.psi[0]) - np.pi / 2)) < 1e-12
    back = io.read_raceline_csv(path)
    assert back.length == pytest.approx(float(t.length), abs=1e-12)
    for f in ("s", "x", "y", "kappa", "v", "ax"):
        np.testing.assert_allclose(getattr(back, f), getattr(line, f), atol=1e-9, rtol=0)
    dpsi = np.angle(np.exp(1j * (back.psi - line.psi)))
    assert np.abs(dpsi).max() < 1e-9


def test_raceline_with_decreasing_s_names_the_line(tmp_path):
    p = tmp_path / "rl.csv"
    p.write_text("# s_m; x_m; y_m; psi_rad; kappa_radpm; vx_mps; ax_mps2\n"
                 "0;0;0;0;0;1;0\n1;1;0;0;0;1;0\n0.5;2;0;0;0;1;0\n")
    with pytest.raises(io.FileFormatError, match=r"rl\.csv:4: s_m must increase"):
        io.read_raceline_csv(p)


def test_ggv_and_ax_max_machines_round_trip_and_validation(tmp_path):
    table = io.GGVTable(np.array([0.0, 2.0, 5.0]), np.array([3.0, 3.0, 2.5]),
                        np.array([9.0, 9.5, 9.0]))
    p = tmp_path / "ggv.csv"
    io.write_ggv_csv(p, table)
    back = io.read_ggv_csv(p)
    np.testing.assert_array_equal(back.v, table.v)
    np.testing.assert_array_equal(back.ay_max, table.ay_max)
    m = tmp_path / "ax_max_machines.csv"
    io.write_ax_max_machines_csv(m, io.GGVTable(table.v, table.ax_max))
    np.testing.assert_array_equal(io.read_ax_max_machines_csv(m).ax_max, table.ax_max)
    p.write_text("# v_mps,ax_max_mps2,ay_max_mps2\n0,3,9\n2,3,-9\n")
    with pytest.raises(io.FileFormatError, match=r"ggv\.csv:3: ay_max_mps2 must be >= 0"):
        io.read_ggv_csv(p)
    p.write_text("# v_mps,ax_max_mps2,ay_max_mps2\n0,3,9\n0,3,9\n")
    with pytest.raises(io.FileFormatError, match=r"ggv\.csv:3: v_mps must increase"):
        io.read_ggv_csv(p)
    m.write_text("0,3,9\n")
    with pytest.raises(io.FileFormatError, match=r"expected 2 \(v_mps,ax_max_mps2\) columns"):
        io.read_ax_max_machines_csv(m)


def test_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.csv: no such file"):
        io.read_centerline_csv(tmp_path / "nope.csv")


def test_a_track_loaded_without_its_index_is_the_same_line_and_key(tmp_path):
    """`rrjax track info` loads a centre line without its projection index (~1 s on a 450 m
    circuit): the same line, the same content key (so the same cached racelines), and a later
    indexed load builds its own rather than returning the unindexed one."""
    from rrjax.track.load import resolve_track, track_source

    path = tmp_path / "b.csv"
    io.track_to_csv(builtin("B"), path)
    bare = resolve_track(str(path), index=False)
    assert not bare.has_index
    full = resolve_track(str(path))
    assert full.has_index and full is not bare
    assert track_source(full) == track_source(bare)
    for f in ("s", "x", "y", "kappa", "w_left", "w_right"):
        np.testing.assert_array_equal(np.asarray(getattr(bare, f)), np.asarray(getattr(full, f)))
    assert resolve_track(str(path), index=False) is full        # the indexed one serves too
