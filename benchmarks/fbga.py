"""FBGA benchmark: rrjax.fbga_jax side by side with the authors' C++ (fbga_py) and TUM's
trajectory_planning_helpers.calc_vel_profile on the same profiles.

    python benchmarks/fbga.py [--quick] [--batch 4096] [--devices 2]

Prints one table: per-profile time for N = 200 and 1000, open and cyclic, compile times,
batched throughput (points/s) in float32 and float64, and the gradient/forward cost ratio.
``--devices N`` splits the batch over N host devices (XLA's host-platform device count), the
way the 2-core CI machine can use both cores.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np


def _parse():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="fewer repetitions")
    p.add_argument("--batch", type=int, default=2048)
    p.add_argument("--devices", type=int, default=1, help="host devices to shard the batch over")
    p.add_argument("--skip-single", action="store_true", help="only the batched section")
    p.add_argument("--points", type=int, default=200, help="nodes per profile in the batch")
    return p.parse_args()


ARGS = _parse()
if ARGS.devices > 1:
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                               f" --xla_force_host_platform_device_count={ARGS.devices}")

import rrjax  # noqa: E402
rrjax.use_fast_cpu_reductions()  # the rrjax command's XLA setting (rrjax/_xla.py)
import jax  # noqa: E402
from _timing import timeit as _timeit  # noqa: E402
import jax.numpy as jnp  # noqa: E402

jax.config.update("jax_enable_x64", True)

from rrjax.fbga_jax import GGV, fbga, fbga_cyclic  # noqa: E402
from rrjax.fbga_jax.planner import solve_profile  # noqa: E402

REPS = 20 if ARGS.quick else 60


def timeit(fn, reps=REPS):
    return _timeit(fn, reps)


def profile(n, seed=0):
    rng = np.random.default_rng(seed)
    s = np.linspace(0.0, 0.1 * (n - 1), n)
    k = 0.6 * np.sin(s * rng.uniform(0.3, 1.2)) + 0.2 * np.cos(2.3 * s)
    return s, k


def fbga_py_time(ggv, s, k, cyclic):
    try:
        import fbga_py
    except ImportError:  # e.g. on the GPU machine
        return float("nan")

    up, lo, amin, amax = ggv.numpy_functions()
    r = fbga_py.GgRangeMaxMin()
    r.min, r.max = amin, amax
    fb = fbga_py.Fb2d(up, lo, r)
    sl, kl = list(s), list(k)

    def run():
        if cyclic:
            fb.compute(sl, kl, 130.0, 130.0)
            v_c = min(fb.evalV(s[0]), fb.evalV(s[-1]))
            fb.compute(sl, kl, v_c, v_c)
        else:
            fb.compute(sl, kl, 1.0, 130.0)

    return timeit(run)


def tph_time(s, k, cyclic):
    try:
        import trajectory_planning_helpers as tph
    except Exception:  # noqa: BLE001
        return float("nan")
    # TUM's ggv: constant ellipse-like limits as a (v, ax, ay) table; point-mass (no drag).
    ggv = np.array([[0.0, 2.0, 6.0], [130.0, 2.0, 6.0]])
    ax_machines = np.array([[0.0, 2.0], [130.0, 2.0]])
    el = np.diff(s)

    def run():
        tph.calc_vel_profile.calc_vel_profile(
            ax_max_machines=ax_machines, kappa=k[:-1] if cyclic else k, el_lengths=el,
            closed=cyclic, drag_coeff=0.0, m_veh=1.0, ggv=ggv, v_max=130.0,
            dyn_model_exp=2.0, filt_window=None, v_start=None if cyclic else 1.0,
        )

    try:
        return timeit(run, reps=max(3, REPS // 5))
    except Exception as e:  # noqa: BLE001
        print(f"  (TPH failed: {e})", file=sys.stderr)
        return float("nan")


def main():
    ggv = GGV.ellipse(2.0, -3.0, 6.0)
    rows = []
    print(f"machine: {os.cpu_count()} CPU cores, jax {jax.__version__}, backend "
          f"{jax.default_backend()}, devices {jax.device_count()}")
    for n in (() if ARGS.skip_single else (200, 1000)):
        s, k = profile(n)
        kc = k.copy()
        kc[-1] = kc[0]
        for cyclic in (False, True):
            kk = kc if cyclic else k
            row = {"case": f"N={n} {'cyclic' if cyclic else 'open'}"}
            for solver in ("cpp", "exact"):
                t0 = time.perf_counter()
                if cyclic:
                    jf = jax.jit(lambda a, b, solver=solver: fbga_cyclic(a, b, ggv, solver=solver).v)
                else:
                    jf = jax.jit(lambda a, b, solver=solver: fbga(a, b, 1.0, ggv, solver=solver).v)
                sj, kj = jnp.asarray(s), jnp.asarray(kk)
                run = lambda: jf(sj, kj).block_until_ready()
                run()
                row[f"compile_{solver}_s"] = time.perf_counter() - t0
                row[f"rrjax_{solver}_ms"] = timeit(run) * 1e3
            row["fbga_py_ms"] = fbga_py_time(ggv, s, kk, cyclic) * 1e3
            row["tph_ms"] = tph_time(s, kk, cyclic) * 1e3
            rows.append(row)
    if rows:
        print_single(rows)
    batched(ggv)


def print_single(rows):
    print("\nSingle profile (float64, jit-warm), ms per profile. fbga_py calls back into the"
          " Python g-g-v functions for every evaluation;\nthe C++ core alone is ~0.028 ms"
          " (N=200) / ~0.14 ms (N=1000) on this CPU (issue anchor, not measurable here).")
    print(f"{'case':<16}{'rrjax cpp':>11}{'rrjax exact':>13}{'fbga_py':>10}{'TPH':>10}"
          f"{'cpp/C++':>9}{'exact/C++':>11}{'compile cpp/exact s':>22}")
    for r in rows:
        print(f"{r['case']:<16}{r['rrjax_cpp_ms']:>11.3f}{r['rrjax_exact_ms']:>13.3f}"
              f"{r['fbga_py_ms']:>10.3f}{r['tph_ms']:>10.2f}"
              f"{r['rrjax_cpp_ms'] / r['fbga_py_ms']:>9.2f}{r['rrjax_exact_ms'] / r['fbga_py_ms']:>11.2f}"
              f"{r['compile_cpp_s']:>12.2f}/{r['compile_exact_s']:.2f}")



def batched(ggv):
    n = ARGS.points
    print(f"\nBatched throughput (batch {ARGS.batch}, open horizon, N={n}), points/s:")
    s, k = profile(n)
    b = ARGS.batch
    rng = np.random.default_rng(1)
    ks = k[None, :] * rng.uniform(0.7, 1.3, (b, 1))
    v0s = rng.uniform(0.0, 3.0, b)
    c_py = fbga_py_time(ggv, s, k, False)
    print(f"  fbga_py (C++ single-threaded, Python callbacks): {n / c_py:.3g} points/s")
    for dtype in (jnp.float32, jnp.float64):
        g = jax.tree_util.tree_map(lambda x: x.astype(dtype), ggv)
        for solver in ("exact", "cpp"):
            if solver == "cpp" and (dtype == jnp.float32 or (ARGS.skip_single and
                                                             jax.default_backend() != "cpu")):
                continue  # cpp is float64-only; its inner while loops are launch-bound on a GPU
            fn = jax.jit(jax.vmap(lambda kk, v0: solve_profile(jnp.asarray(s, dtype), kk, v0,
                                                         jnp.asarray(130.0, dtype), g, solver, 0).v))
            kj, vj = jnp.asarray(ks, dtype), jnp.asarray(v0s, dtype)
            if jax.device_count() > 1:
                from jax.sharding import NamedSharding, PartitionSpec as P
                mesh = jax.sharding.Mesh(np.array(jax.devices()), ("batch",))
                kj = jax.device_put(kj, NamedSharding(mesh, P("batch")))
                vj = jax.device_put(vj, NamedSharding(mesh, P("batch")))
            t0 = time.perf_counter()
            fn(kj, vj).block_until_ready()
            comp = time.perf_counter() - t0
            dt = timeit(lambda: fn(kj, vj).block_until_ready(), reps=max(2, REPS // 5))
            pts = b * n / dt
            print(f"  rrjax {solver:<5} {jnp.dtype(dtype).name}: {pts:.3g} points/s "
                  f"({pts / (n / c_py):.2f}x fbga_py; compile {comp:.1f} s)")
    if ARGS.skip_single:
        return

    # Gradient cost.
    s, k = profile(200)
    f = jax.jit(lambda a: fbga(s, k, 1.0, ggv.scaled(grip=a), solver="exact").lap_time)
    gfn = jax.jit(jax.grad(lambda a: fbga(s, k, 1.0, ggv.scaled(grip=a), solver="exact").lap_time))
    ffn = jax.jit(jax.jacfwd(lambda a: fbga(s, k, 1.0, ggv.scaled(grip=a), solver="exact").lap_time))
    tf = timeit(lambda: f(1.0).block_until_ready())
    tg = timeit(lambda: gfn(1.0).block_until_ready())
    tj = timeit(lambda: ffn(1.0).block_until_ready())
    print(f"\nGradient of lap_time w.r.t. grip (exact, N=200, float64): forward {tf * 1e3:.3f} ms; "
          f"reverse mode {tg * 1e3:.3f} ms (x{tg / tf:.2f}); forward mode {tj * 1e3:.3f} ms "
          f"(x{tj / tf:.2f})")


if __name__ == "__main__":
    main()
