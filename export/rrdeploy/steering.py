"""The steering laws the car runtime runs: the numpy twins of rrjax's steering laws
(``rrjax.components.steering``; the paper's two, ``rrjax.stack.steering``), by the same names.

A steering twin's ``steer(ctrl, inp)`` returns the steering angle [rad] from
:class:`SteerInputs`: the tracker's curvature horizon and its own angle (``None`` for PP and
CL), the speed plan at the horizon's nodes and their arrival times, the measured speed.
:func:`windows` reads the plan in time as rrjax's loop does for every law (``SteerContext``'s
``windows``). A team's own: subclass :class:`SteeringTwin`, :func:`rrdeploy.twins.register_twin`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from rrdeploy.twins import Component, register_twin


class SteerInputs(NamedTuple):
    kappa: np.ndarray       # (N,) the tracker's curvature horizon [1/m] at ctrl.s_grid
    rho0: float             # the curvature at the car (the tracker's) [1/m]
    steer_own: float | None  # the tracker's own angle [rad] (Stanley, MAP, MPC) or None
    v: np.ndarray           # (N,) the speed plan [m/s]
    ax: np.ndarray          # (N,) its longitudinal acceleration [m/s^2]
    t: np.ndarray           # (N,) arrival times at the nodes [s]
    v_est: float            # the measured speed (>= 0) [m/s]


def on_grid(x, h, fp):
    """Linear interpolation of node values ``fp`` at spacing ``h``, clamped at the ends
    (rrjax.components.speed.on_grid)."""
    n = fp.shape[-1]
    u = np.clip(np.asarray(x) / h, 0.0, n - 1.0)
    hat = np.maximum(0.0, 1.0 - np.abs(u[..., None] - np.arange(n, dtype=float)))
    return np.sum(hat * fp, axis=-1)


def s_at_time(tq, t, s):
    """Arc length reached at times ``tq`` along node times ``t`` (clamped at the ends)."""
    tq = np.asarray(tq, dtype=float)
    dt = t[1:] - t[:-1]
    ok = dt > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.where(ok, (tq[..., None] - t[:-1]) / np.where(ok, dt, 1.0),
                        (tq[..., None] >= t[1:]).astype(float))
    return s[0] + np.sum(np.clip(frac, 0.0, 1.0) * (s[1:] - s[:-1]), axis=-1)


def windows(ctrl, inp: SteerInputs, ts: float, w: int):
    """The plan at times ``j ts``, ``j = 0..w``: ``(rho, v, ay, ax)``, ``(w + 1,)`` each."""
    sj = s_at_time(ts * np.arange(w + 1, dtype=float), inp.t, ctrl.s_grid)
    rho, v, ax = (on_grid(sj, ctrl.h, f) for f in (inp.kappa, inp.v, inp.ax))
    return rho, v, rho * v * v, ax


class SteeringTwin(Component):
    """Base class of a steering twin (see the module)."""

    slot = "steering"

    def steer(self, ctrl, inp: SteerInputs) -> float:
        raise NotImplementedError


def kinematic_angle(ctrl, inp: SteerInputs) -> float:
    """``atan(rho L)`` read at ``v steer_preview`` along the horizon."""
    rho_k = float(on_grid(inp.v_est * ctrl.steer_preview, ctrl.h, inp.kappa))
    return math.atan(rho_k * ctrl.wheelbase)


class Kinematic(SteeringTwin):
    """The tracker's own law where it has one, else :func:`kinematic_angle`."""

    name = "kinematic"

    def steer(self, ctrl, inp):
        return inp.steer_own if inp.steer_own is not None else kinematic_angle(ctrl, inp)


def _gates(v, c):
    n = c.shape[0]
    if n == 1:
        return np.ones(np.shape(v) + (1,))
    gap = c[1:] - c[:-1]
    gap = np.where(gap > 0, gap, 1.0)
    rise = np.clip((np.asarray(v)[..., None] - c[:-1]) / gap, 0.0, 1.0)
    one = np.ones(np.shape(v) + (1,))
    return np.minimum(np.concatenate([one, rise], -1), np.concatenate([1.0 - rise, one], -1))


def msnn_predict(hd, taps, centres, kind, L, rho, v, ay, ax):
    """The MS-NN (rrjax.msnn.model.predict) on windows ``(w + 1,)``."""
    if kind == "baseline":
        phi = rho * L + hd[0] * ay
        g = _gates(v[0], centres)
        return float(np.einsum("j,i,ij->", phi, g, taps))
    q = hd[0] + hd[1] * v + hd[2] * ax
    s = hd[3] + hd[4] * v + hd[5] * ax
    phi = rho * L + q * ay + s * ay * ay
    g = _gates(v, centres)
    return float(np.einsum("j,ji,ij->", phi, g, taps))


class MSNN(SteeringTwin):
    """The MS-NN on the plan's windows, its first curvature the car's own (``rho0``); its
    weights are the schema's ``msnn_*`` arrays, its structure the manifest's ``stack.msnn``."""

    name = "msnn"

    def setup(self, ctrl, arrays):
        m = ctrl.stack["msnn"]
        ctrl.msnn = {"hd": arrays["msnn_hd"].astype(float),
                     "taps": arrays["msnn_taps"].astype(float),
                     "centres": arrays["msnn_centres"].astype(float), "kind": m["kind"],
                     "ts": float(m["ts"]), "w": int(m["w"]), "wheelbase": float(m["wheelbase"])}

    def steer(self, ctrl, inp):
        m = ctrl.msnn
        rw, vw, _, axw = windows(ctrl, inp, m["ts"], m["w"])
        rw = rw.copy()
        rw[0] = inp.rho0
        return msnn_predict(m["hd"], m["taps"], m["centres"], m["kind"], m["wheelbase"], rw,
                            vw, rw * vw * vw, axw)


for _t in (Kinematic(), MSNN()):
    register_twin(_t)
