"""RRJAX_REFERENCE_CACHE: solved references kept on disk and read back instead of solved (a
machine without CasADi runs what another solved)."""

import numpy as np

import rrjax.stack.reference as R
from rrjax.fbga_jax import GGV
from rrjax.track.load import resolve_track


def test_references_are_kept_on_disk_and_read_back(tmp_path, monkeypatch):
    line = resolve_track("A")
    calls = []

    def fake_solve(track, ggv, n_knots=None, **kw):
        calls.append(float(ggv.ay_max[0]))
        v = np.full(np.shape(track.s), 2.0 + float(ggv.ay_max[0]))
        return R.reference_from_profile(track, v, 0.0 * v)

    monkeypatch.setattr(R, "solve_reference", fake_solve)
    monkeypatch.setattr(R, "_CACHE", {})
    monkeypatch.setenv("RRJAX_REFERENCE_CACHE", str(tmp_path / "refs"))
    a = R.cached_reference(line, GGV.ellipse(1.0, -1.0, 3.0))
    assert calls == [3.0] and len(list((tmp_path / "refs").glob("*.npz"))) == 1
    monkeypatch.setattr(R, "_CACHE", {})             # a new process: only the disk is left
    b = R.cached_reference(line, GGV.ellipse(1.0, -1.0, 3.0))
    assert calls == [3.0]                           # read back, not solved
    np.testing.assert_array_equal(np.asarray(a.v), np.asarray(b.v))
    np.testing.assert_array_equal(np.asarray(a.line.x), np.asarray(b.line.x))
    R.cached_reference(line, GGV.ellipse(1.0, -1.0, 4.0))     # another envelope: solved
    assert calls == [3.0, 4.0] and len(list((tmp_path / "refs").glob("*.npz"))) == 2


def test_the_cache_is_on_by_default_under_the_users_cache_folder(tmp_path, monkeypatch):
    monkeypatch.delenv("RRJAX_REFERENCE_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert R.reference_cache_dir() == tmp_path / "rrjax" / "references"
    for off in ("off", "0", ""):
        monkeypatch.setenv("RRJAX_REFERENCE_CACHE", off)
        assert R.reference_cache_dir() is None


def test_a_damaged_cache_file_is_solved_again(tmp_path, monkeypatch):
    line = resolve_track("A")
    calls = []

    def fake_solve(track, ggv, n_knots=None, **kw):
        calls.append(1)
        v = np.full(np.shape(track.s), 2.0)
        return R.reference_from_profile(track, v, 0.0 * v)

    monkeypatch.setattr(R, "solve_reference", fake_solve)
    monkeypatch.setattr(R, "_CACHE", {})
    monkeypatch.setenv("RRJAX_REFERENCE_CACHE", str(tmp_path / "refs"))
    R.cached_reference(line, GGV.ellipse(1.0, -1.0, 3.0))
    (f,) = (tmp_path / "refs").glob("*.npz")
    f.write_bytes(b"not an npz")
    monkeypatch.setattr(R, "_CACHE", {})
    b = R.cached_reference(line, GGV.ellipse(1.0, -1.0, 3.0))
    assert calls == [1, 1] and float(b.v[0]) == 2.0
    assert not list((tmp_path / "refs").glob(".*"))        # no temporary file left


def test_a_second_simulate_reuses_the_raceline(tmp_path, monkeypatch):
    """Two `rrjax simulate` processes on the same track and envelope: the second reads the
    first one's raceline (its solver is never called)."""
    import subprocess
    import sys

    env = {**__import__("os").environ, "RRJAX_REFERENCE_CACHE": str(tmp_path / "refs")}
    code = """
import sys
import rrjax.stack.reference as R
calls = []
solve = R.solve_reference
R.solve_reference = lambda *a, **k: (calls.append(1), solve(*a, **k))[1]
from rrjax import cli
rc = cli.main(["simulate", "--track", "A", "--laps", "1", "--quiet", "--out", sys.argv[1]])
print("SOLVES", len(calls))
sys.exit(rc)
"""
    got = []
    for run in ("a", "b"):
        r = subprocess.run([sys.executable, "-c", code, str(tmp_path / run)], env=env,
                           capture_output=True, text=True, timeout=900)
        assert r.returncode == 0, r.stderr[-2000:]
        got.append(int(r.stdout.split("SOLVES")[-1]))
    assert got == [1, 0]
    a = (tmp_path / "a" / "metrics.json").read_text()
    b = (tmp_path / "b" / "metrics.json").read_text()
    assert a == b


def _fake_solver(monkeypatch, calls):
    def fake_solve(track, ggv, n_knots=None, **kw):
        calls.append(1)
        v = np.full(np.shape(track.s), 2.0)
        return R.reference_from_profile(track, v, 0.0 * v)

    monkeypatch.setattr(R, "solve_reference", fake_solve)


def test_the_key_is_the_inputs_content_so_another_machine_finds_it(tmp_path, monkeypatch):
    """The same track and envelope resolved on another machine (every computed float one ulp
    off, as a GPU or another jax version gives) finds the file; a track made in memory is keyed
    by its values; a loader that now gives another centre line does not read the old file."""
    import jax

    from rrjax.track.load import track_source

    calls = []
    _fake_solver(monkeypatch, calls)
    monkeypatch.setattr(R, "_CACHE", {})
    monkeypatch.setenv("RRJAX_REFERENCE_CACHE", str(tmp_path / "refs"))
    line, ggv = resolve_track("A"), GGV.ellipse(1.0, -1.0, 3.0)
    assert track_source(line) == ("A",)
    R.cached_reference(line, ggv)

    def ulp(a):
        a = np.asarray(a)
        return np.nextafter(a, np.inf) if np.issubdtype(a.dtype, np.floating) else a

    other, other_ggv = jax.tree_util.tree_map(ulp, line), jax.tree_util.tree_map(ulp, ggv)
    assert float(other.x[3]) != float(line.x[3]) and track_source(other) is None
    object.__setattr__(other, "_source", track_source(line))     # as resolve_track there
    monkeypatch.setattr(R, "_CACHE", {})
    R.cached_reference(other, other_ggv)
    assert calls == [1]                              # found, not solved

    # made in memory (no source): keyed by its values, so another line is another solve
    R.cached_reference(line.with_widths(line.w_left - 0.05, line.w_right), ggv)
    assert calls == [1, 1]
    # the same source but a centre line 1 cm away (the loader changed): solved again
    moved = line.replace(x=line.x + 0.01)
    object.__setattr__(moved, "_source", track_source(line))
    monkeypatch.setattr(R, "_CACHE", {})
    R.cached_reference(moved, ggv)
    assert calls == [1, 1, 1]


def test_without_casadi_and_without_a_cached_line_one_line_says_what_to_do(tmp_path, monkeypatch,
                                                                          capsys):
    import sys

    from rrjax import cli

    monkeypatch.setitem(sys.modules, "casadi", None)      # import casadi -> ImportError
    monkeypatch.setattr(R, "_CACHE", {})
    monkeypatch.setenv("RRJAX_REFERENCE_CACHE", str(tmp_path / "refs"))
    rc = cli.main(["simulate", "--track", "B", "--laps", "1", "--quiet",
                   "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1, err
    assert "pip install casadi" in err and str(tmp_path / "refs") in err
