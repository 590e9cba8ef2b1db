"""Feasible means it laps: a raceline checked by driving it, and re-solved where the car
could not hold it.

The OCP's line keeps the car's side ``safety_margin`` (5 cm) from the bounds, room for the
closed loop's path deviations. A tracker may need more in places: Pure Pursuit cuts a tight
hairpin's inside by about ``l_d^2 kappa / 2`` (10 cm at ForzaETH's JFR_racingv5 bottom
hairpin, where its raceline passes a wall's tip), and the car's rectangle turns out with the
heading error. :func:`drivable_reference` drives the line on the car (the given stack, two
laps from a flying start, as ``rrjax simulate`` does), reads the car's margin to the bounds at
every tick (:func:`rrjax.stack.loop.bound_margins`, the crash test's rectangle). If the car crashed, each
side of the track is narrowed where the car's margin on that side fell below :data:`BUFFER`,
so far that the OCP must put the line the shortfall further from that bound than it was
(spread over :data:`SPREAD_M` of the track: the deviation builds up over the corner; cut
from where the line ran, not from the width: a line held at a hairpin's fold clip moves
too), and the
line is solved and driven again, until the car laps keeping half the buffer, at most
:data:`MAX_TRIES` times (the last line that lapped is kept). The returned reference's widths are measured
to the *original* bounds (the crash test is unchanged); a line that laps at the first try is
returned as solved, bit for bit.
"""

from __future__ import annotations

import dataclasses

import numpy as np

BUFFER = 0.02      # [m] the car's margin to the bounds the check asks for, where it crashed
SPREAD_M = 0.75    # [m] a shortfall narrows the track this far either side of where it was
MAX_TRIES = 4      # re-solves after the first line


@dataclasses.dataclass
class DriveCheck:
    """One drive of a line: crashed (and where: ``s`` on the centre line [m], x, y), the
    car's smallest margin to the bounds [m], and the narrowing of each side of the track (from
    its own widths, on its knots) that moves the line where the car keeps :data:`BUFFER` [m]."""

    crashed: bool
    crash_s: float | None
    crash_xy: tuple | None
    min_margin_m: float
    need_left: np.ndarray
    need_right: np.ndarray


def drive_check(track, ref, vehicle, log: dict, crashed: bool, line_margin: float) -> DriveCheck:
    """What one run (its every-tick ``log``) says about the line ``ref`` on ``track``.

    Where the car's margin to a bound fell short of :data:`BUFFER`, the line must run that
    much further from the bound than it does: the track's width on that side is to be cut to
    where the OCP (keeping the car's centre ``line_margin`` plus its footprint in the turn from
    the bound) puts the line there. ``need_*``: that cut from the track's own widths, at its
    knots (0 where nothing fell short)."""
    import jax.numpy as jnp

    from rrjax.raceline.pipeline import footprint_coefficient
    from rrjax.stack.loop import bound_margins

    x, y, psi = (jnp.asarray(log[k], jnp.float64) for k in ("x", "y", "psi"))
    line = ref.line
    fp = line.project(x, y, psi)
    wl, wr = (np.asarray(a, float) for a in line.bounds_width(fp.s))
    m_left, m_right = (np.asarray(m, float) for m in bound_margins(ref, fp, vehicle))
    ok = np.isfinite(m_left) & np.isfinite(m_right)
    j = int(np.argmax(np.asarray(log["crashed"]))) if crashed else None
    if crashed:                          # the ticks up to the crash (the car is frozen after)
        ok[j + 1:] = False
    held = line_margin + footprint_coefficient(vehicle) * \
        np.abs(np.asarray(line.curvature(fp.s), float))
    on = np.asarray(track.project(x, y).s, float)
    knots = np.asarray(track.s, float)
    need = []
    for m, w_line in ((m_left, wl), (m_right, wr)):
        short = np.where(ok, BUFFER - m, 0.0)
        k = np.zeros_like(knots)
        hit = short > 0
        if hit.any():
            cut = w_line[hit] + short[hit] - held[hit]      # the line that far from the bound
            d = np.abs(knots[:, None] - on[hit][None, :])
            d = np.minimum(d, float(track.length) - d)
            k = np.max(np.where(d <= SPREAD_M, np.maximum(cut, 0.0)[None, :], 0.0), axis=1)
        need.append(k)
    margin = np.minimum(m_left, m_right)
    return DriveCheck(bool(crashed), None if j is None else float(on[j]),
                      None if j is None else (float(x[j]), float(y[j])),
                      float(np.min(margin[ok])) if ok.any() else float("nan"), *need)


def _widths_to(track, ref, extra_left, extra_right):
    """``ref`` with its line's widths measured to ``track``'s bounds again (the line was
    solved on ``track`` narrowed by ``extra_*``: they are added back where the line runs)."""
    import jax.numpy as jnp

    from rrjax.stack.reference import Reference

    line = ref.line
    on = np.asarray(track.project(line.x, line.y).s, float)
    per = float(track.length)
    knots = np.asarray(track.s, float)
    el = np.interp(on, knots, extra_left, period=per)
    er = np.interp(on, knots, extra_right, period=per)
    out = line.with_widths(np.asarray(line.w_left, float) + el,
                           np.asarray(line.w_right, float) + er)
    return Reference(out, ref.v, ref.ax, jnp.asarray(ref.lap_time))


def drivable_reference(track, env, *, stack="pp-kinematic-fbga", preset="paper", plant=None,
                       msnn=None, laps: int = 2, v_max=None, n_knots=None, solve=None,
                       line_margin=None, progress=None):
    """``(reference, report, solved)``: the raceline of ``env`` on ``track`` for ``preset``'s
    car, driven by ``stack`` (``laps`` laps, as ``rrjax simulate`` drives; ``plant``, ``msnn``
    ``v_max`` as in :func:`rrjax.scenario.build`) and re-solved on a track narrowed where the car's
    margin fell short until it laps (module docstring). ``solve(track) -> (Reference, x)``
    solves a line (default: :func:`rrjax.scenario.reference` with the car's limits, ``x``
    None) keeping the car's centre ``line_margin`` from the bounds (default the references':
    half the car's width plus :data:`rrjax.stack.reference.SAFETY_MARGIN`); ``solved`` is the
    ``x`` of the returned line. ``report``: the tries (crash, where,
    smallest margin, narrowing), whether the returned line laps (``laps``) and whether it is
    the first line (``resolved`` False)."""
    from rrjax.dynamics import preset as vehicle_preset
    from rrjax.stack.drive import run_scenario
    from rrjax.scenario.build import build
    from rrjax.scenario.resolve import reference, resolve_track

    say = progress or (lambda msg: None)
    track = resolve_track(track)
    vp, _ = vehicle_preset(preset)
    if solve is None:
        solve = lambda tr: (reference(tr, env, n_knots=n_knots, vehicle=vp), None)
    if line_margin is None:
        from rrjax.stack.reference import SAFETY_MARGIN

        line_margin = 0.5 * float(vp.width) + SAFETY_MARGIN
    knots = np.asarray(track.s)
    extra_l, extra_r = np.zeros_like(knots, dtype=float), np.zeros_like(knots, dtype=float)
    tries, solved, best = [], track, None
    for attempt in range(MAX_TRIES + 1):
        base, payload = solve(solved)
        ref = base if attempt == 0 else _widths_to(track, base, extra_l, extra_r)
        sc = build(ref=ref, stack=stack, ggv=env, preset=preset, plant=plant, msnn=msnn,
                   laps=laps, v_max=v_max, log_every=1)
        res = run_scenario(sc)
        chk = drive_check(track, ref, vp, res.log, res.crashed, line_margin)
        name = sc.stacks[0].name
        tries.append({"try": attempt, "crashed": chk.crashed, "crash_s_m": chk.crash_s,
                      "crash_xy_m": chk.crash_xy, "min_margin_m": chk.min_margin_m,
                      "narrowed_max_m": float(max(extra_l.max(), extra_r.max())),
                      "lap_time_s": float(ref.lap_time)})
        if chk.crashed:
            say(f"  drive check ({name}, {laps} laps): crashed at s = {chk.crash_s:.2f} m "
                f"({chk.crash_xy[0]:.2f}, {chk.crash_xy[1]:.2f}) m; solving again with the "
                f"track narrowed by up to "
                f"{100 * max(chk.need_left.max(), chk.need_right.max()):.1f} cm there")
        else:
            say(f"  drive check ({name}, {laps} laps): laps, smallest margin "
                f"{100 * chk.min_margin_m:.1f} cm")
            best = (ref, payload, attempt)
            # the OCP's own line that laps is kept as it is; a re-solved one until the car
            # keeps half the buffer
            if attempt == 0 or chk.min_margin_m >= 0.5 * BUFFER:
                break
        if attempt == MAX_TRIES:
            break
        extra_l = np.maximum(extra_l, chk.need_left)
        extra_r = np.maximum(extra_r, chk.need_right)
        solved = track.with_widths(np.asarray(track.w_left, float) - extra_l,
                                   np.asarray(track.w_right, float) - extra_r)
    report = {"stack": name, "laps": best is not None, "tries": tries,
              "resolved": best is not None and best[2] > 0}
    if best is None:
        return ref, report, payload
    return best[0], report, best[1]
