"""The path trackers the car runtime runs: the numpy twins of rrjax's tracker components
(``rrjax.components``), registered by the same names.

A twin reads its numbers from the bundle (``setup``: its arrays, named in
:data:`rrdeploy.schema.ARRAYS` with their units and the tracker that needs them) and, each
cycle, returns the curvature horizon over the controller's node grid, the curvature at the car
(what the MS-NN's first window sample reads), its own steering angle (``None``: the paper's
kinematic law ``atan(rho(v steer_preview) L)`` off the horizon) and diagnostics. The
arithmetic mirrors the rrjax component operation for operation.

A team's own tracker: subclass :class:`Twin`, then :func:`rrdeploy.twins.register_twin` (its
arrays join the schema) before loading a bundle that names it.
"""

from __future__ import annotations

import math

import numpy as np

from rrdeploy.clothoid import g2
from rrdeploy.twins import REGISTRY, Component, register_twin


class Twin(Component):
    """Base class of a tracker twin (see the module)."""

    slot = "controller"

    def track(self, ctrl, x, y, psi, v, r, s):
        raise NotImplementedError


TWINS: dict[str, Twin] = REGISTRY["controller"]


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


class MPC(Twin):
    """rrjax.control.mpc: the kinematic single-track MPC, the same fixed iteration counts
    (Gauss-Newton linearisations x OSQP-style ADMM iterations) operation for operation."""

    name = "mpc"
    fields = ("q_n", "q_mu", "r_ff", "r_rate", "preview", "t_step", "steer_tau", "delta_max",
              "rate_max", "a_up", "rho", "lr")
    N_STEPS, SQP_ITERS, ADMM_ITERS = 20, 2, 30
    SIGMA, ALPHA, V_FLOOR, DEN_FLOOR = 1e-6, 1.6, 0.3, 0.1
    arrays = {
        "mpc_q_n": ("1/m^2", "", "MPC's lateral offset weight"),
        "mpc_q_mu": ("1/rad^2", "", "MPC's heading error weight"),
        "mpc_r_ff": ("1/rad^2", "", "weight of the command's distance from atan(L kappa)"),
        "mpc_r_rate": ("s^2/rad^2", "", "steering rate weight"),
        "mpc_preview": ("s", "", "dead time carried before the horizon starts"),
        "mpc_t_step": ("s", "", "the model's time step"),
        "mpc_steer_tau": ("s", "", "the steering servo's first-order lag in the model"),
        "mpc_delta_max": ("rad", "", "steering limit in the model"),
        "mpc_rate_max": ("rad/s", "", "steering rate limit in the model"),
        "mpc_a_up": ("m/s^2", "", "the horizon's speed rises no faster than this"),
        "mpc_rho": ("1", "", "ADMM step relative to the Hessian's mean diagonal"),
        "mpc_lr": ("m", "", "centre of gravity to rear axle in the model"),
    }
    ranges = {"mpc_q_n": ">= 0", "mpc_q_mu": ">= 0", "mpc_r_ff": ">= 0", "mpc_r_rate": ">= 0",
              "mpc_preview": ">= 0", "mpc_t_step": "> 0", "mpc_steer_tau": "> 0",
              "mpc_delta_max": "> 0", "mpc_rate_max": "> 0", "mpc_a_up": "> 0",
              "mpc_rho": "> 0", "mpc_lr": ">= 0"}

    def setup(self, ctrl, arrays):
        ctrl.mpc = {k: float(arrays[f"mpc_{k}"]) for k in self.fields}
        if not ctrl.mpc["r_ff"] + ctrl.mpc["r_rate"] > 0:
            raise ValueError("arrays 'mpc_r_ff' + 'mpc_r_rate' must be > 0")
        n = self.N_STEPS
        D = np.eye(n) - np.eye(n, k=-1)
        ctrl.mpc_D, ctrl.mpc_DtD, ctrl.mpc_C = D, D.T @ D, np.vstack([np.eye(n), D])
        ctrl.mpc_v = ctrl.line.v.tolist()           # the profile, for scalar reads

    @staticmethod
    def _slip1(k, L, d):
        """The slip angle at ``k = lr / L``, its derivative, the yaw rate per speed and its
        derivative, for one float (rrjax's ``mpc._slip``)."""
        tan_d = math.tan(d)
        beta = math.atan(k * tan_d)
        sec2 = 1.0 + tan_d * tan_d
        beta_d = k * sec2 / (1.0 + k * k * tan_d * tan_d)
        cb, sb = math.cos(beta), math.sin(beta)
        return beta, beta_d, cb * tan_d / L, (cb * sec2 - sb * beta_d * tan_d) / L

    def _rollout(self, c, L, x0, u, v, kap, sens=True):
        """The model's states ``(N + 1, 3)`` and (``sens``) the rows of ``d n_k / d u`` and
        ``d mu_k / d u`` ``(N, N)`` each."""
        dt = c["t_step"]
        a = 1.0 - math.exp(-dt / c["steer_tau"])
        ka = c["lr"] / L
        n_u = len(u)
        xs = [tuple(x0)]
        Jn, Jm = np.zeros((n_u, n_u)), np.zeros((n_u, n_u))
        S0, S1, S2 = np.zeros(n_u), np.zeros(n_u), np.zeros(n_u)
        n, mu, d = (float(q) for q in x0)
        ul, vl, kl = u.tolist(), v.tolist(), kap.tolist()
        for k in range(n_u):
            vk, kk = vl[k], kl[k]
            den_raw = 1.0 - kk * n
            ok = den_raw > self.DEN_FLOOR
            den = den_raw if ok else self.DEN_FLOOR
            beta, beta_d, w, w_d = self._slip1(ka, L, d)
            ct, st = math.cos(mu + beta), math.sin(mu + beta)
            if sens:
                dv = dt * vk
                a01, a02 = dv * ct, dv * ct * beta_d
                a10 = -dv * kk * kk * ct / (den * den) if ok else 0.0
                a11, a12 = 1.0 + dv * kk * st / den, dv * (w_d + kk * st * beta_d / den)
                S0, S1, S2 = (S0 + a01 * S1 + a02 * S2, a10 * S0 + a11 * S1 + a12 * S2,
                              (1.0 - a) * S2)
                S2[k] += a
                Jn[k], Jm[k] = S0, S1
            n, mu, d = (n + dt * vk * st, mu + dt * vk * (w - kk * ct / den),
                        d + a * (ul[k] - d))
            xs.append((n, mu, d))
        return np.array(xs), Jn, Jm

    def _qp(self, ctrl, c, xs, Jn, Jm, u_bar, u_ff, d0):
        """The Gauss-Newton QP by ADMM in the scaled form (rrjax's iteration, the dual kept
        divided by rho: the same numbers to rounding)."""
        n_u = u_bar.shape[0]
        dt = c["t_step"]
        D, DtD, C = ctrl.mpc_D, ctrl.mpc_DtD, ctrl.mpc_C
        rn, rm = xs[1:, 0] - Jn @ u_bar, xs[1:, 1] - Jm @ u_bar
        q_n, q_mu, r_ff = max(c["q_n"], 0.0), max(c["q_mu"], 0.0), max(c["r_ff"], 0.0)
        w_rate = max(c["r_rate"], 0.0) / (dt * dt)
        eye = np.eye(n_u)
        H = q_n * Jn.T @ Jn + q_mu * Jm.T @ Jm + r_ff * eye + w_rate * DtD
        g = q_n * Jn.T @ rn + q_mu * Jm.T @ rm - r_ff * u_ff - w_rate * d0 * D[0]
        rho = c["rho"] * max(np.trace(H) / n_u, 1e-9)
        Minv = np.linalg.inv(H + self.SIGMA * eye + rho * (eye + DtD))
        P, b, K = self.SIGMA * Minv, -(Minv @ g), rho * (Minv @ C.T)
        step = c["rate_max"] * dt
        lo = np.concatenate([-c["delta_max"] * np.ones(n_u), -step * np.ones(n_u)])
        hi = -lo
        lo[n_u] += d0
        hi[n_u] += d0
        al, bl = self.ALPHA, 1.0 - self.ALPHA
        u = u_bar
        z = np.minimum(np.maximum(C @ u, lo), hi)
        yy = np.zeros(2 * n_u)
        for _ in range(self.ADMM_ITERS):
            u_t = P @ u + b + K @ (z - yy)
            t = al * (C @ u_t) + bl * z + yy
            z_new = np.minimum(np.maximum(t, lo), hi)
            yy = t - z_new
            z = z_new
            u = al * u_t + bl * u
        return u

    def track(self, ctrl, x, y, psi, v, r, s):
        c, line = ctrl.mpc, ctrl.line
        v = max(v, 0.0)
        L = ctrl.wheelbase
        dmax = c["delta_max"]
        d0 = min(max(math.atan(L * r / max(v, 0.5)), -dmax), dmax)
        tp = c["preview"]
        psi_p = psi + r * tp
        psi_m = psi + 0.5 * r * tp
        ka = c["lr"] / L
        slip0 = self._slip1(ka, L, d0)
        beta0 = slip0[0]
        xp = x + v * tp * math.cos(psi_m + beta0)
        yp = y + v * tp * math.sin(psi_m + beta0)
        ahead = v * tp
        sp, n0 = line.project_near(xp, yp, s + ahead)
        mu0 = math.remainder(psi_p - line.point(sp)[2], 2.0 * math.pi)
        dt = c["t_step"]
        n_u = self.N_STEPS
        dist, vs = np.zeros(n_u), np.zeros(n_u)
        acc = 0.0
        prof, nk, ds, length_l = ctrl.mpc_v, line.n, line.ds, line.length
        for k in range(n_u):
            q = ((sp + acc) % length_l) / ds                    # the profile, as Line._lin
            i = min(max(int(math.floor(q)), 0), nk - 1)
            f = q - i
            v_prof = (1 - f) * prof[i] + f * prof[(i + 1) % nk]
            vk = min(ctrl.speed_scale * v_prof, max(v, self.V_FLOOR) + c["a_up"] * dt * k)
            vk = max(vk, self.V_FLOOR)
            dist[k], vs[k] = acc, vk
            acc = acc + dt * vk
        dist_end = acc
        kap = line.curvature(sp + dist)
        u_ff = np.clip(np.arctan(L * kap), -dmax, dmax)
        x0 = np.array([n0, mu0, d0])
        u = u_ff
        for _ in range(self.SQP_ITERS):
            xs, Jn, Jm = self._rollout(c, L, x0, u, vs, kap)
            u = np.clip(self._qp(ctrl, c, xs, Jn, Jm, u, u_ff, d0), -dmax, dmax)
        xs = self._rollout(c, L, x0, u, vs, kap, sens=False)[0]
        step = c["rate_max"] * dt
        delta = float(min(max(u[0], max(-dmax, d0 - step)), min(dmax, d0 + step)))
        length = ahead + dist_end
        rho_path = np.array([self._slip1(ka, L, d)[2] for d in xs[1:, 2].tolist()])
        s_rel = ctrl.s_grid - ahead
        on_path = np.interp(s_rel, dist, rho_path)
        beyond = line.curvature(sp + dist_end + np.maximum(s_rel - dist_end, 0.0))
        kappa = np.where(s_rel < 0.0, slip0[2],
                         np.where(ctrl.s_grid < length, on_path, beyond))
        return kappa, self._slip1(ka, L, delta)[2], delta, {
            "lookahead_m": length, "mpc_offset_m": n0, "mpc_first_command": float(u[0])}


for _t in (PurePursuit(), Clothoid(), Stanley(), MAP(), MPC()):
    register_twin(_t)
