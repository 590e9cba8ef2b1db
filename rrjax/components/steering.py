"""The steering-law interface: the stage of the tick that turns the tracker's horizon and the
velocity plan into the steering command (the paper's kinematic law and the MS-NN are two of
them; :mod:`rrjax.stack.steering`).

A steering law gets a :class:`SteerContext`: the stack's parameters and static config, the
tracker's output (its curvature horizon and, for a tracker with a law of its own, its angle),
the plan with the MS-NN curvature detail applied, the plan's time ``t0`` at the car, the
measured speed, the plan read at ``t0 + j Ts`` (``windows``: curvature, speed, lateral and
longitudinal acceleration, ``(w + 1,)`` each, at the MS-NN's sampling) and its own parameters.
It returns the steering angle [rad].

A steering law owns ``init_params``, ``steer(ctx)``, ``compute_mean(vehicle, own)`` (its mean
compute time [s] per tick on the car's computer), ``bundle_arrays(own)`` (read by its numpy
twin in ``rrdeploy``, ``rrdeploy.steering.SteeringTwin``) and ``tunable`` (the fields
``rrjax tune --params`` may reach), as the other components do; its parameters are held in :attr:`rrjax.stack.StackParams.components`
under ``"steering.NAME"``.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax


class SteerContext(NamedTuple):
    p: Any              # rrjax.stack.StackParams
    cfg: Any            # rrjax.stack.StackConfig (static)
    tracked: Any        # rrjax.components.tracker.TrackOut
    plan: Any           # rrjax.components.speed.Plan
    t0: jax.Array       # the plan's time at the car [s] (a held plan is read t0 on)
    v_est: jax.Array    # the measured speed (>= 0) [m/s]
    windows: tuple      # (rho, v, ay, ax) at t0 + j Ts, j = 0..w
    own: Any            # this law's parameters or None


class SteeringLaw:
    """Base class of a steering law (see the module)."""

    name: str = ""
    tunable: tuple = ()

    def init_params(self, vehicle, cfg):
        return None

    def steer(self, ctx: SteerContext) -> jax.Array:
        raise NotImplementedError

    def compute_mean(self, vehicle, own):
        return 0.0

    def bundle_arrays(self, own) -> dict:
        return {}
