"""The speed sources the car runtime runs: the numpy twins of rrjax's speed sources
(``rrjax.components.speed``; the paper's two, ``rrjax.stack.speed``), by the same names.

A speed twin's ``plan(ctrl, s, kappa, v_est)`` returns the speed and the longitudinal
acceleration at the horizon's nodes ``ctrl.s_grid`` (the car at node 0, on the raceline at
``s``) from the tracker's curvature horizon ``kappa`` and the measured speed ``v_est >= 0``;
``braking(ctrl, v)`` is the deceleration [m/s^2, > 0] the fail-safe stops with from speed
``v``. The runtime re-plans every cycle, as rrjax's loop does with ``replan_every = 1``.
A team's own: subclass :class:`SpeedTwin`, :func:`rrdeploy.twins.register_twin` it.
"""

from __future__ import annotations

import numpy as np

from rrdeploy.fbga import Envelope, plan
from rrdeploy.twins import Component, register_twin


class SpeedTwin(Component):
    """Base class of a speed twin (see the module)."""

    slot = "velocity"

    def plan(self, ctrl, s, kappa, v_est):
        raise NotImplementedError

    def braking(self, ctrl, v: float) -> float:
        """The offline profile's strongest braking (scaled as the profile is)."""
        return -float(np.min(ctrl.line.ax)) * ctrl.speed_scale ** 2


class Raceline(SpeedTwin):
    """The offline profile along the horizon, scaled by ``speed_scale``."""

    name = "raceline"

    def plan(self, ctrl, s, kappa, v_est):
        line = ctrl.line
        return (ctrl.speed_scale * line._lin(line.v, s + ctrl.s_grid),
                ctrl.speed_scale ** 2 * line._lin(line.ax, s + ctrl.s_grid))


class FBGA(SpeedTwin):
    """FBGA from the measured speed over the horizon's curvature, free end (the envelope's
    top speed), under the bundle's envelope (``ggv_*``: the schema's)."""

    name = "fbga"

    def setup(self, ctrl, arrays):
        ctrl.env = Envelope(arrays["ggv_v_grid"], arrays["ggv_ax_max"], arrays["ggv_ax_min"],
                            arrays["ggv_ay_max"],
                            [arrays[f"ggv_{k}"] for k in ("p_acc", "p_brk", "grip", "ax_scale",
                                                          "ay_scale", "v_max")])

    def plan(self, ctrl, s, kappa, v_est):
        vp, axs, _ = plan(ctrl.env, ctrl.s_grid, kappa, v_est, ctrl.env.v_max)
        axh = np.concatenate([axs, axs[-1:]])
        return np.where(np.isfinite(vp), vp, 0.0), np.where(np.isfinite(axh), axh, 0.0)

    def braking(self, ctrl, v):
        return -ctrl.env.bounds(0.0, max(v, 0.0))[1]


for _t in (Raceline(), FBGA()):
    register_twin(_t)
