"""Real tracks end to end: load -> raceline -> closed laps, against the repositories' own lines.

    python benchmarks/real_tracks.py --f1tenth PATH/f1tenth_racetracks [--tracks A,B,...]
           [--forzaeth tests/data/forzaeth] [--ggv cautious] [--no-loop] [--out DIR]

``PATH/f1tenth_racetracks`` is a checkout of github.com/f1tenth/f1tenth_racetracks (GPL-3.0:
not vendored here; give its path). ForzaETH's MIT-licensed tracks in ``tests/data/forzaeth``
run by default. Per track, on the paper preset with the envelope capped at the car's top
speed:

* load [s]: the centre line fitted and indexed (``rrjax.track``);
* raceline [s]: ``solve_raceline`` (OCP, re-based where the centre line folds, exported and
  checked) plus the ForzaETH export's shortest path, as ``rrjax raceline`` does (imports and
  plotting excluded);
* OCP / re-timed lap [s]: the OCP's lap and FBGA's lap on the exported line, their difference;
* min 1-nk: the smallest ``1 - n kappa`` of the line on the reference it was solved on;
* repo [s]: the repository's own raceline (f1tenth ``*_raceline.csv``, ForzaETH
  ``global_traj_wpnts_iqp``) re-timed by FBGA under the same envelope; gain = rrjax vs repo;
* closed loop (unless ``--no-loop``): PP/CL x raceline/FBGA speed, kinematic steering, two
  laps from a flying start: crash, second-lap time, mean/max deviation.

Prints one table (markdown) and writes ``DIR/real_tracks.json`` after every track (an
interrupted run keeps what it finished).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

import rrjax  # noqa: E402

rrjax.use_fast_cpu_reductions()  # the rrjax command's XLA setting (rrjax/_xla.py)

DEFAULT_F1TENTH = ("Oschersleben", "IMS", "Spielberg", "YasMarina", "Spa", "Monza")
FORZAETH = ("JFR_racingv6", "hangar")


def retime(points, ggv):
    """FBGA's cyclic lap on a closed line through ``points`` (M, 2)."""
    from rrjax.fbga_jax import fbga_cyclic
    from rrjax.track import Track

    line = Track.from_points(points, 1.0, 1.0)
    s = np.append(np.asarray(line.s), float(line.length))
    k = np.append(np.asarray(line.kappa), float(line.kappa[0]))
    return float(fbga_cyclic(s, k, ggv, solver="exact").lap_time)


def sources(args):
    out = []
    if args.f1tenth:
        root = Path(args.f1tenth)
        for name in args.tracks.split(","):
            d = root / name
            cl = d / f"{name}_centerline.csv"
            rl = d / f"{name}_raceline.csv"
            if not cl.exists():
                sys.exit(f"real_tracks: {cl} not found (is {root} f1tenth_racetracks?)")
            out.append((name, cl, rl))
    if args.forzaeth:
        for name in FORZAETH:
            p = Path(args.forzaeth) / name / "global_waypoints.json"
            if p.exists():
                out.append((name, p, p))
    return out


def repo_points(path):
    if path.suffix == ".json":
        from rrjax.track.io import read_forzaeth_json

        w = read_forzaeth_json(path, "global_traj_wpnts_iqp")
        return np.c_[w["x_m"], w["y_m"]]
    d = np.loadtxt(path, delimiter=";", comments="#")
    return d[:, 1:3]


def closed_loop(track, ggv_name, laps=2):
    from rrjax.experiments.simulate import run_scenario
    from rrjax.scenario import Stack, build

    rows = {}
    for ctrl in ("pp", "cl"):
        for vel in ("raceline", "fbga"):
            t0 = time.perf_counter()
            res = run_scenario(build(track, Stack(ctrl, "kinematic", vel), ggv_name, laps=laps,
                                     log_every=1))
            last = res.laps[-1]
            rows[f"{ctrl}-{vel}"] = {
                "crashed": res.crashed, "crash_time_s": res.crash_time_s,
                "lap_time_s": last["lap_time_s"],
                "mean_dev_cm": max(l["mean_dev_cm"] for l in res.laps),
                "max_dev_cm": max(l["max_dev_cm"] for l in res.laps),
                "wall_s": time.perf_counter() - t0}
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--f1tenth", default=None, help="path of an f1tenth_racetracks checkout")
    ap.add_argument("--tracks", default=",".join(DEFAULT_F1TENTH))
    ap.add_argument("--forzaeth", default=str(Path(__file__).parents[1] / "tests" / "data"
                                              / "forzaeth"))
    ap.add_argument("--ggv", default="cautious")
    ap.add_argument("--no-loop", action="store_true")
    ap.add_argument("--out", default="real_tracks_out")
    args = ap.parse_args(argv)

    import jax

    jax.config.update("jax_enable_x64", True)
    from rrjax.dynamics import preset
    from rrjax.raceline.pipeline import solve_raceline, vehicle_limits
    from rrjax.raceline.qp import qp_line
    from rrjax.scenario import resolve_envelope, resolve_track

    ggv = resolve_envelope(args.ggv)
    limits = vehicle_limits(preset("paper")[0])
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results = []
    for name, path, repo in sources(args):
        print(f"{name}: loading {path} ...", flush=True)
        t0 = time.perf_counter()
        track = resolve_track(str(path))
        t_load = time.perf_counter() - t0
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            rl = solve_raceline(track, ggv, **limits)
        qp_line(rl.track, ggv, "shortest_path")
        t_rl = time.perf_counter() - t0
        repo_lap = retime(repo_points(repo), ggv)
        row = {"track": name, "length_m": float(track.length), "load_s": t_load,
               "raceline_s": t_rl, "ocp_lap_s": rl.result.lap_time,
               "retimed_lap_s": float(rl.profile.lap_time),
               "lap_rel_diff": rl.check["lap_rel_diff"],
               "min_one_minus_nk": rl.check["min_one_minus_n_kappa"],
               "rebased": rl.track is not track, "problems": rl.check["problems"],
               "repo_lap_s": repo_lap,
               "gain_vs_repo": (float(rl.profile.lap_time) - repo_lap) / repo_lap}
        print(f"  raceline {t_rl:.1f} s: OCP {row['ocp_lap_s']:.3f} s, re-timed "
              f"{row['retimed_lap_s']:.3f} s, repo {repo_lap:.3f} s", flush=True)
        if not args.no_loop:
            row["loop"] = closed_loop(track, args.ggv)
        results.append(row)
        (out / "real_tracks.json").write_text(json.dumps(results, indent=2))
    print()
    print("| track | L [m] | load [s] | raceline [s] | OCP lap [s] | re-timed [s] | diff | "
          "min 1-nk | re-based | repo [s] | rrjax vs repo |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in results:
        print(f"| {r['track']} | {r['length_m']:.1f} | {r['load_s']:.2f} | {r['raceline_s']:.1f} "
              f"| {r['ocp_lap_s']:.3f} | {r['retimed_lap_s']:.3f} | "
              f"{100 * r['lap_rel_diff']:+.2f} % | {r['min_one_minus_nk']:.2f} | "
              f"{'yes' if r['rebased'] else 'no'} | {r['repo_lap_s']:.3f} | "
              f"{100 * r['gain_vs_repo']:+.1f} % |")
    if not args.no_loop:
        print()
        print("| track | stack | crash | lap 2 [s] | mean dev [cm] | max dev [cm] |")
        print("|---|---|---|---|---|---|")
        for r in results:
            for k, v in r["loop"].items():
                lap = "-" if v["lap_time_s"] is None else f"{v['lap_time_s']:.3f}"
                crash = f"at {v['crash_time_s']:.1f} s" if v["crashed"] else "no"
                print(f"| {r['track']} | {k} | {crash} | {lap} | {v['mean_dev_cm']:.2f} | "
                      f"{v['max_dev_cm']:.1f} |")


if __name__ == "__main__":
    main()
