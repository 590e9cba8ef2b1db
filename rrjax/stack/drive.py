"""One car's closed-loop run, as ``rrjax simulate`` and the raceline's drive check do it: a
flying start, one compiled rollout, per-lap rows (:class:`SimResult`)."""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from rrjax.stack.config import StackConfig
from rrjax.stack.loop import rollout
from rrjax.stack.metrics import (CRASH_REASONS, LAP_METRICS, lap_metrics, straight_start,
                                 ticks_for)


@dataclasses.dataclass
class SimResult:
    laps: list            # one dict per lap (LAP_METRICS + crashed; lap_time_s None if not done)
    log: dict             # numpy arrays of the TickLog (every tick)
    ref: object           # the Reference followed
    config: StackConfig
    crashed: bool
    crash_time_s: float | None
    crash_reason: str | None = None     # off_track or non_finite (CRASH_REASONS)


def lap_rows(metrics: dict, n_laps: int) -> list[dict]:
    """Per-lap dicts from :func:`~rrjax.stack.lap_metrics` of one run (no batch axis)."""
    m = {k: np.asarray(v) for k, v in metrics.items()}
    rows = []
    for i in range(n_laps):
        row = {"lap": i + 1}
        for k in LAP_METRICS:
            row[k] = float(m[k][i])
        if not bool(m["completed"][i]):
            row["lap_time_s"] = None
        row["crashed"] = bool(m["crashed"][i])
        rows.append(row)
    return rows


# Where one car's rollout runs (``rrjax simulate --device``): "auto" takes the CPU whenever
# the default backend is an accelerator. One car is a chain of small dependent kernels,
# which a GPU launches one by one: measured with PP + MS-NN + every-tick FBGA on Track B,
# 1.5e3 car-steps/s on an H200 against 3.9e4 on a 2-core CPU (benchmarks/RESULTS.md,
# issue 42). "default" keeps JAX's default device; "cpu" always the CPU.
DEVICES = ("auto", "cpu", "default")


def cpu_only_process() -> bool:
    """Make this process's JAX CPU-only (``jax_platforms = "cpu"``) where that can still take
    effect: JAX's backends not started, ``JAX_PLATFORMS`` not set by the user. True if set.

    For one car on a GPU machine: the same compiled CPU rollout ran 2.7x slower in a process
    that had also started the GPU (an H200 host, 16 cores: 5.0e3 against 1.3e4 car-steps/s
    with the GPU backend absent; benchmarks/RESULTS.md, issue 42). ``rrjax simulate`` calls
    it for ``--device auto`` and ``cpu``; a library user may call it first thing."""
    import os
    import sys

    if os.environ.get("JAX_PLATFORMS"):
        return False
    xb = sys.modules.get("jax._src.xla_bridge")
    if xb is not None and xb.backends_are_initialized():
        return False
    jax.config.update("jax_platforms", "cpu")
    return True


def one_car_device(choice: str = "auto"):
    """The device for a one-car rollout (see :data:`DEVICES`), or None for JAX's default."""
    if choice not in DEVICES:
        raise ValueError(f"device must be one of {', '.join(DEVICES)}, got {choice!r}")
    if choice == "default" or (choice == "auto" and jax.default_backend() == "cpu"):
        return None
    return jax.devices("cpu")[0]


def run_scenario(sc, seed: int = 0, n_ticks: int | None = None, s0=None,
                 device: str = "auto") -> SimResult:
    """:func:`run` on a :class:`~rrjax.scenario.Scenario` (its reference, params, config)."""
    return run(sc.ref, sc.params, sc.config, seed, n_ticks, s0, device)


def run(ref, p, cfg, seed: int = 0, n_ticks: int | None = None, s0=None,
        device: str = "auto") -> SimResult:
    """Run from a flying start on the raceline at ``s0`` (default: its straightest point),
    on the device :func:`one_car_device` picks for ``device``."""
    n = ticks_for(ref, cfg) if n_ticks is None else n_ticks
    s0 = straight_start(ref) if s0 is None else s0
    dev = one_car_device(device)
    key = jax.random.PRNGKey(seed)
    if dev is not None:
        ref, p, key = jax.device_put((ref, p, key), dev)
    final, log = _rollout_jit(ref, p, cfg, key, n, s0)
    laps = lap_rows(lap_metrics(final, cfg), cfg.n_laps)
    log = {k: np.asarray(v) for k, v in log._asdict().items()} if log is not None else {}
    crashed = bool(final.crashed)
    return SimResult(laps, log, ref, cfg, crashed,
                     float(final.crash_time) if crashed else None,
                     CRASH_REASONS[int(final.crash_reason)] if crashed else None)


_rollout_jit = jax.jit(rollout, static_argnums=(2, 4))
