"""The path trackers the car runtime runs: the numpy twins of rrjax's tracker components
(``rrjax.components``), registered by the same names.

A twin reads its numbers from the bundle (``setup``: its arrays, named in
:data:`rrdeploy.schema.ARRAYS` with their units and the tracker that needs them) and, each
cycle, returns the curvature horizon over the controller's node grid, the curvature at the car
(what the MS-NN's first window sample reads), its own steering angle (``None``: the paper's
kinematic law ``atan(rho(v steer_preview) L)`` off the horizon) and diagnostics. The
arithmetic mirrors the rrjax component operation for operation.

A team's own tracker: subclass :class:`Twin`, then :func:`register_twin` (its arrays join the
schema) before loading a bundle that names it.
"""

from __future__ import annotations

import math

import numpy as np

from rrdeploy import schema
from rrdeploy.clothoid import g2


class Twin:
    """Base class (see the module)."""

    name = ""
    # name: (unit, shape, meaning), each present in bundles of this tracker
    arrays: dict = {}
    ranges: dict = {}

    def setup(self, ctrl, arrays: dict) -> None:
        pass

    def track(self, ctrl, x, y, psi, v, r, s):
        raise NotImplementedError


TWINS: dict[str, Twin] = {}


def register_twin(twin: Twin, replace: bool = False) -> Twin:
    """Register a tracker twin and its bundle arrays in the schema."""
    if twin.name in TWINS and not replace:
        raise ValueError(f"tracker twin {twin.name!r} is already registered")
    for k, (unit, shape, meaning) in twin.arrays.items():
        if k in schema.ARRAYS and schema.ARRAYS[k][2] != twin.name:
            raise ValueError(f"array {k!r} is already in the schema for "
                             f"{schema.ARRAYS[k][2]!r}")
        schema.ARRAYS[k] = (unit, shape, twin.name, meaning)
    schema.RANGES.update(twin.ranges)
    TWINS[twin.name] = twin
    return twin


def lookahead(ctrl, v_est):
    """The shared look-ahead schedule of PP and CL (rrjax's LookaheadSchedule)."""
    a = min(max((v_est - ctrl.v_low) / (ctrl.v_high - ctrl.v_low), 0.0), 1.0)
    l_d = ctrl.l_min + a * (ctrl.l_max - ctrl.l_min)
    if v_est > ctrl.v_high:                 # constant look-ahead time above v_high
        l_d = ctrl.l_max * v_est / ctrl.v_high
    return l_d


def pursuit(x, y, psi, tx, ty):
    """Pure Pursuit's circle to ``(tx, ty)``: ``(rho, arc length)``."""
    dx, dy = tx - x, ty - y
    d2 = dx * dx + dy * dy
    ok = d2 > 1e-12
    d = math.sqrt(d2 if ok else 1.0)
    lam = math.atan2(dy, dx) - psi
    lam = math.atan2(math.sin(lam), math.cos(lam))
    rho = 2.0 * math.sin(lam) / d if ok else 0.0
    sinc = math.sin(lam) / lam if abs(lam) > 1e-6 else 1.0 - lam * lam / 6.0
    arc = d / (sinc if abs(sinc) > 1e-9 else 1e-9) if ok else 0.0
    return rho, arc


def arc_horizon(ctrl, rho, length, s_on_line):
    """A circle of ``length`` metres, then the raceline from ``s_on_line``."""
    beyond = ctrl.line.curvature(s_on_line + np.maximum(ctrl.s_grid - length, 0.0))
    return np.where(ctrl.s_grid < length, rho, beyond)


class PurePursuit(Twin):
    name = "pp"

    def track(self, ctrl, x, y, psi, v, r, s):
        l_d = lookahead(ctrl, max(v, 0.0))
        s_t = float(np.mod(s + l_d, ctrl.line.length))
        tx, ty, _, _ = ctrl.line.point(s_t)
        rho, arc = pursuit(x, y, psi, tx, ty)
        return arc_horizon(ctrl, rho, arc, s_t), rho, None, {"lookahead_m": l_d}


class Clothoid(Twin):
    name = "cl"

    def track(self, ctrl, x, y, psi, v, r, s):
        v_est = max(v, 0.0)
        l_d = lookahead(ctrl, v_est)
        if ctrl.cl_share:
            # the steering preview point in the clothoid's first cl_preview_share (rrjax's
            # StackConfig.cl_preview_share)
            l_d = max(l_d, v_est * ctrl.steer_preview / ctrl.cl_share)
        s_t = float(np.mod(s + l_d, ctrl.line.length))
        tx, ty, tpsi, tk = ctrl.line.point(s_t)
        info = {"lookahead_m": l_d}
        # the G2 clothoid from the car's pose and measured curvature r / max(v, 0.5) to the
        # look-ahead pose and curvature, then the raceline; PP if the solve fails
        curve = g2(x, y, psi, r / max(v, 0.5), tx, ty, tpsi, tk)
        if not curve.ok:
            rho, arc = pursuit(x, y, psi, tx, ty)
            return arc_horizon(ctrl, rho, arc, s_t), rho, None, {**info,
                                                                 "clothoid_failed": True}
        total = curve.total_length
        beyond = ctrl.line.curvature(s_t + np.maximum(ctrl.s_grid - total, 0.0))
        kappa = np.where(ctrl.s_grid < total, curve.kappa(ctrl.s_grid), beyond)
        return kappa, curve.kappa0[0], None, {**info, "clothoid_length_m": total}


class Stanley(Twin):
    name = "stanley"
    fields = ("k_low", "k_high", "v_low", "v_high", "k_soft", "k_psi", "preview")
    arrays = {
        "stanley_k_low": ("1/s", "", "Stanley's cross-track gain at and below v_low"),
        "stanley_k_high": ("1/s", "", "Stanley's cross-track gain at and above v_high"),
        "stanley_v_low": ("m/s", "", "speed where the gain schedule starts"),
        "stanley_v_high": ("m/s", "", "speed where it ends"),
        "stanley_k_soft": ("m/s", "", "softening speed of the cross-track term"),
        "stanley_k_psi": ("1", "", "heading-error gain"),
        "stanley_preview": ("s", "", "the front axle is read this far ahead"),
    }
    ranges = {"stanley_k_low": ">= 0", "stanley_k_high": ">= 0", "stanley_k_soft": "> 0",
              "stanley_preview": ">= 0", "stanley_v_low": ">= 0", "stanley_v_high": "> 0"}

    def setup(self, ctrl, arrays):
        ctrl.stanley = {k: float(arrays[f"stanley_{k}"]) for k in self.fields}
        if not ctrl.stanley["v_high"] > ctrl.stanley["v_low"]:
            raise ValueError("array 'stanley_v_high' must be above 'stanley_v_low'")

    def track(self, ctrl, x, y, psi, v, r, s):
        c = ctrl.stanley
        v = max(v, 0.0)
        L = ctrl.wheelbase
        tp = c["preview"]
        psi_p = psi + r * tp
        psi_m = psi + 0.5 * r * tp
        xf = x + v * tp * math.cos(psi_m) + L * math.cos(psi_p)
        yf = y + v * tp * math.sin(psi_m) + L * math.sin(psi_p)
        ahead = L + v * tp
        sf, nf = ctrl.line.project_near(xf, yf, s + ahead)
        he = math.remainder(psi_p - ctrl.line.point(sf)[2], 2.0 * math.pi)
        a = min(max((v - c["v_low"]) / (c["v_high"] - c["v_low"]), 0.0), 1.0)
        k = c["k_low"] + a * (c["k_high"] - c["k_low"])
        delta = -c["k_psi"] * he + math.atan(k * (-nf) / (c["k_soft"] + v))
        delta = min(max(delta, -1.2), 1.2)
        rho = math.tan(delta) / L
        return arc_horizon(ctrl, rho, ahead, sf), rho, delta, {"lookahead_m": ahead,
                                                               "stanley_error_m": nf}


class MAP(Twin):
    name = "map"
    fields = ("m_l1", "q_l1", "t_clip_min", "t_clip_max", "t_steer", "lut_a_max", "lut_v_lo",
              "lut_v_hi")
    arrays = {
        "map_m_l1": ("s", "", "MAP's L1 distance per m/s"),
        "map_q_l1": ("m", "", "MAP's L1 distance at standstill"),
        "map_t_clip_min": ("m", "", "least L1 distance"),
        "map_t_clip_max": ("m", "", "largest L1 distance"),
        "map_t_steer": ("s", "", "the lookup speed is the profile's this far ahead"),
        "map_lut": ("rad", "a,v", "steering angle over |lateral acceleration| x speed (the "
                    "inverted steering lookup table, regular grids)"),
        "map_lut_a_max": ("m/s^2", "", "the table's lateral accelerations 0..a_max"),
        "map_lut_v_lo": ("m/s", "", "the table's lowest speed"),
        "map_lut_v_hi": ("m/s", "", "the table's highest speed"),
    }
    ranges = {"map_m_l1": ">= 0", "map_t_clip_min": "> 0", "map_t_clip_max": "> 0",
              "map_t_steer": ">= 0", "map_lut_a_max": "> 0", "map_lut_v_lo": ">= 0",
              "map_lut_v_hi": "> 0"}

    def setup(self, ctrl, arrays):
        ctrl.map = {k: float(arrays[f"map_{k}"]) for k in self.fields}
        ctrl.map_lut = np.asarray(arrays["map_lut"], float)
        if ctrl.map_lut.ndim != 2 or min(ctrl.map_lut.shape) < 2:
            raise ValueError(f"array 'map_lut' must be a 2-D table, got {ctrl.map_lut.shape}")

    @staticmethod
    def _hat(u, n):
        u = min(max(u, 0.0), n - 1.0)
        return np.maximum(0.0, 1.0 - np.abs(u - np.arange(n, dtype=float)))

    def steer(self, ctrl, a_lat, v):
        c, lut = ctrl.map, ctrl.map_lut
        n_a, n_v = lut.shape
        ha = self._hat(abs(a_lat) / c["lut_a_max"] * (n_a - 1), n_a)
        hv = self._hat((v - c["lut_v_lo"]) / (c["lut_v_hi"] - c["lut_v_lo"]) * (n_v - 1), n_v)
        return float(np.sign(a_lat) * np.sum(ha[:, None] * hv[None, :] * lut))

    def track(self, ctrl, x, y, psi, v, r, s):
        c, line = ctrl.map, ctrl.line
        v = max(v, 0.0)
        px, py, ppsi, _ = line.point(s)
        n = -(x - px) * math.sin(ppsi) + (y - py) * math.cos(ppsi)
        lo = max(c["t_clip_min"], math.sqrt(2.0) * abs(n))
        l1 = min(max(c["q_l1"] + c["m_l1"] * v, lo), max(lo, c["t_clip_max"]))
        s_t = float(np.mod(s + l1, line.length))
        tx, ty, _, _ = line.point(s_t)
        dx, dy = tx - x, ty - y
        d2 = dx * dx + dy * dy
        ok = d2 > 1e-12
        d = math.sqrt(d2 if ok else 1.0)
        sin_eta = (-math.sin(psi) * dx + math.cos(psi) * dy) / d if ok else 0.0
        v_lu = ctrl.speed_scale * float(line._lin(line.v, s + v * c["t_steer"]))
        a_lat = 2.0 * v_lu * v_lu * sin_eta / l1
        delta = self.steer(ctrl, a_lat, v_lu)
        rho, arc = pursuit(x, y, psi, tx, ty)
        return arc_horizon(ctrl, rho, arc, s_t), rho, delta, {"lookahead_m": l1,
                                                              "map_lateral_accel": a_lat}


for _t in (PurePursuit(), Clothoid(), Stanley(), MAP()):
    register_twin(_t)
