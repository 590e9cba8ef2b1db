"""The one registry of the stack's choices, by slot, jax-free.

Every place that names a choice reads it here: :class:`rrjax.stack.Stack` and
:class:`rrjax.stack.StackConfig` (validation, the integer a ``"switch"`` config selects by),
the CLI's ``--controller`` choices, a sweep YAML's grid, ``rrjax export`` (the bundle's stack)
and the docs' table. A choice's integer id is its position in its slot (registration order):
the paper's come first, so ``pp`` = 0 and ``cl`` = 1 in every sweep database and bundle.

An entry names its implementation as ``"module:attribute"`` (imported when the tick is built,
so reading names costs no jax import); a tracker, speed source or steering law has its numpy
twin in ``rrdeploy`` (the car runtime, ``rrdeploy.twins``) by the same name.

Adding a method (docs/components.md): write the component (a subclass of
:class:`rrjax.components.tracker.Tracker`, :class:`rrjax.components.steering.SteeringLaw` or
:class:`rrjax.components.speed.SpeedSource`), then ``register("controller", "mine",
"my_package.my_module:MyTracker")`` (slot ``"steering"`` or ``"velocity"`` for the others)
before building a scenario.
"""

from __future__ import annotations

import dataclasses
import importlib

# the stack's slots (a Stack names one choice of each), and the plant's chassis model
STACK_SLOTS = ("controller", "steering", "velocity")
SLOTS = STACK_SLOTS + ("plant",)


@dataclasses.dataclass(frozen=True)
class Entry:
    """One registered choice: its ``slot``, ``name`` (the word users write), ``target``
    (``"module:attribute"`` of its implementation; ``None`` for a choice the tick implements
    itself), a short ``label`` for tables, where it comes from (``source``) and whether it is
    one of the paper's methods."""

    slot: str
    name: str
    target: str | None
    label: str
    source: str = ""
    paper: bool = False

    def load(self):
        """The implementation (imported on first use)."""
        if self.target is None:
            raise ValueError(f"{self.slot} {self.name!r} is built into the tick")
        mod, _, attr = self.target.partition(":")
        try:
            obj = getattr(importlib.import_module(mod), attr)
        except (ImportError, AttributeError) as e:
            raise ValueError(f"{self.slot} {self.name!r}: cannot load {self.target!r} ({e})") \
                from None
        return obj() if isinstance(obj, type) else obj


_REGISTRY: dict[str, dict[str, Entry]] = {slot: {} for slot in SLOTS}
_LOADED: dict[tuple, object] = {}


def register(slot: str, name: str, target: str | None, *, label: str | None = None,
             source: str = "", paper: bool = False, replace: bool = False) -> Entry:
    """Register choice ``name`` of ``slot``. Names are lower-case words (letters, digits,
    ``_``): they appear in stack names (``stanley-kinematic-fbga``), YAML and SQL columns."""
    if slot not in SLOTS:
        raise ValueError(f"unknown slot {slot!r}: one of {SLOTS}")
    if not (isinstance(name, str) and name and name.replace("_", "").isalnum()
            and name == name.lower()) or name == "switch":
        raise ValueError(f"{slot} name {name!r}: a lower-case word (letters, digits, _), "
                         "not 'switch'")
    if name in _REGISTRY[slot] and not replace:
        raise ValueError(f"{slot} {name!r} is already registered (replace=True to redefine)")
    e = Entry(slot, name, target, label or name.upper(), source, paper)
    _REGISTRY[slot][name] = e
    _LOADED.pop((slot, name), None)
    return e


def unregister(slot: str, name: str) -> None:
    """Remove a choice registered by the user (the paper's own cannot be removed)."""
    e = entry(slot, name)
    if e.paper:
        raise ValueError(f"{slot} {name!r} is one of the paper's methods")
    del _REGISTRY[slot][name]
    _LOADED.pop((slot, name), None)


def names(slot: str, paper_only: bool = False) -> tuple:
    """The registered choices of ``slot``, in id order."""
    if slot not in SLOTS:
        raise ValueError(f"unknown slot {slot!r}: one of {SLOTS}")
    return tuple(n for n, e in _REGISTRY[slot].items() if e.paper or not paper_only)


def entry(slot: str, name: str) -> Entry:
    if name not in _REGISTRY.get(slot, {}):
        raise ValueError(f"unknown {slot} {name!r}: one of {', '.join(names(slot))}")
    return _REGISTRY[slot][name]


def index(slot: str, name: str) -> int:
    """The integer a ``"switch"`` config selects ``name`` by."""
    return names(slot).index(entry(slot, name).name)


def component(slot: str, name: str):
    """The implementation of ``name`` (loaded once)."""
    key = (slot, name)
    if key not in _LOADED:
        _LOADED[key] = entry(slot, name).load()
    return _LOADED[key]


# the built-in choices (the paper's first: their ids are those of every existing database)
register("controller", "pp", "rrjax.control.trackers:PurePursuit", label="PP", paper=True,
         source="the paper, Sec. III-A")
register("controller", "cl", "rrjax.control.trackers:Clothoid", label="CL", paper=True,
         source="the paper, Sec. III-A (G2 clothoid)")
register("controller", "stanley", "rrjax.control.stanley:Stanley", label="Stanley",
         source="Thrun et al., Stanley: the robot that won the DARPA Grand Challenge (2006); "
                "Hoffmann et al., ACC 2007")
register("controller", "map", "rrjax.control.map:MAP", label="MAP",
         source="Becker et al., Model- and Acceleration-based Pursuit Controller for "
                "High-Performance Autonomous Racing, ICRA 2023 (ForzaETH race_stack)")
register("controller", "mpc", "rrjax.control.mpc:MPC", label="MPC",
         source="a nonlinear single-track path-tracking MPC (Gauss-Newton RTI, OSQP's ADMM: "
                "Stellato et al., Math. Prog. Comp. 2020); the differentiable MPC of "
                "Amos et al., NeurIPS 2018")
register("steering", "kinematic", "rrjax.stack.steering:Kinematic", label="kinematic",
         paper=True, source="the tracker's own steering law (PP, CL: atan(rho L))")
register("steering", "msnn", "rrjax.stack.steering:MSNN", label="MS-NN", paper=True,
         source="the paper, Sec. III-C")
register("velocity", "raceline", "rrjax.stack.speed:Raceline", label="offline", paper=True,
         source="the offline raceline's profile")
register("velocity", "fbga", "rrjax.stack.speed:FBGA", label="FBGA", paper=True,
         source="the paper, Sec. III-B")
# the plant's chassis models (VehicleConfig.model; rrjax.dynamics.vehicle): the built-in ones
# are the vehicle module's own equations, a registered one a rrjax.dynamics.vehicle.ChassisModel
register("plant", "kinematic", None, label="kinematic", paper=True,
         source="kinematic single track, relaxed to hold its 6 states")
register("plant", "linear", None, label="linear", paper=True,
         source="dynamic single track, linear tyres (f1tenth_gym / CommonRoad)")
register("plant", "mf", None, label="MF", paper=True,
         source="dynamic single track, Magic Formula tyres (the default)")
register("plant", "mjx", None, label="MJX", paper=True,
         source="the MuJoCo MJX multibody car (the mjx extra)")
