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
