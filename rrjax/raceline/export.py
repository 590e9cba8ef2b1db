"""Raceline export: the OCP's line resampled as a C2 reference line, its speed re-planned with
FBGA on that exact path (so the file respects its own envelope), written as TUM CSV."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from rrjax.raceline.pipeline import line_data, raceline_from_ocp  # noqa: F401 (was here)
from rrjax.track.io import write_f1tenth_gym_raceline, write_forzaeth_json, write_raceline_csv


def write_raceline(out, track, result, ggv, envelope_name: str = "", drive_check=None):
    """Write ``raceline.csv`` (TUM), ``raceline_f1tenth_gym.csv``, ``global_waypoints.json``
    (ForzaETH: the raceline, the shortest path as its second line, the centre line) and
    ``raceline.json``; returns the JSON dict.

    ``result`` is a :class:`rrjax.raceline.pipeline.Raceline` (checked) or a bare
    :class:`OCPResult` on ``track`` (exported and checked here); ``ggv`` is the envelope it
    was solved under (the shortest path's speeds and the reported top speed); ``drive_check``:
    :func:`rrjax.scenario.drivable.drivable_reference`'s report, kept in the JSON. ``feasible`` in the JSON is true only when FBGA's profile is feasible
    and the export agrees with the OCP (``problems`` says where not).
    """
    from rrjax.raceline.pipeline import Raceline, check_export
    from rrjax.raceline.qp import qp_line

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if isinstance(result, Raceline):
        rl = result
    else:
        line, prof, data = raceline_from_ocp(track, result, ggv)
        rl = Raceline(track, result, line, prof, data,
                      check_export(track, result, line, prof), [])
    write_raceline_csv(out / "raceline.csv", rl.data)
    write_f1tenth_gym_raceline(out / "raceline_f1tenth_gym.csv", rl.data)
    sp_line, sp_prof = qp_line(rl.track, ggv, "shortest_path")   # on the re-based track
    write_forzaeth_json(out / "global_waypoints.json", track, rl.data,
                        float(rl.profile.lap_time), line_data(sp_line, sp_prof))
    res = rl.result
    info = {
        "track": track.name,
        "envelope": envelope_name,
        "lap_time_s": float(rl.profile.lap_time),
        "ocp_lap_time_s": res.lap_time,
        "solver_time_s": float(sum(p[3] for p in rl.passes)) if rl.passes else res.solve_time_s,
        "solver_status": res.status,
        "solver_iterations": res.iterations,
        "solves": [{"grid": p[0], "nodes": p[1], "lap_time_s": p[2], "solve_time_s": p[3]}
                   for p in rl.passes],
        "rebased": rl.track is not track,
        "dT_dparams": res.dT_dparams,
        "length_m": float(rl.line.length),
        "max_v_mps": float(np.max(rl.data.v)),
        "v_max_mps": float(ggv.v_max),
        "check": {k: v for k, v in rl.check.items() if k != "problems"},
        "problems": rl.check["problems"],
        "feasible": rl.feasible,
    }
    if drive_check is not None:
        info["drive_check"] = drive_check
    (out / "raceline.json").write_text(json.dumps(info, indent=2))
    _plot(out / "raceline.png", track, rl.data, info["lap_time_s"])
    return info


def _plot(path, track, data, lap_time):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    (lx, ly), (rx, ry) = track.bounds()
    fig, ax = plt.subplots(figsize=(8, 5))
    close = lambda a: np.append(np.asarray(a), np.asarray(a)[0])
    ax.plot(close(lx), close(ly), "k-", lw=1)
    ax.plot(close(rx), close(ry), "k-", lw=1)
    sc = ax.scatter(data.x, data.y, c=data.v, s=6, cmap="viridis")
    fig.colorbar(sc, ax=ax, label="v [m/s]")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"{track.name}: raceline, lap {lap_time:.3f} s")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
