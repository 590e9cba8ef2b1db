"""Sweeps: SQLite rows, resume after an interruption, sharding over 4 host devices, and
clear errors for bad configs."""

import json
import os
import sqlite3
import subprocess
import sys

import pytest

from rrjax.experiments.sweep import load_spec, run_sweep

CONFIG = """
track: A
laps: 1
grid:
  controller: [pp, cl]
  lookahead_scale: [0.9, 1.1]
plants: 2
batch: 3
"""


def _rows(path):
    db = sqlite3.connect(path)
    rows = db.execute("SELECT * FROM laps ORDER BY row_key, lap").fetchall()
    db.close()
    return rows


def test_interrupted_sweep_resumes_to_the_same_database(tmp_path):
    cfg = tmp_path / "sweep.yaml"
    cfg.write_text(CONFIG)
    spec = load_spec(cfg)
    full = run_sweep(spec, tmp_path / "full", progress=False)
    assert len(full) == 4 and all(r["plants"] == 2 for r in full)
    assert all(r["crash_rate"] == 0.0 and r["lap_time_s"] > 5 for r in full)

    with pytest.raises(KeyboardInterrupt):
        run_sweep(spec, tmp_path / "cut", progress=False, _stop_after_chunks=1)
    part = _rows(tmp_path / "cut" / "results.sqlite")
    assert 0 < len(part) < 8                    # one chunk of 3 rows landed
    run_sweep(spec, tmp_path / "cut", progress=False)
    assert _rows(tmp_path / "cut" / "results.sqlite") == _rows(tmp_path / "full" / "results.sqlite")
    summary = json.loads((tmp_path / "cut" / "summary.json").read_text())
    assert summary == full

    # the same directory refuses another configuration
    other = tmp_path / "other.yaml"
    other.write_text(CONFIG.replace("plants: 2", "plants: 3"))
    with pytest.raises(ValueError, match="another sweep configuration"):
        run_sweep(load_spec(other), tmp_path / "full", progress=False)

    # sharded over 4 host devices (a fresh process: XLA_FLAGS must precede jax's start)
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4")
    out4 = tmp_path / "four"
    res = subprocess.run([sys.executable, "-m", "rrjax.cli", "sweep", str(cfg), "--out",
                          str(out4), "--quiet"], env=env, capture_output=True, text=True,
                         timeout=900)
    assert res.returncode == 0, res.stderr[-2000:]
    r4, r1 = _rows(out4 / "results.sqlite"), _rows(tmp_path / "full" / "results.sqlite")
    assert [r[:9] for r in r4] == [r[:9] for r in r1]
    for a, b in zip(r4, r1):
        for x, y in zip(a[9:], b[9:]):
            assert x == pytest.approx(y, rel=1e-4, abs=1e-4)


@pytest.mark.parametrize("text,match", [
    ("grid:\n  controller: [pp, lqr]\n", r"grid.controller: 'lqr'"),
    ("grid:\n  lookahead_scale: [0]\n", "must be > 0"),
    ("laps: zero\n", "laps must be a whole number"),
    ("laps: 1.7\n", "laps must be a whole number, got 1.7"),
    ("laps: true\n", "laps must be a whole number"),
    ("laps: 1000000000\n", "laps must be <= 1000"),
    ("plants: 2.5\n", "plants must be a whole number"),
    ("spreads: {mu: .nan}\n", "spreads: mu: the spread must be a finite number >= 0"),
    ("spreads: {mu: -0.1}\n", "spreads: mu: the spread must be"),
    ("spreads: {grip: 0.1}\n", "spreads: 'grip' is not a vehicle parameter"),
    ("spreads: {mu: fast}\n", "spreads: mu: the spread must be"),
    ("preset: nosuchcar\n", "preset:"),
    ("track: C\n", "track: unknown track .C.: expected A or B, a TUM centreline CSV"),
    ("grid:\n  horizon: [1]\n", "unknown key"),
    ("speed: 3\n", "unknown key"),
    ("plant: mujoco\n", "plant must be one of"),
])
def test_bad_sweep_configs_name_the_key(tmp_path, text, match):
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    with pytest.raises(ValueError, match=match) as e:
        load_spec(p)
    assert "bad.yaml" in str(e.value)


def test_sweep_plant_key_selects_the_vehicle_model(tmp_path):
    p = tmp_path / "s.yaml"
    p.write_text("plant: mjx\n")
    assert load_spec(p).plant == "mjx"
    p.write_text("laps: 1\n")
    assert load_spec(p).plant is None              # the preset's own model


def test_a_nan_plant_is_a_crash_in_the_summary(tmp_path):
    """A plant whose numbers go NaN (here a NaN grip spread, which load_spec refuses, given
    to run_sweep directly) is counted as crashed, non-finite, in summary.md and .json."""
    from rrjax.experiments.sweep import SweepSpec

    spec = SweepSpec(track="A", laps=1, plants=2, spreads=(("mu", float("nan")),), batch=2)
    # the spread check runs first: a NaN spread is refused before any database is made
    with pytest.raises(ValueError, match="finite"):
        run_sweep(spec, tmp_path / "refused", progress=False)
    assert not (tmp_path / "refused" / "results.sqlite").exists()
    import rrjax.dynamics.randomize as randomize

    orig = randomize.check_spreads
    randomize.check_spreads = lambda sp: None
    try:
        table = run_sweep(spec, tmp_path / "nan", progress=False)
    finally:
        randomize.check_spreads = orig
    (row,) = table
    assert row["plants"] == 2 and row["crash_rate"] == 0.5     # plant 0 is the nominal car
    assert row["non_finite_plants"] == 1 and row["laps_completed"] == 1
    md = (tmp_path / "nan" / "summary.md").read_text()
    assert "0.50 (1 non-finite)" in md and "completed laps only" in md
    db = sqlite3.connect(tmp_path / "nan" / "results.sqlite")
    got = db.execute("SELECT plant, crashed, crash_reason, mean_dev_cm FROM laps "
                     "ORDER BY plant").fetchall()
    db.close()
    assert got[0][1:3] == (0, None) and got[1][1:3] == (1, "non_finite")
    assert got[1][3] is not None and got[1][3] == got[1][3]      # finite metrics, not NULL


def test_resume_refuses_changed_inputs_and_bad_configs_leave_no_fingerprint(tmp_path):
    from rrjax.track import builtin
    from rrjax.track.io import track_to_csv

    track = tmp_path / "a.csv"
    track_to_csv(builtin("A"), track)
    cfg = tmp_path / "s.yaml"
    cfg.write_text(f"track: {track}\nlaps: 1\nplants: 1\nbatch: 1\n")
    spec = load_spec(cfg)
    with pytest.raises(KeyboardInterrupt):
        run_sweep(spec, tmp_path / "out", progress=False, _stop_after_chunks=0)
    text = track.read_text().splitlines()
    text[5] = ",".join(f"{float(v) + 0.001:.6f}" for v in text[5].split(","))
    track.write_text("\n".join(text) + "\n")
    with pytest.raises(ValueError, match=r"input\(s\) changed.*track .*a\.csv"):
        run_sweep(load_spec(cfg), tmp_path / "out", progress=False)
    # a config refused by validation leaves the output directory usable
    bad = tmp_path / "bad.yaml"
    bad.write_text("track: A\nspreads: {mu: .nan}\n")
    with pytest.raises(ValueError):
        load_spec(bad)
    bad.write_text("track: A\nlaps: 1\nplants: 1\nbatch: 1\n")
    from rrjax.experiments.sweep import SweepSpec

    with pytest.raises(ValueError):
        run_sweep(SweepSpec(track="A", laps=1, spreads=(("nope", 0.1),)), tmp_path / "o2",
                  progress=False)
    assert not (tmp_path / "o2" / "results.sqlite").exists()
    with pytest.raises(KeyboardInterrupt):
        run_sweep(load_spec(bad), tmp_path / "o2", progress=False, _stop_after_chunks=0)


def test_batch_auto_is_the_devices_size_at_most_the_rows(tmp_path, monkeypatch):
    import jax

    from rrjax.experiments import sweep as S

    cfg = tmp_path / "sweep.yaml"
    cfg.write_text("track: A\nlaps: 1\nbatch: auto\n")
    assert load_spec(cfg).batch == "auto"
    assert S.SweepSpec().batch == "auto"
    assert S.sweep_batch("auto", 10, 1) == S.AUTO_BATCH["cpu"] == 64   # the old default
    assert S.sweep_batch(100, 10, 3) == 102                     # a number: as given, per device
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    assert S.sweep_batch("auto", 10 ** 6, 2) == 2 * S.AUTO_BATCH["gpu"]
    assert S.sweep_batch("auto", 10, 1) == 10            # no padding beyond the rows there
    cfg.write_text("track: A\nbatch: lots\n")
    with pytest.raises(ValueError, match="batch must be a whole number"):
        load_spec(cfg)
