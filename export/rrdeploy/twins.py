"""The numpy twins of rrjax's components: one registry per stage of the tick, by the names
rrjax's registry (``rrjax.components.registry``) gives them.

- path trackers (slot ``"controller"``): :class:`rrdeploy.trackers.Twin`;
- speed sources (``"velocity"``): :class:`rrdeploy.speed.SpeedTwin`;
- steering laws (``"steering"``): :class:`rrdeploy.steering.SteeringTwin`.

A twin reads its numbers from the bundle in ``setup(ctrl, arrays)``: the arrays it declares in
``arrays`` (``name: (unit, shape, meaning)``) join :data:`rrdeploy.schema.ARRAYS`, present in
the bundles of a stack that names it, with their admissible values in ``ranges``. A team's own
component: subclass the slot's twin class, then :func:`register_twin` before loading a bundle
that names it (the bundle is refused otherwise, with the registered names).
"""

from __future__ import annotations

from rrdeploy import schema

SLOTS = ("controller", "velocity", "steering")
REGISTRY: dict[str, dict] = {s: {} for s in SLOTS}


class Component:
    """Base class of a twin (see the module)."""

    slot = ""
    name = ""
    # name: (unit, shape, meaning), each present in bundles of this component
    arrays: dict = {}
    ranges: dict = {}

    def setup(self, ctrl, arrays: dict) -> None:
        pass


def register_twin(twin: Component, replace: bool = False) -> Component:
    """Register a twin (in its class's ``slot``) and its bundle arrays in the schema."""
    if twin.slot not in REGISTRY:
        raise ValueError(f"twin {twin.name!r}: slot {twin.slot!r} is not one of {SLOTS}")
    reg = REGISTRY[twin.slot]
    if not twin.name or twin.name in reg and not replace:
        raise ValueError(f"{twin.slot} twin {twin.name!r} is already registered" if twin.name
                         else f"a {twin.slot} twin needs a name")
    for k, (unit, shape, meaning) in twin.arrays.items():
        if k in schema.ARRAYS and schema.ARRAYS[k][2] != twin.name:
            raise ValueError(f"array {k!r} is already in the schema for "
                             f"{schema.ARRAYS[k][2]!r}")
        schema.ARRAYS[k] = (unit, shape, twin.name, meaning)
    schema.RANGES.update(twin.ranges)
    reg[twin.name] = twin
    return twin


def unregister_twin(slot: str, name: str) -> None:
    """Remove a registered twin and its arrays from the schema."""
    twin = REGISTRY[slot].pop(name)
    for k in twin.arrays:
        schema.ARRAYS.pop(k, None)
        schema.RANGES.pop(k, None)


def builtins() -> dict:
    """:data:`REGISTRY` with the built-in twins registered (the paper's and rrjax's own)."""
    from rrdeploy import speed, steering, trackers  # noqa: F401  (they register themselves)

    return REGISTRY


def check_supported(stack: dict, where: str = "bundle") -> None:
    """``ValueError`` unless each slot of ``stack`` names a registered twin (naming the slot,
    the value and the twins this runtime has)."""
    for slot, reg in builtins().items():
        name = stack.get(slot)
        if not isinstance(name, str) or name not in reg:
            raise ValueError(f"{where}: stack {slot} {name!r} is not supported by this rrdeploy "
                             f"(supported: {tuple(reg)}; a team's own needs its twin "
                             "registered: rrdeploy.twins.register_twin)")
