"""g-g-v envelopes: one pytree type for every acceleration-limit shape used by rrjax.

An envelope bounds the longitudinal acceleration ``ax`` given the lateral acceleration ``ay``
and the speed ``v``:

    ay_lim(v)      = g * s_y * interp(v; v_grid, ay_max)                       (> 0)
    r              = min(|ay| / ay_lim(v), 1)
    ax_upper(ay,v) = g * s_x * interp(v; v_grid, ax_max) * (1 - r^p_acc)^(1/p_acc)
    ax_lower(ay,v) = g * s_x * interp(v; v_grid, ax_min) * (1 - r^p_brk)^(1/p_brk)   (ax_min < 0)
    -ay_lim(v) <= ay <= ay_lim(v)

with ``g = grip`` (all three axes), ``s_x = ax_scale``, ``s_y = ay_scale``; ``interp`` is linear
in ``v`` and constant beyond the grid ends. ``p = 2`` is the friction ellipse, ``p = 1`` the
diamond, ``p = inf`` the box; other exponents give super-ellipses, and acceleration and braking
may use different exponents. A one-point grid is a speed-independent envelope. These are the
``gg_Upper(ay, v)``, ``gg_Lower(ay, v)`` and ``gg_range`` functions of the authors' FBGA
(``fbga_py.Fb2d``); :meth:`GGV.numpy_functions` gives exactly those callables for the peer.

Every number is a traced leaf (``vmap`` over envelopes, gradients w.r.t. any of them); the grid
length K is the only structural (shape) choice.
"""

from __future__ import annotations

import numpy as np
import jax.numpy as jnp
from flax import struct

V_TOP = 130.0  # the C++ library's VMAX_SPEED [m/s], the default speed cap


def _interp(v, grid, values):
    """Linear interpolation in speed, constant beyond the ends; (K,) grid, K >= 1 (static)."""
    if grid.shape[-1] == 1:
        return values[..., 0] + 0.0 * v
    return jnp.interp(v, grid, values)


def _shape_of(p_acc: float, p_brk: float) -> tuple:
    """The static shape tags of the two halves: "ellipse" (p = 2), "box" (p = inf) or
    "general" (any exponent, traced)."""
    tag = lambda p: "ellipse" if p == 2.0 else ("box" if np.isinf(p) else "general")
    return tag(float(p_acc)), tag(float(p_brk))


def _shape_static(r, p, tag: str):
    """:func:`_shape` specialised on a static tag: the ellipse and the box need no pow (which,
    with a batched exponent, XLA cannot constant-fold away)."""
    if tag == "box":
        return jnp.ones_like(r)
    if tag == "ellipse":
        base = 1.0 - r * r
        ok = base > 0
        return jnp.where(ok, jnp.sqrt(jnp.where(ok, base, 1.0)), 0.0)
    return _shape(r, p)


def _shape(r, p):
    """``(1 - r^p)^(1/p)`` for r in [0, 1], NaN-free in value and gradient (p = inf: box).

    ``p = 2`` is evaluated as ``sqrt(1 - r*r)``, bit-identical to a correctly rounded pow
    (what numpy and the C++ library's callers compute), so FBGA parity does not depend on
    XLA's pow; other exponents use pow.
    """
    is_box = jnp.isinf(p)
    is_two = p == 2.0
    p_safe = jnp.where(is_box | (p <= 0), 2.0, p)
    r_pos = r > 0
    r_safe = jnp.where(r_pos, r, 1.0)
    rp = jnp.where(r_pos, jnp.where(is_two, r_safe * r_safe, r_safe ** p_safe), 0.0)
    base = 1.0 - rp
    b_pos = base > 0
    b_safe = jnp.where(b_pos, base, 1.0)
    out = jnp.where(b_pos, jnp.where(is_two, jnp.sqrt(b_safe), b_safe ** (1.0 / p_safe)), 0.0)
    return jnp.where(is_box, 1.0, out)


@struct.dataclass
class GGV:
    """A g-g-v envelope (see the module docstring for the equations).

    Attributes (leaves):
      v_grid: (K,) speeds [m/s], strictly increasing (K = 1: speed-independent).
      ax_max: (K,) traction limit at zero ay [m/s^2], > 0.
      ax_min: (K,) braking limit at zero ay [m/s^2], < 0.
      ay_max: (K,) lateral limit [m/s^2], > 0.
      p_acc, p_brk: shape exponents of the acceleration and braking halves (2 = ellipse).
      grip, ax_scale, ay_scale: multiplicative scales (1 = as given).
      v_max: top-speed cap [m/s] (FBGA's ``VMAX_SPEED``, 130 by default as in the C++ code).
    """

    v_grid: jnp.ndarray
    ax_max: jnp.ndarray
    ax_min: jnp.ndarray
    ay_max: jnp.ndarray
    p_acc: jnp.ndarray
    p_brk: jnp.ndarray
    grip: jnp.ndarray
    ax_scale: jnp.ndarray
    ay_scale: jnp.ndarray
    v_max: jnp.ndarray
    # static: which halves are exact ellipses / boxes (set by the constructors from p_acc and
    # p_brk; an envelope whose exponents are to be traced or tuned must be "general", see
    # :meth:`with_exponents`; replacing p_acc / p_brk by hand keeps the old tag)
    shape: tuple = struct.field(pytree_node=False, default=("general", "general"))

    # ------------------------------------------------------------------ constructors
    @classmethod
    def _make(cls, v_grid, ax_max, ax_min, ay_max, p_acc, p_brk, v_max):
        arr = lambda a: np.atleast_1d(np.asarray(a, dtype=float))
        v_grid, ax_max, ax_min, ay_max = arr(v_grid), arr(ax_max), arr(ax_min), arr(ay_max)
        k = len(v_grid)
        ax_max, ax_min, ay_max = (np.broadcast_to(a, (k,)).copy() for a in (ax_max, ax_min, ay_max))
        _validate(v_grid, ax_max, ax_min, ay_max, float(p_acc), float(p_brk), float(v_max))
        return cls(
            shape=_shape_of(p_acc, p_brk),
            v_grid=jnp.asarray(v_grid), ax_max=jnp.asarray(ax_max), ax_min=jnp.asarray(ax_min),
            ay_max=jnp.asarray(ay_max), p_acc=jnp.asarray(float(p_acc)),
            p_brk=jnp.asarray(float(p_brk)), grip=jnp.asarray(1.0), ax_scale=jnp.asarray(1.0),
            ay_scale=jnp.asarray(1.0), v_max=jnp.asarray(float(v_max)),
        )

    def with_exponents(self, p_acc=None, p_brk=None) -> "GGV":
        """New shape exponents (traced allowed); the shape tags become "general"."""
        pick = lambda new, old: old if new is None else jnp.asarray(new, dtype=old.dtype)
        return self.replace(p_acc=pick(p_acc, self.p_acc), p_brk=pick(p_brk, self.p_brk),
                            shape=("general", "general"))

    @classmethod
    def ellipse(cls, ax_max: float, ax_min: float, ay_max: float, v_max: float = V_TOP) -> "GGV":
        """Friction ellipse ``(ax/ax_lim)^2 + (ay/ay_max)^2 <= 1``, asymmetric in ax."""
        return cls._make([0.0], ax_max, ax_min, ay_max, 2.0, 2.0, v_max)

    @classmethod
    def box(cls, ax_max: float, ax_min: float, ay_max: float, v_max: float = V_TOP) -> "GGV":
        """Independent limits ``ax_min <= ax <= ax_max``, ``|ay| <= ay_max``."""
        return cls._make([0.0], ax_max, ax_min, ay_max, np.inf, np.inf, v_max)

    @classmethod
    def superellipse(cls, ax_max: float, ax_min: float, ay_max: float, p_acc: float,
                     p_brk: float | None = None, v_max: float = V_TOP) -> "GGV":
        """``|ax/ax_lim|^p + |ay/ay_max|^p <= 1`` with exponents for traction and braking."""
        p_brk = p_acc if p_brk is None else p_brk
        return cls._make([0.0], ax_max, ax_min, ay_max, p_acc, p_brk, v_max)

    @classmethod
    def diamond(cls, ax_max: float, ax_min: float, ay_max: float, v_max: float = V_TOP) -> "GGV":
        """The exponent-1 super-ellipse (a diamond in the g-g plane)."""
        return cls.superellipse(ax_max, ax_min, ay_max, 1.0, 1.0, v_max)

    @classmethod
    def table(cls, v, ax_max, ay_max, ax_min=None, ax_max_machines=None,
              p_acc: float = 2.0, p_brk: float | None = None, v_max: float = V_TOP) -> "GGV":
        """Speed-dependent limits, as TUM's ``ggv.csv`` (``v, ax_max, ay_max``).

        Args:
          v: (K,) speeds [m/s]; ax_max, ay_max: (K,) limits [m/s^2].
          ax_min: (K,) braking limits (< 0); default ``-ax_max`` (TUM uses one column).
          ax_max_machines: optional ``(v_m, ax_m)`` engine limit (TUM ``ax_max_machines.csv``);
            the traction limit becomes ``min(ax_max(v), ax_m(v))`` on the union of both grids.
        """
        v = np.asarray(v, dtype=float)
        ax_max = np.asarray(ax_max, dtype=float)
        ay_max = np.asarray(ay_max, dtype=float)
        ax_min = -ax_max if ax_min is None else np.asarray(ax_min, dtype=float)
        if ax_max_machines is not None:
            vm, am = (np.asarray(a, dtype=float) for a in ax_max_machines)
            grid = np.union1d(v, vm)
            ax_max = np.minimum(np.interp(grid, v, ax_max), np.interp(grid, vm, am))
            ay_max = np.interp(grid, v, ay_max)
            ax_min = np.interp(grid, v, ax_min)
            v = grid
        p_brk = p_acc if p_brk is None else p_brk
        return cls._make(v, ax_max, ax_min, ay_max, p_acc, p_brk, v_max)

    @classmethod
    def from_tum(cls, ggv_csv, ax_max_machines_csv=None, **kwargs) -> "GGV":
        """Read TUM ``ggv.csv`` (and optionally ``ax_max_machines.csv``)."""
        from rrjax.track.io import read_ax_max_machines_csv, read_ggv_csv

        t = read_ggv_csv(ggv_csv)
        machines = None
        if ax_max_machines_csv is not None:
            m = read_ax_max_machines_csv(ax_max_machines_csv)
            machines = (m.v, m.ax_max)
        try:
            return cls.table(t.v, t.ax_max, t.ay_max, ax_max_machines=machines, **kwargs)
        except ValueError as e:
            raise ValueError(f"{ggv_csv}: {e}") from None

    @classmethod
    def cautious(cls) -> "GGV":
        """The paper's cautious envelope: ellipse ``ay 3, ax +1/-1 m/s^2`` (Sec. IV-A)."""
        return cls.ellipse(1.0, -1.0, 3.0)

    def scaled(self, grip=None, ax_scale=None, ay_scale=None) -> "GGV":
        """The same envelope with other scales (each traced, so they can be tuned)."""
        pick = lambda new, old: old if new is None else jnp.asarray(new, dtype=old.dtype)
        return self.replace(grip=pick(grip, self.grip), ax_scale=pick(ax_scale, self.ax_scale),
                            ay_scale=pick(ay_scale, self.ay_scale))

    # ------------------------------------------------------------------ limits
    def ay_limit(self, v):
        """``ay_lim(v)`` [m/s^2]."""
        return self.grip * self.ay_scale * _interp(v, self.v_grid, self.ay_max)

    def ay_limit_pieces(self):
        """Piecewise-linear ``ay_lim(v) = alpha_j + beta_j v`` on ``[lo_j, hi_j]``, (K+1,) each,
        including the constant extensions below and above the grid."""
        g = self.grip * self.ay_scale
        v, a = self.v_grid, self.ay_max * g
        if v.shape[-1] == 1:
            inf = jnp.full((1,), jnp.inf, dtype=a.dtype)
            return a, jnp.zeros_like(a), jnp.zeros_like(a), inf
        dv = jnp.diff(v)
        beta_in = jnp.diff(a) / dv
        alpha_in = a[:-1] - beta_in * v[:-1]
        zero = jnp.zeros((1,), dtype=a.dtype)
        alpha = jnp.concatenate([a[:1], alpha_in, a[-1:]])
        beta = jnp.concatenate([zero, beta_in, zero])
        lo = jnp.concatenate([jnp.full((1,), -jnp.inf, dtype=a.dtype), v])
        hi = jnp.concatenate([v, jnp.full((1,), jnp.inf, dtype=a.dtype)])
        return alpha, beta, lo, hi

    def ax_upper(self, ay, v):
        """``gg_Upper(ay, v)``: the largest ``ax`` at ``(ay, v)`` [m/s^2]."""
        lim = self.ay_limit(v)
        r = jnp.clip(jnp.abs(ay) / jnp.where(lim > 0, lim, 1.0), 0.0, 1.0)
        return self.grip * self.ax_scale * _interp(v, self.v_grid, self.ax_max) * _shape_static(r, self.p_acc, self.shape[0])

    def ax_lower(self, ay, v):
        """``gg_Lower(ay, v)``: the most negative ``ax`` at ``(ay, v)`` [m/s^2]."""
        lim = self.ay_limit(v)
        r = jnp.clip(jnp.abs(ay) / jnp.where(lim > 0, lim, 1.0), 0.0, 1.0)
        return self.grip * self.ax_scale * _interp(v, self.v_grid, self.ax_min) * _shape_static(r, self.p_brk, self.shape[1])

    def hoisted(self, dtype=None) -> "GGV | ConstantGGV":
        """The envelope as FBGA's scans read it: a speed-independent envelope (one knot) as a
        :class:`ConstantGGV`, whose limits are computed here, once, instead of at every
        evaluation inside the scans; any other envelope as it is. The limits are the same
        numbers (the same products, in the same order), promoted to ``dtype`` (the speeds'
        type, as the envelope's reads promote them when they interpolate)."""
        if self.v_grid.shape[-1] != 1:
            return self
        up = (lambda a: a) if dtype is None else (lambda a: a.astype(jnp.result_type(a, dtype)))
        lim = self.grip * self.ay_scale * up(self.ay_max[..., 0])
        ax_gain = self.grip * self.ax_scale
        view = ConstantGGV(lim=lim, lim_safe=jnp.where(lim > 0, lim, 1.0),
                           ax_up=ax_gain * up(self.ax_max[..., 0]),
                           ax_lo=ax_gain * up(self.ax_min[..., 0]), at_zero_ay=None,
                           at_lateral_limit=None, p_acc=self.p_acc, p_brk=self.p_brk,
                           v_max=self.v_max, shape=self.shape)
        zero = jnp.zeros_like(lim)
        return view.replace(at_zero_ay=(view.ax_upper(zero, None), view.ax_lower(zero, None)),
                            at_lateral_limit=(view.ax_upper(lim, None), view.ax_lower(lim, None)))

    def ax_range_at_zero_ay(self, v):
        """``(ax_upper(0, v), ax_lower(0, v))``."""
        zero = 0.0 * v
        return self.ax_upper(zero, v), self.ax_lower(zero, v)

    def ax_range_at_lateral_limit(self, v, k):
        """``(ax_upper(ay, v), ax_lower(ay, v))`` at ``ay = +-ay_lim(v)``, the sign of ``k``."""
        lim = jnp.where(k >= 0, self.ay_limit(v), -self.ay_limit(v))
        return self.ax_upper(lim, v), self.ax_lower(lim, v)

    def contains(self, ax, ay, v, rtol: float = 0.0):
        """Whether ``(ax, ay)`` lies inside the envelope at speed ``v`` (with relative slack)."""
        lim = self.ay_limit(v) * (1 + rtol)
        ay_c = jnp.clip(ay, -lim, lim)
        up = self.ax_upper(ay_c, v)
        lo = self.ax_lower(ay_c, v)
        slack = rtol * (up - lo)
        return (jnp.abs(ay) <= lim) & (ax <= up + slack) & (ax >= lo - slack)

    def numpy_functions(self):
        """``(gg_upper(ay, v), gg_lower(ay, v), ay_min(v), ay_max(v))`` as float64 Python
        callables (for ``fbga_py.Fb2d`` and other numpy consumers)."""
        vg = np.asarray(self.v_grid, dtype=float)
        g, sx, sy = float(self.grip), float(self.ax_scale), float(self.ay_scale)
        axM, axm, ayM = (np.asarray(a, dtype=float) for a in (self.ax_max, self.ax_min, self.ay_max))
        pa, pb = float(self.p_acc), float(self.p_brk)
        ip = (lambda v, f: float(f[0])) if len(vg) == 1 else (lambda v, f: float(np.interp(v, vg, f)))

        def lim(v):
            return g * sy * ip(v, ayM)

        def shape(r, p):
            if np.isinf(p):
                return 1.0
            return max(1.0 - r**p, 0.0) ** (1.0 / p)

        def upper(ay, v):
            return g * sx * ip(v, axM) * shape(min(abs(ay) / lim(v), 1.0), pa)

        def lower(ay, v):
            return g * sx * ip(v, axm) * shape(min(abs(ay) / lim(v), 1.0), pb)

        return upper, lower, (lambda v: -lim(v)), lim


@struct.dataclass
class ConstantGGV:
    """A speed-independent envelope with its limits read once (:meth:`GGV.hoisted`): the
    methods FBGA's passes call, with the same values as the :class:`GGV`'s, but no
    speed-interpolation, scale products or guards left to repeat at every evaluation.

    Attributes (leaves; gradients flow back to the :class:`GGV` they were read from):
      lim: the lateral limit ``grip * ay_scale * ay_max`` [m/s^2]; lim_safe: the same,
        1 where it is not > 0 (the divisor of ``|ay| / lim``).
      ax_up, ax_lo: the traction and braking limits at zero ay, scales applied [m/s^2].
      at_zero_ay, at_lateral_limit: ``(ax_upper, ax_lower)`` at ``ay = 0`` and at
        ``|ay| = lim``, as :meth:`GGV.ax_range_at_zero_ay` and
        :meth:`GGV.ax_range_at_lateral_limit` compute them.
      p_acc, p_brk, v_max, shape: as in :class:`GGV`.
    """

    lim: jnp.ndarray
    lim_safe: jnp.ndarray
    ax_up: jnp.ndarray
    ax_lo: jnp.ndarray
    at_zero_ay: tuple
    at_lateral_limit: tuple
    p_acc: jnp.ndarray
    p_brk: jnp.ndarray
    v_max: jnp.ndarray
    shape: tuple = struct.field(pytree_node=False, default=("general", "general"))

    def hoisted(self, dtype=None) -> "ConstantGGV":
        return self

    def ax_range_at_zero_ay(self, v):
        return self.at_zero_ay

    def ax_range_at_lateral_limit(self, v, k):
        return self.at_lateral_limit      # |ay| / lim = 1 on either side

    # ``+ 0 * x`` gives a limit the shape of its argument. A divisor XLA sees as a
    # broadcast scalar becomes a multiplication by its reciprocal, which rounds otherwise
    # than the envelope's own division (whose divisor is already per element).
    def ay_limit(self, v):
        return self.lim + 0.0 * v

    def ay_limit_pieces(self):
        a = jnp.reshape(self.lim, jnp.shape(self.lim) + (1,))
        return a, jnp.zeros_like(a), jnp.zeros_like(a), jnp.full_like(a, jnp.inf)

    def _ratio(self, ay):
        return jnp.clip(jnp.abs(ay) / (self.lim_safe + 0.0 * ay), 0.0, 1.0)

    def ax_upper(self, ay, v):
        return self.ax_up * _shape_static(self._ratio(ay), self.p_acc, self.shape[0])

    def ax_lower(self, ay, v):
        return self.ax_lo * _shape_static(self._ratio(ay), self.p_brk, self.shape[1])


def _validate(v, ax_max, ax_min, ay_max, p_acc, p_brk, v_max):
    """Reject non-physical envelopes at construction (the Python boundary)."""
    checks = [
        (np.all(np.isfinite(v)) and np.all(v >= 0), "v_grid must be finite speeds >= 0 m/s"),
        (len(v) == 1 or np.all(np.diff(v) > 0), "v_grid must increase strictly"),
        (np.all(np.isfinite(ax_max)) and np.all(ax_max > 0), f"ax_max must be > 0 m/s^2, got {ax_max}"),
        (np.all(np.isfinite(ax_min)) and np.all(ax_min < 0), f"ax_min must be < 0 m/s^2 (braking), got {ax_min}"),
        (np.all(np.isfinite(ay_max)) and np.all(ay_max > 0), f"ay_max must be > 0 m/s^2, got {ay_max}"),
        (p_acc > 0 and p_brk > 0, f"shape exponents must be > 0, got p_acc={p_acc}, p_brk={p_brk}"),
        (np.isfinite(v_max) and v_max > 0, f"v_max must be a finite speed > 0 m/s, got {v_max}"),
    ]
    for ok, message in checks:
        if not ok:
            raise ValueError(f"invalid g-g-v envelope: {message}")
