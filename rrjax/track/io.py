"""File formats users bring: TUM centreline and raceline CSVs, TUM g-g-v tables.

All readers validate line by line and raise :class:`FileFormatError` naming the file, the line
and what was expected. All writers use ``repr``-exact floats (``%.17g``), so a file written by
rrjax reads back bit-identical.

Formats (TUM global_racetrajectory_optimization / trajectory_planning_helpers):

- centreline ``# x_m,y_m,w_tr_right_m,w_tr_left_m`` (comma separated); also the 3-column
  variant ``x_m,y_m,w_tr_m`` (total width, split evenly) and the 5-column variant
  ``x_m,y_m,z_m,w_tr_right_m,w_tr_left_m`` (z ignored).
- raceline ``# s_m; x_m; y_m; psi_rad; kappa_radpm; vx_mps; ax_mps2`` (semicolon separated,
  closed: the last row repeats the first at ``s = L``). TUM's heading is zero along +y (north);
  rrjax's is zero along +x, so ``psi_rrjax = psi_tum + pi/2`` (wrapped), converted here only.
- ``ggv.csv`` ``# v_mps,ax_max_mps2,ay_max_mps2`` and ``ax_max_machines.csv``
  ``# v_mps,ax_max_mps2``: speeds strictly increasing, limits >= 0.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import math

import numpy as np


class FileFormatError(ValueError):
    """A malformed input file: the message names the file, the line and what was expected."""

    def __init__(self, path, line: int | None, message: str):
        where = f"{path}" if line is None else f"{path}:{line}"
        super().__init__(f"{where}: {message}")
        self.path = str(path)
        self.line = line


def _wrap(a):
    return np.pi - np.mod(np.pi - np.asarray(a, dtype=float), 2 * np.pi)


MAX_ROWS = 1_000_000     # a track table's data rows (a point every 0.5 mm of a 500 m circuit)


def _read_table(path, delimiter: str, columns: dict[int, str], what: str):
    """Rows of floats; ``columns`` maps accepted column counts to their description. At most
    :data:`MAX_ROWS` rows; memory ~16 bytes a value (the values are kept in flat arrays)."""
    from array import array

    path = Path(path)
    if path.is_dir():
        raise FileFormatError(path, None, f"is a directory, expected a {what}")
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file ({what})")
    values, linenos, width = array("d"), array("q"), None
    with open(path, "rb") as f:
        for lineno, raw_bytes in enumerate(f, start=1):
            try:
                raw = raw_bytes.decode("utf-8")
            except UnicodeDecodeError:
                raise FileFormatError(path, lineno, f"not text (bytes that are not UTF-8): "
                                      f"expected a {what}") from None
            if "\x00" in raw:
                raise FileFormatError(path, lineno, f"not text (a NUL byte): expected a {what}")
            line = raw.strip()
            if not line or line.startswith("#"):
                continue
            fields = [x.strip() for x in line.split(delimiter)]
            if width is None:
                if len(fields) not in columns:
                    expected = " or ".join(f"{n} ({d})" for n, d in columns.items())
                    raise FileFormatError(
                        path, lineno,
                        f"expected {expected} columns separated by {delimiter!r}, "
                        f"got {len(fields)}: {line[:200]!r}",
                    )
                width = len(fields)
            elif len(fields) != width:
                raise FileFormatError(
                    path, lineno,
                    f"expected {width} columns ({columns[width]}) like the first data row, "
                    f"got {len(fields)}: {line[:200]!r}",
                )
            if len(linenos) >= MAX_ROWS:
                raise FileFormatError(
                    path, lineno, f"more than {MAX_ROWS:,} data rows: rrjax reads at most "
                    f"{MAX_ROWS:,} (resample the line; a point every 5-10 cm is plenty)")
            for i, field in enumerate(fields):
                try:
                    v = float(field)
                except ValueError:
                    name = columns[width].split(delimiter.strip() or ",")[i].strip()
                    raise FileFormatError(
                        path, lineno, f"column {i + 1} ({name}) is not a number: {field[:50]!r}"
                    ) from None
                if not math.isfinite(v):
                    raise FileFormatError(
                        path, lineno, f"column {i + 1} is not finite: {field!r}"
                    )
                values.append(v)
            linenos.append(lineno)
    if not linenos:
        raise FileFormatError(path, None, f"no data rows ({what})")
    data = np.frombuffer(values, dtype=float).reshape(-1, width).copy()
    return data, np.frombuffer(linenos, dtype=np.int64).tolist(), width


def _write_table(path, header: str, data: np.ndarray, delimiter: str) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(f"# {header}\n")
        for row in np.asarray(data, dtype=float):
            f.write(delimiter.join(f"{v:.17g}" for v in row) + "\n")
    os.replace(tmp, path)  # never leave a half-written file behind


# ---------------------------------------------------------------------- centreline
@dataclasses.dataclass(frozen=True)
class CenterlineData:
    """A TUM track file: centreline points (M,) [m] and distances to the bounds (M,) [m]."""

    x: np.ndarray
    y: np.ndarray
    w_right: np.ndarray
    w_left: np.ndarray

    @property
    def points(self) -> np.ndarray:
        return np.c_[self.x, self.y]


_CENTERLINE_COLUMNS = {
    3: "x_m,y_m,w_tr_m",
    4: "x_m,y_m,w_tr_right_m,w_tr_left_m",
    5: "x_m,y_m,z_m,w_tr_right_m,w_tr_left_m",
}


def read_centerline_csv(path) -> CenterlineData:
    """Read a TUM centreline CSV (3, 4 or 5 columns; see the module docstring)."""
    data, lines, width = _read_table(path, ",", _CENTERLINE_COLUMNS, "TUM centreline CSV")
    if width == 3:
        wr = wl = 0.5 * data[:, 2]
    elif width == 4:
        wr, wl = data[:, 2], data[:, 3]
    else:
        wr, wl = data[:, 3], data[:, 4]
    for label, w in (("w_tr_right_m", wr), ("w_tr_left_m", wl)):
        bad = np.flatnonzero(w <= 0)
        if bad.size:
            raise FileFormatError(
                path, lines[bad[0]], f"{label} must be > 0 m, got {float(w[bad[0]]):g}"
            )
    if len(data) < 4:
        raise FileFormatError(path, None, f"a closed track needs >= 4 points, got {len(data)}")
    return CenterlineData(data[:, 0].copy(), data[:, 1].copy(), np.array(wr), np.array(wl))


def write_centerline_csv(path, x, y, w_right, w_left) -> None:
    """Write the 4-column TUM centreline CSV ``# x_m,y_m,w_tr_right_m,w_tr_left_m``."""
    _write_table(path, _CENTERLINE_COLUMNS[4], np.c_[x, y, w_right, w_left], ",")


def track_from_csv(path, *, smoothing_rms: float = 0.0, ds: float = 0.05, index: bool = True):
    """A :class:`~rrjax.track.Track` fitted to a TUM centreline CSV (``index``: build its
    projection index, as :meth:`Track.from_points`)."""
    from rrjax.track.reference_line import Track

    c = read_centerline_csv(path)
    try:
        return Track.from_points(
            c.points, c.w_left, c.w_right, smoothing_rms=smoothing_rms, ds=ds,
            name=Path(path).stem, index=index,
        )
    except ValueError as e:
        raise FileFormatError(path, None, str(e)) from None


def track_to_csv(track, path) -> None:
    """Write a track's knots as a TUM centreline CSV."""
    write_centerline_csv(
        path, np.asarray(track.x), np.asarray(track.y),
        np.asarray(track.w_right), np.asarray(track.w_left),
    )


# ---------------------------------------------------------------------- raceline
@dataclasses.dataclass(frozen=True)
class RacelineData:
    """A raceline in rrjax's conventions: (M,) arrays, heading 0 = +x; open (no closing row).

    ``length`` is the lap length [m] (the closing row's ``s``).
    """

    s: np.ndarray
    x: np.ndarray
    y: np.ndarray
    psi: np.ndarray
    kappa: np.ndarray
    v: np.ndarray
    ax: np.ndarray
    length: float


_RACELINE_COLUMNS = {7: "s_m; x_m; y_m; psi_rad; kappa_radpm; vx_mps; ax_mps2"}


def read_raceline_csv(path) -> RacelineData:
    """Read a TUM raceline CSV; converts TUM's north-zero heading to rrjax's east-zero."""
    data, lines, _ = _read_table(path, ";", _RACELINE_COLUMNS, "TUM raceline CSV")
    s = data[:, 0]
    bad = np.flatnonzero(np.diff(s) <= 0)
    if bad.size:
        raise FileFormatError(
            path, lines[bad[0] + 1], f"s_m must increase strictly, got {float(s[bad[0] + 1]):g} "
            f"after {float(s[bad[0]]):g}",
        )
    bad = np.flatnonzero(data[:, 5] < 0)
    if bad.size:
        raise FileFormatError(path, lines[bad[0]], f"vx_mps must be >= 0, got {float(data[bad[0], 5]):g}")
    closed = len(data) > 2 and np.hypot(data[-1, 1] - data[0, 1], data[-1, 2] - data[0, 2]) < 1e-6
    if closed:
        length = float(s[-1] - s[0])
        data = data[:-1]
    else:
        step = np.hypot(data[0, 1] - data[-1, 1], data[0, 2] - data[-1, 2])
        length = float(s[-1] - s[0] + step)
    return RacelineData(
        s=data[:, 0] - s[0], x=data[:, 1], y=data[:, 2], psi=_wrap(data[:, 3] + np.pi / 2),
        kappa=data[:, 4], v=data[:, 5], ax=data[:, 6], length=length,
    )


def write_raceline_csv(path, line: RacelineData) -> None:
    """Write a closed TUM raceline CSV (the first row repeated at ``s = L``)."""
    rows = np.c_[line.s, line.x, line.y, _wrap(np.asarray(line.psi) - np.pi / 2),
                 line.kappa, line.v, line.ax]
    closing = rows[:1].copy()
    closing[0, 0] = line.length
    _write_table(path, _RACELINE_COLUMNS[7], np.vstack([rows, closing]), "; ")


# ---------------------------------------------------------------------- g-g-v tables
@dataclasses.dataclass(frozen=True)
class GGVTable:
    """A speed-dependent acceleration table: ``v`` (K,) [m/s], limits (K,) [m/s^2] (>= 0).

    ``ay_max`` is None for ``ax_max_machines.csv`` (engine limits only).
    """

    v: np.ndarray
    ax_max: np.ndarray
    ay_max: np.ndarray | None = None


def _read_speed_table(path, columns: dict[int, str], what: str):
    data, lines, _ = _read_table(path, ",", columns, what)
    bad = np.flatnonzero(np.diff(data[:, 0]) <= 0)
    if bad.size:
        raise FileFormatError(
            path, lines[bad[0] + 1],
            f"v_mps must increase strictly, got {float(data[bad[0] + 1, 0]):g} after {float(data[bad[0], 0]):g}",
        )
    neg = np.argwhere(data < 0)
    if neg.size:
        r, c = neg[0]
        name = list(columns.values())[0].split(",")[c]
        raise FileFormatError(path, lines[r], f"{name} must be >= 0, got {float(data[r, c]):g}")
    return data


def read_ggv_csv(path) -> GGVTable:
    """Read TUM ``ggv.csv`` ``# v_mps,ax_max_mps2,ay_max_mps2``."""
    d = _read_speed_table(path, {3: "v_mps,ax_max_mps2,ay_max_mps2"}, "TUM ggv.csv")
    return GGVTable(d[:, 0], d[:, 1], d[:, 2])


def write_ggv_csv(path, table: GGVTable) -> None:
    _write_table(path, "v_mps,ax_max_mps2,ay_max_mps2", np.c_[table.v, table.ax_max, table.ay_max], ",")


def read_ax_max_machines_csv(path) -> GGVTable:
    """Read TUM ``ax_max_machines.csv`` ``# v_mps,ax_max_mps2`` (engine limit)."""
    d = _read_speed_table(path, {2: "v_mps,ax_max_mps2"}, "TUM ax_max_machines.csv")
    return GGVTable(d[:, 0], d[:, 1], None)


def write_ax_max_machines_csv(path, table: GGVTable) -> None:
    _write_table(path, "v_mps,ax_max_mps2", np.c_[table.v, table.ax_max], ",")


# ---------------------------------------------------------------------- f1tenth_gym, ForzaETH
_GYM_HEADER = ("rrjax raceline for f1tenth_gym (delimiter ';', skip 3 rows; x 1, y 2, "
               "theta 3, v 5)", "heading psi_rad: 0 along +y (TUM convention), open lap",
               _RACELINE_COLUMNS[7])


def write_f1tenth_gym_raceline(path, line: RacelineData) -> None:
    """The raceline as f1tenth_gym's waypoint CSV (read by ``np.loadtxt(delimiter=';',
    skiprows=3)``, as its waypoint follower and ``Raceline.from_raceline_file`` do; TUM's
    columns and heading convention; the lap open, no closing row)."""
    rows = np.c_[line.s, line.x, line.y, _wrap(np.asarray(line.psi) - np.pi / 2),
                 line.kappa, line.v, line.ax]
    tmp = Path(f"{path}.tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        for h in _GYM_HEADER:
            f.write(f"# {h}\n")
        for row in rows:
            f.write("; ".join(f"{v:.17g}" for v in row) + "\n")
    os.replace(tmp, path)


_WPNT_KEYS = ("id", "s_m", "d_m", "x_m", "y_m", "d_right", "d_left", "psi_rad", "kappa_radpm",
              "vx_mps", "ax_mps2")


def _wpnts(s, x, y, d_right, d_left, psi, kappa, v, ax):
    return {"header": {"frame_id": "map"},
            "wpnts": [{"id": i, "s_m": float(s[i]), "d_m": 0.0, "x_m": float(x[i]),
                       "y_m": float(y[i]), "d_right": float(d_right[i]),
                       "d_left": float(d_left[i]), "psi_rad": float(psi[i]),
                       "kappa_radpm": float(kappa[i]), "vx_mps": float(v[i]),
                       "ax_mps2": float(ax[i])} for i in range(len(s))]}


def write_forzaeth_json(path, track, line: RacelineData, lap_time_s: float,
                        shortest: RacelineData | None = None) -> None:
    """ForzaETH race stack's ``global_waypoints.json``: ``centerline_waypoints`` (the track),
    ``global_traj_wpnts_iqp`` (the raceline: the slot the stack drives), optionally
    ``global_traj_wpnts_sp`` (a second line), ``est_lap_time``, ``map_info_str`` and empty
    marker arrays. Headings ``psi_rad`` 0 along +x; ``d_left`` / ``d_right`` the distances to
    the bounds at each waypoint."""
    import json

    def widths(data):
        f = track.project(np.asarray(data.x), np.asarray(data.y))
        wl, wr = (np.asarray(a, float) for a in track.bounds_width(f.s))
        n = np.asarray(f.n, float)
        return np.maximum(wr + n, 0.0), np.maximum(wl - n, 0.0)

    def block(data):
        dr, dl = widths(data)
        return _wpnts(data.s, data.x, data.y, dr, dl, data.psi, data.kappa, data.v, data.ax)

    z = np.zeros(track.n_knots)
    centre = _wpnts(np.asarray(track.s), np.asarray(track.x), np.asarray(track.y),
                    np.asarray(track.w_right), np.asarray(track.w_left), np.asarray(track.psi),
                    np.asarray(track.kappa), z, z)
    doc = {"map_info_str": {"data": f"rrjax raceline on {track.name}: estimated lap time "
                                    f"{lap_time_s:.4f} s"},
           "est_lap_time": {"data": float(lap_time_s)},
           "centerline_markers": {"markers": []}, "centerline_waypoints": centre,
           "global_traj_markers_iqp": {"markers": []}, "global_traj_wpnts_iqp": block(line),
           "global_traj_markers_sp": {"markers": []},
           "global_traj_wpnts_sp": block(shortest if shortest is not None else line),
           "trackbounds_markers": {"markers": []}}
    tmp = Path(f"{path}.tmp")
    tmp.write_text(json.dumps(doc))
    os.replace(tmp, path)


def read_forzaeth_json(path, which: str = "centerline_waypoints") -> dict:
    """Waypoints of a ForzaETH ``global_waypoints.json`` as arrays (``x_m``, ``y_m``,
    ``d_left``, ``d_right``, ...; ``which`` = ``centerline_waypoints``,
    ``global_traj_wpnts_iqp`` or ``global_traj_wpnts_sp``). Errors name the file, the key and
    the waypoint."""
    import json

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file (ForzaETH global_waypoints.json)")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise FileFormatError(path, e.lineno, f"not valid JSON: {e.msg}") from None
    except UnicodeDecodeError:
        raise FileFormatError(path, None, "not text (bytes that are not UTF-8): expected a "
                              "ForzaETH global_waypoints.json") from None
    block = doc.get(which) if isinstance(doc, dict) else None
    if not isinstance(block, dict) or not isinstance(block.get("wpnts"), list):
        raise FileFormatError(path, None, f"expected an object {which!r} with a list 'wpnts'")
    wp = block["wpnts"]
    if len(wp) < 4:
        raise FileFormatError(path, None, f"{which}.wpnts needs >= 4 waypoints, got {len(wp)}")
    out = {}
    for key in ("s_m", "x_m", "y_m", "d_right", "d_left", "psi_rad", "kappa_radpm", "vx_mps",
                "ax_mps2"):
        col = []
        for i, w in enumerate(wp):
            v = w.get(key) if isinstance(w, dict) else None
            if key in ("x_m", "y_m", "d_right", "d_left") and not isinstance(v, (int, float)):
                raise FileFormatError(path, None, f"{which}.wpnts[{i}].{key}: expected a "
                                                  f"number, got {v!r}")
            col.append(float(v) if isinstance(v, (int, float)) else np.nan)
        out[key] = np.asarray(col)
    for key in ("d_right", "d_left"):
        bad = np.flatnonzero(~(out[key] > 0))
        if bad.size:
            raise FileFormatError(path, None, f"{which}.wpnts[{bad[0]}].{key} must be > 0, got "
                                              f"{float(out[key][bad[0]]):g}")
    return out


def track_from_forzaeth(path, ds: float = 0.05, smoothing_rms: float = 0.0,
                        index: bool = True):
    """A :class:`~rrjax.track.Track` from a ForzaETH ``global_waypoints.json``'s centre line
    (the duplicated closing waypoint, if any, dropped; ``index`` as in
    :meth:`Track.from_points`)."""
    from rrjax.track import Track

    w = read_forzaeth_json(path)
    xy = np.c_[w["x_m"], w["y_m"]]
    if np.hypot(*(xy[-1] - xy[0])) < 1e-6:
        xy, w = xy[:-1], {k: v[:-1] for k, v in w.items()}
    return Track.from_points(xy, w["d_left"], w["d_right"], ds=ds, smoothing_rms=smoothing_rms,
                             name=Path(path).stem, index=index)
