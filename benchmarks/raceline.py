"""Raceline benchmark: rrjax's point-mass minimum-time OCP against TUM's minimum-curvature
line (trajectory_planning_helpers.opt_min_curv, the QP of global_racetrajectory_optimization)
with the forward-backward velocity profile on top, on Tracks A and B, for the cautious and a
wider envelope.

    python benchmarks/raceline.py

Prints solve times and lap times; both lines get their speed from rrjax's FBGA (cyclic) on
the exported path, so the lap times compare the geometry.
"""

from __future__ import annotations

import os
import time


import rrjax  # noqa: E402
rrjax.use_fast_cpu_reductions()  # the rrjax command's XLA setting (rrjax/_xla.py)
from rrjax.fbga_jax import GGV
from rrjax.raceline import solve_min_time
from rrjax.raceline.export import raceline_from_ocp
from rrjax.raceline.qp import qp_line
from rrjax.track import builtin


def min_curvature_lap(track, ggv, w_veh):
    """TUM recipe: iterated minimum-curvature QP (``rrjax.raceline.qp.min_curvature`` wraps
    ``opt_min_curv``), then FBGA on the line: ``(lap time, solve time)``."""
    t0 = time.perf_counter()
    _, prof = qp_line(track, ggv, "min_curvature", car_width=w_veh - 0.1, safety_margin=0.05)
    return float(prof.lap_time), time.perf_counter() - t0


def main():
    print(f"machine: {os.cpu_count()} cores")
    print(f"{'track':<7}{'envelope':<22}{'OCP solve s':>12}{'OCP lap s':>11}"
          f"{'min-curv solve s':>18}{'min-curv lap s':>16}{'OCP gain':>10}")
    envelopes = {"cautious (ay 3, ax 1)": GGV.cautious(),
                 "wide (ay 7, ax 3/-4)": GGV.ellipse(3.0, -4.0, 7.0)}
    for name in ("A", "B"):
        track = builtin(name)
        for label, ggv in envelopes.items():
            solve_min_time(track, ggv)  # warm (jit of the initial guess)
            res = solve_min_time(track, ggv)
            _, prof, _ = raceline_from_ocp(track, res, ggv)
            lap = float(prof.lap_time)
            try:
                mc_lap, mc_solve = min_curvature_lap(track, ggv, 0.31 + 2 * 0.05)
            except ImportError:
                mc_lap, mc_solve = float("nan"), float("nan")
            gain = (mc_lap - lap) / mc_lap * 100
            print(f"{name:<7}{label:<22}{res.solve_time_s:>12.3f}{lap:>11.3f}"
                  f"{mc_solve:>18.3f}{mc_lap:>16.3f}{gain:>9.2f}%")


if __name__ == "__main__":
    main()
