"""SLAM / occupancy maps end to end: map.yaml + image -> centre line -> raceline -> two laps.

    python benchmarks/maps.py [--forzaeth tests/data/forzaeth] [--race-stack PATH]
           [--f1tenth PATH/f1tenth_racetracks] [--tracks Austin,...] [--ggv nominal]
           [--no-loop] [--out DIR]

Maps: ForzaETH race_stack's (``stack_master/maps``: JFR_racingv5, JFR_racingv6, f, circle;
MIT, the vendored copies in ``tests/data/forzaeth`` by default, or a race_stack checkout's
with ``--race-stack``) and f1tenth_racetracks' ``*_map.yaml`` (GPL-3.0: not vendored, give a
checkout's path). race_stack's ``circle.yaml`` names an all-white image; its walls are in
``map_boundaries_map.png`` beside it, which the loader's error names: the benchmark loads
that image through a copy of the yaml, as the error tells a user to.

Per map, on the paper preset: the start and direction of the repository's own centre line
(ForzaETH ``centerline_waypoints``, f1tenth ``*_centerline.csv``);

* load [s]: the map read, the corridor's centre line extracted, fitted and indexed;
* L, repo L [m]: the extracted centre line's length and the repository's;
* |n| p95 [cm]: how far the repository's centre line points lie from the extracted one;
* width [m]: the extracted corridor's total width, min-max;
* raceline [s], feasible: ``solve_raceline`` with the car's limits (as ``rrjax raceline``);
* loop (unless ``--no-loop``): PP + FBGA, kinematic steering, two laps from a flying start:
  crash, second-lap time, max deviation.

Prints one table (markdown) and writes ``DIR/maps.json`` after every map (an interrupted run
keeps what it finished).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

import rrjax  # noqa: E402

rrjax.use_fast_cpu_reductions()  # the rrjax command's XLA setting (rrjax/_xla.py)

RACE_STACK = ("JFR_racingv5", "JFR_racingv6", "f", "circle")
DEFAULT_F1TENTH = ("Austin", "Catalunya", "Hockenheim", "Melbourne", "Zandvoort")


def _repo_line(folder: Path, name: str):
    """The repository's own centre line (M, 2) beside a map, or None."""
    js = folder / "global_waypoints.json"
    if js.exists():
        w = json.loads(js.read_text())["centerline_waypoints"]["wpnts"]
        return np.array([[p["x_m"], p["y_m"]] for p in w])
    csv = folder / f"{name}_centerline.csv"
    if csv.exists():
        return np.loadtxt(csv, delimiter=",", comments="#")[:, :2]
    return None


def sources(args, tmp: Path):
    out = []
    rs = Path(args.race_stack) / "stack_master" / "maps" if args.race_stack else \
        Path(args.forzaeth)
    for name in RACE_STACK:
        y = rs / name / f"{name}.yaml"
        if not y.exists():
            continue
        if name == "circle":            # the walls are in the second image (see above)
            y2 = tmp / "circle.yaml"
            y2.write_text(y.read_text().replace("image: circle.png",
                                                f"image: {rs / name / 'map_boundaries_map.png'}"))
            out.append((name, y2, _repo_line(rs / name, name)))
        else:
            out.append((name, y, _repo_line(rs / name, name)))
    if args.f1tenth:
        root = Path(args.f1tenth)
        for name in args.tracks.split(","):
            d = root / name
            y = d / f"{name}_map.yaml"
            if not y.exists():
                raise SystemExit(f"maps: {y} not found (is {root} f1tenth_racetracks?)")
            out.append((name, y, _repo_line(d, name)))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--forzaeth", default=str(Path(__file__).parents[1] / "tests" / "data"
                                              / "forzaeth"))
    ap.add_argument("--race-stack", default=None, help="path of a race_stack checkout")
    ap.add_argument("--f1tenth", default=None, help="path of an f1tenth_racetracks checkout")
    ap.add_argument("--tracks", default=",".join(DEFAULT_F1TENTH))
    ap.add_argument("--ggv", default="nominal")
    ap.add_argument("--no-loop", action="store_true")
    ap.add_argument("--out", default="maps_out")
    args = ap.parse_args(argv)

    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from rrjax.dynamics import preset
    from rrjax.experiments.simulate import run_scenario
    from rrjax.raceline.pipeline import solve_raceline, vehicle_limits
    from rrjax.scenario import Stack, build, resolve_envelope
    from rrjax.track.occupancy import track_from_map

    ggv = resolve_envelope(args.ggv)
    limits = vehicle_limits(preset("paper")[0])
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, y, repo in sources(args, Path(tmp)):
            start, direction = (0.0, 0.0), "ccw"
            if repo is not None:
                start = tuple(float(v) for v in repo[0])
                area = 0.5 * np.sum(repo[:, 0] * np.roll(repo[:, 1], -1)
                                    - np.roll(repo[:, 0], -1) * repo[:, 1])
                direction = "ccw" if area > 0 else "cw"
            print(f"{name}: {y} ...", flush=True)
            t0 = time.perf_counter()
            track = track_from_map(y, start=start, direction=direction)
            t_load = time.perf_counter() - t0
            w = np.asarray(track.w_left) + np.asarray(track.w_right)
            row = {"map": name, "length_m": float(track.length), "load_s": t_load,
                   "width_min_m": float(w.min()), "width_max_m": float(w.max()),
                   "direction": direction}
            if repo is not None:
                fp = track.project(jnp.asarray(repo[:, 0]), jnp.asarray(repo[:, 1]))
                row["repo_length_m"] = float(np.sum(np.hypot(*np.diff(
                    np.r_[repo, repo[:1]], axis=0).T)))
                row["repo_n_p95_cm"] = float(np.percentile(np.abs(np.asarray(fp.n)), 95) * 100)
            t0 = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                try:
                    rl = solve_raceline(track, ggv, **limits)
                    row["feasible"] = bool(rl.feasible)
                    row["raceline_lap_s"] = float(rl.profile.lap_time)
                except Exception as e:          # reported in the table, the run goes on
                    row["feasible"], row["raceline_error"] = False, str(e)
            row["raceline_s"] = time.perf_counter() - t0
            print(f"  load {t_load:.2f} s, L {row['length_m']:.1f} m, raceline "
                  f"{row['raceline_s']:.1f} s, feasible {row['feasible']}", flush=True)
            if not args.no_loop and row["feasible"]:
                t0 = time.perf_counter()
                res = run_scenario(build(track, Stack("pp", "kinematic", "fbga"), args.ggv,
                                         laps=2, log_every=1))
                row["loop"] = {"crashed": res.crashed, "crash_time_s": res.crash_time_s,
                               "lap2_s": res.laps[-1]["lap_time_s"],
                               "max_dev_cm": max(lap["max_dev_cm"] for lap in res.laps),
                               "wall_s": time.perf_counter() - t0}
                print(f"  PP + FBGA: {'crashed' if res.crashed else 'no crash'}", flush=True)
            results.append(row)
            (out / "maps.json").write_text(json.dumps(results, indent=2))
    print()
    print(f"| map | load [s] | L [m] | repo L [m] | repo |n| p95 [cm] | width [m] | raceline [s] "
          f"| feasible | PP + FBGA ({args.ggv}), 2 laps | lap 2 [s] | max dev [cm] |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in results:
        lp = r.get("loop")
        crash = "-" if lp is None else (f"crash at {lp['crash_time_s']:.1f} s" if lp["crashed"]
                                        else "no crash")
        lap = "-" if lp is None or lp["lap2_s"] is None else f"{lp['lap2_s']:.3f}"
        dev = "-" if lp is None else f"{lp['max_dev_cm']:.1f}"
        print(f"| {r['map']} | {r['load_s']:.2f} | {r['length_m']:.1f} | "
              f"{r.get('repo_length_m', float('nan')):.1f} | "
              f"{r.get('repo_n_p95_cm', float('nan')):.1f} | "
              f"{r['width_min_m']:.2f}-{r['width_max_m']:.2f} | {r['raceline_s']:.1f} | "
              f"{'yes' if r['feasible'] else 'no'} | {crash} | {lap} | {dev} |")


if __name__ == "__main__":
    main()
