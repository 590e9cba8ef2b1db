"""Batched ablation sweeps: a grid of stack choices x envelopes x look-aheads x randomised
plants, run as few batched closed-loop rollouts, written to SQLite as it goes.

Config (YAML)::

    track: B                    # A, B, or a track file (CSV, global_waypoints.json, map.yaml)
    laps: 2
    grid:
      controller: [pp, cl]
      steering: [kinematic]     # msnn needs `msnn: path/to/params.json` (or trains one)
      velocity: [raceline, fbga]
      ggv: [cautious, nominal]  # names or TUM ggv.csv paths
      lookahead_scale: [0.9, 1.0, 1.1]   # multiplies the paper's l_d(v) schedule
    plants: 4                   # randomised cars per configuration (the first is nominal)
    spreads: {mu: 0.05, steer_tau: 0.15}  # relative spreads (default: dynamics.randomize)
    seed: 0
    batch: auto                 # rollouts per compiled batch (rounded up to the devices);
                                # auto: AUTO_BATCH of the device kind (CPU 64, GPU
                                # 65536, at most the rows)
    preset: paper
    plant: mf                   # vehicle model (default: the preset's); mjx = MuJoCo car

Every row (configuration x plant) is one rollout; rows sharing an envelope share one raceline
and one compiled program: the choices that vary inside the group are ``"switch"`` variants
selected per batch element. Rows are cut into fixed chunks; each finished chunk is committed
to ``DIR/results.sqlite`` in one transaction, so an interrupted sweep loses at most the chunk
in flight and a rerun skips every finished row (same rows, same random numbers: the same
database as an uninterrupted run). The database is made only once the whole configuration is
valid; it keeps the configuration's fingerprint and each input file's content digest, and a
rerun whose configuration or input content differs is refused, naming what changed. A car
whose numbers go non-finite is a crash (``crash_reason`` ``non_finite``). The batch is
sharded over all visible devices (``jax.sharding``, one mesh axis); with ``distributed=True`` each process of a
``jax.distributed`` job takes every ``process_count``-th chunk and writes its own database
``results.p{index}.sqlite`` (merged by :func:`summary`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import sqlite3
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from rrjax.dynamics import preset as vehicle_preset
from rrjax.dynamics.randomize import check_spreads, sample_plants
from rrjax.scenario import build, track_label
from rrjax.stack import CHOICES, CRASH_REASONS, LAP_METRICS, Stack
from rrjax.stack.batch import batched_runner, stack_params
from rrjax.limits import MAX_LAPS

GRID_KEYS = ("controller", "steering", "velocity", "ggv", "lookahead_scale")
LAP_COLUMNS = LAP_METRICS


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    track: str = "A"
    laps: int = 2
    controller: tuple = ("pp",)
    steering: tuple = ("kinematic",)
    velocity: tuple = ("raceline",)
    ggv: tuple = ("cautious",)
    lookahead_scale: tuple = (1.0,)
    plants: int = 1
    spreads: tuple = ()
    seed: int = 0
    batch: int | str = "auto"
    preset: str = "paper"
    msnn: str | None = None
    plant: str | None = None      # the preset's vehicle model unless given ("mjx": MuJoCo car)

    def fingerprint(self) -> str:
        d = dataclasses.asdict(self)
        d.pop("batch")
        return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]

    def inputs(self) -> dict:
        """What each input *is*, by content: ``{label: digest}`` for the track, every
        envelope, the preset and the MS-NN (a file's or folder's sha1; a built-in's name)."""
        from rrjax.track.load import track_digest

        out = {f"track {self.track}": track_digest(self.track)}
        for g in self.ggv:
            out[f"ggv {g}"] = _content_digest(g)
        out[f"preset {self.preset}"] = _content_digest(self.preset)
        if self.msnn is not None:
            out[f"msnn {self.msnn}"] = _content_digest(self.msnn)
        return out


def _content_digest(spec: str) -> str:
    """A name's digest: the sha1 of a file's bytes, of a folder's files (names and bytes),
    else the name itself (a built-in preset or envelope)."""
    from rrjax.track.load import digest_file

    path = Path(spec)
    if path.is_file():
        sibling = path.parent / "ax_max_machines.csv"    # a TUM ggv.csv's companion
        if path.name == "ggv.csv" and sibling.is_file():
            return digest_file(path) + digest_file(sibling)
        return digest_file(path)
    if not path.is_dir():
        return f"name:{spec}"
    h = hashlib.sha1()
    for f in sorted(q for q in path.rglob("*") if q.is_file()):
        h.update(str(f.relative_to(path)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()


# rollouts per compiled batch and device where a sweep says ``batch: auto``: a GPU is
# launch-bound below tens of thousands of cars (benchmarks/closed_loop.py: car-steps/s still
# rise from 4096 to 262144 cars); a CPU's car-steps/s are flat from 64 to 4096 (2 cores,
# benchmarks/RESULTS.md, "Closed loop": 9.8e4 / 9.5e4 / 9.9e4), and a small batch loses less
# to padding (64 was the fixed default before "auto")
AUTO_BATCH = {"gpu": 65536, "tpu": 16384, "cpu": 64}


def sweep_batch(batch, rows: int, n_dev: int) -> int:
    """The chunk size: ``batch``, or for ``"auto"`` :data:`AUTO_BATCH` of the default device's
    platform per device, on an accelerator at most ``rows`` (the largest envelope group; chunks
    are padded to the batch; a CPU keeps 64, the numbers of the fixed default before "auto");
    rounded up to a multiple of the devices."""
    if batch == "auto":
        platform = jax.default_backend()
        batch = AUTO_BATCH.get(platform, AUTO_BATCH["cpu"]) * n_dev
        if platform != "cpu":
            batch = min(batch, max(int(rows), 1))
    return int(math.ceil(int(batch) / n_dev) * n_dev)


def load_spec(path) -> SweepSpec:
    """Read a sweep YAML; errors name the file and the key."""
    import yaml

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such sweep config")
    try:
        doc = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:
        raise ValueError(f"{path}: not valid YAML ({e})") from None
    if not isinstance(doc, dict):
        raise ValueError(f"{path}: expected a mapping at the top level")
    known = {"track", "laps", "grid", "plants", "spreads", "seed", "batch", "preset", "msnn",
             "plant"}
    unknown = sorted(set(doc) - known)
    if unknown:
        raise ValueError(f"{path}: unknown key(s) {unknown}; expected some of {sorted(known)}")
    grid = doc.get("grid", {}) or {}
    if not isinstance(grid, dict):
        raise ValueError(f"{path}: 'grid' must be a mapping of choice -> list")
    bad = sorted(set(grid) - set(GRID_KEYS))
    if bad:
        raise ValueError(f"{path}: grid: unknown key(s) {bad}; expected some of {GRID_KEYS}")
    kw = {}
    allowed = CHOICES
    for k in GRID_KEYS:
        if k not in grid:
            continue
        v = grid[k]
        v = list(v) if isinstance(v, (list, tuple)) else [v]
        if not v:
            raise ValueError(f"{path}: grid.{k} is empty")
        if k in allowed:
            for x in v:
                if x not in allowed[k]:
                    raise ValueError(f"{path}: grid.{k}: {x!r} is not one of {allowed[k]}")
        if k == "lookahead_scale":
            try:
                v = [float(x) for x in v]
            except (TypeError, ValueError):
                raise ValueError(f"{path}: grid.lookahead_scale must be numbers, got {v}") from None
            if min(v) <= 0:
                raise ValueError(f"{path}: grid.lookahead_scale must be > 0, got {v}")
        kw[k] = tuple(v)
    for k, typ in (("track", str), ("laps", int), ("plants", int), ("seed", int),
                   ("batch", int), ("preset", str), ("msnn", str), ("plant", str)):
        if k in doc and doc[k] is not None:
            v = doc[k]
            if k == "batch" and v == "auto":
                kw[k] = v
                continue
            if typ is int:
                # a whole number, never cut: laps 1.7 is an error, not 1 lap
                if isinstance(v, bool) or not isinstance(v, (int, float)) or \
                        not float(v).is_integer():
                    raise ValueError(f"{path}: {k} must be a whole number, got {v!r}")
                kw[k] = int(v)
                continue
            if not isinstance(v, (str, int, float)) or isinstance(v, bool):
                raise ValueError(f"{path}: {k} must be a {typ.__name__}, got {v!r}")
            kw[k] = typ(v)
    from rrjax.dynamics.vehicle import models

    if "plant" in kw and kw["plant"] not in models():
        raise ValueError(f"{path}: plant must be one of {models()}, got {kw['plant']!r}")
    if "track" in kw:
        from rrjax.scenario import check_track_spec

        try:
            check_track_spec(kw["track"])
        except (ValueError, FileNotFoundError) as e:
            raise ValueError(f"{path}: track: {e}") from None
    for k in ("laps", "plants", "batch"):
        if k in kw and kw[k] != "auto" and kw[k] < 1:
            raise ValueError(f"{path}: {k} must be >= 1, got {kw[k]}")
    if kw.get("laps", 1) > MAX_LAPS:
        raise ValueError(f"{path}: laps must be <= {MAX_LAPS}, got {kw['laps']}")
    if "spreads" in doc:
        sp = doc["spreads"] or {}
        if not isinstance(sp, dict):
            raise ValueError(f"{path}: spreads must be a mapping name -> relative spread")
        kw["spreads"] = tuple(sorted((str(a), b) for a, b in sp.items()))
        try:
            check_spreads(dict(kw["spreads"]))
        except ValueError as e:
            raise ValueError(f"{path}: spreads: {e}") from None
    if "preset" in kw:
        try:
            vehicle_preset(kw["preset"])
        except (ValueError, FileNotFoundError) as e:
            raise ValueError(f"{path}: preset: {e}") from None
    if kw.get("msnn") is not None and not Path(kw["msnn"]).exists():
        raise ValueError(f"{path}: msnn: {kw['msnn']}: no such MS-NN file or folder")
    return SweepSpec(**kw)


def rows_of(spec: SweepSpec) -> list[dict]:
    """Every row of the grid (configuration x plant), in a fixed order."""
    out = []
    for g, c, st, v, la in itertools.product(spec.ggv, spec.controller, spec.steering,
                                             spec.velocity, spec.lookahead_scale):
        for plant in range(spec.plants):
            key = f"{g}|{c}|{st}|{v}|{la:g}|{plant}"
            out.append({"row_key": key, "ggv": g, "controller": c, "steering": st,
                        "velocity": v, "lookahead_scale": la, "plant": plant})
    return out


def _open_db(path: Path, spec: SweepSpec):
    """The sweep's database; a new one records the configuration's fingerprint and its
    inputs' content, an existing one must hold the same (else ``ValueError`` saying what
    changed). Called only once the configuration has been validated."""
    inputs = spec.inputs()
    db = sqlite3.connect(path)
    cols = ", ".join(f"{c} REAL" for c in LAP_COLUMNS)
    db.execute("CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT)")
    db.execute(f"CREATE TABLE IF NOT EXISTS laps (row_key TEXT, lap INTEGER, track TEXT, "
               f"ggv TEXT, controller TEXT, steering TEXT, velocity TEXT, "
               f"lookahead_scale REAL, plant INTEGER, {cols}, crashed INTEGER, "
               f"crash_reason TEXT, PRIMARY KEY (row_key, lap))")
    db.execute("CREATE TABLE IF NOT EXISTS done (row_key TEXT PRIMARY KEY)")
    # a sweep begun before a metric existed gains its column (NULL for the rows it holds)
    have = {r[1] for r in db.execute("PRAGMA table_info(laps)")}
    for c in LAP_COLUMNS:
        if c not in have:
            db.execute(f"ALTER TABLE laps ADD COLUMN {c} REAL")
    if "crash_reason" not in have and have:
        db.execute("ALTER TABLE laps ADD COLUMN crash_reason TEXT")
    fp = spec.fingerprint()
    got = db.execute("SELECT value FROM meta WHERE key = 'fingerprint'").fetchone()
    if got is None:
        db.execute("INSERT INTO meta VALUES ('fingerprint', ?)", (fp,))
        db.execute("INSERT INTO meta VALUES ('spec', ?)",
                   (json.dumps(dataclasses.asdict(spec), default=str),))
        db.execute("INSERT INTO meta VALUES ('inputs', ?)", (json.dumps(inputs),))
        db.commit()
        return db
    if got[0] != fp:
        db.close()
        raise ValueError(f"{path} holds the results of another sweep configuration; use a new "
                         "--out directory (or delete it) to run this one")
    old = db.execute("SELECT value FROM meta WHERE key = 'inputs'").fetchone()
    old = json.loads(old[0]) if old is not None else {}
    changed = [k for k in inputs if k in old and old[k] != inputs[k]]
    if changed:
        db.close()
        raise ValueError(f"{path}: input(s) changed since this sweep began: "
                         f"{', '.join(changed)} (the content differs from the results'); "
                         "restore them, or use a new --out directory")
    if old != inputs:           # a sweep begun before inputs were recorded: record them
        db.execute("INSERT OR REPLACE INTO meta VALUES ('inputs', ?)", (json.dumps(inputs),))
        db.commit()
    return db


def _shard(tree, n_dev):
    """``tree`` on the devices: split over ``n_dev`` of them, or whole on the default one."""
    if n_dev <= 1:
        return jax.device_put(tree, jax.devices()[0])
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    mesh = Mesh(np.array(jax.devices()), ("batch",))
    sh = NamedSharding(mesh, PartitionSpec("batch"))
    return jax.tree_util.tree_map(lambda a: jax.device_put(a, sh), tree)


def run_sweep(spec: SweepSpec, out_dir, progress: bool = True, distributed: bool = False,
              dtype=jnp.float32, _stop_after_chunks: int | None = None) -> list[dict]:
    """Run (or resume) a sweep into ``out_dir``; returns :func:`summary`'s rows."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    pid, pcount = 0, 1
    if distributed:
        jax.distributed.initialize()
        pid, pcount = jax.process_index(), jax.process_count()
    db_path = out / ("results.sqlite" if pcount == 1 else f"results.p{pid}.sqlite")
    # everything checked and loaded before the database is made (a bad setting leaves no
    # fingerprint behind; sample_plants checks the spreads)
    if spec.laps > MAX_LAPS:
        raise ValueError(f"laps must be <= {MAX_LAPS}, got {spec.laps}")
    rows = rows_of(spec)
    vp, _ = vehicle_preset(spec.preset)
    cars = sample_plants(vp, jax.random.PRNGKey(spec.seed + 1), spec.plants,
                         dict(spec.spreads) if spec.spreads else None)
    msnn = None
    if "msnn" in spec.steering:
        from rrjax.experiments.msnn_data import msnn_or_default

        msnn = msnn_or_default(spec.msnn, train_to=out / "msnn", progress=progress)
    db = _open_db(db_path, spec)
    done = {r[0] for r in db.execute("SELECT row_key FROM done")}
    stacks = [Stack(c, s, v) for c in spec.controller for s in spec.steering
              for v in spec.velocity]
    n_dev = len(jax.devices()) if pcount == 1 else jax.local_device_count()
    batch = sweep_batch(spec.batch, max(sum(r["ggv"] == g for r in rows) for g in spec.ggv),
                        n_dev)
    chunks = []
    for g in spec.ggv:
        grp = [r for r in rows if r["ggv"] == g]
        for i in range(0, len(grp), batch):
            chunks.append((g, grp[i:i + batch]))
    todo = [(i, g, ch) for i, (g, ch) in enumerate(chunks)
            if i % pcount == pid and not all(r["row_key"] in done for r in ch)]
    if progress:
        print(f"sweep: {len(rows)} rollouts in {len(chunks)} chunks of <= {batch} "
              f"({n_dev} device(s)); {len(chunks) - len(todo)} chunks already done",
              file=sys.stderr, flush=True)
    host_cars = jax.device_get(cars)         # the rows' plants, read on the host
    t_start = time.perf_counter()
    for n_run, (ci, g, ch) in enumerate(todo):
        if _stop_after_chunks is not None and n_run >= _stop_after_chunks:
            raise KeyboardInterrupt("sweep interrupted (test hook)")
        sc = build(spec.track, stacks, g, spec.preset, msnn, spec.plant, dtype,
                   laps=spec.laps)
        ref, cfg, n_ticks = sc.ref, sc.config, sc.n_ticks()
        # each row's numbers are made on the CPU (thousands of tiny ops: on a GPU each is a
        # kernel launch) and the chunk's arrays go to the devices once
        with jax.default_device(jax.devices("cpu")[0]):
            params = []
            for r in ch:
                car = jax.tree_util.tree_map(lambda a: a[r["plant"]], host_cars)
                params.append(sc.params_for(Stack(r["controller"], r["steering"],
                                                  r["velocity"]),
                                            vehicle=car, lookahead_scale=r["lookahead_scale"]))
            pad = batch - len(params)
            params += [params[-1]] * pad
            keys = [jax.random.fold_in(jax.random.PRNGKey(spec.seed), r["plant"]) for r in ch]
            keys += [keys[-1]] * pad
            P, K = stack_params(params), stack_params(keys)
        P, K = _shard(P, n_dev), _shard(K, n_dev)
        t0 = time.perf_counter()
        m, _ = batched_runner(cfg, n_ticks)(ref, P, K, sc.s0)
        m = {k: np.asarray(v) for k, v in m.items()}
        dt = time.perf_counter() - t0
        with db:
            for j, r in enumerate(ch):
                for lap in range(spec.laps):
                    vals = [None if (c == "lap_time_s" and not m["completed"][j, lap])
                            else float(m[c][j, lap]) for c in LAP_COLUMNS]
                    crashed = int(m["crashed"][j, lap])
                    db.execute(
                        "INSERT OR REPLACE INTO laps (row_key, lap, track, ggv, controller, "
                        "steering, velocity, lookahead_scale, plant, " + ", ".join(LAP_COLUMNS) +
                        ", crashed, crash_reason) VALUES (?,?,?,?,?,?,?,?,?," +
                        ",".join("?" * len(LAP_COLUMNS)) + ",?,?)",
                        (r["row_key"], lap + 1, track_label(spec.track), r["ggv"], r["controller"],
                         r["steering"], r["velocity"], r["lookahead_scale"], r["plant"], *vals,
                         crashed, CRASH_REASONS[int(m["crash_reason"][j])] if crashed else None))
                db.execute("INSERT OR REPLACE INTO done VALUES (?)", (r["row_key"],))
        if progress:
            frac = (n_run + 1) / len(todo)
            bar = "#" * int(30 * frac)
            steps = batch * n_ticks / max(dt, 1e-9)
            print(f"  [{bar:<30}] chunk {n_run + 1}/{len(todo)} ({g}, {len(ch)} rows) "
                  f"{dt:.1f} s, {steps:.3g} car-steps/s, elapsed "
                  f"{time.perf_counter() - t_start:.0f} s", file=sys.stderr, flush=True)
    db.close()
    return summary(out)


def summary(out_dir) -> list[dict]:
    """Per configuration (over plants and laps): crash rate (the share of plants that crashed,
    for any reason; ``non_finite_plants``: those whose numbers blew up), laps completed of laps
    driven, and the mean lap time, mean / max path deviation and RMS steering rate of the
    *completed* laps only (a crashed lap has no lap time; ``summary.md`` says so under the
    table); written to ``summary.md`` and ``summary.json``."""
    out = Path(out_dir)
    dbs = sorted(out.glob("results*.sqlite"))
    rows: dict = {}
    for p in dbs:
        db = sqlite3.connect(p)
        have = {r[1] for r in db.execute("PRAGMA table_info(laps)")}
        reason = "crash_reason" if "crash_reason" in have else "NULL"
        q = ("SELECT ggv, controller, steering, velocity, lookahead_scale, plant, lap, "
             f"lap_time_s, mean_dev_cm, max_dev_cm, rms_steer_rate, crashed, {reason} FROM laps")
        for g, c, st, v, la, plant, lap, lt, md, xd, sr, cr, why in db.execute(q):
            k = (g, c, st, v, la)
            d = rows.setdefault(k, {"lap_times": [], "mean_dev": [], "max_dev": [], "rate": [],
                                    "crashed_plants": set(), "non_finite": set(),
                                    "plants": set(), "laps": 0})
            d["plants"].add(plant)
            d["laps"] += 1
            if cr:
                d["crashed_plants"].add(plant)
                if why == "non_finite":
                    d["non_finite"].add(plant)
            if lt is not None:
                d["lap_times"].append(lt)
                d["mean_dev"].append(md)
                d["max_dev"].append(xd)
                d["rate"].append(sr)
        db.close()
    table = []
    for (g, c, st, v, la), d in sorted(rows.items()):
        mean = lambda a: float(np.mean(a)) if a else None
        table.append({"ggv": g, "controller": c, "steering": st, "velocity": v,
                      "lookahead_scale": la, "plants": len(d["plants"]),
                      "crash_rate": len(d["crashed_plants"]) / max(len(d["plants"]), 1),
                      "non_finite_plants": len(d["non_finite"]),
                      "laps_completed": len(d["lap_times"]), "laps": d["laps"],
                      "lap_time_s": mean(d["lap_times"]), "mean_dev_cm": mean(d["mean_dev"]),
                      "max_dev_cm": max(d["max_dev"]) if d["max_dev"] else None,
                      "rms_steer_rate": mean(d["rate"])})
    f = lambda x, fmt: "-" if x is None else format(x, fmt)
    lines = ["| ggv | controller | steering | velocity | l_d scale | plants | crash rate | "
             "laps done | lap time [s] | mean dev [cm] | max dev [cm] | "
             "RMS steer rate [rad/s] |",
             "|---|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in table:
        crash = f"{r['crash_rate']:.2f}"
        if r["non_finite_plants"]:
            crash += f" ({r['non_finite_plants']} non-finite)"
        lines.append(f"| {r['ggv']} | {r['controller']} | {r['steering']} | {r['velocity']} | "
                     f"{r['lookahead_scale']:g} | {r['plants']} | {crash} | "
                     f"{r['laps_completed']}/{r['laps']} | "
                     f"{f(r['lap_time_s'], '.3f')} | {f(r['mean_dev_cm'], '.2f')} | "
                     f"{f(r['max_dev_cm'], '.2f')} | {f(r['rms_steer_rate'], '.3f')} |")
    lines += ["", "Crash rate: the share of plants that crashed (off the track, or non-finite: "
              "numbers that blew up). Lap time, deviations and steering rate are means over "
              "the completed laps only (`laps done`); a crashed lap counts in the crash rate, "
              "never in those means."]
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    (out / "summary.json").write_text(json.dumps(table, indent=2))
    return table
