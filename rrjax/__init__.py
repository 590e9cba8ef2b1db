"""rrjax: differentiable, batched planning and control near the handling limits (RoboRacer)."""

from rrjax._xla import COMPILER_OPTIONS, XLA_DEFAULTS, configure as _configure_xla

XLA_SETUP = _configure_xla()    # "set", "user", "defaults" or "late": see rrjax/_xla.py

__version__ = "0.1.0"

__all__ = ["COMPILER_OPTIONS", "XLA_DEFAULTS", "XLA_SETUP", "__version__"]
