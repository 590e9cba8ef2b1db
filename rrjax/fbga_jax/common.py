"""FBGA's shared vocabulary: the C++ library's constants, the segment types and the
:class:`Profile` a solve returns."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

TOL = 1e-10  # the C++ solver tolerance (STD_TOL); it also offsets the boundary roots
V_TOP = 130.0  # the C++ VMAX_SPEED [m/s]
K_SMALL = 1e-4  # curvature below which the lateral cap is the top speed (as in C++)

UNKNOWN, FORWARD, BACKWARD, TRANSITION, FORWARD_NAN, BACKWARD_NAN = 0, 1, 2, 3, 4, 5
SEGMENT_TYPES = {0: "UNKNOWN", 1: "FORWARD", 2: "BACKWARD", 3: "TRANSITION",
                 4: "FORWARD_NAN", 5: "BACKWARD_NAN"}


class Profile(NamedTuple):
    """A velocity profile on the nodes of the horizon.

    Attributes:
      v: (N,) node speeds [m/s] (as ``Fb2d.evalV(s_i)``).
      ax: (N-1,) constant longitudinal acceleration per segment [m/s^2].
      ay: (N,) lateral acceleration at the nodes ``kappa v^2`` [m/s^2].
      t: (N,) arrival time at each node [s], ``t[0] = 0``.
      lap_time: total time [s] (``compute``'s return value).
      segment_type: (N-1,) int, FORWARD=1, BACKWARD=2, TRANSITION=3, FORWARD_NAN=4,
        BACKWARD_NAN=5 (the C++ ``SegmentType`` codes).
      vmax: (N,) lateral speed cap [m/s].
      feasible: True when no segment is a NAN type and the profile is finite.
    """

    v: jax.Array
    ax: jax.Array
    ay: jax.Array
    t: jax.Array
    lap_time: jax.Array
    segment_type: jax.Array
    vmax: jax.Array
    feasible: jax.Array


def cmp_tol(x):
    """The C++ comparison tolerance, widened to a few ulps where the dtype cannot hold 1e-10
    (float32); exactly ``TOL`` in float64."""
    return max(TOL, 16.0 * float(jnp.finfo(jnp.result_type(x)).eps))
