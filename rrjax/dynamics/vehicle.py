"""The virtual RoboRacer: vehicle parameters, tyres and single-track models (body frame).

State of the chassis ``q = [x, y, psi, vx, vy, r]`` (world position [m], heading [rad], body
velocities [m/s], yaw rate [rad/s]); inputs: front steering angle ``delta`` [rad] and the
longitudinal acceleration ``ax`` the drive delivers [m/s^2].

Models (``VehicleConfig.model``):

* ``"kinematic"``: ``vy = vx lr tan(delta) / L``, ``r = vx tan(delta) / L``, held by a fast
  first-order relaxation (time constant ``tau_kin``) so the state stays 6-dimensional.
* ``"linear"``: dynamic single track with linear tyres ``Fy = C alpha Fz`` (the f1tenth_gym /
  CommonRoad cornering stiffness per unit load, ``C_Sf``, ``C_Sr``).
* ``"mf"`` (default): simplified Magic Formula
  ``Fy = mu Fz D sin(C atan(B alpha - E (B alpha - atan(B alpha))))``.

Loads with longitudinal transfer: ``Fzf = m (g lr - ax h) / L``, ``Fzr = m (g lf + ax h) / L``.
Slip angles ``alpha_f = delta - atan2(vy + lf r, vx)``, ``alpha_r = -atan2(vy - lr r, vx)``
(``vx`` floored at ``v_blend_low`` inside the arctan, guarded before use). Body equations:

    vx' = ax + vy r - Fyf sin(delta) / m
    vy' = (Fyf cos(delta) + Fyr) / m - vx r
    r'  = (lf Fyf cos(delta) - lr Fyr) / Iz

Below ``v_blend_high`` the dynamic derivatives are blended smoothly (``smoothstep`` weight
between ``v_blend_low`` and ``v_blend_high``) with the kinematic ones, so values and gradients
are finite at ``vx = 0`` and the car does not spin up from slip-angle noise at rest.

A team's own chassis model (another tyre law, a learned residual on the single track) joins
by name: a :class:`ChassisModel` registered with :func:`register_model` is a
``VehicleConfig.model`` like the built-in ones, driven by the same actuators, sensors and
integrator (``docs/components.md``).

The trigonometry is :mod:`rrjax.numerics`' vectorised ``sincos`` and ``atan`` (XLA's are
scalar library calls on the CPU, most of a step's time); ``tan(delta)`` is ``sin / cos``.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np
from flax import struct

from rrjax.components import registry
from rrjax.numerics import atan, once, sin, sincos

G = 9.81


# the built-in plant models (models(): with the registered ones)
MODELS = ("kinematic", "linear", "mf", "mjx")


class ChassisModel:
    """A plant model of the chassis: ``rates(p, q, delta, ax)`` returns the six rates
    ``(x', y', psi', vx', vy', r')`` of ``q = (x, y, psi, vx, vy, r)`` (a tuple of arrays) for
    the steering angle ``delta`` the servo reached and the drive's acceleration ``ax``, from the
    car's :class:`VehicleParams` ``p`` (pure jax, NaN-free at standstill: the built-in models
    blend into the kinematic car below ``v_blend_high``). Registered in slot ``"plant"`` of
    :mod:`rrjax.components.registry` (:func:`register_model`), it is a ``VehicleConfig.model``."""

    name: str = ""

    def rates(self, p, q, delta, ax) -> tuple:
        raise NotImplementedError


def register_model(name: str, target: str, **kw):
    """Register a :class:`ChassisModel` (``"module:attribute"``) as plant model ``name``."""
    return registry.register("plant", name, target, **kw)


def models() -> tuple:
    """Every plant model a ``VehicleConfig`` may name: the built-in :data:`MODELS`, then the
    registered ones."""
    return registry.names("plant")


@dataclasses.dataclass(frozen=True)
class MJXCar:
    """Geometry and suspension of the multibody (``model="mjx"``) car that
    :class:`VehicleParams` does not hold (static; see ``rrjax.dynamics.mjx_car``)."""

    wheel_radius: float = 0.05          # [m]
    track: float = 0.27                 # [m], wheel centre to wheel centre
    wheel_mass: float = 0.1             # [kg] each (part of the vehicle's mass)
    roll_inertia_ratio: float = 0.4     # Ix / Iz
    pitch_inertia_ratio: float = 1.0    # Iy / Iz
    susp_frequency: float = 6.0         # [Hz] heave natural frequency of a corner
    susp_damping_ratio: float = 0.5
    susp_travel: float = 0.03           # [m] each way
    steer_kp: float = 20.0              # steering servo stiffness [N m / rad]
    steer_kv: float = 0.2               # steering servo damping [N m s / rad]
    substeps: int = 4                   # MuJoCo steps per control tick (600 Hz at 150 Hz)
    solver_iterations: int = 4          # constraint solver (4 frictionless contacts, limits)

    def __post_init__(self):
        for k in ("wheel_radius", "track", "wheel_mass", "roll_inertia_ratio",
                  "pitch_inertia_ratio", "susp_frequency", "susp_damping_ratio", "susp_travel",
                  "steer_kp", "steer_kv"):
            v = getattr(self, k)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"MJXCar.{k} must be > 0, got {v}")
        if self.substeps < 1 or self.solver_iterations < 1:
            raise ValueError(f"MJXCar.substeps and solver_iterations must be >= 1, got "
                             f"{self.substeps}, {self.solver_iterations}")


@dataclasses.dataclass(frozen=True)
class VehicleConfig:
    """Structural (static) choices of the plant."""

    model: str = "mf"  # "kinematic" | "linear" | "mf" | "mjx" (the MuJoCo multibody car)
    substeps: int = 2  # RK4 sub-steps per control tick (300 Hz RK4: stable to ~1000 1/s)
    dt: float = 1.0 / 150.0  # control tick [s]
    steer_delay_ticks: int = 8  # steering dead time (ring buffer) [ticks]
    # True: steer_delay_ticks is the buffer's length, the largest dead time, and each car's
    # own dead time is VehicleParams.steer_delay (traced: cars of different dead times share
    # one compiled rollout). False: the dead time is steer_delay_ticks, static.
    steer_delay_traced: bool = False
    sensor_delay_ticks: int = 1  # estimate delay [ticks]
    # the onboard computer's overruns (VehicleParams.compute_*): a tick whose compute time
    # passes dt holds the last commands and sends its own one tick late; past
    # compute_timeout it is dropped and the next tick is skipped too (the paper, Sec. V-D)
    overruns: bool = False
    compute_timeout: float = 0.010  # [s]
    mjx: MJXCar = MJXCar()  # the multibody car's extra geometry (model "mjx" only)

    def __post_init__(self):
        if self.model not in models():
            raise ValueError(f"model must be one of {models()}, got {self.model!r}")
        if self.substeps < 1 or self.dt <= 0:
            raise ValueError("substeps must be >= 1 and dt > 0")
        if self.steer_delay_ticks < 0 or self.sensor_delay_ticks < 0:
            raise ValueError("delays must be >= 0 ticks")
        if not self.compute_timeout >= self.dt:
            raise ValueError(f"compute_timeout must be >= dt ({self.dt} s), got "
                             f"{self.compute_timeout}")


@struct.dataclass
class VehicleParams:
    """Physical parameters (all traced leaves; SI units). See :func:`make_params`."""

    m: jnp.ndarray  # mass [kg]
    Iz: jnp.ndarray  # yaw inertia [kg m^2]
    lf: jnp.ndarray  # CoG to front axle [m]
    lr: jnp.ndarray  # CoG to rear axle [m]
    h: jnp.ndarray  # CoG height [m]
    mu: jnp.ndarray  # friction coefficient (scales all tyre forces)
    C_Sf: jnp.ndarray  # linear cornering stiffness per load, front [1/rad]
    C_Sr: jnp.ndarray  # rear [1/rad]
    B_f: jnp.ndarray  # Magic Formula, front: stiffness, shape, peak, curvature
    C_f: jnp.ndarray
    D_f: jnp.ndarray
    E_f: jnp.ndarray
    B_r: jnp.ndarray
    C_r: jnp.ndarray
    D_r: jnp.ndarray
    E_r: jnp.ndarray
    width: jnp.ndarray  # footprint [m]
    length: jnp.ndarray
    # steering actuator
    delta_max: jnp.ndarray  # [rad]
    delta_rate_max: jnp.ndarray  # [rad/s]
    steer_tau: jnp.ndarray  # first-order lag [s]
    # dead time [ticks] where VehicleConfig.steer_delay_traced is on (rounded, at most the
    # buffer's length); < 0: the buffer's length, VehicleConfig.steer_delay_ticks
    steer_delay: jnp.ndarray
    # drive (VESC-like speed loop)
    speed_kp: jnp.ndarray  # [1/s]
    speed_ki: jnp.ndarray  # [1/s^2]
    accel_tau: jnp.ndarray  # acceleration lag [s]
    a_max: jnp.ndarray  # traction-limited acceleration [m/s^2]
    a_min: jnp.ndarray  # braking limit [m/s^2] (< 0)
    v_switch: jnp.ndarray  # above it the drive is power-limited: a <= a_max v_switch / v
    v_max: jnp.ndarray  # top speed [m/s]
    # sensors (noise standard deviations and biases)
    pos_noise: jnp.ndarray  # [m]
    yaw_noise: jnp.ndarray  # [rad]
    speed_noise: jnp.ndarray  # [m/s]
    gyro_noise: jnp.ndarray  # [rad/s]
    gyro_bias: jnp.ndarray  # [rad/s]
    accel_noise: jnp.ndarray  # [m/s^2]
    accel_bias: jnp.ndarray  # [m/s^2]
    # the onboard computer: mean compute time of each module per stack tick [s] (0: instant)
    # and the spread of every module's log-normal time (sigma of its log); used where
    # VehicleConfig.overruns is on (the paper's overrun hold and 10 ms skip)
    compute_track: jnp.ndarray    # path tracking (PP or CL) and the kinematic steering
    compute_fbga_pp: jnp.ndarray  # one FBGA re-plan over PP's arc curvatures
    compute_fbga_cl: jnp.ndarray  # one FBGA re-plan over CL's clothoid curvatures
    compute_msnn: jnp.ndarray     # one MS-NN inference
    compute_spread: jnp.ndarray
    # low-speed blend
    v_blend_low: jnp.ndarray
    v_blend_high: jnp.ndarray
    tau_kin: jnp.ndarray

    @property
    def wheelbase(self):
        return self.lf + self.lr


_DEFAULTS = dict(
    h=0.074, mu=1.0, C_Sf=4.718, C_Sr=5.4562,
    B_f=7.4, C_f=1.2, D_f=1.0, E_f=0.0, B_r=7.4, C_r=1.2, D_r=1.0, E_r=0.0,
    width=0.31, length=0.58, delta_max=0.4189, delta_rate_max=3.2, steer_tau=0.05,
    steer_delay=-1.0, speed_kp=4.0, speed_ki=0.0, accel_tau=0.05, a_max=9.51, a_min=-9.51,
    v_switch=7.319,
    v_max=20.0, pos_noise=0.0, yaw_noise=0.0, speed_noise=0.0, gyro_noise=0.0, gyro_bias=0.0,
    accel_noise=0.0, accel_bias=0.0, compute_track=0.0, compute_fbga_pp=0.0,
    compute_fbga_cl=0.0, compute_msnn=0.0, compute_spread=0.0, v_blend_low=0.5,
    v_blend_high=1.0, tau_kin=0.02,
)


def make_params(**kwargs) -> VehicleParams:
    """Build and validate :class:`VehicleParams` (defaults: f1tenth_gym's car where it has one).

    Raises ``ValueError`` naming the field for non-physical values (negative mass,
    ``lf + lr <= 0``, non-positive time constants, braking limit >= 0, ...).
    """
    required = ("m", "Iz", "lf", "lr")
    missing = [k for k in required if k not in kwargs]
    if missing:
        raise ValueError(f"vehicle parameters missing: {missing}")
    unknown = set(kwargs) - set(required) - set(_DEFAULTS)
    if unknown:
        raise ValueError(f"unknown vehicle parameters: {sorted(unknown)}")
    values = {**_DEFAULTS, **kwargs}
    _validate(values)
    return VehicleParams(**{k: jnp.asarray(float(v)) for k, v in values.items()})


def _validate(v):
    positive = ["m", "Iz", "mu", "width", "length", "delta_max", "delta_rate_max", "a_max",
                "v_max", "B_f", "C_f", "D_f", "B_r", "C_r", "D_r", "C_Sf", "C_Sr", "v_blend_high",
                "tau_kin"]
    for k in positive:
        if not (np.isfinite(v[k]) and v[k] > 0):
            raise ValueError(f"vehicle parameter {k} must be > 0, got {v[k]}")
    for k in ("lf", "lr"):
        if not (np.isfinite(v[k]) and v[k] >= 0):
            raise ValueError(f"vehicle parameter {k} must be >= 0 m, got {v[k]}")
    if not v["lf"] + v["lr"] > 0:
        raise ValueError(f"wheelbase lf + lr must be > 0 m, got {v['lf'] + v['lr']}")
    if not np.isfinite(v["steer_delay"]):
        raise ValueError(f"vehicle parameter steer_delay must be finite [ticks] (< 0: the "
                         f"config's steer_delay_ticks), got {v['steer_delay']}")
    for k in ("steer_tau", "accel_tau", "h", "speed_kp", "speed_ki", "v_switch", "v_blend_low",
              "pos_noise", "yaw_noise", "speed_noise", "gyro_noise", "accel_noise",
              "compute_track", "compute_fbga_pp", "compute_fbga_cl", "compute_msnn",
              "compute_spread"):
        if not (np.isfinite(v[k]) and v[k] >= 0):
            raise ValueError(f"vehicle parameter {k} must be >= 0, got {v[k]}")
    if not v["a_min"] < 0:
        raise ValueError(f"braking limit a_min must be < 0 m/s^2, got {v['a_min']}")
    if not v["v_blend_low"] < v["v_blend_high"]:
        raise ValueError("v_blend_low must be < v_blend_high")


# ---------------------------------------------------------------------- tyres and models
def magic_formula(alpha, B, C, D, E):
    """Normalised lateral force ``D sin(C atan(B a - E (B a - atan(B a))))`` (per unit load)."""
    ba = B * alpha
    return D * sin(C * atan(ba - E * (ba - atan(ba))))


def _smoothstep(x):
    x = jnp.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _loads(p: VehicleParams, ax):
    L = p.lf + p.lr
    fzf = p.m * (G * p.lr - ax * p.h) / L
    fzr = p.m * (G * p.lf + ax * p.h) / L
    return jnp.maximum(fzf, 0.0), jnp.maximum(fzr, 0.0)


def lateral_forces(p: VehicleParams, model: str, vx, vy, r, delta, ax):
    """Front and rear lateral tyre forces [N] and the slip angles [rad]."""
    vx_s = jnp.maximum(jnp.abs(vx), p.v_blend_low)  # floored before the division in atan
    alpha_f = delta - atan((vy + p.lf * r) / vx_s)
    alpha_r = -atan((vy - p.lr * r) / vx_s)
    fzf, fzr = _loads(p, ax)
    if model == "linear":
        ff, fr = p.C_Sf * alpha_f, p.C_Sr * alpha_r
    else:
        ff = magic_formula(alpha_f, p.B_f, p.C_f, p.D_f, p.E_f)
        fr = magic_formula(alpha_r, p.B_r, p.C_r, p.D_r, p.E_r)
    return p.mu * fzf * ff, p.mu * fzr * fr, alpha_f, alpha_r


def chassis_derivative(p: VehicleParams, model: str, q, delta, ax):
    """``dq/dt`` for ``q = [x, y, psi, vx, vy, r]`` (see the module docstring)."""
    return jnp.stack(chassis_rates(p, model, tuple(q[..., i] for i in range(6)), delta, ax),
                     axis=-1)


def chassis_rates(p: VehicleParams, model: str, q, delta, ax):
    """:func:`chassis_derivative` on the state as a tuple of its six components, the rates as
    a tuple.

    The tyre forces and each rate go through :func:`rrjax.numerics.once`: stacked, the six
    rates are one concatenation kernel per integrator stage, and XLA's CPU backend would
    otherwise copy the forces (two Magic Formulas) into the kernel of every rate that reads
    them, and a stage into every later stage. Same values to the bit; at batch 1024 the step
    is ~3x faster with the vectorised trigonometry (``benchmarks/plant.py``). A registered
    model's rates are its own (:class:`ChassisModel`)."""
    if model not in MODELS:
        return tuple(once(k) for k in registry.component("plant", model).rates(p, q, delta, ax))
    x, y, psi, vx, vy, r = q
    s, c = sincos(psi)
    s_d, c_d = sincos(delta)
    tan_d = s_d / c_d  # cos(delta) of a float is never 0; |delta| is within the steering limit
    L = p.lf + p.lr
    # Kinematic targets and the relaxation that holds them.
    vy_k = vx * p.lr * tan_d / L
    r_k = vx * tan_d / L
    f_kin = (ax, (vy_k - vy) / p.tau_kin, (r_k - r) / p.tau_kin)
    if model == "kinematic":
        dvx, dvy, dr = f_kin
    else:
        fyf, fyr, _, _ = lateral_forces(p, model, vx, vy, r, delta, ax)
        fyf, fyr = once(fyf), once(fyr)  # read by three rates: computed once (numerics.once)
        dvx_d = ax + vy * r - fyf * s_d / p.m
        dvy_d = (fyf * c_d + fyr) / p.m - vx * r
        dr_d = (p.lf * fyf * c_d - p.lr * fyr) / p.Iz
        w = _smoothstep((jnp.abs(vx) - p.v_blend_low) / (p.v_blend_high - p.v_blend_low))
        dvx = w * dvx_d + (1 - w) * f_kin[0]
        dvy = w * dvy_d + (1 - w) * f_kin[1]
        dr = w * dr_d + (1 - w) * f_kin[2]
    # Each rate once: the integrator's next stage and its final sum both read it.
    return tuple(once(k) for k in (vx * c - vy * s, vx * s + vy * c, r, dvx, dvy, dr))


def rk4(f, q, h, substeps: int):
    """``substeps`` classical RK4 steps of size ``h / substeps`` (inputs held)."""
    dt = h / substeps
    for _ in range(substeps):
        k1 = f(q)
        k2 = f(q + 0.5 * dt * k1)
        k3 = f(q + 0.5 * dt * k2)
        k4 = f(q + dt * k3)
        q = q + (dt / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    return q
