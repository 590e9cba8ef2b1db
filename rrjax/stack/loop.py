"""The closed loop: one pure 150 Hz stack tick, ``lax.scan`` rollouts, lap metrics.

One tick (docs/ARCHITECTURE.md, "The closed loop"):

1. estimate ``(x, y, psi, v, r, ax, ay)`` from the plant's (delayed, noisy) sensors;
2. Frenet projection of the estimate on the raceline (Newton from the last foot point);
3. path tracking, PP or CL, to the raceline point ``l_d(v)`` ahead -> a curvature horizon of
   ``horizon_nodes`` nodes over ``horizon_m`` metres (tracking curve, then the raceline);
4. velocity: the offline raceline's ``v, ax`` along the horizon, or FBGA over the horizon from
   the estimated speed (re-planned every ``replan_every`` ticks; in between the last plan is
   held and advanced along its own time axis);
5. references in time: ``t_j = j Ts`` mapped through ``s(t)`` of the plan -> the MS-NN windows
   ``rho_j, v_j, ay_j = rho_j v_j^2, ax_j``;
6. steering: kinematic ``atan(rho(s_p) L)`` at the preview distance ``s_p = v steer_preview``
   (the paper's ``delta(s)`` along the curve, read where the actuator's dead time and lag put
   the car; for PP ``rho`` is constant on the arc) or the MS-NN;
7. speed command: the planned speed ``speed_preview`` seconds ahead (without replanning,
   ``raceline_speed = "position"`` reads the offline speed at the car instead);
8. delivery: with the car's computer modelled (``VehicleConfig.overruns``), a tick whose
   compute time passes ``dt`` holds the last commands and its own reach the car one tick
   late; past ``compute_timeout`` they are dropped and the next tick is skipped too (see
   :func:`_deliver`);
9. the plant (actuators, dynamics).

The car's *true* pose is projected too (for the metrics): path deviation ``n``, progress
(unwrapped arc length), lap crossings, and the crash test: the footprint (length x width at
the heading error) outside the track bounds freezes the car and records the crash.

The structure and numbers of a stack are in :mod:`rrjax.stack.config`, the lap accounting in
:mod:`rrjax.stack.metrics`. Each stage of the tick runs in a ``jax.named_scope`` (``estimate``,
``project``, ``track``, ``velocity``, ``steer``, ``speed_command``, ``plant``, ``account``), so
profiles and HLO dumps name it.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from rrjax.components import registry
from rrjax.components.speed import Plan, PlanContext, on_grid
from rrjax.components.steering import SteerContext
from rrjax.components.tracker import TrackContext, TrackOut
from rrjax.control.tracking import tracker_only
from rrjax.dynamics import plant
from rrjax.dynamics.vehicle import VehicleParams
from rrjax.numerics import safe_div
from rrjax.stack.config import (StackConfig, StackParams, candidates, component_key,
                                detail_is)
from rrjax.stack.metrics import (NON_FINITE, OFF_TRACK, SPAWN_SETTLE_S, STEER_LP_HZ, LapStats,
                                 lowpass_init, lowpass_step)
from rrjax.stack.reference import Reference
from rrjax.stack.speed import fbga_unrolled
from rrjax.stack.steering import kinematic_angle


@struct.dataclass
class LoopState:
    plant: plant.PlantState
    s_est: jax.Array            # foot point of the estimate on the raceline [m]
    s_true: jax.Array           # foot point of the true position [m]
    progress: jax.Array         # unwrapped true progress since the start [m]
    steer_prev: jax.Array       # last steering command sent to the car [rad]
    speed_prev: jax.Array       # last speed command sent to the car [m/s]
    late: jax.Array             # (2,) an overrun tick's (steer, speed), sent at the next tick
    pending: jax.Array          # next tick: 0 computes, 1 sends ``late``, 2 holds (skipped)
    steer_lp: jax.Array         # (3,) the command's 5 Hz low-pass (filter state, last output)
    plan: Plan                  # last plan (held between re-plans)
    plan_age: jax.Array         # ticks since the plan was made
    tick: jax.Array
    crashed: jax.Array
    crash_time: jax.Array
    crash_reason: jax.Array     # int32: 0 none, 1 off track, 2 non-finite (CRASH_REASONS)
    key: jax.Array
    laps: LapStats
    barrier: jax.Array          # sum over ticks of eps softplus((buffer - margin) / eps) [m]
    dev2: jax.Array             # sum over ticks of n^2 [m^2]


BARRIER_EPS = 0.02
BARRIER_BUFFER = 0.05   # [m] the barrier starts this far inside the bounds


def _select(flag, a, b):
    """``a`` where ``flag`` (traced bool) else ``b``, leaf by leaf."""
    return jax.tree_util.tree_map(lambda x, y: jnp.where(flag, x, y), a, b)


def _by_detail(p: StackParams, cfg: StackConfig, name: str, options: dict):
    """The value of detail ``name``: ``options[value]()`` for a static config value (only
    that one is computed); for ``"switch"``, every option computed and the run's selected
    (:attr:`StackParams.detail_ids`), so each element gets exactly its static result."""
    if getattr(cfg, name) != "switch":
        return options[getattr(cfg, name)]()
    values = list(options)
    out = options[values[-1]]()
    for value in reversed(values[:-1]):
        out = _select(detail_is(p, cfg, name, value), options[value](), out)
    return out


def _s_at_time(tq, t, s):
    """Arc length reached at times ``tq`` along a plan with increasing node times ``t``:
    ``s(t) = s_0 + sum_i clip((t - t_i) / (t_{i+1} - t_i), 0, 1) (s_{i+1} - s_i)`` (clamped
    at the ends; gather-free, like :func:`rrjax.components.speed.on_grid`)."""
    dt = t[1:] - t[:-1]
    ok = dt > 0
    frac = safe_div(tq[..., None] - t[:-1], dt, ok, (tq[..., None] >= t[1:]).astype(t.dtype))
    return s[0] + jnp.sum(jnp.clip(frac, 0.0, 1.0) * (s[1:] - s[:-1]), axis=-1)


def _each(cfg: StackConfig, slot: str, p: StackParams | None = None) -> list:
    """``[(name, component, own parameters)]`` for every candidate the config's ``slot`` runs
    (one, or a switch's), in id order; the parameters from ``p`` (None without it)."""
    return [(n, registry.component(slot, n),
             None if p is None else p.components.get(component_key(slot, n)))
            for n in candidates(getattr(cfg, slot), slot)]


def _track(ref: Reference, p: StackParams, cfg: StackConfig, est, s_est, s_grid) -> TrackOut:
    """The path tracker's horizon and steering (:mod:`rrjax.components.tracker`): the
    config's tracker, or every candidate of a switch and the run's own selected
    (:attr:`StackParams.controller_id`, the registry's id). Where no candidate steers by its
    own law the steering is read off the selected horizon (the paper's PP and CL)."""
    each = _each(cfg, "controller", p)
    outs = [c.track(TrackContext(ref, p, cfg, est, s_est, s_grid, own)) for _, c, own in each]
    if len(outs) == 1:
        return outs[0]
    if any(o.steer is not None for o in outs):
        outs = [o if o.steer is not None else
                o._replace(steer=kinematic_angle(p, cfg, o.horizon, est.v)) for o in outs]
    return _select_by(p, "controller", [n for n, _, _ in each], outs)


def _select_by(p: StackParams, slot: str, names: tuple, outs: list):
    """The run's own of ``outs`` (one per candidate ``names`` of ``slot``), selected by its
    id (``controller_id``, ``steering_id``, ``velocity_id``: the registry's index)."""
    if len(outs) == 1:
        return outs[0]
    ids = {"controller": p.controller_id, "steering": p.steering_id, "velocity": p.velocity_id}
    out = outs[-1]
    for name, o in zip(reversed(names[:-1]), reversed(outs[:-1])):
        out = _select(ids[slot] == registry.index(slot, name), o, out)
    return out


def replans(cfg: StackConfig) -> bool:
    """Whether the config's speed source plans online (any of a switch's candidates does):
    then the plan is made every ``replan_every`` ticks and held in between."""
    return any(c.replans for _, c, _ in _each(cfg, "velocity"))


def _plan(ref: Reference, p: StackParams, cfg: StackConfig, est, s_est, hor,
          v_start=None) -> Plan:
    """The velocity plan over the horizon: the config's speed source
    (:mod:`rrjax.components.speed`; the paper's: :mod:`rrjax.stack.speed`), or every
    candidate of a switch and the run's own selected (:attr:`StackParams.velocity_id`)."""
    detail = lambda name, options: _by_detail(p, cfg, name, options)
    each = _each(cfg, "velocity", p)
    outs = [c.plan(PlanContext(ref, p, cfg, est, s_est, hor, v_start, own, detail))
            for _, c, own in each]
    return _select_by(p, "velocity", [n for n, _, _ in each], outs)


def _windows(plan: Plan, cfg: StackConfig, t0):
    """MS-NN windows at ``t0 + j Ts`` along the plan, and the speed command time."""
    w = cfg.msnn.w
    tj = t0 + cfg.msnn.ts * jnp.arange(w + 1, dtype=plan.s.dtype)
    h = cfg.horizon_m / (cfg.horizon_nodes - 1)
    sj = _s_at_time(tj, plan.t, plan.s)
    rho = on_grid(sj, h, plan.kappa)
    v = on_grid(sj, h, plan.v)
    ax = on_grid(sj, h, plan.ax)
    return rho, v, rho * v * v, ax


def bound_margins(ref: Reference, fp, vehicle: VehicleParams):
    """``(left, right)``: distances [m] from the car's rectangle (length x width at the
    heading error) to the left and the right bound, at the foot point."""
    wl, wr = ref.line.bounds_width(fp.s)
    c, s = jnp.abs(jnp.cos(fp.heading_error)), jnp.abs(jnp.sin(fp.heading_error))
    half = 0.5 * vehicle.length * s + 0.5 * vehicle.width * c
    return wl - (fp.n + half), wr - (half - fp.n)


def bound_margin(ref: Reference, fp, vehicle: VehicleParams):
    """Distance [m] from the car's rectangle to the nearer bound (:func:`bound_margins`);
    negative once a corner is outside (the crash test)."""
    return jnp.minimum(*bound_margins(ref, fp, vehicle))


def _empty_laps(n_laps, dtype):
    z = jnp.zeros((n_laps + 1,), dtype)
    return LapStats(z, z, z, z, z, z, z, z, z, z, z, z)


def init_state(ref: Reference, p: StackParams, cfg: StackConfig, key, s0=0.0, v0=None,
               n0=0.0) -> LoopState:
    """The car on the raceline at ``s0`` (offset ``n0`` to the left), heading along it, at
    the profile's speed there (a flying start) unless ``v0`` is given."""
    dtype = ref.line.s.dtype
    s0 = jnp.asarray(s0, dtype)
    pt = ref.line.evaluate(s0)
    # a flying start at a speed the car can have (never above its top speed)
    v = ref.speed(s0) * p.speed_scale if v0 is None else jnp.asarray(v0, dtype)
    v = jnp.minimum(v, p.vehicle.v_max).astype(dtype)
    x = pt.x - n0 * jnp.sin(pt.psi)
    y = pt.y + n0 * jnp.cos(pt.psi)
    ps = plant.init(p.vehicle, jnp.stack([x, y, pt.psi, v]).astype(dtype), cfg.vehicle)
    delta0 = jnp.arctan(pt.kappa * p.vehicle.wheelbase).astype(dtype)
    # a flying start: yaw rate of the line, steering (and the commands in its dead-time
    # buffer) already at the kinematic angle, the speed loop already delivering nothing
    ps = plant.with_steering(ps, delta0, cfg.vehicle)
    ps = ps.replace(q=ps.q.at[5].set(v * pt.kappa),
                    steer_buffer=jnp.full_like(ps.steer_buffer, delta0),
                    imu=jnp.stack([jnp.zeros((), dtype), v * v * pt.kappa]))
    ps = ps.replace(sensor_buffer=jnp.broadcast_to(plant.truth(ps), ps.sensor_buffer.shape))
    n = cfg.horizon_nodes
    zero = jnp.zeros((), dtype)
    plan0 = Plan(jnp.zeros((n,), dtype), jnp.zeros((n,), dtype), jnp.zeros((n,), dtype),
                 jnp.zeros((n,), dtype), jnp.linspace(0.0, 1.0, n, dtype=dtype))
    return LoopState(plant=ps, s_est=s0, s_true=s0, progress=zero, steer_prev=ps.delta,
                     speed_prev=v, late=jnp.stack([ps.delta, v]),
                     pending=jnp.asarray(0, jnp.int32),
                     steer_lp=lowpass_init(ps.delta, STEER_LP_HZ, cfg.dt),
                     plan=plan0, plan_age=jnp.asarray(10 ** 6, jnp.int32),
                     tick=jnp.asarray(0, jnp.int32), crashed=jnp.asarray(False),
                     crash_time=jnp.asarray(-1.0, dtype),
                     crash_reason=jnp.asarray(0, jnp.int32), key=key,
                     laps=_empty_laps(cfg.n_laps, dtype), barrier=zero, dev2=zero)


class TickLog(NamedTuple):
    """One tick: truth (t, x, y, v, n = deviation from the raceline, ax, ay, crashed), the
    commands, the offline reference speed, what the stack measured (``est_*``) and the
    steering angle the servo reached (``delta``, what a servo-feedback sensor reads)."""

    t: jax.Array
    x: jax.Array
    y: jax.Array
    psi: jax.Array
    v: jax.Array
    n: jax.Array
    steer: jax.Array
    v_cmd: jax.Array
    ax: jax.Array
    ay: jax.Array
    v_ref: jax.Array
    crashed: jax.Array
    est_x: jax.Array
    est_y: jax.Array
    est_psi: jax.Array
    est_v: jax.Array
    est_r: jax.Array
    est_ax: jax.Array
    est_ay: jax.Array
    delta: jax.Array            # the steering angle the servo reached (true) [rad]


def tick(ref: Reference, p: StackParams, cfg: StackConfig, st: LoopState,
         replan: bool = True, command=None):
    """One 150 Hz stack step. Returns ``(new state, TickLog)``.

    ``replan`` (static): plan the velocity afresh (always, for the raceline velocity); False
    holds the last plan and reads it ``age * dt`` seconds on (the car has moved along it).
    ``command``: ``(steer, speed) -> (steer, speed)``, applied to the stack's commands before
    they are delivered (an agent's residual or its own command, :mod:`rrjax.env`).
    """
    dtype = ref.line.s.dtype
    dt = cfg.dt
    with jax.named_scope("estimate"):
        key, k_obs = jax.random.split(st.key)
        est = plant.observe(p.vehicle, st.plant, k_obs, cfg.vehicle)
        v_est = jnp.maximum(est.v, 0.0)
    with jax.named_scope("project"):
        fe = ref.line.project_near(est.x, est.y, st.s_est + v_est * dt, est.psi)
    with jax.named_scope("track"):
        s_grid = _horizon_grid(cfg, dtype)
        tracked = _track(ref, p, cfg, est, fe.s, s_grid)
        hor = tracked.horizon

    # velocity plan (re-planned every k ticks; held and advanced in between)
    with jax.named_scope("velocity"):
        if replan or not replans(cfg):
            v_start = None
            if cfg.fbga_start != "measured" and replans(cfg):
                # the previous plan read where the car is now (the first plan: measured)
                t_now = (st.plan_age + 1).astype(dtype) * dt
                h = cfg.horizon_m / (cfg.horizon_nodes - 1)
                v_prev = on_grid(_s_at_time(t_now, st.plan.t, st.plan.s), h, st.plan.v)
                fresh = ((st.plan_age < 10 ** 5) & (t_now < st.plan.t[-1])
                         & detail_is(p, cfg, "fbga_start", "plan"))
                v_start = jnp.where(fresh, v_prev, jnp.maximum(est.v, 0.0))
            plan = _plan(ref, p, cfg, est, fe.s, hor, v_start)
            age, t0 = jnp.asarray(0, jnp.int32), jnp.zeros((), dtype)
        else:
            plan, age = st.plan, st.plan_age + 1
            t0 = age.astype(dtype) * dt          # the held plan is read t0 seconds on
    with jax.named_scope("steer"):
        steer = _steer(p, cfg, plan, tracked, t0, v_est)
    with jax.named_scope("speed_command"):
        s_cmd = _s_at_time(t0 + _speed_lead(p, cfg), plan.t, plan.s)
        h_grid = cfg.horizon_m / (cfg.horizon_nodes - 1)
        v_cmd = on_grid(s_cmd, h_grid, plan.v)
        if cfg.speed_command == "preview+ff":
            v_cmd = v_cmd + p.speed_ff * on_grid(s_cmd, h_grid, plan.ax)
    if command is not None:
        steer, v_cmd = command(steer, v_cmd)
    late, pending = st.late, st.pending
    if cfg.vehicle.overruns:
        with jax.named_scope("deliver"):
            c = compute_time(p, cfg, jax.random.fold_in(k_obs, 1), replan)
            steer, v_cmd, late, pending = _deliver(st, steer, v_cmd, c, cfg)
    with jax.named_scope("plant"):
        new_plant = plant.step(p.vehicle, st.plant, plant.Command(steer, v_cmd), None,
                               cfg.vehicle)
    with jax.named_scope("account"):
        new, log = _account(ref, p, cfg, st, new_plant, fe, key, plan, age, steer, v_cmd, est)
    return new.replace(late=late, pending=pending), log


def _horizon_grid(cfg: StackConfig, dtype):
    """The horizon's arc lengths, the same every tick. Where FBGA's passes are unrolled fully
    they are a constant of the program: traced, they and FBGA's segment lengths are kernels
    of every tick (on an H100 at batch 4096 with the scatters of ``numerics.set_index``:
    68 -> 60 launches a tick, 0.29 -> 0.25 ms). Where the passes are loops the grid stays
    traced: XLA sinks a constant into the loops' bodies, and there it splits their fusions
    (FBGA unrolled by 10: 132 -> 200 launches, 0.39 -> 0.45 ms; benchmarks/RESULTS.md)."""
    grid = lambda: jnp.linspace(0.0, cfg.horizon_m, cfg.horizon_nodes, dtype=dtype)
    unrolled = fbga_unrolled(cfg) >= cfg.horizon_nodes - 1
    if not (unrolled and "fbga" in candidates(cfg.velocity, "velocity")):
        return grid()           # as measured: only the unrolled FBGA's tick takes the constant
    with jax.ensure_compile_time_eval():
        return grid()


def _speed_lead(p: StackParams, cfg: StackConfig):
    """How far ahead along the plan the speed command reads [s]: ``speed_preview``, except
    for an offline profile with ``raceline_speed = "position"`` (read at the car: 0)."""
    each = _each(cfg, "velocity")
    offline = [n for n, c, _ in each if c.offline]
    if cfg.raceline_speed == "preview" or not offline:
        return p.speed_preview
    at_car = jnp.asarray(detail_is(p, cfg, "raceline_speed", "position"))  # traced if "switch"
    if len(each) == 1:
        return jnp.where(at_car, 0.0, p.speed_preview)
    on_offline = functools.reduce(jnp.logical_or, [
        p.velocity_id == registry.index("velocity", n) for n in offline])
    return jnp.where(on_offline & at_car, 0.0, p.speed_preview)


def compute_time(p: StackParams, cfg: StackConfig, key, replan: bool = True):
    """One tick's compute time on the car's computer [s]: the modules the stack runs, each
    log-normal with its mean (``VehicleParams.compute_*``) and the common spread, drawn
    independently (FBGA only on a re-planning tick)."""
    veh = p.vehicle
    dtype = veh.compute_track.dtype
    ids = {"controller": p.controller_id, "steering": p.steering_id, "velocity": p.velocity_id}

    def share(slot, choice):    # 1 where the stack runs ``choice`` in ``slot`` (traced)
        val = getattr(cfg, slot)
        if not isinstance(val, str) or val == "switch":
            return (ids[slot] == registry.index(slot, choice)).astype(dtype)
        return jnp.asarray(float(val == choice), dtype)

    trackers = _each(cfg, "controller", p)
    track_means = [(n, c.compute_means(veh, own)) for n, c, own in trackers]
    if len(track_means) == 1:
        track = track_means[0][1][0]
    else:
        track = sum(share("controller", n) * m[0] for n, m in track_means)
    fbga = sum(share("controller", n) * m[1] for n, m in track_means)
    plan = sum(share("velocity", n) * c.compute_mean(veh, fbga, own)
               for n, c, own in _each(cfg, "velocity", p))
    steer = sum(share("steering", n) * c.compute_mean(veh, own)
                for n, c, own in _each(cfg, "steering", p))
    means = jnp.stack([track, plan * (1.0 if replan else 0.0), steer])
    z = jax.random.normal(key, (3,), means.dtype)
    sig = veh.compute_spread
    return jnp.sum(means * jnp.exp(sig * z - 0.5 * sig * sig))


def _deliver(st: LoopState, steer, v_cmd, c, cfg: StackConfig):
    """The commands the car receives this tick, given the tick's compute time ``c``.

    The paper (Sec. V-D): "In rare overruns, the last control inputs are held; if the
    execution exceeds a 10 ms timeout, the system skips to the next control cycle". At
    150 Hz: ``c <= dt`` sends this tick's commands; ``dt < c <= timeout`` holds the last
    ones and sends these at the next tick, whose own computation the busy computer never
    starts; past the timeout this computation is dropped, the last commands are held for
    this tick and the next (the loop resumes at the cycle after the timeout). A tick after
    an overrun draws no compute time of its own; the simulated stack's own state (foot
    point, plan) still advances on it. Returns ``(steer, speed, late, pending)``.
    """
    dt, timeout = cfg.dt, cfg.vehicle.compute_timeout
    held = jnp.stack([st.steer_prev, st.speed_prev])
    fresh = jnp.stack([steer, v_cmd])
    computes = st.pending == 0
    on_time = c <= dt
    sent = jnp.where(st.pending == 1, st.late,
                     jnp.where(computes & on_time, fresh, held))
    pending = jnp.where(computes & ~on_time, jnp.where(c <= timeout, 1, 2), 0)
    late = jnp.where(computes & ~on_time, fresh, st.late)
    return sent[0], sent[1], late, pending.astype(jnp.int32)


def _steer(p: StackParams, cfg: StackConfig, plan: Plan, tracked: TrackOut, t0, v_est):
    """The steering command: the config's steering law (:mod:`rrjax.components.steering`;
    the paper's, :mod:`rrjax.stack.steering`: ``kinematic``, the tracker's own law or
    ``atan(rho L)`` at the preview, and the MS-NN on the plan's windows), or every candidate
    of a switch and the run's own selected. ``tracked``: the tracker's :class:`TrackOut`, or
    a bare curvature horizon (no steering of its own)."""
    if not isinstance(tracked, TrackOut):
        tracked = TrackOut(tracked)
    hor = tracked.horizon
    plan = plan._replace(kappa=_by_detail(p, cfg, "msnn_curvature", {
        "tracker+raceline": lambda: plan.kappa,
        "tracker": lambda: tracker_only(hor, cfg.horizon_m, cfg.horizon_nodes)}))
    windows = _windows(plan, cfg, t0)
    each = _each(cfg, "steering", p)
    outs = [c.steer(SteerContext(p, cfg, tracked, plan, t0, v_est, windows, own))
            for _, c, own in each]
    return _select_by(p, "steering", [n for n, _, _ in each], outs)


def _account(ref: Reference, p: StackParams, cfg: StackConfig, st: LoopState, new_plant, fe,
             key, plan: Plan, age, steer, v_cmd, est):
    """The true pose on the line, the crash test, lap accounting, the next state and log.

    A tick whose plant state or commands are not finite is a crash (reason ``non_finite``)
    from that tick on: the car is frozen at its last finite state, which the metrics see."""
    dtype = ref.line.s.dtype
    dt = cfg.dt
    bad = ~(jnp.all(jnp.isfinite(new_plant.q)) & jnp.isfinite(new_plant.delta)
            & jnp.isfinite(steer) & jnp.isfinite(v_cmd))
    new_plant = _select(bad, st.plant, new_plant)
    steer = jnp.where(bad, st.steer_prev, steer)
    v_cmd = jnp.where(bad, st.speed_prev, v_cmd)
    q = new_plant.q
    v_true = jnp.hypot(q[3], q[4])
    ft = ref.line.project_near(q[0], q[1], st.s_true + v_true * dt, q[2])
    margin = bound_margin(ref, ft, p.vehicle)
    out = (margin < 0) | bad
    crashed_now = (~st.crashed) & out
    crashed = st.crashed | out
    length = ref.line.length
    ds = jnp.mod(ft.s - st.s_true + 0.5 * length, length) - 0.5 * length
    progress = st.progress + ds
    t_new = (st.tick + 1).astype(dtype) * dt

    # lap accounting (only while running)
    run = ~st.crashed & ~bad
    nl = cfg.n_laps
    lap_old = jnp.floor(st.progress / length)
    lap_new = jnp.floor(progress / length)
    crossed = run & (lap_new > lap_old) & (lap_new >= 1) & (lap_new <= nl)
    frac = jnp.clip((lap_new * length - st.progress) / jnp.where(ds > 1e-9, ds, 1.0), 0.0, 1.0)
    t_cross = jnp.where(crossed, t_new - dt + frac * dt, 0.0)
    idx = jnp.clip(lap_old, 0, nl).astype(jnp.int32)
    rate = (steer - st.steer_prev) / dt
    steer_lp, y_lp = lowpass_step(st.steer_lp, steer, STEER_LP_HZ, dt)
    rate_lp = (y_lp - st.steer_lp[2]) / dt
    v_ref = ref.speed(ft.s) * p.speed_scale
    verr = v_true - v_ref
    L = st.laps
    w = run.astype(dtype)
    ax_t, ay_t = new_plant.imu[0], new_plant.imu[1]
    # one-hot lap bins (cheaper than scatters under vmap)
    bins = jnp.arange(nl + 1)
    hot = (bins == idx).astype(dtype) * w
    add = lambda acc, x: acc + hot * x
    mx = lambda acc, x: jnp.maximum(acc, hot * x)
    settled = (t_new > SPAWN_SETTLE_S).astype(dtype)
    laps = LapStats(
        ticks=add(L.ticks, 1.0), sum_dev=add(L.sum_dev, jnp.abs(ft.n)),
        max_dev=mx(L.max_dev, jnp.abs(ft.n)), sum_rate2=add(L.sum_rate2, rate * rate),
        sum_rate2_lp=add(L.sum_rate2_lp, rate_lp * rate_lp),
        max_v=mx(L.max_v, settled * v_true), max_ax=mx(L.max_ax, settled * jnp.abs(ax_t)),
        max_ay=mx(L.max_ay, settled * jnp.abs(ay_t)), sum_verr=add(L.sum_verr, verr),
        sum_verr2=add(L.sum_verr2, verr * verr), max_verr=mx(L.max_verr, jnp.abs(verr)),
        t_cross=L.t_cross + (bins == jnp.clip(lap_new, 0, nl).astype(jnp.int32)) * t_cross,
    )
    # a crashed car is frozen where it left the track
    keep = (st.crashed if cfg.freeze_on_crash else jnp.asarray(False)) | bad
    barrier = st.barrier + BARRIER_EPS * jax.nn.softplus((BARRIER_BUFFER - margin) / BARRIER_EPS)
    new = LoopState(
        plant=_select(keep, st.plant, new_plant),
        s_est=jnp.where(keep, st.s_est, fe.s), s_true=jnp.where(keep, st.s_true, ft.s),
        progress=jnp.where(keep, st.progress, progress), steer_prev=jnp.where(keep, st.steer_prev, steer),
        speed_prev=jnp.where(keep, st.speed_prev, v_cmd), late=st.late, pending=st.pending,
        steer_lp=jnp.where(keep, st.steer_lp, steer_lp),
        plan=plan, plan_age=age, tick=st.tick + 1, crashed=crashed,
        crash_time=jnp.where(crashed_now, t_new, st.crash_time),
        crash_reason=jnp.where(crashed_now, jnp.where(bad, NON_FINITE, OFF_TRACK),
                               st.crash_reason).astype(jnp.int32), key=key, laps=laps,
        barrier=jnp.where(keep, st.barrier, barrier),
        dev2=jnp.where(keep, st.dev2, st.dev2 + ft.n * ft.n))
    log = TickLog(t_new, q[0], q[1], q[2], v_true, ft.n, steer, v_cmd, ax_t, ay_t, v_ref, crashed,
                  est.x, est.y, est.psi, est.v, est.r, est.ax, est.ay, new_plant.delta)
    return new, log


def rollout(ref: Reference, p: StackParams, cfg: StackConfig, key, n_ticks: int, s0=0.0,
            v0=None, n0=0.0, checkpoint: bool = False):
    """Stack ticks from :func:`init_state`. Returns ``(final LoopState, logs)``; ``logs`` is a
    :class:`TickLog` every ``cfg.log_every`` ticks (``None`` when 0).

    The scan runs over re-planning periods of ``k = cfg.replan_every`` ticks (FBGA once, then
    ``k - 1`` ticks on the held plan: a static structure, so under ``vmap`` the skipped
    re-plans really cost nothing); ``n_ticks`` is rounded up to a multiple of ``k``.
    ``checkpoint``: rematerialise each period in the backward pass (long horizons).
    """
    st = init_state(ref, p, cfg, key, s0, v0, n0)
    k = cfg.replan_every if replans(cfg) else 1
    n_periods = -(-n_ticks // k)
    keep_log = cfg.log_every > 0

    def period(s, _):
        logs = []
        for j in range(k):
            s, lg = tick(ref, p, cfg, s, replan=(j == 0))
            logs.append(lg)
        if not keep_log:
            return s, None
        return s, jax.tree_util.tree_map(lambda *a: jnp.stack(a), *logs)

    if checkpoint:
        period = jax.checkpoint(period)
    final, logs = jax.lax.scan(period, st, None, length=n_periods,
                               unroll=max(1, min(cfg.tick_unroll, n_periods)))
    if not keep_log:
        return final, None
    logs = jax.tree_util.tree_map(lambda a: a.reshape((-1,) + a.shape[2:])[cfg.log_every - 1::
                                                                          cfg.log_every], logs)
    return final, logs


