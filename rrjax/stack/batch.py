"""Batched closed-loop runs: one compiled program per (structure, length), ``vmap`` over
parameters, keys and (optionally) stacked references."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from rrjax.stack.config import StackConfig
from rrjax.stack.loop import rollout
from rrjax.stack.metrics import lap_metrics

_RUNNERS: dict = {}


def batched_runner(cfg: StackConfig, n_ticks: int, ref_batched: bool = False):
    """``f(ref, params, keys, s0) -> (metrics, logs)``: metrics are :func:`lap_metrics` arrays
    ``(B, n_laps)`` plus ``crashed_any (B,)``, ``crash_time (B,)``, ``progress (B,)``; logs
    the :class:`TickLog` ``(B, T)`` when ``cfg.log_every > 0`` (else None). ``s0`` is the
    start arc length, shared (or ``(B,)`` when ``ref_batched``)."""
    key = (cfg, int(n_ticks), bool(ref_batched))
    if key not in _RUNNERS:
        def one(ref, p, k, s0):
            final, logs = rollout(ref, p, cfg, k, n_ticks, s0)
            m = lap_metrics(final, cfg)
            m = {**m, "crashed_any": final.crashed, "crash_time": final.crash_time,
                 "progress": final.progress}
            return m, logs
        axes = (0 if ref_batched else None, 0, 0, 0 if ref_batched else None)
        _RUNNERS[key] = jax.jit(jax.vmap(one, in_axes=axes))
    return _RUNNERS[key]


def stack_params(params_list):
    """Stack a list of parameter pytrees on a leading batch axis."""
    return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *params_list)
