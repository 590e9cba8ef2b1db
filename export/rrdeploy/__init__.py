"""rrdeploy: run an rrjax-exported stack on the car with numpy alone (never jax or rrjax).

    import rrdeploy
    ctrl = rrdeploy.load("bundle/")            # verifies schema, names, shapes, sha256
    cmd = ctrl.step((x, y, psi, v, r, ax, ay)) # Command(steer, speed, diagnostics)

Supported stacks: Pure Pursuit; the offline speed profile or FBGA re-planning (speed-
independent ellipse or box envelopes: the closed-form solver); kinematic or MS-NN steering.
The G2-clothoid controller is not in this runtime yet: bundles asking for it are refused with
a clear error.
"""

from rrdeploy.bundle import BundleError, load_bundle
from rrdeploy.controller import Command, Controller

__version__ = "0.1.0"


def load(path) -> Controller:
    """A :class:`Controller` for the bundle directory ``path``."""
    return Controller.from_bundle(path)


__all__ = ["load", "Controller", "Command", "BundleError", "load_bundle"]
