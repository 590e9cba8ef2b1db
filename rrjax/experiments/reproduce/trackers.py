"""Beyond the paper: every registered path tracker on the same car (``rrjax reproduce``'s
``trackers`` stage; the findings list does not read it).

Each tracker with kinematic steering and with the MS-NN where it takes one (``msnn``), the
offline speed and FBGA, on Tracks A and B and ForzaETH's two real lab tracks (JFR_racingv6,
hangar: ``tests/data/forzaeth``, the raceline solved here), with the nominal and extended
envelopes the search found on Track B, over the nominal car and randomised plants
(:data:`rrjax.train.tune.ROBUST_SPREADS`), all in one batched rollout (a controller switch
over the trackers). Per row: lap time, mean and max deviation, steering rate, crash rate,
and the tracker's per-step p99 in ``rrdeploy`` on this machine (numpy, one process) where
rrdeploy is installed. The MuJoCo multibody car drives the rows on Track B (both envelopes)
where the ``mjx`` extra is there.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

import jax

from rrjax.components import registry
from rrjax.experiments.reproduce.runs import Context, lap_summary, run_batch
from rrjax.stack.envelopes import search_envelope

REAL_TRACKS = {"JFR_racingv6": "JFR_racingv6/global_waypoints.json",
               "hangar": "hangar/global_waypoints.json"}
ENVELOPES = ("nominal", "extended")


def tracker_stacks() -> list:
    """``controller-steering-velocity`` names: every registered tracker x {kinematic, MS-NN
    where it applies} x {raceline, fbga}."""
    out = []
    for c in registry.names("controller"):
        steer = ("kinematic", "msnn") if registry.component("controller", c).msnn \
            else ("kinematic",)
        out += [f"{c}-{s}-{v}" for s in steer for v in ("raceline", "fbga")]
    return out


def _tracks(quick: bool) -> dict:
    data = Path(__file__).resolve().parents[3] / "tests" / "data" / "forzaeth"
    tracks = {"A": "A", "B": "B"} if not quick else {"B": "B"}
    for name, rel in REAL_TRACKS.items():
        if (data / rel).exists() and (not quick or name == "hangar"):
            tracks[name] = str(data / rel)
    return tracks


def _p99(ctx: Context, env, stacks, steps: int) -> dict:
    """rrdeploy's per-step p99 [ms] of each tracker's tracking stage (its ``kinematic-fbga``
    bundle on Track B), or ``{}`` without rrdeploy."""
    try:
        import rrdeploy
    except ImportError:
        return {}
    import jax.numpy as jnp

    from rrjax.deploy.bundle import write_bundle
    from rrjax.stack import cast_floats

    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in stacks:
            if not name.endswith("-kinematic-fbga"):
                continue
            sc = ctx.scenario("B", env, [name], 1)
            write_bundle(Path(tmp) / name, sc.ref64, cast_floats(sc.params, jnp.float64),
                         sc.config)
            ctrl = rrdeploy.load(Path(tmp) / name)
            ctrl.reset()
            line = ctrl.line
            times = []
            for i in range(steps):
                s = (i * 0.05) % line.length
                x, y, psi, k = line.point(s)
                t = time.perf_counter()
                ctrl.tracker.track(ctrl, x, y, psi, 2.5, 2.5 * k, s)
                times.append(time.perf_counter() - t)
            out[name.split("-")[0]] = float(np.percentile(times, 99) * 1e3)
    return out


def run(ctx: Context, env_doc: dict) -> dict:
    """The stage's document: ``rows`` (one per track x envelope x stack x plant set), the
    MJX rows, the rrdeploy p99s."""
    from rrjax.dynamics.randomize import sample_plants
    from rrjax.train.tune import ROBUST_SPREADS

    quick = ctx.settings.quick
    stacks = tracker_stacks()
    tracks = _tracks(quick)
    envs = ENVELOPES if not quick else ("nominal",)
    n_plants = 2 if quick else 4
    laps = 1 if quick else 2
    cars = sample_plants(ctx.vp, jax.random.PRNGKey(40), n_plants, ROBUST_SPREADS)
    vehicles = [jax.tree_util.tree_map(lambda a: a[i], cars) for i in range(n_plants)]
    ctx.say(f"trackers (beyond the paper): {len(stacks)} stacks x {len(tracks)} tracks x "
            f"{len(envs)} envelopes x {n_plants} plants ...")
    t0 = time.perf_counter()
    scs, labels, skipped = [], [], {}
    for tname, spec in tracks.items():
        for e in envs:
            try:
                scs.append(ctx.scenario(spec, search_envelope(env_doc[f"{e}_scale"]), stacks,
                                        laps))
            except (RuntimeError, ValueError) as err:
                if tname in ("A", "B"):
                    raise
                # a real track whose raceline does not solve under this envelope: said so
                skipped[f"{tname} {e}"] = str(err).splitlines()[0][:300]
                ctx.say(f"trackers: {tname} with the {e} envelope skipped: {err}")
                continue
            labels.append((tname, e))
    jobs = run_batch(ctx, scs, vehicles=vehicles)
    rows = []
    for i, (tname, e) in enumerate(labels):
        for j, name in enumerate(stacks):
            per = [lap_summary(job["metrics"]) for job in jobs
                   if job["ref"] == i and job["stack"] == j]
            done = [r["lap_time_s"] for r in per if r["lap_time_s"] is not None
                    and not r["crashed"]]
            c, s, v = name.split("-")
            rows.append({"track": tname, "ggv": e, "controller": c, "steering": s,
                         "velocity": v, "plants": len(per),
                         "lap_time_s": float(np.mean(done)) if done else None,
                         "mean_dev_cm": float(np.mean([r["mean_dev_cm"] for r in per])),
                         "max_dev_cm": float(np.max([r["max_dev_cm"] for r in per])),
                         "rms_steer_rate": float(np.mean([r["rms_steer_rate"] for r in per])),
                         "crash_rate": float(np.mean([r["crashed"] for r in per])),
                         "raceline_lap_time_s": float(scs[i].ref64.lap_time)})
    wall = time.perf_counter() - t0
    mjx = _mjx_rows(ctx, env_doc, stacks, envs) if not quick else {"skipped": "quick run"}
    calls = 300 if not quick else 100
    p99 = _p99(ctx, search_envelope(env_doc["nominal_scale"]), stacks, calls)
    return {"rows": rows, "mjx": mjx, "rrdeploy_p99_ms": p99, "p99_calls": calls, "wall_s": wall,
            "skipped": skipped,
            "stacks": stacks, "tracks": list(tracks), "envelopes": list(envs),
            "plants": n_plants, "laps": laps}


def _mjx_rows(ctx: Context, env_doc: dict, stacks, envs) -> dict:
    try:
        from rrjax.dynamics.mjx_car import require_mjx

        require_mjx()
    except ImportError as e:
        return {"skipped": str(e)}
    ctx.say(f"trackers on the MuJoCo car: {len(stacks)} stacks x Track B x {len(envs)} "
            "envelopes ...")
    scs = [ctx.scenario("B", search_envelope(env_doc[f"{e}_scale"]), stacks, 1, plant="mjx")
           for e in envs]
    jobs = run_batch(ctx, scs)
    rows = []
    for job in jobs:
        r = lap_summary(job["metrics"])
        c, s, v = stacks[job["stack"]].split("-")
        rows.append({"track": "B", "ggv": envs[job["ref"]], "controller": c, "steering": s,
                     "velocity": v, "lap_time_s": None if r["crashed"] else r["lap_time_s"],
                     "mean_dev_cm": r["mean_dev_cm"], "max_dev_cm": r["max_dev_cm"],
                     "rms_steer_rate": r["rms_steer_rate"], "crashed": r["crashed"]})
    return {"rows": rows}


def write(w, doc: dict) -> None:
    """The report's section."""
    w("## Beyond the paper: every tracker on the same car\n")
    names = list(dict.fromkeys(r["controller"] for r in doc["rows"]))
    w(f"Every registered path tracker ({', '.join(names)}"
      f") with kinematic steering and, where it takes one, the MS-NN; offline speed or FBGA; "
      f"tracks {', '.join(doc['tracks'])}; envelopes {', '.join(doc['envelopes'])}; "
      f"{doc['plants']} plants (the nominal car and randomised ones, "
      f"`rrjax.train.tune.ROBUST_SPREADS`), {doc['laps']} lap(s) each; one batched rollout "
      f"({doc['wall_s']:.0f} s). Lap time: the mean over plants that completed without a "
      "crash (relative to the raceline's in brackets); deviation: mean of the plants' mean, "
      "max of their max; steering rate: mean RMS [rad/s]. Hand-set gains and weights (each "
      "tracker's defaults); `rrjax tune --controller NAME --params NAME` tunes them. The "
      "paper's findings do not read this table.\n")
    for k, why in (doc.get("skipped") or {}).items():
        w(f"Skipped: {k} (its raceline did not solve: {why}).\n")
    p99 = doc.get("rrdeploy_p99_ms") or {}
    w("| track | ggv | tracker | steering | speed | lap [s] | mean dev [cm] | max dev [cm] | "
      "steer rate | crash rate | rrdeploy p99 [ms] |")
    w("|---|---|---|---|---|---:|---:|---:|---:|---:|---:|")
    for r in doc["rows"]:
        lap = "-" if r["lap_time_s"] is None else \
            f"{r['lap_time_s']:.3f} ({r['lap_time_s'] / r['raceline_lap_time_s']:.3f})"
        pc = p99.get(r["controller"]) if (r["steering"], r["velocity"]) == \
            ("kinematic", "fbga") else None
        w(f"| {r['track']} | {r['ggv']} | {r['controller']} | {r['steering']} | "
          f"{r['velocity']} | {lap} | {r['mean_dev_cm']:.2f} | {r['max_dev_cm']:.2f} | "
          f"{r['rms_steer_rate']:.2f} | {r['crash_rate']:.2f} | "
          f"{'-' if pc is None else f'{pc:.3f}'} |")
    if p99:
        w(f"\nrrdeploy p99: the tracking stage alone, {doc.get('p99_calls', 300)} calls around "
          "Track B's raceline on "
          "this machine (numpy; the 150 Hz budget is 6.67 ms for the whole step).\n")
    mj = doc.get("mjx", {})
    if "rows" in mj:
        w("\nOn the MuJoCo multibody car (Track B, one lap, one seed):\n")
        w("| ggv | tracker | steering | speed | lap [s] | mean dev [cm] | max dev [cm] | "
          "crashed |")
        w("|---|---|---|---|---:|---:|---:|---|")
        for r in mj["rows"]:
            lap = "-" if r["lap_time_s"] is None else f"{r['lap_time_s']:.3f}"
            w(f"| {r['ggv']} | {r['controller']} | {r['steering']} | {r['velocity']} | {lap} "
              f"| {r['mean_dev_cm']:.2f} | {r['max_dev_cm']:.2f} | {r['crashed']} |")
    else:
        w(f"\nMuJoCo car: {mj.get('skipped', 'not run')}.\n")
    w("\n![trackers](figures/trackers.png)\n")


def plot(doc: dict, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in doc["rows"] if r["velocity"] == "fbga" and r["steering"] == "kinematic"]
    ctrls = sorted({r["controller"] for r in rows}, key=registry.names("controller").index)
    keys = sorted({(r["track"], r["ggv"]) for r in rows})
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    wbar = 0.8 / max(1, len(keys))
    for k, key in enumerate(keys):
        mine = {r["controller"]: r for r in rows if (r["track"], r["ggv"]) == key}
        xs = np.arange(len(ctrls)) + k * wbar
        lap = [mine[c]["lap_time_s"] / mine[c]["raceline_lap_time_s"]
               if mine[c]["lap_time_s"] else np.nan for c in ctrls]
        ax[0].bar(xs, lap, wbar, label=f"{key[0]} {key[1]}")
        ax[1].bar(xs, [mine[c]["max_dev_cm"] for c in ctrls], wbar)
        for x, c in zip(xs, ctrls):
            if mine[c]["crash_rate"] > 0:
                ax[0].text(x, 1.0, "x", ha="center", color="red")
    for a, t in zip(ax, ("lap time / raceline's (kinematic + FBGA)", "max deviation [cm]")):
        a.set_xticks(np.arange(len(ctrls)) + 0.4 - wbar / 2)
        a.set_xticklabels(ctrls)
        a.set_title(t)
    ax[0].set_ylim(0.9, None)
    ax[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
