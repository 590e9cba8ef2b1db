"""Lap accounting of the closed loop: the per-lap accumulators a rollout carries, the lap
metrics read from them (one list of names, :data:`LAP_METRICS`), the start line and the
rollout length."""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp

from rrjax.stack.reference import Reference

if TYPE_CHECKING:
    from rrjax.stack.config import StackConfig
    from rrjax.stack.loop import LoopState

# the per-lap numbers every entry point reports (tables, SQLite columns, metrics.json)
LAP_METRICS = ("lap_time_s", "mean_dev_cm", "max_dev_cm", "rms_steer_rate",
               "rms_steer_rate_5hz", "max_v", "max_ax", "max_ay", "mean_v_err", "rms_v_err",
               "max_v_err")

# The steering rate with the command low-passed at 5 Hz (a second-order Butterworth): at
# 150 Hz the raw rate of a command computed from noisy mocap poses is mostly the noise
# differentiated; below 5 Hz is the steering the car's motion needs (and its oscillations).
STEER_LP_HZ = 5.0
# why a car crashed (LoopState.crash_reason): its footprint left the track, or its numbers
# stopped being finite (a plant or controller that blew up: a crash, never a fast lap)
CRASH_REASONS = ("none", "off_track", "non_finite")
OFF_TRACK, NON_FINITE = 1, 2

# The maxima (speed, |ax|, |ay|) skip the run's first half second: a run spawns at the
# raceline's speed with its loops at rest, the same state for every stack, so the spawn
# instant's speed is no stack's own (2.5 time constants of the preset's speed loop).
SPAWN_SETTLE_S = 0.5


def butterworth2(fc: float, dt: float):
    """``(b0, b1, b2, a1, a2)`` of a second-order Butterworth low-pass at ``fc`` [Hz] for the
    sampling step ``dt`` (bilinear transform with pre-warping; unit gain at DC)."""
    import math

    k = math.tan(math.pi * fc * dt)
    q = 1.0 / math.sqrt(2.0)
    norm = 1.0 / (1.0 + k / q + k * k)
    b0 = k * k * norm
    return b0, 2.0 * b0, b0, 2.0 * (k * k - 1.0) * norm, (1.0 - k / q + k * k) * norm


def lowpass_init(x0, fc: float, dt: float):
    """The filter state ``(z1, z2, y)`` at rest at the input ``x0`` (output ``y = x0``)."""
    b0, b1, b2, a1, a2 = butterworth2(fc, dt)
    return jnp.stack([(b1 + b2 - a1 - a2) * x0, (b2 - a2) * x0, x0])


def lowpass_step(state, x, fc: float, dt: float):
    """One step of :func:`butterworth2` (direct form II transposed): ``(new state, y)``."""
    b0, b1, b2, a1, a2 = butterworth2(fc, dt)
    z1, z2 = state[0], state[1]
    y = b0 * x + z1
    return jnp.stack([b1 * x - a1 * y + z2, b2 * x - a2 * y, y]), y


class LapStats(NamedTuple):
    """Per-lap accumulators, ``(n_laps + 1,)`` (the last bin collects ticks past the laps)."""

    ticks: jax.Array
    sum_dev: jax.Array
    max_dev: jax.Array
    sum_rate2: jax.Array
    sum_rate2_lp: jax.Array     # the squared rate of the 5 Hz low-passed command
    max_v: jax.Array            # the maxima skip the run's first SPAWN_SETTLE_S
    max_ax: jax.Array
    max_ay: jax.Array
    sum_verr: jax.Array
    sum_verr2: jax.Array
    max_verr: jax.Array
    t_cross: jax.Array          # (n_laps + 1,) time the car crossed lap k's end (0 = start)


def straight_start(ref: Reference) -> float:
    """Arc length of the raceline's straightest point (least |curvature|, smoothed over 1 m):
    the default start/finish line, so the flying start has no cornering transient."""
    import numpy as np

    k = np.abs(np.asarray(ref.line.kappa, dtype=float))
    n = max(1, int(round(1.0 / float(ref.line.ds))))
    smooth = np.convolve(np.r_[k[-n:], k, k[:n]], np.ones(2 * n + 1) / (2 * n + 1), "valid")
    return float(np.asarray(ref.line.s)[int(np.argmin(smooth))])


def ticks_for(ref: Reference, cfg: StackConfig, margin: float = 1.35) -> int:
    """Ticks for ``cfg.n_laps`` laps at the profile's lap time, with a margin."""
    return int(float(ref.lap_time) * cfg.n_laps * margin / cfg.dt) + 1


METRIC_KEYS = LAP_METRICS + ("crashed", "completed")


def lap_metrics(final: LoopState, cfg: StackConfig) -> dict:
    """Per-lap metrics as arrays ``(..., n_laps)`` (batch dimensions kept)."""
    L = final.laps
    nl = cfg.n_laps
    ticks = L.ticks[..., :nl]
    n = jnp.maximum(ticks, 1.0)
    t_cross = L.t_cross
    t_prev = jnp.concatenate([jnp.zeros_like(t_cross[..., :1]), t_cross[..., 1:nl]], axis=-1)
    t_end = t_cross[..., 1:nl + 1]
    completed = t_end > 0
    lap_time = jnp.where(completed, t_end - t_prev, jnp.nan)
    crashed = final.crashed[..., None] & ~completed
    return {
        "lap_time_s": lap_time,
        "mean_dev_cm": 100.0 * L.sum_dev[..., :nl] / n,
        "max_dev_cm": 100.0 * L.max_dev[..., :nl],
        "rms_steer_rate": jnp.sqrt(L.sum_rate2[..., :nl] / n),
        "rms_steer_rate_5hz": jnp.sqrt(L.sum_rate2_lp[..., :nl] / n),
        "max_v": L.max_v[..., :nl], "max_ax": L.max_ax[..., :nl], "max_ay": L.max_ay[..., :nl],
        "mean_v_err": L.sum_verr[..., :nl] / n,
        "rms_v_err": jnp.sqrt(L.sum_verr2[..., :nl] / n),
        "max_v_err": L.max_verr[..., :nl],
        "crashed": crashed, "completed": completed,
    }
