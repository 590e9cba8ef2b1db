"""rrjax: differentiable, batched planning and control near the handling limits (RoboRacer)."""

__version__ = "0.1.0"
