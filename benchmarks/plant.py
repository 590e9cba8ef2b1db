"""Virtual-car benchmark: car-steps per second of rrjax's plant, batch 1 ... 4096, float32,
chassis only and with actuators + sensors, plus the cost of forward- and reverse-mode
gradients over a 1500-step horizon, side by side with a numpy f1tenth_gym-style step
(single-track ST model, P speed control, 2-step steering buffer, Euler) measured in the
same run.

    python benchmarks/plant.py [--quick] [--batches 1,64,1024,4096]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
p.add_argument("--quick", action="store_true")
p.add_argument("--batches", default="1,64,1024,4096")
p.add_argument("--steps", type=int, default=300, help="ticks per timed rollout")
p.add_argument("--devices", type=int, default=1, help="host devices to shard the batch over")
ARGS = p.parse_args()
if ARGS.devices > 1:
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                               f" --xla_force_host_platform_device_count={ARGS.devices}")

import rrjax  # noqa: E402
rrjax.use_fast_cpu_reductions()  # the rrjax command's XLA setting (rrjax/_xla.py)
import jax  # noqa: E402
from _timing import timeit  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from rrjax.dynamics import Command, init, observe, preset, step  # noqa: E402
from rrjax.dynamics.commonroad import CRParams  # noqa: E402
from rrjax.dynamics.vehicle import chassis_derivative, rk4  # noqa: E402




def numpy_f1tenth_rate(n=3000):
    """Steps/s of a plain-numpy f1tenth_gym-style step (no lidar), one car."""
    pr = CRParams.f1tenth_gym()
    x = np.zeros(7)
    x[3] = 2.0
    buf = [0.0, 0.0]
    g = 9.81

    def st(x, sv, a):
        lf, lr, h, m, I, mu = pr.lf, pr.lr, pr.h, pr.m, pr.I, pr.mu
        L = lf + lr
        Ff, Fr = g * lr - a * h, g * lf + a * h
        return np.array([
            x[3] * np.cos(x[6] + x[4]), x[3] * np.sin(x[6] + x[4]), sv, a, x[5],
            -mu * m / (x[3] * I * L) * (lf**2 * pr.C_Sf * Ff + lr**2 * pr.C_Sr * Fr) * x[5]
            + mu * m / (I * L) * (lr * pr.C_Sr * Fr - lf * pr.C_Sf * Ff) * x[6]
            + mu * m / (I * L) * lf * pr.C_Sf * Ff * x[2],
            (mu / (x[3] ** 2 * L) * (pr.C_Sr * Fr * lr - pr.C_Sf * Ff * lf) - 1) * x[5]
            - mu / (x[3] * L) * (pr.C_Sr * Fr + pr.C_Sf * Ff) * x[6]
            + mu / (x[3] * L) * (pr.C_Sf * Ff) * x[2]])

    t = time.perf_counter()
    for i in range(n):
        steer = buf[-1]
        buf = [0.1 * np.sin(i * 0.01)] + buf[:-1]
        diff = steer - x[2]
        sv = np.sign(diff) * pr.sv_max if abs(diff) > 1e-4 else 0.0
        a = min(max(2 * pr.a_max / pr.v_max * (2.0 - x[3]), -pr.a_max), pr.a_max)
        x = x + st(x, sv, a) * 0.01
    return n / (time.perf_counter() - t)


def main():
    params, cfg = preset("paper")
    params = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float32), params)
    T = ARGS.steps
    reps = 2 if ARGS.quick else 5
    print(f"machine: {os.cpu_count()} cores, jax {jax.__version__}, backend {jax.default_backend()}")
    np_rate = numpy_f1tenth_rate()
    print(f"numpy f1tenth_gym-style step (1 car, no lidar): {np_rate:.3g} steps/s")
    print(f"{'batch':>7}{'chassis only':>16}{'actuators+sensors':>20}{'vs numpy':>10}")

    def chassis_roll(q0):
        f = lambda q: chassis_derivative(params, cfg.model, q, jnp.float32(0.1), jnp.float32(0.5))
        return jax.lax.scan(lambda q, _: (rk4(f, q, cfg.dt, cfg.substeps), None), q0, None, length=T)[0]

    def full_roll(st, key):
        def body(carry, k):
            st = carry
            est = observe(params, st, k, cfg)
            st = step(params, st, Command(0.1 + 0.0 * est.v, jnp.float32(3.0)), None, cfg)
            return st, est.v
        return jax.lax.scan(body, st, jax.random.split(key, T))[0].q

    for b in (int(x) for x in ARGS.batches.split(",")):
        q0 = jnp.tile(jnp.array([0, 0, 0, 2.0, 0, 0], jnp.float32), (b, 1))
        st0 = jax.vmap(lambda _: init(params, jnp.array([0, 0, 0, 2.0], jnp.float32), cfg))(jnp.arange(b))
        keys = jax.random.split(jax.random.PRNGKey(0), b)
        if jax.device_count() > 1 and b % jax.device_count() == 0:
            from jax.sharding import NamedSharding, PartitionSpec as P
            mesh = jax.sharding.Mesh(np.array(jax.devices()), ("batch",))
            shard = lambda tree: jax.device_put(tree, NamedSharding(mesh, P("batch")))
            q0, st0, keys = shard(q0), shard(st0), shard(keys)
        fc = jax.jit(jax.vmap(chassis_roll))
        ff = jax.jit(jax.vmap(full_roll))
        tc = timeit(lambda: fc(q0).block_until_ready(), reps)
        tf = timeit(lambda: ff(st0, keys).block_until_ready(), reps)
        rc, rf = b * T / tc, b * T / tf
        print(f"{b:>7}{rc:>16.3g}{rf:>20.3g}{rf / np_rate:>9.0f}x")

    # Gradient cost over 1500 ticks (one car).
    H = 1500

    def objective(steer):
        st = init(params, jnp.array([0, 0, 0, 2.0], jnp.float32), cfg)
        def body(st, _):
            st = step(params, st, Command(steer, jnp.float32(3.0)), None, cfg)
            return st, st.q[1]
        st, ys = jax.lax.scan(body, st, None, length=H)
        return jnp.sum(ys ** 2)

    f = jax.jit(objective)
    gr = jax.jit(jax.grad(objective))
    gf = jax.jit(jax.jacfwd(objective))
    x = jnp.float32(0.1)
    t0 = timeit(lambda: f(x).block_until_ready(), reps)
    t1 = timeit(lambda: gr(x).block_until_ready(), reps)
    t2 = timeit(lambda: gf(x).block_until_ready(), reps)
    print(f"\n1500-tick horizon, one car: forward {t0 * 1e3:.2f} ms, reverse-mode gradient "
          f"{t1 * 1e3:.2f} ms (x{t1 / t0:.2f}), forward-mode {t2 * 1e3:.2f} ms (x{t2 / t0:.2f})")


if __name__ == "__main__":
    main()
