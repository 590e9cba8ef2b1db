"""Where a closed-loop tick goes: kernel launches (XLA thunks / GPU kernels) and their self
time per tick, by the stack's named scopes (estimate, project, track, velocity = FBGA, steer =
MS-NN, speed_command, plant, account), from a profiler trace of a batched rollout. Side by
side in the same run, alternating, on the CPU: the program as rrjax compiles it (reductions
left to XLA, rrjax/_xla.py), with XLA's defaults (reductions handed to YNNPACK), and with all
of XLA's YNNPACK library fusions off.

    python benchmarks/tick_profile.py [--batch 1024] [--ticks 30] [--top 12] [--controller pp]

The stack is closed_loop.py's: Track B, nominal raceline, PP (or CL, the G2 clothoid) +
every-tick FBGA (41 nodes) + MS-NN + the paper preset plant, float32, domain-randomised cars.
"""

from __future__ import annotations

import argparse
import collections
import gzip
import json
import re
import statistics
import sys
import tempfile
import time
from pathlib import Path

p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
p.add_argument("--batch", type=int, default=1024)
p.add_argument("--ticks", type=int, default=30, help="ticks in the traced rollout")
p.add_argument("--top", type=int, default=12, help="heaviest kernels listed")
p.add_argument("--reps", type=int, default=3,
               help="traces per variant, alternating (the median per scope is shown)")
p.add_argument("--wall-reps", type=int, default=8, help="timed rollouts per variant")
p.add_argument("--controller", default="pp", choices=("pp", "cl"))
p.add_argument("--unroll", type=int, default=None,
               help="FBGA's unroll factor (StackConfig.fbga_unroll; default: the device's)")
p.add_argument("--no-once", dest="no_once", action="store_true",
               help="experiment: rrjax.numerics.once as the identity (XLA may then fuse or "
                    "duplicate what once keeps as one kernel output)")
p.add_argument("--dump-hlo", dest="dump_hlo", default=None,
               help="write the compiled program's HLO (rrjax's settings) to this file")
ARGS = p.parse_args()

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import rrjax  # noqa: E402
rrjax.use_fast_cpu_reductions()  # the rrjax command's XLA setting (rrjax/_xla.py)
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

jax.config.update("jax_enable_x64", True)       # the raceline is solved in float64
from rrjax.dynamics.randomize import sample_plants  # noqa: E402
if ARGS.no_once:
    import rrjax.dynamics.vehicle as _veh
    import rrjax.fbga_jax.passes as _passes
    _veh.once = _passes.once = lambda x, like=None: x
from rrjax.msnn import MSNN  # noqa: E402
from _timing import track_b_nominal  # noqa: E402
sys.path.insert(0, str(ROOT / "benchmarks" / "gpu"))
from thunks import tick_launches  # noqa: E402
from rrjax.scenario import Stack, build  # noqa: E402
from rrjax.stack import cast_floats, rollout  # noqa: E402

dev = jax.devices()[0]
SCOPES = ("estimate", "project", "track", "velocity", "steer", "speed_command", "plant",
          "account")
MS = MSNN.init()
STACK = Stack(ARGS.controller, "msnn", "fbga")
env, ref64 = track_b_nominal(STACK, MS)
sc = build("B", STACK, env, msnn=MS, laps=3, ref=ref64, horizon_nodes=41,
           fbga_unroll=ARGS.unroll)
ref, s0, cfg, B, T = sc.ref, sc.s0, sc.config, ARGS.batch, ARGS.ticks
cars = sample_plants(sc.vehicle, jax.random.PRNGKey(0), B)
P = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (B,) + jnp.shape(a)), sc.params)
P = P.replace(vehicle=cast_floats(cars, jnp.float32))
keys = jax.random.split(jax.random.PRNGKey(1), B)
prog = jax.vmap(lambda q, k: rollout(ref, q, cfg, k, T, s0)[0].progress)


def _events(trace_dir: Path) -> list:
    files = sorted(trace_dir.glob("**/*perfetto_trace.json.gz"))
    if not files:
        raise RuntimeError(f"no perfetto trace written under {trace_dir}")
    d = json.load(gzip.open(files[-1]))
    return [e for e in (d["traceEvents"] if isinstance(d, dict) else d)
            if e.get("ph") == "X" and "dur" in e]


def _self_times(events) -> tuple:
    """Self time (own duration less nested events on the same thread) and count by name."""
    by_thread = collections.defaultdict(list)
    for e in events:
        by_thread[(e.get("pid"), e.get("tid"))].append(e)
    own, count = collections.Counter(), collections.Counter()
    for es in by_thread.values():
        es.sort(key=lambda e: (e["ts"], -e["dur"]))
        open_ = []
        for e in es:
            while open_ and open_[-1]["ts"] + open_[-1]["dur"] <= e["ts"]:
                open_.pop()
            if open_:
                own[open_[-1]["name"]] -= e["dur"]
            own[e["name"]] += e["dur"]
            count[e["name"]] += 1
            open_.append(e)
    return own, count


def _scopes(hlo: str) -> dict:
    """HLO instruction name -> the stack scope of its ``op_name`` metadata."""
    out = {}
    for line in hlo.splitlines():
        m = re.match(r"\s*(?:ROOT )?%?([\w.\-]+) = .*?op_name=\"([^\"]+)\"", line)
        if m and m.group(1) not in out:
            scope = next((s for s in SCOPES if f"/{s}/" in m.group(2)), "other")
            out[m.group(1)] = (scope, m.group(2))
    return out


def profile(f, names) -> dict:
    with tempfile.TemporaryDirectory() as d:
        jax.profiler.start_trace(d, create_perfetto_trace=True)
        jax.block_until_ready(f(P, keys))
        jax.profiler.stop_trace()
        own, count = _self_times(_events(Path(d)))
    rows = collections.defaultdict(lambda: [0.0, 0])
    kernels = []
    for n, t in own.items():
        if n not in names:           # Python frames, the executor's own waits
            continue
        scope, op = names[n]
        rows[scope][0] += t / 1e3 / T
        rows[scope][1] += count[n] / T
        kernels.append((t / 1e3 / T, count[n] / T, n, op))
    kernels.sort(reverse=True)
    return {"scopes": dict(rows), "kernels": kernels}


def _median(runs: list) -> dict:
    """Per scope: the median time over the traces (launch counts do not vary)."""
    scopes = {}
    for s in {s for r in runs for s in r["scopes"]}:
        ts = sorted(r["scopes"].get(s, (0.0, 0))[0] for r in runs)
        scopes[s] = (ts[len(ts) // 2], runs[0]["scopes"].get(s, (0.0, 0))[1])
    return {"scopes": scopes, "kernels": runs[len(runs) // 2]["kernels"]}

print(f"jax {jax.__version__} on {dev.platform} ({dev.device_kind}); batch {B}, {T} traced "
      f"ticks; {ARGS.controller.upper()} + every-tick FBGA (41 nodes) + MS-NN + paper preset plant, float32")
NO_YNN = {"xla_cpu_experimental_ynn_fusion_type": ""}   # an empty list: no YNNPACK fusions
fns = {"rrjax": jax.jit(prog)}
if dev.platform == "cpu":
    fns["xla"] = jax.jit(prog, compiler_options=rrjax.XLA_DEFAULTS)
    fns["no_ynn"] = jax.jit(prog, compiler_options=NO_YNN)
names = {}
for k, f in fns.items():
    jax.block_until_ready(f(P, keys))
    hlo = f.lower(P, keys).compile().as_text()
    names[k] = _scopes(hlo)
    # the trace's count below misses kernels without op_name metadata (H100: 19 of 68)
    t = tick_launches(hlo)
    print(f"{k}: launches per tick from the compiled HLO (gpu/thunks.py): "
          f"{t.get('launches_per_tick', 'no loop')} {t.get('by_kind', '')}")
    if k == "rrjax" and ARGS.dump_hlo:
        Path(ARGS.dump_hlo).write_text(hlo)
runs = {k: [] for k in fns}
for _ in range(ARGS.reps):           # alternating: a shared machine's drift hits both
    for k, f in fns.items():
        runs[k].append(profile(f, names[k]))
res = {k: _median(v) for k, v in runs.items()}
cols = list(res)
label = {"rrjax": f"rrjax (XLA_SETUP {rrjax.XLA_SETUP})", "xla": "XLA defaults",
         "no_ynn": "YNNPACK fusions off"}
print("\n| scope | " + " | ".join(f"{label[k]}: kernels / tick | ms / tick" for k in cols) + " |")
print("|---|" + "---:|---:|" * len(cols))
tot = {k: [0.0, 0.0] for k in cols}
for s in SCOPES + ("other",):
    cells = []
    for k in cols:
        t, n = res[k]["scopes"].get(s, (0.0, 0))
        tot[k][0] += t
        tot[k][1] += n
        cells.append(f"{n:.0f} | {t:.2f}")
    print(f"| {s} | {' | '.join(cells)} |")
print("| **all (self time; threads overlap)** | " +
      " | ".join(f"{tot[k][1]:.0f} | {tot[k][0]:.2f}" for k in cols) + " |")
for k in cols:
    print(f"\nheaviest kernels ({label[k]}):")
    print("| ms / tick | launches / tick | kernel | op |")
    print("|---:|---:|---|---|")
    for t, n, name, op in res[k]["kernels"][:ARGS.top]:
        print(f"| {t:.3f} | {n:.0f} | {name} | {op.split('closed_call/')[-1][-70:]} |")

# wall clock, alternating (the self times above overlap on the executor's threads)
walls = {k: [] for k in fns}
for _ in range(ARGS.wall_reps):
    for k, f in fns.items():
        t0 = time.perf_counter()
        jax.block_until_ready(f(P, keys))
        walls[k].append(time.perf_counter() - t0)
print("\n| program | wall ms / tick (median) | car-steps/s | vs rrjax |")
print("|---|---:|---:|---:|")
base = statistics.median(walls["rrjax"])
for k, w in walls.items():
    m = statistics.median(w)
    print(f"| {label[k]} | {m / T * 1e3:.2f} | {B * T / m:.3g} | {base / m:.2f}x |")
