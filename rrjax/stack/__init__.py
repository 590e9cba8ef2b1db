"""The closed loop: the stack's structure and numbers (:mod:`~rrjax.stack.config`), the
150 Hz tick and rollouts (:mod:`~rrjax.stack.loop`), lap accounting
(:mod:`~rrjax.stack.metrics`), the offline reference (:mod:`~rrjax.stack.reference`) and
batched runs (:mod:`~rrjax.stack.batch`)."""

from rrjax.stack.config import (
    CHOICES, STACK_NAMES, Stack, StackConfig, StackParams, cast_floats, make_params,
    newton_steps_for,
)
from rrjax.stack.loop import LoopState, Plan, TickLog, init_state, rollout, tick
from rrjax.stack.metrics import (CRASH_REASONS, LAP_METRICS, METRIC_KEYS, lap_metrics,
                                 straight_start, ticks_for)
from rrjax.stack.reference import Reference, cached_reference, reference_from_profile, solve_reference

__all__ = ["Stack", "STACK_NAMES", "CHOICES", "StackConfig", "StackParams", "LoopState", "Plan",
           "TickLog", "make_params", "cast_floats", "newton_steps_for", "init_state", "tick",
           "rollout", "lap_metrics", "ticks_for", "straight_start", "LAP_METRICS", "METRIC_KEYS",
           "CRASH_REASONS",
           "Reference", "solve_reference", "cached_reference", "reference_from_profile"]
