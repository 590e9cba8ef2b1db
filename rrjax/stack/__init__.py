"""The closed loop: references, the 150 Hz stack tick, rollouts and lap metrics."""

from rrjax.stack.loop import (
    METRIC_KEYS, LoopState, Plan, StackConfig, StackParams, TickLog, init_state, lap_metrics,
    make_params, rollout, tick, ticks_for,
)
from rrjax.stack.reference import Reference, cached_reference, reference_from_profile, solve_reference

__all__ = ["StackConfig", "StackParams", "LoopState", "Plan", "TickLog", "make_params",
           "init_state", "tick", "rollout", "lap_metrics", "ticks_for", "METRIC_KEYS",
           "Reference", "solve_reference", "cached_reference", "reference_from_profile"]
