"""The one set-up of a closed-loop run: :func:`build` turns the user's words (a track, a
stack, an envelope, a car preset, an MS-NN, a plant model) into a :class:`Scenario` that holds
the reference, the static :class:`~rrjax.stack.StackConfig` and the traced
:class:`~rrjax.stack.StackParams`. Every entry point (simulate, sweep, tune, reproduce,
export, the MS-NN data collection, the closed-loop benchmark) builds its runs here.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from rrjax.control.tracking import LookaheadSchedule
from rrjax.dynamics.vehicle import VehicleParams
from rrjax.fbga_jax import GGV
from rrjax.msnn.model import MSNN
from rrjax.stack import (Reference, Stack, StackConfig, StackParams, cast_floats, make_params,
                         newton_steps_for, straight_start, ticks_for)
from rrjax.stack.config import component_params


def paper_lookahead(controller: str, scale: float = 1.0) -> LookaheadSchedule:
    """The paper's look-ahead schedule of ``controller`` (PP 0.8-1.4 m, CL 1.0-1.4 m),
    its distances multiplied by ``scale``."""
    base = LookaheadSchedule.cl_paper() if controller == "cl" else LookaheadSchedule.pp_paper()
    if scale == 1.0:
        return base
    return base.replace(l_min=base.l_min * scale, l_max=base.l_max * scale)


@dataclasses.dataclass(frozen=True)
class Scenario:
    """A built run: the track and envelope resolved, the reference solved, the stack set up.

    ``ref64`` is the reference as solved (float64), ``ref`` the same in ``dtype`` (what the
    loop runs on); ``vehicle`` the preset's nominal car (the plant of ``params`` and the
    controller's wheelbase); ``stacks`` the stack(s) the ``config`` holds (several: a
    ``"switch"`` config, one program for all; pick one per batch element with
    :meth:`params_for`).
    """

    track: object
    envelope: GGV
    vehicle: VehicleParams
    ref64: Reference
    ref: Reference
    config: StackConfig
    params: StackParams
    stacks: tuple
    msnn: MSNN | None
    lookahead_scale: float
    dtype: object

    @property
    def stack(self) -> Stack:
        return self.stacks[0]

    @property
    def s0(self) -> float:
        """The default start: the raceline's straightest point."""
        return straight_start(self.ref64)

    def n_ticks(self, config: StackConfig | None = None, margin: float = 1.35) -> int:
        """Ticks for the laps of ``config`` (default this one's) at the profile's lap time,
        with a ``margin``."""
        return ticks_for(self.ref64, self.config if config is None else config, margin)

    def with_config(self, **changes) -> "Scenario":
        """The same scenario with static config fields changed (e.g. ``n_laps``)."""
        return dataclasses.replace(self, config=dataclasses.replace(self.config, **changes))

    def params_for(self, stack=None, *, vehicle: VehicleParams | None = None,
                   lookahead: LookaheadSchedule | None = None,
                   lookahead_scale: float | None = None, envelope: GGV | None = None,
                   msnn: MSNN | None = None, details: dict | None = None,
                   components: dict | None = None) -> StackParams:
        """Parameters of one batch element: ``stack`` (default the first; it selects its
        branch of a ``"switch"`` config), the plant ``vehicle`` (default the nominal car; the
        controller keeps the nominal wheelbase), the look-ahead (default the paper's for the
        stack's controller, times ``lookahead_scale``), the FBGA ``envelope`` and the MS-NN
        (defaults: the scenario's), cast to the scenario's dtype. ``details``: the values of
        the config's ``"switch"`` details this element runs (``{name: value}``, see
        :data:`rrjax.stack.config.SWITCHED_DETAILS`). ``components``: own parameters of the
        config's trackers (``{name: pytree}``; the rest at their defaults for the *nominal*
        car: a controller knows the car it was made for, not the randomised plant)."""
        stack = self.stack if stack is None else Stack.parse(stack)
        if lookahead is None:
            scale = self.lookahead_scale if lookahead_scale is None else lookahead_scale
            lookahead = paper_lookahead(stack.controller, scale)
        m = self.msnn if msnn is None else msnn
        p = make_params(self.vehicle if vehicle is None else vehicle,
                        self.envelope if envelope is None else envelope, lookahead,
                        None if m is None else m.params, self.config,
                        wheelbase=float(self.vehicle.wheelbase), details=details,
                        components=component_params(self.config, self.vehicle, components),
                        **stack.ids())
        return cast_floats(p, self.dtype)


def build(track="A", stack="pp-kinematic-raceline", ggv="cautious", preset="paper",
          msnn=None, plant: str | None = None, dtype=jnp.float32, *, laps: int = 3,
          v_max: float | None = None, lookahead: LookaheadSchedule | None = None,
          lookahead_scale: float = 1.0, n_knots: int | None = None,
          vehicle_limits: bool = True, log_every: int = 0, ref: Reference | None = None,
          **config) -> Scenario:
    """Set up a closed-loop run.

    ``track``: ``A``, ``B``, a TUM centreline CSV, a ForzaETH ``global_waypoints.json``, a ROS
    ``map.yaml`` or a :class:`~rrjax.track.Track`. ``stack``: a :class:`~rrjax.stack.Stack`,
    a name (``pp-msnn-fbga``) or a 3-tuple; a list of them builds one ``"switch"`` config for
    all. ``ggv``: ``cautious``, ``nominal``, ``extended``, a TUM ``ggv.csv`` or a
    :class:`~rrjax.fbga_jax.GGV`, capped at ``v_max`` (default 0.96 x the preset car's top
    speed). ``preset``: a vehicle preset name. ``msnn``: an :class:`~rrjax.msnn.MSNN` or an
    MS-NN directory / ``params.json`` (needed by MS-NN steering). ``plant``: the vehicle model
    instead of the preset's (``kinematic``, ``linear``, ``mf``, ``mjx``). ``dtype``: of the
    loop (the reference is solved in float64: entry points enable ``jax_enable_x64`` first,
    :func:`rrjax.scenario.offline_precision`).

    The reference is solved once per value of (track, envelope, car limits, ``n_knots``)
    (:func:`rrjax.scenario.reference`); with ``vehicle_limits`` the raceline is one the preset
    car can drive (its width, steering lock and footprint in turns). ``config``: further
    :class:`~rrjax.stack.StackConfig` fields (``horizon_nodes``, ``replan_every``, ...).
    ``ref``: a reference already solved (e.g. :func:`rrjax.stack.reference.load_reference`
    on a machine without CasADi); ``track`` is then its line and nothing is solved.
    """
    from rrjax.dynamics import preset as vehicle_preset
    from rrjax.scenario.resolve import reference, resolve_envelope, resolve_msnn, resolve_track

    stacks = tuple(Stack.parse(s) for s in
                   ([stack] if isinstance(stack, (str, Stack)) or
                    (isinstance(stack, tuple) and len(stack) == 3 and
                     all(isinstance(x, str) for x in stack)) else stack))
    if not stacks:
        raise ValueError("build: no stack given")
    if ref is None and not jax.config.jax_enable_x64:
        raise RuntimeError("build solves the raceline in float64: call "
                           "rrjax.scenario.offline_precision() (jax_enable_x64) first")
    needs_msnn = any(s.steering == "msnn" for s in stacks)
    m = resolve_msnn(msnn) if (msnn is not None or needs_msnn) else None
    if needs_msnn and m is None:
        raise ValueError("MS-NN steering needs an MS-NN (msnn=: an MSNN or a params.json)")
    env = resolve_envelope(ggv, v_max=v_max, preset=preset)
    vp, vc = vehicle_preset(preset)
    if plant is not None:
        vc = dataclasses.replace(vc, model=plant)
    if ref is None:
        track = resolve_track(track)
        ref64 = reference(track, env, n_knots=n_knots, vehicle=vp if vehicle_limits else None)
    else:
        track, ref64 = ref.line, ref
    config.setdefault("fbga_newton_steps", newton_steps_for(env))
    cfg = StackConfig(**Stack.covering(stacks), vehicle=vc, n_laps=laps, log_every=log_every,
                      msnn=m.config if m is not None else StackConfig().msnn, **config)
    sc = Scenario(track=track, envelope=env, vehicle=vp, ref64=ref64, ref=ref64.astype(dtype),
                  config=cfg, params=None, stacks=stacks, msnn=m,
                  lookahead_scale=float(lookahead_scale), dtype=dtype)
    return dataclasses.replace(sc, params=sc.params_for(lookahead=lookahead))
