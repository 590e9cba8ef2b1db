"""The offline reference the closed loop follows: a raceline (as a C2 reference line whose
widths are the distances to the track bounds) with its speed and acceleration profile."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from rrjax.track import Track


@struct.dataclass
class Reference:
    """Raceline + speed profile.

    line: the raceline as a :class:`~rrjax.track.Track` (uniform knots; ``w_left``/``w_right``
    are the distances from the line to the track bounds); v, ax: ``(N,)`` speed [m/s] and
    longitudinal acceleration [m/s^2] at the knots; lap_time: the profile's lap time [s].
    """

    line: Track
    v: jax.Array
    ax: jax.Array
    lap_time: jax.Array

    @property
    def length(self):
        return self.line.length

    def _lin(self, values, s):
        n = values.shape[-1]
        u = jnp.mod(s, self.line.length) / self.line.ds
        i = jnp.clip(jnp.floor(u).astype(jnp.int32), 0, n - 1)
        a = u - i
        return (1 - a) * values[i] + a * values[jnp.mod(i + 1, n)]

    def speed(self, s):
        """Profile speed at arc length ``s`` (periodic, linear between knots) [m/s]."""
        return self._lin(self.v, s)

    def accel(self, s):
        return self._lin(self.ax, s)

    def astype(self, dtype) -> "Reference":
        return Reference(self.line.astype(dtype), jnp.asarray(self.v, dtype),
                         jnp.asarray(self.ax, dtype), jnp.asarray(self.lap_time, dtype))


def reference_from_profile(line: Track, v, ax, lap_time=None) -> Reference:
    v = jnp.asarray(v)
    if v.shape != line.s.shape:
        raise ValueError(f"reference: speed profile has {v.shape} values, the line "
                         f"{line.n_knots} knots")
    if lap_time is None:
        ds = float(line.ds)
        vn = np.asarray(v, dtype=float)
        avg = 0.5 * (vn + np.roll(vn, -1))
        lap_time = float(np.sum(ds / np.maximum(avg, 1e-6)))
    return Reference(line, v, jnp.asarray(ax), jnp.asarray(float(lap_time)))


SAFETY_MARGIN = 0.10  # [m] kept between the car's side and the bounds by the raceline


def solve_reference(track: Track, ggv, ds: float = 0.05, safety_margin: float = SAFETY_MARGIN,
                    n_knots: int | None = None, **ocp_kw) -> Reference:
    """Minimum-time raceline of ``ggv`` on ``track`` (CasADi OCP), resampled every ``ds`` m and
    re-planned with FBGA on that exact line (float64; cast with :meth:`Reference.astype`).

    ``safety_margin``: the raceline keeps the car's side this far from the bounds, room for
    the path deviations of the closed loop (the paper reports up to ~9 cm; its own margin is
    not stated). ``n_knots``: resample the line to exactly that many knots (racelines of
    equal knot counts stack into one batch, e.g. an envelope search). The line comes from
    :func:`rrjax.raceline.pipeline.solve_raceline` (re-based where the centre line folds,
    the export checked against the OCP; a disagreement warns); ``ocp_kw`` go to it
    (``kappa_max``, ``jerk_max``, ...).
    """
    from rrjax.raceline.pipeline import solve_raceline

    rl = solve_raceline(track, ggv, safety_margin=safety_margin, ds=ds, n_knots=n_knots,
                        **ocp_kw)
    return reference_of(rl)


def reference_of(rl) -> Reference:
    """The :class:`Reference` of a solved :class:`~rrjax.raceline.pipeline.Raceline`: its
    line, exported speeds and accelerations, and its profile's lap time."""
    return Reference(rl.line, jnp.asarray(rl.data.v), jnp.asarray(rl.data.ax),
                     jnp.asarray(float(rl.profile.lap_time)))


def save_reference(ref: Reference, path, **extra) -> None:
    """Store a reference as ``.npz`` (every leaf, plus the line's static fields; ``extra``
    arrays beside them)."""
    import numpy as np

    line = ref.line
    leaves = {f"line_{f}": np.asarray(getattr(line, f)) for f in
              ("s", "x", "y", "psi", "kappa", "w_left", "w_right", "coef_x", "coef_y",
               "length", "grid_origin", "grid_cell", "grid_knot")}
    np.savez(path, **leaves, v=np.asarray(ref.v), ax=np.asarray(ref.ax),
             lap_time=np.asarray(ref.lap_time), window=np.asarray(line.window),
             name=np.asarray(line.name), **extra)


def load_reference(path) -> Reference:
    """Read :func:`save_reference`'s file (no CasADi needed: e.g. on a GPU machine)."""
    import numpy as np

    with np.load(path) as z:
        f = {k[5:]: jnp.asarray(z[k]) for k in z.files if k.startswith("line_")}
        line = Track(**f, window=int(z["window"]), name=str(z["name"]))
        return Reference(line, jnp.asarray(z["v"]), jnp.asarray(z["ax"]),
                         jnp.asarray(z["lap_time"]))


_CACHE: dict = {}


def value_key(*trees, digits: int | None = None) -> str:
    """A digest of pytrees' structure and leaf values (the memo key of references). With
    ``digits``, floats count rounded to that many significant digits (and as 0 below 1e-12,
    -0 as 0): equal for the same inputs on every machine, where a float computed on a GPU or by
    another jax version may differ from the CPU's in the last bits."""
    import hashlib

    h = hashlib.sha1()
    for tree in trees:
        leaves, treedef = jax.tree_util.tree_flatten(tree)
        h.update(str(treedef).encode())
        for leaf in leaves:
            a = np.asarray(leaf)
            if digits is None or not np.issubdtype(a.dtype, np.floating):
                h.update(str((a.dtype, a.shape)).encode())
                h.update(np.ascontiguousarray(a).tobytes())
                continue
            a = a.astype(np.float64)
            a = np.where(np.abs(a) < 1e-12, 0.0, a) + 0.0
            h.update(str(a.shape).encode())
            h.update(" ".join(np.ravel(np.char.mod(f"%.{digits}g", a))).encode())
    return h.hexdigest()


def rounded_key(*trees) -> str:
    """:func:`value_key` to 12 significant digits (the cache's key of envelopes and options)."""
    return value_key(*trees, digits=12)


# bump when a solved reference's values would change for the same inputs (a file of another
# format is not read); 2: keyed by the inputs' content, the centre line stored for checking
CACHE_FORMAT = 2
CENTRE_ATOL = 1e-6   # [m] a cached line is used only where its centre line is this close


def reference_cache_dir():
    """Where solved references are kept on disk (``None``: nowhere). ``RRJAX_REFERENCE_CACHE``
    names a directory, or ``off`` (also ``0``, ``none``, empty) for none; unset, the user's
    cache folder: ``$XDG_CACHE_HOME/rrjax/references`` (``~/.cache/rrjax/references``)."""
    import os
    from pathlib import Path

    env = os.environ.get("RRJAX_REFERENCE_CACHE")
    if env is not None:
        return None if env.strip().lower() in ("", "0", "off", "none", "no") else Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "rrjax" / "references"


def _centre_arrays(track) -> dict:
    return {f"centre_{f}": np.asarray(getattr(track, f), dtype=float)
            for f in ("s", "x", "y", "w_left", "w_right")}


def _same_centre(path, track) -> bool:
    """Whether the cache file at ``path`` was solved on (nearly, :data:`CENTRE_ATOL`) this
    centre line: a content key names the inputs, and this catches a track loader that changed
    since."""
    want = _centre_arrays(track)
    with np.load(path) as z:
        return all(k in z.files and z[k].shape == v.shape and
                   np.allclose(z[k], v, rtol=0.0, atol=CENTRE_ATOL) for k, v in want.items())


def reference_key(track, ggv, n_knots=None, **kw) -> tuple:
    """The reference cache's key: the track's content (:func:`rrjax.track.load.track_source`:
    the built-in's name, or the file's bytes and its import options) or, for a track made in
    memory, its values; the envelope's leaves and the options rounded to 12 digits; and
    ``n_knots``. The same inputs give the same key on every machine."""
    from rrjax.track.load import track_source

    src = track_source(track)
    tk = ("content",) + tuple(src) if src is not None else ("values", value_key(track))
    opts = tuple(sorted((name, rounded_key(v)) for name, v in kw.items()))
    from rrjax.raceline.pipeline import MAX_OCP_NODES

    if track.n_knots > MAX_OCP_NODES and "max_nodes" not in kw:
        # a track the OCP solves on a capped grid: the cap is part of what was solved (a
        # lab track's key, solved on its own knots, stays as it was)
        opts = tuple(sorted(opts + (("max_nodes", MAX_OCP_NODES),)))
    return (CACHE_FORMAT, tk, rounded_key(ggv), n_knots, opts)


def cached_reference(track, ggv, key=None, n_knots: int | None = None, **kw) -> Reference:
    """:func:`solve_reference` memoised by the content of its inputs (:func:`reference_key`):
    ``track`` is a Track or any track spec of :func:`rrjax.track.load.resolve_track` (``A``,
    ``B``, a CSV, JSON or map.yaml); the envelope's leaves, ``n_knots`` and the options. ``key``
    is accepted for older callers and ignored: two envelopes of equal values share one solve,
    two of different values never do, whatever they are called.

    Solved references are also kept on disk (:func:`reference_cache_dir`: on by default under
    the user's cache folder; ``RRJAX_REFERENCE_CACHE`` moves or disables it, the CLI's
    ``--no-cache`` too) as ``.npz`` (:func:`save_reference`, plus the centre line it was solved
    on) under the key's digest, and read back instead of solved: a second ``rrjax simulate`` on
    the same track and envelope, or another machine given the folder (the GPU one, without
    CasADi), runs what was solved before. A file that does not read back, or whose centre
    line is not the track's, is solved again and replaced; files are written whole (a
    temporary file renamed) so an interrupted run leaves none half written. Without CasADi and
    without a cached line: :class:`~rrjax.raceline.ocp.MissingCasadi`, one line naming the
    cache."""
    del key
    import hashlib
    import os

    from rrjax.raceline.ocp import MissingCasadi
    from rrjax.track.load import resolve_track

    track = resolve_track(track)
    k = reference_key(track, ggv, n_knots, **kw)
    if k not in _CACHE:
        disk = reference_cache_dir()
        path = None
        if disk is not None:
            digest = hashlib.sha1(repr(k).encode()).hexdigest()[:20]
            path = disk / f"{digest}.npz"
        if path is not None and path.exists():
            try:
                if _same_centre(path, track):
                    _CACHE[k] = load_reference(path)
            except Exception:               # a damaged file: solved again below
                path.unlink(missing_ok=True)
        if k not in _CACHE:
            try:
                _CACHE[k] = solve_reference(track, ggv, n_knots=n_knots, **kw)
            except MissingCasadi as e:
                where = (f"the reference cache of a machine that solved it into {disk}"
                         if disk is not None else "a reference cache (it is off here)")
                raise MissingCasadi(f"{e}; or copy {where} (RRJAX_REFERENCE_CACHE names the "
                                    "folder): none is cached for this track, envelope and "
                                    "car") from None
            if path is not None:
                try:
                    path.parent.mkdir(parents=True, exist_ok=True)
                    tmp = path.with_name(f".{path.stem}.{os.getpid()}.npz")
                    save_reference(_CACHE[k], tmp, **_centre_arrays(track))
                    os.replace(tmp, path)
                except OSError:             # a read-only or full cache: solving still works
                    pass
    return _CACHE[k]


def stack_references(refs) -> Reference:
    """Stack references of equal knot counts on a leading batch axis.

    The lines' coarse projection grids differ in shape, so the stack carries the first
    line's grid for all: the closed loop projects locally (:meth:`Track.project_near`), but
    the global :meth:`Track.project` of a stacked line other than the first is not valid.
    """
    refs = list(refs)
    n = {int(r.line.n_knots) for r in refs}
    if len(n) != 1:
        raise ValueError(f"stack_references: knot counts differ {sorted(n)}; solve them with "
                         "the same n_knots")
    g = refs[0].line
    same = [r.replace(line=r.line.replace(grid_origin=g.grid_origin, grid_cell=g.grid_cell,
                                          grid_knot=g.grid_knot, window=g.window,
                                          name=g.name)) for r in refs]
    return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *same)
