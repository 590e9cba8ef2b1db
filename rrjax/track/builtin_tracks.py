"""Built-in synthetic replicas of the paper's indoor circuits, Track A and Track B.

The paper (Piccinini et al. 2026, Sec. IV) describes Track A as "a near-oval baseline layout,
approximately 18 m long and 1.6-2.1 m wide", and Track B as extending Track A "by introducing
an additional turn, increasing curvature variability and inducing more frequent and asymmetric
steering actions". The layouts themselves are only shown in figures, so rrjax builds replicas
from those numbers. Both are driven counter-clockwise (left turns have kappa > 0); s = 0 is on
the lower straight, heading east.

Construction: each centreline is defined by its *curvature profile* ``kappa(s)``, a sequence of
straights and turns whose curvature rises and falls with raised-cosine ramps (clothoid-like,
C-infinity), integrated to heading and position. The small misclosure left by the asymmetric
turns is removed by a linear-in-s shift of the position, which keeps the curve smooth and its
heading and curvature continuous across the seam; the result is sampled every 2 cm and fitted
by the periodic C2 spline of :mod:`rrjax.track.spline`.

Track A (near-oval), 17.98 m:
  lower straight 3.75 m, right-end turn at radius 1.55 m, upper straight 3.75 m, left-end turn
  at radius 1.35 m, each turn with 1.0 m curvature ramps in and out. As in a stadium with
  those end radii 4.55 m apart, the straights are the outer tangents (tilted by
  ``asin(0.2 / 4.55)``), and they are 40 m-radius arcs rather than lines, so A's curvature
  is positive all the way round (0.025 to 0.77 1/m). Total width 1.6 m on the straights,
  growing smoothly (over about 2 m) with the turn's curvature to 2.1 m at the apex (widened
  corners), split evenly.

Track B (Track A plus a turn), 20.59 m:
  as A, with the lower straight replaced by a left-right-left sequence pushing into the
  infield (5.2 m in all): a left flick (+0.4 rad, peak curvature +0.8 1/m above the base),
  a right turn (-0.8 rad, peak -0.9 1/m, i.e. about 1.15 m radius), a left flick back
  (+0.4 rad); the upper straight is lengthened to close the lap. Curvature ranges from -0.88
  to 0.83 1/m and changes sign twice per lap where A's never does; the steering becomes
  asymmetric. Total width 1.6 m on the straights and through the new turn, 2.0 m at the apex
  of the end turns.

The numbers (length, width range, curvature extrema, sign changes) are checked in the tests
and printed by ``rrjax track show``.
"""

from __future__ import annotations

import functools

import numpy as np

from rrjax.track.reference_line import Track

_SPACING = 0.02  # sampling of the construction curve [m]
_RAMP = 1.0  # curvature ramp length of the end turns [m]
_STRAIGHT_RADIUS = 40.0  # the indoor "straights" bow slightly outwards [m]


def _turn(angle: float, radius: float, ramp: float = _RAMP):
    """A turn as (length, kappa(u) for u in [0, length]): plateau 1/radius with cosine ramps.

    The ramps integrate to ``ramp / 2`` each, so the plateau is ``angle * radius - ramp``.
    """
    kp = np.sign(angle) / radius
    plateau = abs(angle) * radius - ramp
    if plateau < 0:
        raise ValueError("turn too short for its ramps")
    length = plateau + 2 * ramp

    def kappa(u):
        up = np.clip(u / ramp, 0, 1)
        down = np.clip((length - u) / ramp, 0, 1)
        return kp * 0.5 * (1 - np.cos(np.pi * np.minimum(up, down)))

    return length, kappa


def _flick(angle: float, peak: float):
    """A pure raised-cosine curvature bump turning ``angle`` with peak curvature ``peak``."""
    length = 2 * abs(angle) / abs(peak)
    kp = np.sign(angle) * abs(peak)
    return length, lambda u: kp * 0.5 * (1 - np.cos(2 * np.pi * np.clip(u / length, 0, 1)))


def _straight(length: float):
    return length, lambda u: np.zeros_like(u)


def _integrate(segments, tags, base: float, psi0: float):
    """Integrate ``kappa = base + segment profile``; heading starts at ``psi0``.

    Returns the points (M, 2), the corner weight (M,) (|segment curvature| x tag), the
    misclosure (2,) and the arc lengths (M,).
    """
    total = sum(length for length, _ in segments)
    m = int(np.ceil(total / _SPACING))
    s = np.arange(m) * (total / m)
    kappa = np.full(m, base)
    weight = np.zeros(m)
    start = 0.0
    for (length, k), tag in zip(segments, tags):
        inside = (s >= start) & (s < start + length)
        bump = k(s[inside] - start)
        kappa[inside] += bump
        weight[inside] = np.abs(bump) * tag
        start += length
    # Heading and position by the trapezoidal rule on the fine grid (closing the loop).
    h = total / m
    k_closed = np.append(kappa, kappa[0])
    turning = np.concatenate([[0.0], np.cumsum(0.5 * (k_closed[1:] + k_closed[:-1]) * h)])
    # Exact 2*pi turning: scale the tiny quadrature error out of the heading.
    psi = psi0 + turning * (2 * np.pi / turning[-1])
    c = np.c_[np.cos(psi), np.sin(psi)]
    xy = np.vstack([[0.0, 0.0], np.cumsum(0.5 * (c[1:] + c[:-1]) * h, axis=0)])
    # Remove the misclosure by the linear shift p(s) -= (s / L) * closure (keeps C-infinity).
    closure = xy[-1]
    xy = xy[:-1] - (s / total)[:, None] * closure[None, :]
    return xy, weight, closure, total


def _layout(lower_segments, upper_length: float, apex_extra: float):
    """Lower straight (or feature), right-end turn, upper straight, left-end turn.

    As in a stadium whose end radii differ (1.55 m right, 1.35 m left, centres 4.55 m apart)
    the straights are the outer tangents, tilted by ``beta = asin(0.2 / 4.55)``; everything
    rides on the straights' base curvature ``1/40 1/m``, which the end turns give back.
    """
    beta = np.arcsin((1.55 - 1.35) / 4.55)
    base = 1.0 / _STRAIGHT_RADIUS
    total = sum(length for length, _ in lower_segments) + upper_length + 2 * np.pi * 1.45
    for _ in range(3):  # the turns' angles depend on the lap length through the base
        right = _turn(np.pi + 2 * beta - 0.5 * base * total, 1.55)
        left = _turn(np.pi - 2 * beta - 0.5 * base * total, 1.35)
        segments = [*lower_segments, right, _straight(upper_length), left]
        total = sum(length for length, _ in segments)
    tags = [0.0] * len(lower_segments) + [1.55, 0.0, 1.35]
    xy, weight, closure, _ = _integrate(segments, tags, base, psi0=-beta)
    # Widen the corners smoothly: the turn's normalised curvature, averaged over 2 m.
    window = int(round(2.0 / _SPACING))
    kernel = np.hanning(window) / np.hanning(window).sum()
    w = np.clip(weight, 0, 1)
    padded = np.concatenate([w[-window:], w, w[:window]])
    smooth = np.convolve(padded, kernel, mode="same")[window:-window]
    return xy, 1.6 + apex_extra * smooth / smooth.max(), closure


def _track_a_points():
    xy, width, _ = _layout([_straight(3.75)], upper_length=3.75, apex_extra=0.5)
    return xy, width


def _track_b_points():
    lower = [_straight(0.5), _flick(0.4, 0.8), _straight(0.2), _flick(-0.8, 0.9),
             _straight(0.2), _flick(0.4, 0.8), _straight(0.5)]
    upper = 3.75
    # Lengthen the upper straight until the lap closes along it (fixed-point passes).
    for _ in range(3):
        _, _, closure = _layout(lower, upper, 0.4)
        upper += closure[0]
    xy, width, _ = _layout(lower, upper, 0.4)
    return xy, width


_BUILDERS = {"A": _track_a_points, "B": _track_b_points}


@functools.lru_cache(maxsize=None)
def _builtin_cached(name: str, ds: float) -> Track:
    pts, width = _BUILDERS[name]()
    return Track.from_points(pts, 0.5 * width, 0.5 * width, smoothing_rms=0.0, ds=ds,
                             name=f"Track {name}")


def builtin(name: str, ds: float = 0.05) -> Track:
    """Track ``"A"`` or ``"B"`` (see the module docstring), knots every ~``ds`` metres."""
    key = str(name).upper()
    if key not in _BUILDERS:
        raise ValueError(f"unknown built-in track {name!r}: expected one of {sorted(_BUILDERS)}")
    return _builtin_cached(key, float(ds))


def builtin_names() -> list[str]:
    return sorted(_BUILDERS)
