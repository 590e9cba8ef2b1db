"""Driving logs with a known answer, for checking an MS-NN fit end to end."""

from __future__ import annotations

import numpy as np

from rrjax.msnn.logs import DriveLog


def synthetic_log(rng, T: float = 24.0, rate: float = 150.0, noise: float = 0.004,
                  coupling: bool = True, wheelbase: float = 0.33, lag: float = 0.2) -> DriveLog:
    """A ``T``-second log at ``rate`` Hz whose steering follows a known law: the extended
    MS-NN's handling diagram (``Q = 0.008 + 0.002 v + 0.004 ax``, with ``coupling``
    ``S = 0.0015 - 0.0002 v + 0.0006 ax``) led by ``lag`` seconds, plus white ``noise`` [rad].
    Speed and curvature are broadband (identifiable taps). A fit should recover the noise
    floor and an FIR peak at ``lag``."""
    t = np.arange(0, T, 1 / rate)
    v = 2.6 + 1.2 * np.sin(0.41 * t) + 0.3 * np.sin(1.3 * t + 1)
    knots = np.arange(0, T + 0.5, 0.25)                # broadband path: identifiable taps
    rho = 0.9 * np.sin(0.9 * t) + np.interp(t, knots, 0.6 * rng.normal(size=knots.size))
    ay = rho * v ** 2
    ax = np.gradient(v, t)
    r = rho * v
    phi = rho * wheelbase + (0.008 + 0.002 * v + 0.004 * ax) * ay
    if coupling:
        phi = phi + (0.0015 - 0.0002 * v + 0.0006 * ax) * ay * ay
    steer = np.interp(t + lag, t, phi) + noise * rng.normal(size=t.size)
    psi = np.cumsum(r) / rate
    x = np.cumsum(v * np.cos(psi)) / rate
    y = np.cumsum(v * np.sin(psi)) / rate
    return DriveLog(t=t, x=x, y=y, psi=np.angle(np.exp(1j * psi)), v=v, r=r, ax=ax, ay=ay,
                    steer_cmd=steer)
