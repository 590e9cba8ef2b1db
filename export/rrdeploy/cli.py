"""``rrdeploy bench BUNDLE``: per-step latency of the exported stack on this machine."""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np


def bench(path, n: int = 2000) -> dict:
    from rrdeploy import load

    ctrl = load(path)
    line = ctrl.line
    s = np.linspace(0.0, line.length, n, endpoint=False)
    x, y, psi, k = line.evaluate(s)
    v = line._lin(line.v, s)
    ctrl.reset(float(s[0]))
    total = []
    for i in range(n):
        est = (float(x[i]) + 0.02, float(y[i]) - 0.01, float(psi[i]), float(v[i]),
               float(v[i] * k[i]), 0.0, float(v[i] ** 2 * k[i]))
        t = time.perf_counter()
        ctrl.step(est)
        total.append(time.perf_counter() - t)
    total = 1e3 * np.asarray(total)
    return {"steps": n, "mean_ms": float(total.mean()), "p99_ms": float(np.percentile(total, 99)),
            "max_ms": float(total.max()), "overruns": ctrl.overruns, "skipped": ctrl.skipped,
            "stack": ctrl.stack}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="rrdeploy", description=__doc__)
    sub = p.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("bench", help="per-step latency (mean, p99, max)")
    b.add_argument("bundle")
    b.add_argument("--steps", type=int, default=2000)
    a = p.parse_args(argv)
    try:
        r = bench(a.bundle, a.steps)
    except (ValueError, FileNotFoundError) as e:
        print(f"rrdeploy: error: {e}", file=sys.stderr)
        return 2
    st = r["stack"]
    print(f"stack: {st['controller']} + {st['steering']} steering + {st['velocity']} speed")
    print("| step | mean [ms] | p99 [ms] | max [ms] | overruns | skipped |")
    print("|---|---:|---:|---:|---:|---:|")
    print(f"| whole step | {r['mean_ms']:.4f} | {r['p99_ms']:.4f} | {r['max_ms']:.4f} | "
          f"{r['overruns']} | {r['skipped']} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
