"""The model-structured neural network (MS-NN) steering models: extended and baseline.

Paper (Piccinini et al. 2026, Sec. III-D) with the authors' nnodely convention (the kinematic
term sits inside the gated, filtered function). Inputs are windows of ``w + 1`` future samples
at ``Ts`` (``j = 0`` is now), each of shape ``(..., w + 1)``:

    Phi_j   = rho_j L + Q(v_j, ax_j) ay_j + S(v_j, ax_j) ay_j^2
    Q       = q0 + qv v + qx ax,      S = s0 + sv v + sx ax
    extended:  delta_k = sum_i sum_j h_ij psi_i(v_j) Phi_j           (gates on every sample)
    baseline:  delta_k = sum_i psi_i(v_0) sum_j h_ij (rho_j L + A ay_j)   (Da Lio et al. 2020)

``psi_i`` are triangular gates with saturated end shoulders (a partition of unity, exactly
nnodely's ``Fuzzify(functions='Triangular')``); ``n = 1`` means ``psi = 1``. ``h_i`` are FIR
taps over the window (tap 0 = now). Units: rho [1/m], v [m/s], ax, ay [m/s^2], delta [rad],
``Q`` [rad s^2/m], ``S`` [rad s^4/m^2].

Trainable scalars (the AIC's ``k``): extended ``6 + n (w + 1)``, baseline ``1 + n (w + 1)``.
The gate centres are fixed (spread evenly over the training speed range).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

KINDS = ("extended", "baseline")
HD_NAMES = {"extended": ("q0", "qv", "qx", "s0", "sv", "sx"), "baseline": ("A",)}


@dataclasses.dataclass(frozen=True)
class MSNNConfig:
    """Structure of an MS-NN (static, hashable).

    kind: ``"extended"`` or ``"baseline"``; n: number of speed gates (>= 1); w: the window
    holds ``w + 1`` samples; ts: window sampling time [s]; wheelbase: ``L`` [m].
    """

    kind: str = "extended"
    n: int = 1
    w: int = 9
    ts: float = 0.05
    wheelbase: float = 0.33

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"MS-NN kind must be one of {KINDS}, got {self.kind!r}")
        if int(self.n) < 1:
            raise ValueError(f"MS-NN needs n >= 1 gates, got {self.n}")
        if int(self.w) < 0:
            raise ValueError(f"MS-NN needs a window w >= 0, got {self.w}")
        if not self.ts > 0:
            raise ValueError(f"MS-NN sampling time ts must be > 0 s, got {self.ts}")
        if not self.wheelbase > 0:
            raise ValueError(f"MS-NN wheelbase must be > 0 m, got {self.wheelbase}")

    @property
    def n_hd(self) -> int:
        return len(HD_NAMES[self.kind])

    @property
    def n_params(self) -> int:
        """Trainable scalars: handling-diagram coefficients plus FIR taps."""
        return self.n_hd + self.n * (self.w + 1)


@struct.dataclass
class MSNNParams:
    """MS-NN parameters.

    hd: ``(6,)`` ``[q0, qv, qx, s0, sv, sx]`` (extended) or ``(1,)`` ``[A]`` (baseline);
    taps: ``(n, w + 1)`` FIR taps ``h_ij``; centres: ``(n,)`` gate centres [m/s], increasing.
    """

    hd: jax.Array
    taps: jax.Array
    centres: jax.Array


def gate_centres(v_min: float, v_max: float, n: int) -> np.ndarray:
    """``n`` centres spread evenly over ``[v_min, v_max]`` (one centre: the midpoint)."""
    if n == 1:
        return np.array([0.5 * (v_min + v_max)])
    if not v_max > v_min:
        raise ValueError(f"gate centres need v_max > v_min, got {v_min}, {v_max}")
    return np.linspace(v_min, v_max, n)


def init_params(config: MSNNConfig, v_range=(1.0, 4.0), dtype=jnp.float32) -> MSNNParams:
    """Neutral start: zero handling diagram, taps averaging the window (``delta = mean Phi``,
    i.e. kinematic steering on a steady reference); centres over ``v_range`` [m/s]."""
    taps = np.full((config.n, config.w + 1), 1.0 / (config.w + 1))
    return MSNNParams(
        hd=jnp.zeros((config.n_hd,), dtype),
        taps=jnp.asarray(taps, dtype),
        centres=jnp.asarray(gate_centres(float(v_range[0]), float(v_range[1]), config.n), dtype),
    )


def gates(v, centres):
    """Triangular gates with saturated shoulders. ``v (...,)``, ``centres (n,)`` -> ``(..., n)``.

    ``psi_0 = clip(1 - (v - c_0)/(c_1 - c_0), 0, 1)``, ``psi_{n-1} = clip((v - c_{n-2}) /
    (c_{n-1} - c_{n-2}), 0, 1)``, inner gates the min of a rising and a falling ramp; they sum
    to one for every ``v``.
    """
    v = jnp.asarray(v)
    n = centres.shape[-1]
    if n == 1:
        return jnp.ones(v.shape + (1,), v.dtype)
    gap = centres[1:] - centres[:-1]
    gap = jnp.where(gap > 0, gap, 1.0)                       # guarded before dividing
    vv = v[..., None]
    rise = jnp.clip((vv - centres[:-1]) / gap, 0.0, 1.0)     # (..., n-1): ramp up to gate i+1
    fall = 1.0 - rise                                        # ramp down from gate i
    one = jnp.ones(v.shape + (1,), rise.dtype)
    up = jnp.concatenate([one, rise], axis=-1)               # gate 0 saturated on the left
    down = jnp.concatenate([fall, one], axis=-1)             # gate n-1 saturated on the right
    return jnp.minimum(up, down)


def handling_term(hd, config: MSNNConfig, rho, v, ay, ax):
    """``Phi_j`` of the model, shape of the inputs."""
    kin = rho * config.wheelbase
    if config.kind == "baseline":
        return kin + hd[0] * ay
    q = hd[0] + hd[1] * v + hd[2] * ax
    s = hd[3] + hd[4] * v + hd[5] * ax
    return kin + q * ay + s * ay * ay


def predict(params: MSNNParams, config: MSNNConfig, rho, v, ay, ax):
    """Steering ``delta_k`` [rad] from windows ``(..., w + 1)``; returns ``(...,)``."""
    phi = handling_term(params.hd, config, rho, v, ay, ax)
    if config.kind == "baseline":
        g = gates(v[..., 0], params.centres)                       # (..., n)
        return jnp.einsum("...j,...i,ij->...", phi, g, params.taps)
    g = gates(v, params.centres)                                   # (..., w+1, n)
    return jnp.einsum("...j,...ji,ij->...", phi, g, params.taps)


def features(params: MSNNParams, config: MSNNConfig, rho, v, ay, ax):
    """The model as linear maps, for the least-squares warm start.

    Returns ``(X_taps, c_hd, X_hd)``: ``delta = X_taps . taps.ravel()`` for the current
    handling diagram, and ``delta = c_hd + X_hd . hd`` for the current taps.
    """
    phi = handling_term(params.hd, config, rho, v, ay, ax)
    if config.kind == "baseline":
        g = jnp.broadcast_to(gates(v[..., 0], params.centres)[..., None, :],
                             v.shape + (config.n,))
    else:
        g = gates(v, params.centres)                                # (..., w+1, n)
    x_taps = jnp.einsum("...j,...ji->...ij", phi, g).reshape(phi.shape[:-1] + (-1,))
    weight = jnp.einsum("...ji,ij->...j", g, params.taps)          # (..., w+1)
    c_hd = jnp.sum(weight * rho * config.wheelbase, axis=-1)
    if config.kind == "baseline":
        basis = ay[..., None]
    else:
        basis = jnp.stack([ay, v * ay, ax * ay, ay * ay, v * ay * ay, ax * ay * ay], axis=-1)
    x_hd = jnp.einsum("...j,...jk->...k", weight, basis)
    return x_taps, c_hd, x_hd


def describe(params: MSNNParams, config: MSNNConfig) -> dict:
    """A JSON-able view: named handling-diagram coefficients, taps, centres, FIR peak."""
    taps = np.asarray(params.taps, dtype=float)
    peak = int(np.argmax(np.abs(taps).sum(axis=0)))
    return {
        "kind": config.kind, "n": config.n, "w": config.w, "ts": config.ts,
        "wheelbase": config.wheelbase,
        "hd": dict(zip(HD_NAMES[config.kind], np.asarray(params.hd, dtype=float).tolist())),
        "taps": taps.tolist(),
        "centres": np.asarray(params.centres, dtype=float).tolist(),
        "fir_peak_index": peak, "fir_peak_s": peak * config.ts,
    }


@struct.dataclass
class MSNN:
    """One MS-NN: its weights (traced) with its structure (static). Call it on windows.

    ``MSNN.init(config)`` is the neutral start; :func:`rrjax.msnn.io.load` /
    :func:`rrjax.msnn.io.save` read and write it (``params.json`` + ``params.npz``).
    """

    params: MSNNParams
    config: MSNNConfig = struct.field(pytree_node=False, default=MSNNConfig())

    @classmethod
    def init(cls, config: MSNNConfig = MSNNConfig(), **kw) -> "MSNN":
        return cls(init_params(config, **kw), config)

    def __call__(self, rho, v, ay, ax):
        return predict(self.params, self.config, rho, v, ay, ax)

    def with_weights(self, hd=None, taps=None, source: str = "MS-NN") -> "MSNN":
        """The same MS-NN with new handling-diagram coefficients and/or FIR taps, checked
        against this one's shapes (``source`` names where they came from, for the error)."""
        p = self.params
        new = {}
        for name, val in (("hd", hd), ("taps", taps)):
            if val is None:
                continue
            a = jnp.asarray(val, getattr(p, name).dtype)
            if a.shape != getattr(p, name).shape:
                raise ValueError(f"{source}: {name} has shape {a.shape}, the "
                                 f"{self.config.kind} n={self.config.n} w={self.config.w} "
                                 f"MS-NN needs {getattr(p, name).shape}")
            new[name] = a
        return self.replace(params=p.replace(**new))

    def describe(self) -> dict:
        return describe(self.params, self.config)
