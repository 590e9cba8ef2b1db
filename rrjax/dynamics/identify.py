"""Identify the virtual car from driving logs: the plant fitted by gradient, so that the car the
stack is tuned and benchmarked on is a measured one.

Method (multiple shooting):

* The logs (the driving-log schema of :mod:`rrjax.msnn.logs` with the commanded speed
  ``v_cmd``, optionally the measured steering ``steer_meas``) are resampled to the plant's
  tick. Windows of ``window_s`` start every ``stride_s`` from the *logged* state ``x, y,
  psi, v, r`` (``vy`` from the kinematic relation ``lr r``); before each window the actuator
  states (steering angle, delivered acceleration, speed-loop integrator) are run for
  ``warmup_s`` on the logged commands and the logged speed, with the parameters being fitted.
* Each window is simulated open loop by the plant itself (:func:`rrjax.dynamics.plant.step`:
  the same steering actuator, speed loop and RK4 chassis the closed loop uses), the steering
  commands shifted by the dead time. The residuals are ``x, y, psi, v, r`` against the log,
  each divided by its sensor noise (the preset's, floored).
* The continuous parameters are fitted by Levenberg-Marquardt (optimistix), all windows in
  one ``vmap`` inside one ``jit``; forward-mode Jacobians (few parameters, many residuals).
  Positive parameters live in log space, bounded to a factor :data:`BOUND` of the start,
  through ``tanh``. Standard errors come from the Gauss-Newton Hessian ``J^T J`` at the
  optimum, scaled by the residual variance.
* The steering dead time trades off against the steering lag (both delay the response), so
  it is found on the cost *profile*: a scan over whole ticks at the start values gives a
  first guess, the parameters are fitted at every second tick walking away from it (each
  fit warm-started from its neighbour) until the cost rises, then at the ticks beside the
  profile's minimum; among those three the validation error (the weighted residual of 1-s
  open-loop predictions) chooses. The dead time is a traced integer (a dynamic slice of
  the command sequence), so one compiled fit serves every tick. The sensor delay is the preset's: the logs cannot separate it from the dead time (only their
  sum shifts the steering response).
* The fit's residuals are pseudo-Huber (:data:`ROBUST`): the few windows where the car slides
  out and a prediction diverges must not decide the fit.

Entry point: :func:`identify` (``rrjax identify``); :func:`predict_windows` for any
parameter set; the files and figures in :mod:`rrjax.dynamics.identify_outputs`; steady-state
lookup tables in :mod:`rrjax.dynamics.lut`.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rrjax._xla import program_cache
from rrjax.dynamics import plant
from rrjax.dynamics.vehicle import VehicleConfig, VehicleParams
from rrjax.numerics import dense_jacobian, sqrt0

# name: kind. "log": positive, fitted as log(p / p0); "neg": negative (a_min), as
# log(p / p0) too; "lin": additive (biases, curvature factors), in units of its scale.
PARAMS = {
    "mu": "log", "B_f": "log", "C_f": "log", "D_f": "log", "E_f": "lin", "B_r": "log",
    "C_r": "log", "D_r": "log", "E_r": "lin", "C_Sf": "log", "C_Sr": "log", "Iz": "log",
    "steer_tau": "log", "delta_rate_max": "log", "speed_kp": "log", "speed_ki": "log",
    "accel_tau": "log", "a_max": "log", "a_min": "neg", "gyro_bias": "lin",
}
LIN_SCALE = {"E_f": 0.2, "E_r": 0.2, "gyro_bias": 0.02}
DEFAULT_PARAMS = ("mu", "B_f", "B_r", "steer_tau", "speed_kp", "accel_tau")
BOUND = 10.0              # a positive parameter stays within [p0 / BOUND, p0 * BOUND]
PROFILE_STRIDE = 2        # dead-time profile: ticks between fits before the refinement
ROBUST = 3.0              # pseudo-Huber scale of the fit's residuals [noise units]
RTOL, ATOL = 1e-4, 1e-6    # Levenberg-Marquardt termination (Cauchy: step and residual changes)
# residual scales: the preset's sensor noise, floored (a noiseless preset still weighs the
# five channels sensibly): x, y [m], psi [rad], v [m/s], r [rad/s]
NOISE_FLOOR = (0.005, 0.005, 0.005, 0.02, 0.02)
# identifiability: a parameter is "not identified, kept at the preset" when the predictions do
# not move with it (its Jacobian column below FLAT_REL of the largest), when its standard
# error in the fit's own coordinates exceeds STD_U_MAX (log space: a 1-sigma band wider than a
# factor e), or, for the tyres' peak and shape near it, when the logs' lateral acceleration
# stays below AY_MIN (friction shows only near the limit)
FLAT_REL = 1e-6
STD_U_MAX = 1.0
AY_MIN = 1.0              # [m/s^2]
PEAK_PARAMS = ("mu", "D_f", "E_f", "D_r", "E_r")
AT_BOUND = 0.98           # |tanh(u / log BOUND)| past this: the parameter sits on its bound


@dataclasses.dataclass(frozen=True)
class IdentifySettings:
    params: tuple = DEFAULT_PARAMS
    window_s: float = 0.5          # training windows (multiple shooting)
    stride_s: float = 0.5
    warmup_s: float = 0.5          # actuator warm-up before each window
    val_window_s: float = 1.0      # the validation metric: 1-s open-loop predictions
    val_stride_s: float = 0.1
    max_delay_ticks: int = 16      # dead-time search range [0, max]
    max_steps: int = 20            # Levenberg-Marquardt iterations per fit (warm-started
                                   # fits settle in 15-20; the cost moves < 1e-4 after)

    def __post_init__(self):
        bad = [p for p in self.params if p not in PARAMS]
        if bad or not self.params:
            raise ValueError(f"identify: unknown parameter(s) {bad}; choose from "
                             f"{', '.join(PARAMS)}")
        for k in ("window_s", "stride_s", "val_window_s", "val_stride_s"):
            if not getattr(self, k) > 0:
                raise ValueError(f"identify: {k} must be > 0 s, got {getattr(self, k)}")
        if self.warmup_s < 0 or self.max_delay_ticks < 0 or self.max_steps < 1:
            raise ValueError("identify: warmup_s, max_delay_ticks >= 0 and max_steps >= 1")


class Windows(NamedTuple):
    """Multiple-shooting windows (numpy), ``N`` windows of ``W`` ticks after ``H`` warm-up
    ticks, commands long enough for any dead time up to ``Dmax``."""

    z0: np.ndarray          # (N, 7) logged x, y, psi, v, r, ax, ay at the window start
    steer: np.ndarray       # (N, Dmax + H + W) commanded steering, oldest first
    speed: np.ndarray       # (N, H + W) commanded speed applied at each tick
    v_hist: np.ndarray      # (N, H) logged speed during the warm-up
    a0: np.ndarray          # (N,) logged ax at the start of the warm-up
    target: np.ndarray      # (N, W, 5) logged x, y, psi, v, r after each tick
    delta0: np.ndarray      # (N,) measured steering at the start (NaN: not measured)
    vy0: np.ndarray         # (N,) lateral velocity at the start, from the mocap track [m/s]

    @property
    def size(self) -> int:
        return int(self.z0.shape[0])


# ---------------------------------------------------------------------- input checks
def check_log(log, what: str = "identify") -> None:
    """Raise ``ValueError`` naming file and line for what identification cannot use: no
    ``v_cmd``, a heading in degrees, time gaps."""
    if log.v_cmd is None:
        raise ValueError(f"{log.source}: no v_cmd column (the commanded speed [m/s]); {what} "
                         "needs it to fit the speed loop")
    big = np.flatnonzero(np.abs(log.psi) > math.pi + 0.05)
    if big.size:
        i = int(big[0])
        raise ValueError(f"{log.where(i)}: heading psi = {log.psi[i]:.4g} is outside "
                         "[-pi, pi]: degrees? psi must be in radians")
    dt = np.diff(log.t)
    med = float(np.median(dt))
    gap = np.flatnonzero(dt > 3.0 * med)
    if gap.size:
        i = int(gap[0]) + 1
        raise ValueError(f"{log.where(i)}: time gap of {dt[i - 1]:.4g} s (the log's step is "
                         f"{med:.4g} s); split the log at gaps")


def _on_tick(log, dt: float):
    """The log resampled to the plant tick when its rate differs by more than 1 %."""
    step = float(np.median(np.diff(log.t)))
    return log if abs(step - dt) <= 0.01 * dt else log.resample(dt)


SLIP_HALF_S = 0.05       # half-width of the local line fit that differentiates the mocap track


def body_velocity(log, half_s: float = SLIP_HALF_S):
    """``(vx, vy) (T,)`` [m/s] in the body frame: the slope of a local line fit to the mocap
    positions over +-``half_s`` (noise-robust differentiation), rotated by the heading. The
    lateral velocity is what the logs do not measure and the start of a window needs."""
    t = log.t
    n = t.shape[0]
    k = max(1, int(round(half_s / float(np.median(np.diff(t))))))
    vx_w = np.empty(n)
    vy_w = np.empty(n)
    for i in range(n):
        lo, hi = max(0, i - k), min(n, i + k + 1)
        tt = t[lo:hi] - t[lo:hi].mean()
        den = float(np.sum(tt * tt)) or 1.0
        vx_w[i] = np.sum(tt * (log.x[lo:hi] - log.x[lo:hi].mean())) / den
        vy_w[i] = np.sum(tt * (log.y[lo:hi] - log.y[lo:hi].mean())) / den
    c, s = np.cos(log.psi), np.sin(log.psi)
    return c * vx_w + s * vy_w, -s * vx_w + c * vy_w


def make_windows(logs, config: VehicleConfig, window_s: float, stride_s: float,
                 warmup_s: float, max_delay_ticks: int) -> Windows:
    """Windows from each log (never across logs). Log row ``k`` measures the truth of tick
    ``k - S`` (``S`` the sensor delay); the steering applied at tick ``k`` is the command of
    row ``k - D`` (the dead time), the speed command acts at once."""
    dt, S = config.dt, config.sensor_delay_ticks
    W = max(1, int(round(window_s / dt)))
    H = int(round(warmup_s / dt))
    stride = max(1, int(round(stride_s / dt)))
    Dmax = int(max_delay_ticks)
    parts = {k: [] for k in Windows._fields}
    for log in logs:
        check_log(log)
        lg = _on_tick(log, dt)
        n = lg.t.shape[0]
        first = S + Dmax + H                        # history the first window needs
        last = n - W - 1
        if last < first:
            need = (first + W + 1) * dt
            raise ValueError(f"{log.source}: {log.duration:.3f} s is shorter than one window "
                             f"with its history ({need:.2f} s: {window_s} s window, "
                             f"{warmup_s} s warm-up, {Dmax} ticks of dead-time search)")
        z = np.stack([lg.x, lg.y, lg.psi, lg.v, lg.r, lg.ax, lg.ay], axis=1)
        meas = lg.steer_meas if lg.steer_meas is not None else np.full(n, np.nan)
        _, vy = body_velocity(lg)
        for j in range(first, last + 1, stride):
            b = j - S                               # the tick the window starts at
            parts["z0"].append(z[j])
            parts["steer"].append(lg.steer_cmd[b - Dmax - H:b + W])
            parts["speed"].append(lg.v_cmd[b - H:b + W])
            parts["v_hist"].append(lg.v[j - H:j])
            parts["a0"].append(lg.ax[j - H] if H else lg.ax[j])
            parts["target"].append(z[j + 1:j + W + 1, :5])
            parts["delta0"].append(meas[j])
            parts["vy0"].append(vy[j])
    return Windows(*(np.asarray(parts[k], dtype=float) for k in Windows._fields))


# ---------------------------------------------------------------------- the model
def param_transform(names, p0: VehicleParams):
    """``u -> VehicleParams`` (bounded, log space for positive ones) and its inverse at 0."""
    b = math.log(BOUND)

    def apply(u, base: VehicleParams = p0) -> VehicleParams:
        new = {}
        for i, k in enumerate(names):
            kind, v0 = PARAMS[k], getattr(p0, k)
            if kind == "lin":
                new[k] = v0 + LIN_SCALE[k] * u[i]
            else:
                new[k] = v0 * jnp.exp(b * jnp.tanh(u[i] / b))
        return base.replace(**new)
    return apply


def _window(p: VehicleParams, cfg0: VehicleConfig, H: int, W: int, Dmax: int, delay,
            z0, steer, speed, v_hist, a0, delta0, vy0):
    """Predicted ``x, y, psi, v, r`` (measured, gyro bias included) after each of ``W``
    ticks of one window."""
    dt = cfg0.dt
    # the dead time in whole ticks (traced: one program for every tick)
    cmds = jax.lax.dynamic_slice(steer, (Dmax - jnp.asarray(delay, jnp.int32),), (H + W,))

    def warm(c, k):
        delta, accel, integ = c
        delta = plant.steering_actuator(p, delta, cmds[k], dt)
        accel, integ = plant.speed_loop(p, v_hist[k], accel, integ, speed[k], dt)
        return (delta, accel, integ), None

    zero = jnp.zeros_like(z0[0])
    (delta, accel, integ), _ = jax.lax.scan(warm, (cmds[0], a0, zero), jnp.arange(H))
    delta = jnp.where(jnp.isfinite(delta0), jnp.nan_to_num(delta0), delta)
    r0 = z0[4] - p.gyro_bias
    vx0 = sqrt0(z0[3] * z0[3] - vy0 * vy0)
    st = plant.init(p, jnp.stack([z0[0], z0[1], z0[2], vx0]), cfg0)
    st = st.replace(q=jnp.stack([z0[0], z0[1], z0[2], vx0, vy0, r0]), delta=delta,
                    accel=accel, speed_integral=integ, imu=z0[5:7])

    def body(s, k):
        s = plant.step(p, s, plant.Command(cmds[H + k], speed[H + k]), None, cfg0)
        t = plant.truth(s)
        return s, jnp.stack([t[0], t[1], t[2], t[3], t[4] + p.gyro_bias])

    _, pred = jax.lax.scan(body, st, jnp.arange(W))
    return pred


def _zero_delay(config: VehicleConfig) -> VehicleConfig:
    if config.model == "mjx":
        raise ValueError("identify fits the single-track models (kinematic, linear, mf), "
                         "not the multibody mjx car")
    return dataclasses.replace(config, steer_delay_ticks=0, sensor_delay_ticks=0)


def predict_windows(p: VehicleParams, config: VehicleConfig, win: Windows, delay: int,
                    max_delay_ticks: int, warmup_ticks: int):
    """``(N, W, 5)`` open-loop predictions of every window with plant ``p`` and dead time
    ``delay`` ticks."""
    W = win.target.shape[1]
    f = _predictor(_zero_delay(config), warmup_ticks, W, int(max_delay_ticks))
    return f(p, jnp.asarray(delay), *(jnp.asarray(a) for a in win))


_PREDICTORS: dict = program_cache()


def _predictor(cfg0, H, W, Dmax):
    key = (cfg0, H, W, Dmax)
    if key not in _PREDICTORS:
        def run(p, delay, z0, steer, speed, v_hist, a0, target, delta0, vy0):
            del target
            one = lambda *a: _window(p, cfg0, H, W, Dmax, delay, *a)
            return jax.vmap(one)(z0, steer, speed, v_hist, a0, delta0, vy0)
        _PREDICTORS[key] = jax.jit(run)
    return _PREDICTORS[key]


def _residuals(pred, target, sigma, robust: float | None = None):
    """Residuals in noise units; with ``robust = c`` pseudo-Huber ones (quadratic below ``c``,
    growing like ``sqrt(|r|)`` above), so that the few windows where the car slides out and
    the prediction diverges do not pull the fit."""
    e = pred - target
    e = e.at[..., 2].set(jnp.arctan2(jnp.sin(e[..., 2]), jnp.cos(e[..., 2])))
    r = (e / sigma).reshape(-1)
    if robust is None:
        return r
    c = robust
    return jnp.sign(r) * jnp.sqrt(2.0 * c * c * (jnp.sqrt(1.0 + (r / c) ** 2) - 1.0))


def noise_scales(p: VehicleParams) -> np.ndarray:
    """The residual scale of each channel: the sensor noise, floored (:data:`NOISE_FLOOR`)."""
    raw = np.array([float(p.pos_noise), float(p.pos_noise), float(p.yaw_noise),
                    float(p.speed_noise), float(p.gyro_noise)])
    return np.maximum(raw, np.asarray(NOISE_FLOOR))


class Fit(NamedTuple):
    params: VehicleParams
    u: np.ndarray
    std: dict
    cost: float
    steps: int


def _fitter(cfg0, H, W, Dmax, names, p0, sigma, max_steps):
    """A jitted ``(u0, delay, *windows) -> (u, cost, jac, steps)`` (Levenberg-Marquardt,
    forward-mode Jacobians) at a dead time of ``delay`` ticks (traced: one compiled program
    for every tick)."""
    import optimistix as optx

    apply = param_transform(names, p0)
    sig = jnp.asarray(sigma)

    def resid(u, args):
        delay, z0, steer, speed, v_hist, a0, target, delta0, vy0 = args
        p = apply(u)
        one = lambda *a: _window(p, cfg0, H, W, Dmax, delay, *a)
        pred = jax.vmap(one)(z0, steer, speed, v_hist, a0, delta0, vy0)
        return _residuals(pred, target, sig, ROBUST)

    # the solver sees the residuals with a materialised Jacobian: the windows' scans appear
    # once in the compiled program, not once per use of the linear map (18 s of XLA
    # compilation -> 4 s)
    resid_mat = dense_jacobian(resid)

    solver = optx.LevenbergMarquardt(rtol=RTOL, atol=ATOL)

    @jax.jit
    def run(u0, delay, *args):
        a = (jnp.asarray(delay, jnp.int32), *args)
        sol = optx.least_squares(resid_mat, solver, u0, args=a, max_steps=max_steps,
                                 throw=False, options={"jac": "fwd"})
        r = sol.state.f_info.residual          # at the accepted point, sol.value
        jac = sol.state.f_info.jac.as_matrix()
        return sol.value, jnp.sum(r * r), jac, sol.stats["num_steps"]

    return run, apply


def gauss_newton_cov(jac, cost, n_res: int):
    """Covariance of the fit's own coordinates by the Gauss-Newton Hessian ``J^T J``, scaled
    by the residual variance ``cost / (n_res - n_params)``."""
    jac = np.asarray(jac, float)
    dof = max(n_res - jac.shape[1], 1)
    return float(cost) / dof * np.linalg.pinv(jac.T @ jac)


def std_errors(names, p0, u, cov) -> dict:
    """Standard errors in the parameters' own units from the covariance ``cov`` of the fit's
    coordinates ``u`` (:func:`param_transform` around ``p0``)."""
    b = math.log(BOUND)
    out = {}
    for i, k in enumerate(names):
        su = math.sqrt(max(cov[i, i], 0.0))
        v0 = float(getattr(p0, k))
        if PARAMS[k] == "lin":
            out[k] = LIN_SCALE[k] * su
        else:   # p = p0 exp(b tanh(u / b)): dp/du = p (1 - tanh^2)
            t = math.tanh(float(u[i]) / b)
            out[k] = abs(v0 * math.exp(b * t) * (1 - t * t)) * su
    return out


def _std(names, p0, u, jac, cost, n_res) -> dict:
    """Standard errors by the Gauss-Newton Hessian, in the parameters' own units."""
    return std_errors(names, p0, u, gauss_newton_cov(jac, cost, n_res))


def val_metrics(p, config, win: Windows, delay, Dmax, H) -> dict:
    """1-s open-loop prediction errors over validation windows: RMS position error at the
    horizon (``pos_rmse_1s_m``) and over it, heading, speed and yaw-rate errors at it."""
    pred = np.asarray(predict_windows(p, config, win, delay, Dmax, H))
    e = pred - win.target
    e[..., 2] = np.angle(np.exp(1j * e[..., 2]))
    pos = np.hypot(e[..., 0], e[..., 1])
    r = np.asarray(_residuals(jnp.asarray(pred), jnp.asarray(win.target), noise_scales(p),
                              ROBUST))
    return {"pos_rmse_1s_m": float(np.sqrt(np.mean(pos[:, -1] ** 2))),
            "weighted_rms": float(np.sqrt(np.mean(r ** 2))),
            "pos_rmse_mean_1s_m": float(np.sqrt(np.mean(pos ** 2))),
            "yaw_rmse_1s_rad": float(np.sqrt(np.mean(e[:, -1, 2] ** 2))),
            "speed_rmse_1s_mps": float(np.sqrt(np.mean(e[:, -1, 3] ** 2))),
            "yaw_rate_rmse_1s_radps": float(np.sqrt(np.mean(e[:, -1, 4] ** 2))),
            "windows": int(win.size)}


# ---------------------------------------------------------------------- the job
def hold_out(logs, st: IdentifySettings, say=lambda m: None):
    """``(train, val)`` when no validation logs are given: the last quarter of each log where
    every quarter holds a validation window after its warm-up; else whole logs (every fourth,
    at least one) when there are several; else a ``ValueError`` saying what is needed."""
    need = st.warmup_s + st.val_window_s + st.val_stride_s
    if all(0.25 * lg.duration >= need for lg in logs):
        split = [(lg.slice_time(lg.t[0], lg.t[0] + 0.75 * lg.duration),
                  lg.slice_time(lg.t[0] + 0.75 * lg.duration, lg.t[-1] + 1.0)) for lg in logs]
        say("identify: no validation logs: the last 25 % of each training log is held out")
        return [a for a, _ in split], [b for _, b in split]
    long = [lg for lg in logs if lg.duration >= need]
    if len(logs) >= 2 and long:
        val = long[::4] if len(long) >= 4 else long[-1:]
        keep = [lg for lg in logs if all(lg is not v for v in val)]
        if keep:
            say(f"identify: no validation logs, and the logs are too short to hold out their "
                f"last quarter ({need:.2g} s each needed): {len(val)} of {len(logs)} whole logs "
                "are held out")
            return keep, val
    top = max(logs, key=lambda lg: lg.duration)
    raise ValueError(f"{top.source}: no validation logs (--val) and none can be held out: "
                     f"{len(logs)} log(s) of {top.duration:.2g} s at most, shorter than one "
                     f"window of training plus a validation window of {need:.2g} s (warm-up "
                     f"{st.warmup_s:g} s + {st.val_window_s:g} s); pass --val or more logs")


def identifiability(names, u, jac, cost, n_res, ay_max: float) -> dict:
    """What the data determine: ``not_identified`` (name: why), ``at_bound`` (name: lower or
    upper), the fit's standard errors in its own coordinates (``std_u``) and the Jacobian
    columns' norms relative to the largest (``sensitivity``)."""
    jac = np.asarray(jac, float)
    col = np.linalg.norm(jac, axis=0)
    rel = col / max(float(col.max()), 1e-300)
    std_u = np.sqrt(np.maximum(np.diag(gauss_newton_cov(jac, cost, n_res)), 0.0))
    b = math.log(BOUND)
    out, bound = {}, {}
    for i, k in enumerate(names):
        if k in PEAK_PARAMS and ay_max < AY_MIN:
            out[k] = (f"the logs' lateral acceleration is at most {ay_max:.2g} m/s^2 "
                      f"(< {AY_MIN:g}): the tyres never near their peak")
        elif PARAMS[k] != "lin" and abs(math.tanh(float(u[i]) / b)) > AT_BOUND:
            # pushed to a bound (there dp/du, so its Jacobian column, vanishes): the data
            # want it further, which is information, not a flat direction
            bound[k] = "lower" if u[i] < 0 else "upper"
        elif rel[i] < FLAT_REL:
            out[k] = "the predictions do not move with it (a flat direction of the Jacobian)"
        elif std_u[i] > STD_U_MAX:
            out[k] = (f"its standard error in the fit's coordinates is {std_u[i]:.2g} "
                      f"(> {STD_U_MAX:g}: beyond a factor e)")
    return {"not_identified": out, "at_bound": bound,
            "std_u": {k: float(std_u[i]) for i, k in enumerate(names)},
            "sensitivity": {k: float(rel[i]) for i, k in enumerate(names)},
            "lateral_accel_max": ay_max}


def identify(train_logs, val_logs=None, preset="paper", settings: IdentifySettings =
             IdentifySettings(), progress: bool = True) -> dict:
    """Fit the plant of ``preset`` (a name, a preset.json or a ``(VehicleParams,
    VehicleConfig)`` pair) to the logs. Returns
    ``{"params", "std", "val", "preset", "vehicle", "config", "fit"}``: the identified values
    (``steer_delay_s`` included), their standard errors, the validation metrics (and the
    untouched preset's as ``baseline_*``), the full :class:`VehicleParams` and
    :class:`VehicleConfig` of the identified car, and the fit's history."""
    from rrjax.dynamics.presets import preset as load_preset

    say = (lambda m: print(m, file=sys.stderr, flush=True)) if progress else (lambda m: None)
    p0, config = preset if isinstance(preset, tuple) else load_preset(preset)
    _zero_delay(config)
    t_start = time.perf_counter()
    train_logs = list(train_logs)
    if not train_logs:
        raise ValueError("identify: no training logs")
    for lg in train_logs + list(val_logs or []):
        check_log(lg)
    st = settings
    if not val_logs:
        train_logs, val_logs = hold_out(train_logs, st, say)
    Dmax, dt = st.max_delay_ticks, config.dt
    H = int(round(st.warmup_s / dt))
    trn = make_windows(train_logs, config, st.window_s, st.stride_s, st.warmup_s, Dmax)
    val = make_windows(val_logs, config, st.val_window_s, st.val_stride_s, st.warmup_s, Dmax)
    W = trn.target.shape[1]
    sigma = noise_scales(p0)
    names = tuple(st.params)
    cfg0 = _zero_delay(config)
    say(f"identify: {trn.size} training windows of {st.window_s} s, {val.size} validation "
        f"windows of {st.val_window_s} s; parameters {', '.join(names)}")
    # the dead time by coordinate descent: scan every tick at the current parameters (cheap
    # forward runs), fit the parameters at the best tick, repeat until the tick stays; then
    # its neighbours are fitted too and the validation error chooses
    pred_fn = _predictor(cfg0, H, W, Dmax)
    args = [jnp.asarray(a) for a in trn]     # z0, steer, speed, v_hist, a0, target, delta0, vy0
    target = jnp.asarray(trn.target)
    run, apply = _fitter(cfg0, H, W, Dmax, names, p0, sigma, st.max_steps)

    def scan(p):
        return [float(jnp.sum(_residuals(pred_fn(p, jnp.asarray(d), *args), target,
                                         sigma, ROBUST) ** 2)) for d in range(Dmax + 1)]

    history: list = []

    costs = scan(p0)
    d0 = int(np.argmin(costs))
    say(f"  dead-time scan at the start values: {d0} ticks; the cost profile over the dead "
        "time (it trades off against the steering lag), each tick fitted ...")
    fits: dict = {}          # dead time -> (u, cost, jac, row of the history)

    def at(d, u_start):
        """The fit at a dead time of ``d`` ticks (once), warm-started from ``u_start``."""
        if d not in fits:
            t0 = time.perf_counter()
            u, cost, jac, steps = run(u_start, jnp.asarray(d), *args)
            row = {"steer_delay_ticks": d, "cost": float(cost), "steps": int(steps),
                   "wall_s": time.perf_counter() - t0}
            history.append(row)
            say(f"  fit at dead time {d} ticks ({d * dt * 1e3:.0f} ms): cost "
                f"{float(cost):.4g} after {int(steps)} steps ({row['wall_s']:.1f} s)")
            fits[d] = (u, float(cost), jac, row)
        return fits[d]

    # walk the profile in steps of PROFILE_STRIDE ticks from the scan's best, each fit
    # warm-started from its neighbour, until the cost rises
    at(d0, jnp.zeros((len(names),)))
    for step in (-PROFILE_STRIDE, PROFILE_STRIDE):
        d, rises, prev = d0, 0, fits[d0][1]
        while 0 <= d + step <= Dmax and rises < 1:
            u_prev = fits[d][0]
            d += step
            c = at(d, u_prev)[1]
            rises = rises + 1 if c > prev else 0
            prev = min(prev, c)
    d_best = min(fits, key=lambda k: fits[k][1])
    for nb in range(d_best - PROFILE_STRIDE + 1, d_best + PROFILE_STRIDE):
        if 0 <= nb <= Dmax:
            at(nb, fits[d_best][0])
    # the ticks around the profile's minimum, chosen on validation
    cands = [d for d in sorted(fits) if abs(d - d_best) <= 1]
    best = None
    for d in cands:
        u, cost, jac, row = fits[d]
        p_f = apply(u)
        m = val_metrics(p_f, config, val, d, Dmax, H)
        say(f"    dead time {d} ticks: validation 1-s position RMSE "
            f"{m['pos_rmse_1s_m'] * 100:.2f} cm, weighted RMS {m['weighted_rms']:.3f}")
        row.update(val_weighted_rms=m["weighted_rms"], val_pos_rmse_1s_m=m["pos_rmse_1s_m"])
        if best is None or m["weighted_rms"] < best[3]["weighted_rms"]:
            best = (d, u, (cost, jac), m, p_f)
    d, u_best, (cost, jac), m, p_best = best
    n_res = trn.size * W * 5
    std = _std(names, p0, np.asarray(u_best), jac, cost, n_res)
    ay_max = max(float(np.max(np.abs(lg.ay))) for lg in train_logs)
    report = identifiability(names, np.asarray(u_best), jac, cost, n_res, ay_max)
    report["converged"] = bool(fits[d][3]["steps"] < st.max_steps)
    report["steps"] = int(fits[d][3]["steps"])
    if report["not_identified"]:
        # kept at the preset: the others fitted again without them (at the same dead time,
        # warm-started), their errors and the validation read again
        sub = tuple(k for k in names if k not in report["not_identified"])
        if sub:
            run2, apply2 = _fitter(cfg0, H, W, Dmax, sub, p0, sigma, st.max_steps)
            u0 = jnp.asarray([float(u_best[names.index(k)]) for k in sub])
            u2, cost2, jac2, steps2 = run2(u0, jnp.asarray(d), *args)
            p_best = apply2(u2)
            std = _std(sub, p0, np.asarray(u2), jac2, cost2, n_res)
            report["converged"] = bool(int(steps2) < st.max_steps)
            report["steps"] = int(steps2)
            report["at_bound"] = identifiability(sub, np.asarray(u2), jac2, cost2, n_res,
                                                 ay_max)["at_bound"]
            history.append({"steer_delay_ticks": d, "cost": float(cost2),
                            "steps": int(steps2), "params": list(sub)})
        else:
            p_best = p0
        m = val_metrics(p_best, config, val, d, Dmax, H)
    for k in report["not_identified"]:
        std[k] = None
    for k in report["at_bound"]:
        std[k] = None                    # dp/du vanishes on a bound: no error to read
    base = val_metrics(p0, config, val, config.steer_delay_ticks, Dmax, H)
    params = {k: float(getattr(p_best, k)) for k in names}
    params["steer_delay_s"] = d * dt
    val_doc = {**m, **{f"baseline_{k}": v for k, v in base.items() if k != "windows"}}
    better = bool(m["pos_rmse_1s_m"] <= base["pos_rmse_1s_m"])
    for k, why in report["not_identified"].items():
        say(f"  {k}: not identified, kept at the preset ({why})")
    for k, side in report["at_bound"].items():
        say(f"  {k}: on its {side} bound (a factor {BOUND:g} from the preset): no standard "
            "error")
    if not report["converged"]:
        say(f"  the fit did not converge within {st.max_steps} steps (max_steps)")
    if not better:
        say("identify: WARNING: the fit predicts the validation logs worse than the untouched "
            "preset: it is not a better car (better_than_preset false)")
    new_config = dataclasses.replace(config, steer_delay_ticks=int(d))
    say(f"identify: validation 1-s position RMSE {m['pos_rmse_1s_m'] * 100:.2f} cm "
        f"(untouched preset {base['pos_rmse_1s_m'] * 100:.2f} cm), "
        f"{time.perf_counter() - t_start:.1f} s")
    return {"params": params, "std": std, "val": val_doc,
            "identifiability": report, "better_than_preset": better,
            "preset": preset if isinstance(preset, str) else "custom",
            "vehicle": p_best, "config": new_config, "start": (p0, config),
            "fit": {"dead_time_scan": costs, "candidates": history,
                    "training_windows": trn.size, "wall_s": time.perf_counter() - t_start},
            "_windows": (trn, val, H, Dmax)}
