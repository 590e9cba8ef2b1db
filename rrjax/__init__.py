"""rrjax: differentiable, batched planning and control near the handling limits (RoboRacer).

Importing rrjax changes nothing in the process. :func:`use_fast_cpu_reductions` opts in to
rrjax's one XLA setting (reductions compiled by XLA rather than YNNPACK on the CPU: 2-4x on
rrjax's quadratures, ``rrjax/_xla.py``); call it before the first JAX computation. The
``rrjax`` command calls it.
"""

from rrjax._xla import COMPILER_OPTIONS, XLA_DEFAULTS, configure as _configure_xla

XLA_SETUP = "off"   # "off" until use_fast_cpu_reductions(): then "set", "user", "defaults", "late"


def use_fast_cpu_reductions() -> str:
    """Append rrjax's XLA flag to ``XLA_FLAGS`` for this process where it can still take
    effect (see :mod:`rrjax._xla` for when it does not); returns (and stores in
    :data:`XLA_SETUP`) ``"set"``, ``"user"``, ``"defaults"`` or ``"late"``. Calling it again
    returns the first call's answer (the flag it appended is not "the user's")."""
    global XLA_SETUP
    if XLA_SETUP == "off":
        XLA_SETUP = _configure_xla()
    return XLA_SETUP


__version__ = "0.1.0"

__all__ = ["COMPILER_OPTIONS", "XLA_DEFAULTS", "XLA_SETUP", "use_fast_cpu_reductions",
           "__version__"]
