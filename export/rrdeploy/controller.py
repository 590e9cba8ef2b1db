"""The car-side stack step in numpy: Frenet projection, the path tracker, the speed source
along the horizon, time-sampled references, the steering law (each a registered twin,
:mod:`rrdeploy.twins`), the speed command; with the paper's real-time behaviour and input
guards.

The arithmetic mirrors rrjax's ``rrjax.stack.loop.tick`` (controller part) operation for
operation, so commands agree to float64 rounding on the same estimates.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from rrdeploy import schema
from rrdeploy.bundle import BundleError, load_bundle
from rrdeploy.steering import SteerInputs, on_grid, s_at_time
from rrdeploy.twins import builtins, check_supported

BUDGET_S = 1.0 / 150.0      # the 150 Hz cycle
TIMEOUT_S = 0.010           # past this the cycle is skipped (the paper's loop)
HOLD_LIMIT_S = 0.1          # default: how long a held command may last before the car stops
RESUME_S = 0.1              # after a fail-safe stop: this long of plausible estimates to go on
# plausibility of an estimate against the last accepted one, ``elapsed`` seconds before: a
# heading, speed or position change beyond ``rate * elapsed + slack`` is not a car's motion
YAW_RATE_MAX = 10.0         # [rad/s] (a 1:10 car at 7 m/s on its steering lock: ~9)
YAW_SLACK = 0.3             # [rad]
ACCEL_MAX = 15.0            # [m/s^2]
SPEED_SLACK = 1.0           # [m/s]
POSITION_SLACK = 0.5        # [m]
HEADING_ERROR_MAX = 0.5 * math.pi   # [rad] facing further from the raceline's direction:
#                                     reversed (or spun), not drivable by the tracker
# the runtime's states (Controller.status["state"])
OK, HELD, BRAKING, STOPPED, RESUMING = "ok", "held", "braking", "stopped", "resuming"
# the components this runtime runs, by slot and name: the registered twins (rrdeploy.twins),
# read live (a team's registered twin is supported from then on)
SUPPORTED = builtins()
# the details of the stack this runtime implements (absent from older bundles: these)
DETAILS = {"fbga_curvature": ("tracker+raceline",), "fbga_start": ("measured",),
           "fbga_end": ("free",), "speed_command": ("preview",),
           "msnn_curvature": ("tracker+raceline",), "raceline_speed": ("preview",)}


@dataclass
class Command:
    steer: float            # [rad], within the actuator limit
    speed: float            # [m/s], within [0, v_max]
    diagnostics: dict = field(default_factory=dict)


class Line:
    """The raceline: periodic cubic pieces on uniform knots (rrjax's Track)."""

    def __init__(self, a):
        self.cx, self.cy = a["line_coef_x"].astype(float), a["line_coef_y"].astype(float)
        self.kappa = a["line_kappa"].astype(float)
        self.wl, self.wr = a["line_w_left"].astype(float), a["line_w_right"].astype(float)
        self.length = float(a["line_length"])
        self.n = self.kappa.shape[0]
        self.ds = self.length / self.n
        self.v = a["profile_v"].astype(float)
        self.ax = a["profile_ax"].astype(float)
        self._cxl, self._cyl = self.cx.tolist(), self.cy.tolist()   # scalar fast path

    def _piece1(self, s):
        s = s % self.length
        i = min(max(int(math.floor(s / self.ds)), 0), self.n - 1)
        return i, s - i * self.ds

    def point(self, s):
        """``evaluate`` for one float ``s`` in plain Python arithmetic (the hot path)."""
        i, u = self._piece1(float(s))
        a, b, c, d = self._cxl[i]
        e, f, g, h = self._cyl[i]
        x, y = ((a * u + b) * u + c) * u + d, ((e * u + f) * u + g) * u + h
        dx, dy = (3.0 * a * u + 2.0 * b) * u + c, (3.0 * e * u + 2.0 * f) * u + g
        ddx, ddy = 6.0 * a * u + 2.0 * b, 6.0 * e * u + 2.0 * f
        sp2 = dx * dx + dy * dy
        sp2 = sp2 if sp2 > 1e-12 else 1.0
        return x, y, math.atan2(dy, dx), (dx * ddy - dy * ddx) / (sp2 * math.sqrt(sp2))

    def piece(self, s):
        s = np.mod(s, self.length)
        i = np.clip(np.floor(s / self.ds).astype(np.int64), 0, self.n - 1)
        return i, s - i * self.ds

    @staticmethod
    def _h(c, u):
        return ((c[..., 0] * u + c[..., 1]) * u + c[..., 2]) * u + c[..., 3]

    @staticmethod
    def _d1(c, u):
        return (3.0 * c[..., 0] * u + 2.0 * c[..., 1]) * u + c[..., 2]

    @staticmethod
    def _d2(c, u):
        return 6.0 * c[..., 0] * u + 2.0 * c[..., 1]

    def evaluate(self, s):
        i, u = self.piece(s)
        cx, cy = self.cx[i], self.cy[i]
        x, y = self._h(cx, u), self._h(cy, u)
        dx, dy = self._d1(cx, u), self._d1(cy, u)
        ddx, ddy = self._d2(cx, u), self._d2(cy, u)
        sp2 = dx * dx + dy * dy
        sp2 = np.where(sp2 > 1e-12, sp2, 1.0)
        kappa = (dx * ddy - dy * ddx) / (sp2 * np.sqrt(sp2))
        return x, y, np.arctan2(dy, dx), kappa

    def _lin(self, values, s):
        u = np.mod(s, self.length) / self.ds
        i = np.clip(np.floor(u).astype(np.int64), 0, self.n - 1)
        a = u - i
        return (1 - a) * values[i] + a * values[np.mod(i + 1, self.n)]

    def width(self, s):
        """Left and right bound widths at one ``s`` (the track-limit guard)."""
        u = (float(s) % self.length) / self.ds
        i = min(max(int(math.floor(u)), 0), self.n - 1)
        a, j = u - i, (i + 1) % self.n
        return ((1 - a) * float(self.wl[i]) + a * float(self.wl[j]),
                (1 - a) * float(self.wr[i]) + a * float(self.wr[j]))

    def curvature(self, s):
        i, u = self.piece(s)
        a = u / self.ds
        return (1 - a) * self.kappa[i] + a * self.kappa[np.mod(i + 1, self.n)]

    def newton(self, s, x, y):
        i, u = self._piece1(s)
        a, b, c, d = self._cxl[i]
        e, f_, g, h = self._cyl[i]
        ex, ey = x - (((a * u + b) * u + c) * u + d), y - (((e * u + f_) * u + g) * u + h)
        dx, dy = (3.0 * a * u + 2.0 * b) * u + c, (3.0 * e * u + 2.0 * f_) * u + g
        f = ex * dx + ey * dy
        fp = -(dx * dx + dy * dy) + ex * (6.0 * a * u + 2.0 * b) + ey * (6.0 * e * u + 2.0 * f_)
        fp_safe = fp if fp < -1e-3 else -1.0
        step = min(max(-f / fp_safe, -self.ds), self.ds)
        return s + (step if fp < -1e-3 else 0.0)

    def project_near(self, x, y, s_guess, steps=3):
        s = s_guess
        for _ in range(steps + 1):
            s = self.newton(s, x, y)
        s = float(s % self.length)
        px, py, psi, _ = self.point(s)
        n = -(x - px) * math.sin(psi) + (y - py) * math.cos(psi)
        return s, float(n)

    def project_global(self, x, y):
        """Nearest knot over the whole line, then the local projection."""
        s_k = np.arange(self.n) * self.ds
        px, py = self._h(self.cx, 0.0 * s_k), self._h(self.cy, 0.0 * s_k)
        k = int(np.argmin((px - x) ** 2 + (py - y) ** 2))
        return self.project_near(x, y, k * self.ds)


RESIDUAL_PREVIEW_M = (0.0, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0)   # rrjax.env.PREVIEW_M


def residual_observation(line, speed_scale, s, n, psi, v, r, ax, ay, steer_prev, speed_prev):
    """rrjax.env's Frenet observation (``rrjax.env.FRENET_FIELDS``): offset and heading error
    to the raceline, speed, yaw rate, accelerations, the last commands, the raceline's
    curvature ahead, its speed here and 2 m on, the room to both bounds."""
    head = math.remainder(psi - line.point(s)[2], 2.0 * math.pi)
    kap = [float(line.curvature(s + d)) for d in RESIDUAL_PREVIEW_M]
    v_ref = [speed_scale * float(line._lin(line.v, s + d)) for d in (0.0, 2.0)]
    wl, wr = line.width(s)
    return np.array([n, head, v, r, ax, ay, steer_prev, speed_prev, *kap, *v_ref, wl - n,
                     wr + n], float)


def residual_action(w: dict, obs) -> float:
    """The residual MLP's mean action on ``obs``, clipped to [-1, 1]."""
    x = (obs - w["obs_mean"]) / np.sqrt(w["obs_var"] + 1e-8)
    h = np.tanh(x @ w["w0"] + w["b0"])
    h = np.tanh(h @ w["w1"] + w["b1"])
    return float(np.clip((h @ w["w2"] + w["b2"])[0], -1.0, 1.0))


def _times(s, v):
    ds = np.diff(s)
    vs = v[:-1] + v[1:]
    ok = vs > 1e-3
    dt = np.where(ok, 2.0 * ds / np.where(ok, vs, 1.0), 2.0 * ds / 1e-3)
    return np.concatenate([[0.0], np.cumsum(dt)])


class Controller:
    """``step(estimate, t) -> Command``: one 150 Hz cycle of the exported stack.

    Fail safe: an estimate that is missing, non-finite, frozen (bit for bit the last one),
    implausible against the last accepted one (a heading, speed or position change no car makes
    in the time between them) or facing against the raceline is not used; the last command is
    held for at most ``hold_limit_s`` (default: the bundle's ``stack.hold_limit_s``, else 0.1 s),
    then the speed command brakes to 0 at ``stop_decel`` (default: the envelope's braking limit
    at the current command; for the offline profile, its strongest braking) with the steering
    held, and stays 0 until ``RESUME_S`` of consecutive plausible estimates. ``status`` says
    which state the runtime is in and why.
    """

    def __init__(self, manifest: dict, arrays: dict, hold_limit_s: float | None = None,
                 stop_decel: float | None = None):
        st = manifest["stack"]
        try:
            check_supported(st, "rrdeploy")
        except ValueError as e:
            raise BundleError(str(e)) from None
        for k, allowed in DETAILS.items():
            if st.get(k, allowed[0]) not in allowed:
                raise BundleError(f"stack {k} {st.get(k)!r} is not supported by this rrdeploy "
                                  f"(supported: {allowed})")
        self.stack = st
        self.line = Line(arrays)
        f = lambda name: float(arrays[name])
        self.l_min, self.l_max = f("lookahead_l_min"), f("lookahead_l_max")
        self.v_low, self.v_high = f("lookahead_v_low"), f("lookahead_v_high")
        self.wheelbase, self.delta_max, self.v_top = f("wheelbase"), f("delta_max"), f("v_top")
        self.steer_preview, self.speed_preview = f("steer_preview"), f("speed_preview")
        self.speed_scale = f("speed_scale")
        self.h_m, self.h_n = float(st["horizon_m"]), int(st["horizon_nodes"])
        share = st.get("cl_preview_share")          # absent in older bundles: no extension
        if share is not None and not (isinstance(share, (int, float)) and 0 < share <= 1):
            raise BundleError(f"stack cl_preview_share must be in (0, 1] or null, got {share!r}")
        self.cl_share = None if share is None else float(share)
        self.s_grid = np.linspace(0.0, self.h_m, self.h_n)
        self.h = self.h_m / (self.h_n - 1)
        self.dt = float(st.get("dt", 1.0 / 150.0))
        self.tracker, self.speed, self.steering = (SUPPORTED[k][st[k]] for k in
                                                   ("controller", "velocity", "steering"))
        for k, twin in (("controller", self.tracker), ("velocity", self.speed),
                        ("steering", self.steering)):
            try:
                twin.setup(self, arrays)
            except (KeyError, ValueError) as e:
                raise BundleError(f"bundle {k} {st[k]}: {e}") from None
        self.residual = None
        if st.get("residual") == "mlp":
            self.residual = {k: np.asarray(arrays[f"residual_{k}"], float) for k in
                             ("w0", "b0", "w1", "b1", "w2", "b2", "obs_mean", "obs_var")}
            self.residual_max = float(arrays["residual_max"])
            self.residual_repeat = int(st.get("residual_repeat") or 1)
            n_obs = self.residual["w0"].shape[0]
            if n_obs != len(RESIDUAL_PREVIEW_M) + 12:
                raise BundleError(f"bundle residual: the MLP reads {n_obs} inputs, this "
                                  f"rrdeploy's observation has {len(RESIDUAL_PREVIEW_M) + 12}")
        hold = st.get("hold_limit_s") if hold_limit_s is None else hold_limit_s
        schema.check_stack_field("hold_limit_s", hold, "rrdeploy")
        self.hold_limit_s = HOLD_LIMIT_S if hold is None else float(hold)   # null: default
        if stop_decel is not None and not (math.isfinite(stop_decel) and stop_decel > 0):
            raise ValueError(f"stop_decel must be a deceleration > 0 m/s^2, got {stop_decel!r}")
        self._stop_decel = stop_decel
        self.reset()

    def stop_decel(self, v: float) -> float:
        """The fail-safe braking deceleration [m/s^2, > 0] at speed ``v``."""
        if self._stop_decel is not None:
            return self._stop_decel
        d = self.speed.braking(self, v)
        return d if (math.isfinite(d) and d > 0.1) else 0.1

    @classmethod
    def from_bundle(cls, path, **kw) -> "Controller":
        return cls(*load_bundle(path), **kw)

    def reset(self, s0: float | None = None):
        self.s_est = s0
        self.last = Command(0.0, 0.0, {})
        self.skipped = 0
        self.overruns = 0
        self.cycles = 0
        self.timing = (0.0, 0.0, 0.0)
        self.accepted = None        # (t, x, y, psi, v) of the last accepted estimate
        self.last_raw = None        # the last estimate as given (the frozen-input check)
        self.bad_since = None       # time of the first unusable estimate of a run of them
        self.brake_from = None      # (t, speed) where the fail-safe braking began
        self.state, self.reason, self.since = OK, "", 0.0
        self.good_since = None      # RESUMING: time of the first plausible estimate
        self.t_last = None
        self.residual_cycle, self.residual_value = 0, 0.0

    @property
    def status(self) -> dict:
        """``{"state", "reason", "since"}``: ok, held (an unusable estimate, the last command
        held), braking (held past ``hold_limit_s``: braking to a stop), stopped, resuming."""
        return {"state": self.state, "reason": self.reason, "since": self.since}

    def _set_state(self, state, reason, t):
        if state != self.state:
            self.since = t
        self.state, self.reason = state, reason

    # --------------------------------------------------------------------------- the step
    def compute(self, x, y, psi, v, r, ax, ay):
        """The stack arithmetic (no guards, no timing): ``(steer, speed, info)``."""
        line = self.line
        clock = time.perf_counter
        t0 = clock()
        v_est = max(v, 0.0)
        if self.s_est is None:
            s, n = line.project_global(x, y)
        else:
            s, n = line.project_near(x, y, self.s_est + v_est * self.dt)
        kappa, rho0, steer_own, info = self.tracker.track(self, x, y, psi, v, r, s)
        t1 = clock()
        vh, axh = self.speed.plan(self, s, kappa, v_est)
        th = _times(self.s_grid, vh)
        t2 = clock()
        steer = self.steering.steer(self, SteerInputs(kappa, rho0, steer_own, vh, axh, th, v_est))
        speed = float(on_grid(s_at_time(self.speed_preview, th, self.s_grid), self.h, vh))
        if self.residual is not None:
            if self.residual_cycle % self.residual_repeat == 0:
                obs = residual_observation(line, self.speed_scale, s, n, psi, v, r, ax, ay,
                                           self.last.steer, self.last.speed)
                self.residual_value = self.residual_max * residual_action(self.residual, obs)
            self.residual_cycle += 1
            steer = steer + self.residual_value
        # per-module wall times [s] of this cycle: tracking (projection, look-ahead, PP/CL
        # horizon), velocity (FBGA or the offline profile), steering (MS-NN or kinematic)
        self.timing = (t1 - t0, t2 - t1, clock() - t2)
        return steer, speed, {"s": s, "n": n, **info}

    def _clock(self, t):
        """The cycle's time [s]: ``t`` if given (a monotonic clock: never moves back), else
        ``cycles * dt`` (each call one cycle)."""
        now = self.cycles * self.dt if t is None else float(t)
        if not math.isfinite(now):
            now = self.cycles * self.dt if self.t_last is None else self.t_last + self.dt
        if self.t_last is not None and now < self.t_last:
            now = self.t_last
        self.t_last = now
        return now

    def _unusable(self, vals, now):
        """Why an estimate cannot be used (``""``: it can); a finite one is remembered for
        the next cycle's frozen-input check."""
        if vals is None:
            return "no estimate"
        if len(vals) != 7 or not all(math.isfinite(a) for a in vals):
            return "non-finite or malformed estimate"
        prev, self.last_raw = self.last_raw, vals       # the frozen-input check's memory
        if max(abs(a) for a in vals) > 1e5:
            return "implausible estimate (|value| > 1e5)"
        if prev is not None and vals == prev:
            return "frozen estimate (the same as the last one)"
        x, y, psi, v = vals[:4]
        if self.accepted is not None:
            t0, x0, y0, psi0, v0 = self.accepted
            e = max(now - t0, 0.0)
            dpsi = abs(math.remainder(psi - psi0, 2.0 * math.pi))
            if dpsi > YAW_RATE_MAX * e + YAW_SLACK:
                return f"implausible heading change ({dpsi:.2f} rad in {e:.3f} s)"
            if abs(v - v0) > ACCEL_MAX * e + SPEED_SLACK:
                return f"implausible speed change ({v0:.2f} -> {v:.2f} m/s in {e:.3f} s)"
            d = math.hypot(x - x0, y - y0)
            if d > (self.v_top + SPEED_SLACK) * e + POSITION_SLACK:
                return f"implausible position jump ({d:.2f} m in {e:.3f} s)"
        return ""

    def step(self, estimate, t: float | None = None) -> Command:
        """One cycle. ``estimate``: ``(x, y, psi, v, r, ax, ay)`` (sequence or mapping), or
        ``None`` for a cycle in which no estimate came (the ROS 2 node's watchdog). ``t``: the
        cycle's time [s] on a monotonic clock (default: ``cycles * dt``).

        Guards: an unusable estimate (see the class) holds the last command, for at most
        ``hold_limit_s``, then brakes to a stop; a pose far from the last foot point (a stale
        start) re-projects globally; negative speeds count as 0. Outputs are clipped to the
        actuator limits. Real time: a cycle longer than the 150 Hz budget holds the last
        command (``overrun``); past 10 ms it is also counted as skipped.
        """
        t0 = time.perf_counter()
        self.cycles += 1
        now = self._clock(t)
        keys = ("x", "y", "psi", "v", "r", "ax", "ay")
        vals = None
        if estimate is not None:
            try:
                vals = [float(estimate[k]) for k in keys] if isinstance(estimate, dict) else \
                    [float(a) for a in estimate]
            except (TypeError, ValueError, KeyError):
                vals = [math.nan] * 7
        diag = {"cycle": self.cycles, "t": now, "held": False}
        why = self._unusable(vals, now)
        if why:
            return self._unusable_cycle(diag, why, now)
        x, y, psi, v, r, ax, ay = vals
        if v < 0:
            diag["negative_speed"] = v
        if self.s_est is not None:
            px, py, _, _ = self.line.point(self.s_est)
            if math.hypot(px - x, py - y) > 2.0:       # a stale start: find the car again
                diag["reprojected"] = True
                self.s_est = None
        try:
            steer, speed, info = self.compute(x, y, psi, v, r, ax, ay)
        except (ArithmeticError, ValueError) as e:        # incl. ZeroDivisionError
            return self._unusable_cycle(diag, f"step failed: {e}", now)
        if not (math.isfinite(steer) and math.isfinite(speed)):
            return self._unusable_cycle(diag, "non-finite command", now)
        err = abs(math.remainder(psi - self.line.point(info["s"])[2], 2.0 * math.pi))
        if err > HEADING_ERROR_MAX:
            self.s_est = None
            return self._unusable_cycle(
                diag, f"heading {err:.2f} rad off the raceline's direction (reversed or spun)",
                now)
        self.s_est = info["s"]
        self.accepted = (now, x, y, psi, v)
        self.bad_since = None
        if self.state in (BRAKING, STOPPED, RESUMING):
            if self.state != RESUMING:
                self.good_since = now
                self._set_state(RESUMING, "plausible estimates again", now)
            if now - self.good_since < RESUME_S:
                return self._stopped_cycle(diag)
        self.brake_from = None
        self._set_state(OK, "", now)
        off = abs(info["n"])
        wl, wr = self.line.width(info["s"])
        if info["n"] > wl or -info["n"] > wr:
            diag["off_track"] = True
            speed = 0.0
        diag.update(info, deviation_m=off)
        cmd = self._command(steer, speed, diag)
        elapsed = time.perf_counter() - t0
        diag["compute_ms"] = 1e3 * elapsed
        if elapsed > BUDGET_S:
            self.overruns += 1
            diag["overrun"] = True
            if elapsed > TIMEOUT_S:
                self.skipped += 1
                diag["skipped"] = True
            return self._hold(diag)
        self.last = cmd
        return cmd

    def _command(self, steer, speed, diag):
        """A command within the actuator limits (NaN limits or commands give 0)."""
        lim = self.delta_max if self.delta_max > 0 else 0.0
        steer = float(np.clip(steer, -lim, lim)) if math.isfinite(steer) else 0.0
        speed = float(np.clip(speed, 0.0, self.v_top)) if math.isfinite(speed) else 0.0
        diag["status"] = self.state
        return Command(steer, speed, diag)

    def _unusable_cycle(self, diag, why, now):
        """A cycle without a usable estimate: hold, then brake, then stay stopped."""
        diag["reason"] = why
        if self.bad_since is None:
            self.bad_since = now
        self.good_since = None
        if self.state in (STOPPED, RESUMING):
            if self.state == RESUMING or not self.reason:
                self._set_state(STOPPED, f"stopped, unusable estimates ({why})", now)
            return self._stopped_cycle(diag)
        if now - self.bad_since < self.hold_limit_s and self.state != BRAKING:
            self._set_state(HELD, why, now)
            return self._hold(diag)
        if self.brake_from is None:                 # the hold limit is reached: brake
            self.brake_from = (self.bad_since + self.hold_limit_s, self.last.speed)
        t_b, v_b = self.brake_from
        speed = max(v_b - self.stop_decel(v_b) * max(now - t_b, 0.0), 0.0)
        if speed > 0.0:
            self._set_state(BRAKING, f"held for {now - self.bad_since:.3f} s > "
                            f"{self.hold_limit_s:g} s: braking to a stop ({why})", now)
        else:
            self._set_state(STOPPED, f"stopped after {now - self.bad_since:.3f} s of unusable "
                            f"estimates ({why})", now)
        diag.update(held=True, braking=speed > 0.0, stopped=speed == 0.0, reason=self.reason)
        self.last = self._command(self.last.steer, speed, diag)
        return self.last

    def _stopped_cycle(self, diag):
        diag.update(held=True, stopped=True, reason=self.reason)
        self.last = self._command(self.last.steer, 0.0, diag)
        return self.last

    def _hold(self, diag):
        diag["held"] = True
        return self._command(self.last.steer, self.last.speed, diag)
