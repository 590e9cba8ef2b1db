"""Batched closed-loop runs: one compiled program per (structure, length), ``vmap`` over
parameters, keys and (optionally) stacked references.

With several CPU devices (``jax_num_cpu_devices`` set before jax starts, e.g. by the CLI's
``RRJAX_CPU_DEVICES``) the batch is split over them, padded to a multiple with copies of its
first element: XLA's CPU backend runs one device's ~2000 small kernels per tick nearly on
one core, and one device per core runs about twice as fast on two cores
(``benchmarks/cpu_shards.py``). Each car's numbers then round as at a smaller batch (1 ulp
level, as any change of batch size), so one device stays the default."""

from __future__ import annotations

import numpy as np

import jax
import jax.numpy as jnp
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from rrjax._xla import program_cache
from rrjax.stack.config import StackConfig
from rrjax.stack.loop import rollout
from rrjax.stack.metrics import lap_metrics

_RUNNERS: dict = program_cache()


def batched_runner(cfg: StackConfig, n_ticks: int, ref_batched: bool = False):
    """``f(ref, params, keys, s0) -> (metrics, logs)``: metrics are :func:`lap_metrics` arrays
    ``(B, n_laps)`` plus ``crashed_any (B,)``, ``crash_time (B,)``, ``crash_reason (B,)``
    (an index into :data:`~rrjax.stack.metrics.CRASH_REASONS`), ``progress (B,)``; logs
    the :class:`TickLog` ``(B, T)`` when ``cfg.log_every > 0`` (else None). ``s0`` is the
    start arc length, shared (or ``(B,)`` when ``ref_batched``)."""
    key = (cfg, int(n_ticks), bool(ref_batched))
    if key not in _RUNNERS:
        def one(ref, p, k, s0):
            final, logs = rollout(ref, p, cfg, k, n_ticks, s0)
            m = lap_metrics(final, cfg)
            m = {**m, "crashed_any": final.crashed, "crash_time": final.crash_time,
                 "crash_reason": final.crash_reason, "progress": final.progress}
            return m, logs
        axes = (0 if ref_batched else None, 0, 0, 0 if ref_batched else None)
        f = jax.jit(jax.vmap(one, in_axes=axes))
        _RUNNERS[key] = _split_over_cpus(f, axes) if len(_cpus()) > 1 else f
    return _RUNNERS[key]


def _cpus():
    return jax.devices() if jax.default_backend() == "cpu" else []


def _split_over_cpus(f, axes):
    """``f`` with its batch (the arguments whose ``axes`` entry is 0) split over the CPU
    devices; the batch padded to a multiple of the device count, the results cut back."""
    devs = _cpus()
    n = len(devs)
    mesh = Mesh(np.array(devs), ("batch",))
    split, whole = NamedSharding(mesh, PartitionSpec("batch")), NamedSharding(mesh, PartitionSpec())

    def run(*args):
        b = next(jax.tree_util.tree_leaves(a)[0].shape[0] for a, ax in zip(args, axes)
                 if ax == 0)
        pad = -b % n

        def place(a, ax):
            if ax != 0:
                return jax.device_put(a, whole)
            if pad:
                a = jax.tree_util.tree_map(
                    lambda x: jnp.concatenate([x, jnp.repeat(x[:1], pad, axis=0)]), a)
            return jax.device_put(a, split)
        out = f(*(place(a, ax) for a, ax in zip(args, axes)))
        return jax.tree_util.tree_map(lambda x: x[:b], out)
    return run


def stack_params(params_list):
    """Stack a list of parameter pytrees (or PRNG keys) on a leading batch axis.

    Stacked on the host, one transfer per leaf: ``jnp.stack`` of thousands of arrays is one
    XLA concatenation with as many operands, which a GPU compiles for minutes (a 6144-row
    sweep chunk on an H200 did not get past it in 240 s; benchmarks/RESULTS.md). The same
    values and dtypes; a weakly typed leaf keeps ``jnp.stack`` (its weak type)."""
    first = jax.tree_util.tree_leaves(params_list[0])
    if any(getattr(a, "weak_type", False) for a in first):
        return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *params_list)
    host = jax.device_get(list(params_list))
    return jax.tree_util.tree_map(lambda *a: jnp.asarray(np.stack(a)), *host)
