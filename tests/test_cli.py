"""The command line: help, track show/export/info, and clear errors."""

import json

import numpy as np

from rrjax import cli
from rrjax.track import io


def test_help_lists_commands(capsys):
    try:
        cli.main(["--help"])
    except SystemExit as e:
        assert e.code == 0
    assert "track" in capsys.readouterr().out


def test_track_show_writes_a_png(tmp_path, capsys):
    out = tmp_path / "a.png"
    assert cli.main(["track", "show", "A", "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "Track A" in capsys.readouterr().out


def test_track_export_then_info_from_the_file(tmp_path, capsys):
    out = tmp_path / "b.csv"
    assert cli.main(["track", "export", "B", "--out", str(out)]) == 0
    data = io.read_centerline_csv(out)
    assert len(data.x) > 100
    capsys.readouterr()
    assert cli.main(["track", "info", str(out)]) == 0
    info = json.loads(capsys.readouterr().out)
    assert 19 < info["length_m"] < 23 and info["kappa_sign_changes"] >= 2
    assert np.isclose(info["width_min_m"], 1.6, atol=1e-3)


def test_malformed_track_file_is_reported_not_raised(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("0,0,1,1\n1,x,1,1\n")
    assert cli.main(["track", "info", str(bad)]) == 2
    assert "bad.csv:2" in capsys.readouterr().err


def test_raceline_command_writes_csv_json_and_plot(tmp_path, capsys):
    out = tmp_path / "rl"
    assert cli.main(["raceline", "--track", "A", "--ggv", "cautious", "--out", str(out)]) == 0
    info = json.loads((out / "raceline.json").read_text())
    assert info["solver_status"] == "Solve_Succeeded" and info["lap_time_s"] > 0
    line = io.read_raceline_csv(out / "raceline.csv")
    assert abs(line.length - info["length_m"]) < 1e-9
    assert (out / "raceline.png").read_bytes()[:4] == b"\x89PNG"


def test_unknown_envelope_is_reported():
    import pytest

    with pytest.raises(SystemExit, match="unknown envelope"):
        cli.main(["raceline", "--track", "A", "--ggv", "nope", "--out", "x"])
