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
    # the estimates' times as the car would pass these points (the fail-safe's plausibility
    # checks compare each estimate with the last in time)
    t_est = np.concatenate([[0.0], np.cumsum(np.diff(s) / np.maximum(v[:-1], 0.1))])
    ctrl.reset(float(s[0]))
    total, modules, held = [], [], 0
    for i in range(n):
        est = (float(x[i]) + 0.02, float(y[i]) - 0.01, float(psi[i]), float(v[i]),
               float(v[i] * k[i]), 0.0, float(v[i] ** 2 * k[i]))
        t = time.perf_counter()
        cmd = ctrl.step(est, float(t_est[i]))
        total.append(time.perf_counter() - t)
        modules.append(ctrl.timing)
        held += bool(cmd.diagnostics.get("held"))
    st = ctrl.stack
    cols = {"whole step": np.asarray(total)}
    names = (f"tracking ({st['controller'].upper()})", f"velocity ({st['velocity']})",
             f"steering ({st['steering']})")
    for name, col in zip(names, np.asarray(modules).T):
        cols[name] = col
    rows = {k: {"mean_ms": 1e3 * float(c.mean()), "p99_ms": 1e3 * float(np.percentile(c, 99)),
                "max_ms": 1e3 * float(c.max())} for k, c in cols.items()}
    return {"steps": n, **rows["whole step"], "modules": rows, "overruns": ctrl.overruns,
            "skipped": ctrl.skipped, "held": held, "stack": st}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="rrdeploy", description=__doc__)
    sub = p.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("bench", help="per-step latency (mean, p99, max)")
    b.add_argument("bundle")
    b.add_argument("--steps", type=int, default=2000)
    a = p.parse_args(argv)
    if a.steps < 1:
        p.error(f"--steps must be >= 1, got {a.steps}")
    try:
        r = bench(a.bundle, a.steps)
    except (ValueError, OSError) as e:          # BundleError is a ValueError
        print(f"rrdeploy: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("rrdeploy: interrupted", file=sys.stderr)
        return 130
    st = r["stack"]
    print(f"stack: {st['controller']} + {st['steering']} steering + {st['velocity']} speed")
    print(f"{r['steps']} steps around the raceline; budget {1e3 / 150:.2f} ms (150 Hz); "
          f"overruns {r['overruns']}, skipped {r['skipped']}, held {r['held']}")
    print("| module | mean [ms] | p99 [ms] | max [ms] |")
    print("|---|---:|---:|---:|")
    for name, m in r["modules"].items():
        print(f"| {name} | {m['mean_ms']:.4f} | {m['p99_ms']:.4f} | {m['max_ms']:.4f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
