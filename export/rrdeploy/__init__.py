"""rrdeploy: run an rrjax-exported stack on the car with numpy alone (never jax or rrjax).

    import rrdeploy
    ctrl = rrdeploy.load("bundle/")            # verifies schema, names, shapes, sha256
    cmd = ctrl.step((x, y, psi, v, r, ax, ay)) # Command(steer, speed, diagnostics)

Supported stacks: the components with a registered twin (``rrdeploy.twins``): Pure Pursuit,
the clothoid tracker, Stanley, MAP and the MPC; the offline speed profile or FBGA re-planning
(speed-independent ellipse or box envelopes: the closed-form solver); kinematic or MS-NN
steering; and a team's own, once its twins are registered.
Fail safe: unusable estimates hold the last command for at most ``hold_limit_s`` (0.1 s),
then the car brakes to a stop with the steering held (``Controller.status`` says why).
"""

from rrdeploy.bundle import BundleError, load_bundle
from rrdeploy.controller import Command, Controller

__version__ = "0.1.0"


def load(path, hold_limit_s: float | None = None, stop_decel: float | None = None) -> Controller:
    """A :class:`Controller` for the bundle directory ``path`` (``hold_limit_s``,
    ``stop_decel``: the fail-safe's, instead of the bundle's; see :class:`Controller`)."""
    return Controller.from_bundle(path, hold_limit_s=hold_limit_s, stop_decel=stop_decel)


__all__ = ["load", "Controller", "Command", "BundleError", "load_bundle"]
