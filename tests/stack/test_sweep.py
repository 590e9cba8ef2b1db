"""Sweeps: SQLite rows, resume after an interruption, sharding over 4 host devices, and
clear errors for bad configs."""

import json
import os
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from rrjax.train.sweep import load_spec, run_sweep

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
    ("grid:\n  controller: [pp, mpc]\n", r"grid.controller: 'mpc'"),
    ("grid:\n  lookahead_scale: [0]\n", "must be > 0"),
    ("laps: zero\n", "laps must be a int"),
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
