"""The stack's components: what each slot of the tick (path tracker, speed source, steering
law) can be, registered by name (:mod:`rrjax.components.registry`, jax-free), and the
interface a path tracker implements (:mod:`rrjax.components.tracker`)."""

from rrjax.components.registry import (SLOTS, Entry, component, entry, index, names, register,
                                       unregister)

__all__ = ["SLOTS", "Entry", "component", "entry", "index", "names", "register", "unregister"]
