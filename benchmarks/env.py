"""Environment benchmark: steps/s of rrjax.env (one 150 Hz tick of the closed loop per step,
auto-reset, the Frenet observation or f1tenth_gym's dictionary with the 1080-beam LiDAR) at
batch 1 and 1024, beside an f1tenth_gym-style numpy step in the same run, and the LiDAR's
cost per scan.

    python benchmarks/env.py [--batches 1,1024] [--steps 100] [--reps 3]

The numpy step is f1tenth_gym's per-agent work written in numpy (f1tenth_gym is not on PyPI):
its ``pid`` and single-track model integrated by Euler at 0.01 s (as in
``rrjax.dynamics.commonroad.f1tenth_rollout``), and its scan: ray marching on the Euclidean
distance transform of the map (0.05 m cells), vectorised over the beams (f1tenth_gym marches
each beam in numba). A batch of numpy envs is a Python loop over single envs, as in
f1tenth_gym's vector use, so its rate does not change with the batch.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
p.add_argument("--batches", default="1,1024")
p.add_argument("--steps", type=int, default=100, help="steps per timed (scanned) rollout")
p.add_argument("--reps", type=int, default=3)
ARGS = p.parse_args()

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import rrjax  # noqa: E402
rrjax.use_fast_cpu_reductions()
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from scipy.ndimage import distance_transform_edt  # noqa: E402

from _timing import timeit  # noqa: E402

jax.config.update("jax_enable_x64", True)
from rrjax.dynamics.commonroad import CRParams  # noqa: E402
from rrjax.env import LidarConfig, RoboRacerEnv, scan  # noqa: E402
from rrjax.scenario import build  # noqa: E402

SC = build("B", "pp-kinematic-raceline", "nominal", "paper", laps=2)
dev = jax.devices()[0]
print(f"jax {jax.__version__} on {dev.platform} ({dev.device_kind}); Track B, base stack "
      f"PP + kinematic + raceline speeds, steer residual, float32")


def env_rate(env: RoboRacerEnv, b: int):
    """(steps/s scanned in one jit, steps/s one jitted call per step, compile s)."""
    prm = env.default_params
    reset = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))
    _, st = reset(jax.random.split(jax.random.PRNGKey(0), b), prm)
    act = jnp.zeros((b,) + env.action_space().shape, jnp.float32)
    vstep = jax.vmap(env.step, in_axes=(0, 0, 0, None))

    def many(st, key):
        def body(c, k):
            obs, c, r, d, _ = vstep(jax.random.split(k, b), c, act, prm)
            # the observation is consumed (else XLA drops its computation, the LiDAR's too)
            used = sum(jnp.sum(v) for v in jax.tree_util.tree_leaves(obs))
            return c, r.sum() + 0.0 * used
        return jax.lax.scan(body, st, jax.random.split(key, ARGS.steps))

    f = jax.jit(many)
    t0 = time.perf_counter()
    jax.block_until_ready(f(st, jax.random.PRNGKey(1)))
    compile_s = time.perf_counter() - t0
    t = timeit(lambda: jax.block_until_ready(f(st, jax.random.PRNGKey(1))), ARGS.reps)
    one = jax.jit(vstep)
    keys = jax.random.split(jax.random.PRNGKey(2), b)
    jax.block_until_ready(one(keys, st, act, prm))

    def calls():
        s = st
        for _ in range(20):
            s = one(keys, s, act, prm)[1]
        jax.block_until_ready(s)
    t1 = timeit(calls, ARGS.reps)
    return b * ARGS.steps / t, b * 20 / t1, compile_s


# ---------------------------------------------------------------- f1tenth_gym-style numpy
F1 = dataclasses.asdict(CRParams.f1tenth_gym())    # f1tenth_gym's default car
G = 9.81


def st_dynamics(x, sv, a, p=F1):
    """f1tenth_gym's vehicle_dynamics_st (CommonRoad single track, linear tyres)."""
    lf, lr, h, m, I, mu = p["lf"], p["lr"], p["h"], p["m"], p["I"], p["mu"]
    lwb = lf + lr
    if abs(x[3]) < 0.5:
        return np.array([x[3] * math.cos(x[4]), x[3] * math.sin(x[4]), sv, a,
                         x[3] / lwb * math.tan(x[2]),
                         a / lwb * math.tan(x[2]) + x[3] / (lwb * math.cos(x[2]) ** 2) * sv, 0.0])
    ff, fr = G * lr - a * h, G * lf + a * h
    v = x[3]
    return np.array([
        v * math.cos(x[6] + x[4]), v * math.sin(x[6] + x[4]), sv, a, x[5],
        -mu * m / (v * I * lwb) * (lf ** 2 * p["C_Sf"] * ff + lr ** 2 * p["C_Sr"] * fr) * x[5]
        + mu * m / (I * lwb) * (lr * p["C_Sr"] * fr - lf * p["C_Sf"] * ff) * x[6]
        + mu * m / (I * lwb) * lf * p["C_Sf"] * ff * x[2],
        (mu / (v ** 2 * lwb) * (p["C_Sr"] * fr * lr - p["C_Sf"] * ff * lf) - 1) * x[5]
        - mu / (v * lwb) * (p["C_Sr"] * fr + p["C_Sf"] * ff) * x[6]
        + mu / (v * lwb) * (p["C_Sf"] * ff) * x[2]])


class NumpyF1tenth:
    """One f1tenth_gym-style car: pid + ST by Euler at 0.01 s, and the distance-transform
    scan (1080 beams, 270 degrees, 10 m)."""

    def __init__(self, track, res=0.05, beams=1080, fov=1.5 * math.pi, rmax=10.0):
        (lx, ly), (rx, ry) = track.bounds(jnp.linspace(0, float(track.length), 2000,
                                                       endpoint=False))
        pts = np.concatenate([np.stack([lx, ly], 1), np.stack([rx, ry], 1)])
        lo = pts.min(0) - 1.0
        shape = np.ceil((pts.max(0) + 1.0 - lo) / res).astype(int)
        occ = np.ones(shape, bool)
        for b in (np.stack([lx, ly], 1), np.stack([rx, ry], 1)):       # the walls, densely
            seg = np.linspace(0, 1, 20)[:, None, None]
            dense = (b[None] + seg * (np.roll(b, -1, 0) - b)[None]).reshape(-1, 2)
            ij = ((dense - lo) / res).astype(int)
            occ[ij[:, 0], ij[:, 1]] = False
        self.dt_map = distance_transform_edt(occ) * res
        self.lo, self.res, self.rmax = lo, res, rmax
        self.angles = np.linspace(-0.5 * fov, 0.5 * fov, beams)
        pt = track.evaluate(jnp.asarray(0.0))
        self.x = np.array([float(pt.x), float(pt.y), 0.0, 3.0, float(pt.psi), 0.0, 0.0])
        self.rng = np.random.default_rng(0)

    def scan(self):
        o = self.x[:2]
        th = self.x[4] + self.angles
        d = np.stack([np.cos(th), np.sin(th)], 1)
        t = np.zeros(len(th))
        active = np.ones(len(th), bool)
        for _ in range(100):                       # f1tenth_gym's ray marching
            p = o + t[:, None] * d
            ij = np.clip(((p - self.lo) / self.res).astype(int), 0,
                         np.array(self.dt_map.shape) - 1)
            dist = self.dt_map[ij[:, 0], ij[:, 1]]
            active &= (dist > 1e-4) & (t < self.rmax)
            if not active.any():
                break
            t = np.where(active, t + dist, t)
        return np.minimum(t, self.rmax) + self.rng.normal(0, 0.01, len(t))

    def step(self, steer, speed):
        x = self.x
        diff = steer - x[2]
        sv = F1["sv_max"] * np.sign(diff) if abs(diff) > 1e-4 else 0.0
        a = 2.0 * F1["a_max"] / F1["v_max"] * (speed - x[3])
        a = min(max(a, -F1["a_max"]), F1["a_max"])
        self.x = x + st_dynamics(x, sv, a) * 0.01
        return self.scan()


rows = []
for b in [int(v) for v in ARGS.batches.split(",")]:
    for obs in ("frenet", "f1tenth"):
        env = RoboRacerEnv(scenario=SC, observation=obs)
        scanned, called, comp = env_rate(env, b)
        rows.append((f"rrjax.env, {obs}" + (" + LiDAR 1080" if obs == "f1tenth" else ""),
                     b, scanned, called, comp))
        print(f"  {rows[-1][0]}, batch {b}: {scanned:.3g} steps/s scanned, {called:.3g} "
              f"per-call", flush=True)

car = NumpyF1tenth(SC.ref.line)
t = timeit(lambda: [car.step(0.05, 3.0) for _ in range(50)], ARGS.reps) / 50
np_rate = 1.0 / t
for b in [int(v) for v in ARGS.batches.split(",")]:
    rows.append(("f1tenth_gym-style numpy (ST + scan 1080)", b, np_rate, np_rate, 0.0))

print("\n| env | batch | steps/s (jit scan) | steps/s (one call per step) | compile [s] | "
      "vs numpy |")
print("|---|---:|---:|---:|---:|---:|")
for name, b, r, c, comp in rows:
    print(f"| {name} | {b} | {r:.3g} | {c:.3g} | {comp:.1f} | {r / np_rate:.3g}x |")

# the LiDAR alone
cfg = LidarConfig()
w = RoboRacerEnv(scenario=SC, observation="f1tenth").walls
line = SC.ref.line
print("\n| LiDAR, 1080 beams | batch | ms per scan | scans/s |")
print("|---|---:|---:|---:|")
for b in [int(v) for v in ARGS.batches.split(",")]:
    s = jnp.linspace(0.0, float(line.length), b, endpoint=False, dtype=jnp.float32)
    pt = line.evaluate(s)
    f = jax.jit(jax.vmap(lambda x, y, ps, ss, k: scan(w, x, y, ps, ss, k, cfg)))
    keys = jax.random.split(jax.random.PRNGKey(0), b)
    args = (pt.x, pt.y, pt.psi, s, keys)
    jax.block_until_ready(f(*args))
    t = timeit(lambda: jax.block_until_ready(f(*args)), ARGS.reps)
    print(f"| rrjax (window of {w.window - 1} x 2 segments) | {b} | {1e3 * t / b:.4f} | "
          f"{b / t:.3g} |")
t = timeit(lambda: [car.scan() for _ in range(20)], ARGS.reps) / 20
print(f"| numpy ray marching on the distance transform | 1 | {1e3 * t:.4f} | {1 / t:.3g} |")
