"""The stack's components: what each slot of the tick (path tracker, speed source, steering
law) can be, registered by name (:mod:`rrjax.components.registry`, jax-free), and the
interface each implements: a path tracker (:mod:`rrjax.components.tracker`), a speed source
(:mod:`rrjax.components.speed`), a steering law (:mod:`rrjax.components.steering`)."""

from rrjax.components.registry import (SLOTS, STACK_SLOTS, Entry, component, entry, index, names,
                                       register, unregister)

__all__ = ["SLOTS", "STACK_SLOTS", "Entry", "component", "entry", "index", "names", "register", "unregister"]
