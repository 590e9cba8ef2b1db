"""The stack's structure and numbers: the stack choice (:class:`Stack`), the static
:class:`StackConfig` (one compile per value) and the traced :class:`StackParams`.

Structural choices (controller, steering, velocity source, horizon sizes) live in the static
:class:`StackConfig`; a choice set to ``"switch"`` is instead selected per batch element by the
integer leaves of :class:`StackParams` (both branches are computed and one is kept), so a
single compiled rollout can hold a whole ablation grid. Everything numeric is a traced leaf.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import jax
import jax.numpy as jnp
from flax import struct

from rrjax.components import registry
from rrjax.control.tracking import LookaheadSchedule
from rrjax.dynamics.vehicle import VehicleConfig, VehicleParams
from rrjax.fbga_jax import GGV
from rrjax.fbga_jax.planner import auto_newton_steps
from rrjax.limits import MAX_LAPS  # noqa: F401  (re-exported: stack.config.MAX_LAPS)
from rrjax.msnn.model import MSNNConfig, MSNNParams, init_params



class _Choices(Mapping):
    """The registered choices of each slot (a live view of :mod:`rrjax.components.registry`:
    a method registered later is in it), in the order of the integer a ``"switch"`` config
    selects them by."""

    def __getitem__(self, slot):
        if slot not in registry.STACK_SLOTS:
            raise KeyError(slot)
        return registry.names(slot)

    def __iter__(self):
        return iter(registry.STACK_SLOTS)

    def __len__(self):
        return len(registry.STACK_SLOTS)


CHOICES = _Choices()
# the paper's two trackers: what a config's controller "switch" selects between
PAPER_CONTROLLERS = ("pp", "cl")
# what a config's "switch" selects between in each slot: the paper's two
PAPER_CHOICES = {"controller": PAPER_CONTROLLERS, "steering": ("kinematic", "msnn"),
                 "velocity": ("raceline", "fbga")}


def candidates(cfg_value: str | tuple, slot: str = "controller") -> tuple:
    """The components a config's ``slot`` runs: one name, ``"switch"`` (the paper's two) or
    a tuple of registered names (a switch over them)."""
    if cfg_value == "switch":
        return PAPER_CHOICES[slot]
    return tuple(cfg_value) if isinstance(cfg_value, tuple) else (cfg_value,)


@dataclasses.dataclass(frozen=True)
class Stack:
    """One stack: path tracker (``pp`` | ``cl``), steering law (``kinematic`` | ``msnn``) and
    speed source (``raceline`` | ``fbga``). Named ``controller-steering-velocity``, e.g.
    ``pp-msnn-fbga`` (the names ``rrjax export`` and the bundles use)."""

    controller: str = "pp"
    steering: str = "kinematic"
    velocity: str = "raceline"

    def __post_init__(self):
        for slot, allowed in CHOICES.items():
            if getattr(self, slot) not in allowed:
                raise ValueError(f"stack {slot} must be one of {allowed}, got "
                                 f"{getattr(self, slot)!r}")
        if self.steering == "msnn" and self.controller not in PAPER_CONTROLLERS and \
                not registry.component("controller", self.controller).msnn:
            raise ValueError(f"stack {self.name}: {self.controller}'s steering is its own (the "
                             "MS-NN cannot replace it); use kinematic steering")

    @property
    def name(self) -> str:
        return f"{self.controller}-{self.steering}-{self.velocity}"

    @classmethod
    def parse(cls, spec) -> "Stack":
        """A :class:`Stack` from itself, a name ``pp-msnn-fbga`` or a 3-tuple."""
        if isinstance(spec, cls):
            return spec
        parts = tuple(spec.split("-")) if isinstance(spec, str) else tuple(spec)
        if len(parts) != 3:
            raise ValueError(f"unknown stack {spec!r}: a stack is controller-steering-velocity, "
                             f"one of {', '.join(stack_names())}")
        try:
            return cls(*parts)
        except ValueError as e:
            raise ValueError(f"unknown stack {spec!r}: {e}; expected one of "
                             f"{', '.join(stack_names())}") from None

    def ids(self) -> dict:
        """The :class:`StackParams` integers that select this stack in a ``"switch"`` config
        (the registry's ids)."""
        return {f"{slot}_id": registry.index(slot, getattr(self, slot)) for slot in CHOICES}

    @staticmethod
    def covering(stacks) -> dict:
        """The :class:`StackConfig` slots that hold all of ``stacks``: the common choice, or
        ``"switch"`` where they differ."""
        stacks = [Stack.parse(s) for s in stacks]
        out = {}
        for slot in CHOICES:
            vals = {getattr(s, slot) for s in stacks}
            if len(vals) == 1:
                out[slot] = vals.pop()
            elif vals != set(PAPER_CHOICES[slot]):
                out[slot] = tuple(n for n in CHOICES[slot] if n in vals)   # a switch over them
            else:
                out[slot] = "switch"
        return out


# the paper's stacks (stack_names(): every registered one)
STACK_NAMES = tuple(f"{c}-{s}-{v}" for c in PAPER_CONTROLLERS for s in CHOICES["steering"]
                    for v in CHOICES["velocity"])


def stack_names() -> tuple:
    """Every stack the registered choices make (an MS-NN only where the tracker takes one)."""
    out = []
    for c in CHOICES["controller"]:
        for s in CHOICES["steering"]:
            for v in CHOICES["velocity"]:
                try:
                    out.append(Stack(c, s, v).name)
                except ValueError:
                    pass
    return tuple(out)

FBGA_CURVATURES = ("tracker+raceline", "tracker", "raceline")
MSNN_CURVATURES = ("tracker+raceline", "tracker")
FBGA_STARTS = ("measured", "plan")
# the details a config may set to "switch": each batch element then picks its value by
# StackParams.detail_ids (in this order; the index into the detail's choices), so runs
# that differ only in them share one compiled rollout (the sensitivity study)
FBGA_ENDS = ("free", "raceline")
SPEED_COMMANDS = ("preview", "preview+ff")
RACELINE_SPEEDS = ("preview", "position")
SWITCHED_DETAILS = {"fbga_curvature": FBGA_CURVATURES, "msnn_curvature": MSNN_CURVATURES,
                    "fbga_start": FBGA_STARTS, "raceline_speed": RACELINE_SPEEDS}


@dataclasses.dataclass(frozen=True)
class StackConfig:
    """Static structure of the stack (hashable; one compile per distinct value)."""

    controller: str | tuple = "pp"     # a registered tracker, "switch" (PP or CL per run)
    #                                     or a tuple of them (a switch over those)
    steering: str | tuple = "kinematic"   # a registered steering law, "switch" or a tuple
    velocity: str | tuple = "raceline"    # a registered speed source, "switch" or a tuple
    horizon_m: float = 8.0
    horizon_nodes: int = 41
    replan_every: int = 1
    fbga_newton_steps: int | None = None   # None: 8; 0 is exact for constant ellipses/boxes
                                           # (see :func:`newton_steps_for`)
    # FBGA's passes (and Newton steps) unrolled by this factor: 1 loops, >= horizon_nodes - 1
    # straight-line code; None: stack.speed.GPU_UNROLL on a GPU, 1 elsewhere (on a CPU
    # unrolling only costs: 4 ran 3.4x slower and compiled 1.3x longer, benchmarks/RESULTS.md)
    fbga_unroll: int | None = None
    # re-planning periods per iteration of the rollout's scan (lax.scan's unroll): fewer loop
    # iterations, each a longer straight-line body (results equal to float rounding: 1.8e-7
    # in float32 steering over 200 ticks at 3; a GPU knob for benchmarks, +6 % at 4 on an H200)
    tick_unroll: int = 1
    msnn: MSNNConfig = MSNNConfig()
    vehicle: VehicleConfig = VehicleConfig()
    n_laps: int = 3
    log_every: int = 0          # >0: record the trajectory every k ticks (for plots)
    freeze_on_crash: bool = True  # False: keep driving after a crash (smooth objectives)
    # CL: the look-ahead is at least v * steer_preview / cl_preview_share, so the point where
    # the kinematic steering reads the clothoid (v * steer_preview ahead) lies in its first
    # cl_preview_share. A 3-arc G2 curve back to the line is an S: its curvature, the only
    # feedback on a lateral offset, peaks near 0.2 of its length and is zero at mid-length,
    # where the paper's 1.4 m look-ahead puts the preview point at 4.8 m/s (a steady offset
    # and a slow drift off the line at speed). 0.4 leaves the paper's schedule unchanged up
    # to 3.2 m/s (Track A, cautious). None: the bare schedule.
    cl_preview_share: float | None = 0.4
    # Details the paper leaves open (FBGA_CURVATURES etc. list the choices; the defaults are
    # what rrjax did before they were switches):
    # - the curvature FBGA plans over: the tracking curve continued by the raceline's beyond
    #   the look-ahead point ("tracker+raceline"), or the tracking curve alone, its last
    #   curvature held to the horizon ("tracker": the paper's Fig. 1 feeds FBGA the
    #   controller's own curvatures), or the raceline's own from the car's foot point on
    #   ("raceline": no tracking curve; the controlled experiment that separates what FBGA
    #   does from the curvature the tracker feeds it)
    fbga_curvature: str = "tracker+raceline"
    # - FBGA's start speed: the measured speed ("measured") or the previous plan's speed where
    #   the car is now ("plan"; the first plan starts from the measured one)
    fbga_start: str = "measured"
    # - FBGA's end speed: free up to the envelope's top speed ("free") or the offline
    #   profile's speed at the horizon's end ("raceline")
    fbga_end: str = "free"
    # - the speed command: the plan's speed speed_preview seconds ahead ("preview"), plus the
    #   plan's acceleration there times StackParams.speed_ff ("preview+ff": feed-forward
    #   through the speed loop's lag)
    speed_command: str = "preview"
    # - where a stack without replanning reads the offline speed it commands: as the FBGA
    #   stacks do, speed_preview seconds ahead along the plan ("preview"), or at the car's
    #   own position ("position": the paper's footnote 1, "tracks the velocity profile of the
    #   offline-generated raceline without real-time changes", read literally, so the speed
    #   loop's lag is not led)
    raceline_speed: str = "preview"
    # - the curvature the MS-NN's windows read: the tracking curve continued by the raceline
    #   ("tracker+raceline") or the tracking curve alone, its last curvature held
    #   ("tracker"), as FBGA's fbga_curvature
    msnn_curvature: str = "tracker+raceline"
    # Each of fbga_curvature, msnn_curvature, fbga_start and raceline_speed may also be
    # "switch": every batch element then runs the value its StackParams.detail_ids names
    # (all of them are computed and one selected, so the results are those of the static
    # value).

    def __post_init__(self):
        for slot in CHOICES:
            val = getattr(self, slot)
            if isinstance(val, (tuple, list)):
                object.__setattr__(self, slot, tuple(val))
                bad = [c for c in val if c not in CHOICES[slot]]
                if bad or len(val) < 2 or len(set(val)) != len(val):
                    raise ValueError(f"stack {slot}: a switch over 2 or more distinct registered "
                                     f"choices ({CHOICES[slot]}), got {tuple(val)}")
        sw = lambda v: v if isinstance(v, str) else "switch"
        for name, val, allowed in (("controller", sw(self.controller),
                                    CHOICES["controller"] + ("switch",)),
                                   ("steering", sw(self.steering),
                                    CHOICES["steering"] + ("switch",)),
                                   ("velocity", sw(self.velocity),
                                    CHOICES["velocity"] + ("switch",)),
                                   ("fbga_curvature", self.fbga_curvature,
                                    FBGA_CURVATURES + ("switch",)),
                                   ("msnn_curvature", self.msnn_curvature,
                                    MSNN_CURVATURES + ("switch",)),
                                   ("fbga_start", self.fbga_start, FBGA_STARTS + ("switch",)),
                                   ("fbga_end", self.fbga_end, FBGA_ENDS),
                                   ("speed_command", self.speed_command, SPEED_COMMANDS),
                                   ("raceline_speed", self.raceline_speed,
                                    RACELINE_SPEEDS + ("switch",))):
            if val not in allowed:
                raise ValueError(f"stack {name} must be one of {allowed}, got {val!r}")
        if self.horizon_nodes < 3 or not self.horizon_m > 0:
            raise ValueError("stack horizon needs >= 3 nodes and a positive length, got "
                             f"{self.horizon_nodes}, {self.horizon_m}")
        if self.replan_every < 1 or self.n_laps < 1:
            raise ValueError("replan_every and n_laps must be >= 1")

    @property
    def dt(self) -> float:
        return self.vehicle.dt


@struct.dataclass
class StackParams:
    """Traced parameters of the stack (``vmap`` over any of them)."""

    lookahead: LookaheadSchedule
    ggv: GGV                    # FBGA's envelope
    msnn: MSNNParams
    vehicle: VehicleParams      # the plant (domain randomisation acts here)
    wheelbase: jax.Array        # the controller's nominal L [m] (kinematic steering)
    speed_preview: jax.Array    # [s]
    steer_preview: jax.Array    # [s] kinematic steering reads rho(s) at s = v * steer_preview
    speed_scale: jax.Array      # scales the offline speed profile (raceline velocity)
    speed_ff: jax.Array         # [s] acceleration feed-forward of speed_command "preview+ff"
    controller_id: jax.Array    # 0 = PP, 1 = CL        (used with controller="switch")
    steering_id: jax.Array      # 0 = kinematic, 1 = MS-NN
    velocity_id: jax.Array      # 0 = raceline, 1 = FBGA
    detail_ids: jax.Array       # (4,) int: the value of each SWITCHED_DETAILS entry, an index
                                # into its choices (used where the config says "switch")
    # the own parameters of the config's trackers that have some, by name (Stanley's gains,
    # MAP's look-ahead and lookup table, ...); PP and CL read ``lookahead``
    components: dict = struct.field(default_factory=dict)


def newton_steps_for(ggv: GGV) -> int:
    """FBGA refinement steps the envelope needs: 0 where the closed form is exact (a
    speed-independent ellipse or box, at any scale), else 8. Decide it on the concrete
    envelope, outside the traced loop."""
    return auto_newton_steps(ggv, None)


def make_params(vehicle: VehicleParams, ggv: GGV, lookahead: LookaheadSchedule | None = None,
                msnn: MSNNParams | None = None, config: StackConfig = StackConfig(),
                wheelbase: float | None = None, speed_preview: float = 0.2,
                steer_preview: float = 0.15,
                speed_scale: float = 1.0, speed_ff: float = 0.2, controller_id: int = 0,
                steering_id: int = 0,
                velocity_id: int = 0, details: dict | None = None,
                components: dict | None = None) -> StackParams:
    """Stack parameters with the paper's defaults (PP 0.8-1.4 m, CL 1.0-1.4 m look-ahead).

    ``details``: ``{name: value}`` of :data:`SWITCHED_DETAILS` this element runs where the
    config says ``"switch"`` (required there; elsewhere the config's own value).
    ``components``: own parameters of the config's trackers (``{name: pytree}``); the others
    at their defaults (``Tracker.init_params``)."""
    if lookahead is None:
        lookahead = (LookaheadSchedule.cl_paper() if config.controller == "cl"
                     else LookaheadSchedule.pp_paper())
    if msnn is None:
        msnn = init_params(config.msnn)
    f = lambda a: jnp.asarray(float(a))
    i = lambda a: jnp.asarray(int(a), jnp.int32)
    return StackParams(lookahead=lookahead, ggv=ggv, msnn=msnn, vehicle=vehicle,
                       wheelbase=f(vehicle.wheelbase if wheelbase is None else wheelbase),
                       speed_preview=f(speed_preview), steer_preview=f(steer_preview),
                       speed_scale=f(speed_scale), speed_ff=f(speed_ff),
                       controller_id=i(controller_id), steering_id=i(steering_id),
                       velocity_id=i(velocity_id), detail_ids=detail_ids(config, details),
                       components=component_params(config, vehicle, components))


def component_key(slot: str, name: str) -> str:
    """Where :attr:`StackParams.components` holds a component's own parameters: a tracker's
    under its name, a steering law's and a speed source's under ``steering.NAME`` and
    ``velocity.NAME``."""
    return name if slot == "controller" else f"{slot}.{name}"


def component_params(config: StackConfig, vehicle: VehicleParams,
                     given: dict | None = None) -> dict:
    """The own parameters of each of ``config``'s components that has some (keyed by
    :func:`component_key`): ``given[key]`` or the component's defaults for ``vehicle``."""
    given = dict(given or {})
    out, runs = {}, []
    for slot in CHOICES:
        for name in candidates(getattr(config, slot), slot):
            key = component_key(slot, name)
            runs.append(key)
            if key in given:
                out[key] = given.pop(key)
                continue
            if name in PAPER_CHOICES[slot]:
                continue
            own = registry.component(slot, name).init_params(vehicle, config)
            if own is not None:
                out[key] = own
    if given:
        raise ValueError(f"parameters given for {sorted(given)}, which the stack does not run "
                         f"(its components: {runs})")
    return out


def detail_ids(config: StackConfig, details: dict | None = None) -> jax.Array:
    """The :attr:`StackParams.detail_ids` of ``details`` (``{name: value}``), the rest at the
    config's static value; a detail the config switches must be named."""
    details = dict(details or {})
    unknown = sorted(set(details) - set(SWITCHED_DETAILS))
    if unknown:
        raise ValueError(f"details {unknown} cannot be switched per run; switchable: "
                         f"{', '.join(SWITCHED_DETAILS)}")
    ids = []
    for name, choices in SWITCHED_DETAILS.items():
        value = details.get(name, getattr(config, name))
        if value == "switch":
            raise ValueError(f"the config switches {name} per run: give each run's value "
                             f"(details={{{name!r}: one of {choices}}})")
        if value not in choices:
            raise ValueError(f"stack {name} must be one of {choices}, got {value!r}")
        ids.append(choices.index(value))
    return jnp.asarray(ids, jnp.int32)


def detail_is(p: StackParams, config: StackConfig, name: str, value: str):
    """Whether the run uses ``value`` for detail ``name``: a Python bool for a static config
    value, a traced one (from :attr:`StackParams.detail_ids`) where it says ``"switch"``."""
    if getattr(config, name) != "switch":
        return getattr(config, name) == value
    i = list(SWITCHED_DETAILS).index(name)
    return p.detail_ids[i] == SWITCHED_DETAILS[name].index(value)


def cast_floats(tree, dtype):
    """Cast every floating leaf of a pytree to ``dtype`` (integers and bools kept)."""
    def cast(a):
        a = jnp.asarray(a)
        return a.astype(dtype) if jnp.issubdtype(a.dtype, jnp.floating) else a
    return jax.tree_util.tree_map(cast, tree)


# the details a reproduction may set for every stack (``rrjax reproduce --detail``)
DETAIL_FIELDS = {"fbga_curvature": str, "msnn_curvature": str, "fbga_start": str,
                 "fbga_end": str,
                 "speed_command": str, "raceline_speed": str, "horizon_m": float,
                 "horizon_nodes": int}


def parse_details(items) -> tuple:
    """``("name=value", ...)`` -> sorted ``((name, value), ...)`` of :data:`DETAIL_FIELDS`,
    each checked by :class:`StackConfig` (an unknown name or value is a ``ValueError``
    that names it and the choices)."""
    out = {}
    for item in items or ():
        name, sep, raw = str(item).partition("=")
        name = name.strip()
        if not sep or name not in DETAIL_FIELDS:
            raise ValueError(f"--detail {item!r}: expected NAME=VALUE with NAME one of "
                             f"{', '.join(DETAIL_FIELDS)}")
        try:
            out[name] = DETAIL_FIELDS[name](raw.strip())
        except ValueError:
            raise ValueError(f"--detail {item!r}: {name} must be a "
                             f"{DETAIL_FIELDS[name].__name__}") from None
    StackConfig(**out)                       # the choices checked here
    switched = sorted(k for k, v in out.items() if v == "switch")
    if switched:
        raise ValueError(f"--detail {switched[0]}=switch: 'switch' is internal to batched "
                         "runs; name one value")
    return tuple(sorted(out.items()))

