"""g-g-v envelopes (:mod:`~rrjax.fbga_jax.ggv`) and the FBGA forward-backward velocity planner:
its constants and Profile (:mod:`~rrjax.fbga_jax.common`), root solves
(:mod:`~rrjax.fbga_jax.roots`), the two passes and the traced core
(:mod:`~rrjax.fbga_jax.passes`) and the checked API (:mod:`~rrjax.fbga_jax.planner`)."""

from rrjax.fbga_jax.ggv import GGV
from rrjax.fbga_jax.common import (
    BACKWARD, BACKWARD_NAN, FORWARD, FORWARD_NAN, SEGMENT_TYPES, TRANSITION, Profile,
)
from rrjax.fbga_jax.passes import solve_profile
from rrjax.fbga_jax.planner import auto_newton_steps, fbga, fbga_cyclic
from rrjax.fbga_jax.roots import compute_vmax, signed_distance

__all__ = ["GGV", "Profile", "fbga", "fbga_cyclic", "solve_profile", "auto_newton_steps",
           "compute_vmax", "signed_distance",
           "FORWARD", "BACKWARD", "TRANSITION", "FORWARD_NAN", "BACKWARD_NAN", "SEGMENT_TYPES"]
