"""g-g-v envelopes and the FBGA forward-backward velocity planner."""

from rrjax.fbga_jax.ggv import GGV
from rrjax.fbga_jax.planner import (
    BACKWARD, BACKWARD_NAN, FORWARD, FORWARD_NAN, SEGMENT_TYPES, TRANSITION, Profile,
    auto_newton_steps, compute_vmax, fbga, fbga_cyclic, signed_distance, solve_profile,
)

__all__ = ["GGV", "Profile", "fbga", "fbga_cyclic", "solve_profile", "auto_newton_steps",
           "compute_vmax", "signed_distance",
           "FORWARD", "BACKWARD", "TRANSITION", "FORWARD_NAN", "BACKWARD_NAN", "SEGMENT_TYPES"]
