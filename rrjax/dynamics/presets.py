"""Vehicle presets.

* ``f1tenth_gym``: the community simulator's default car (f1tenth_gym ``F110Env`` params:
  m 3.74 kg, Iz 0.04712 kg m^2, lf 0.15875 m, lr 0.17145 m, h 0.074 m, mu 1.0489,
  C_Sf 4.718, C_Sr 5.4562 1/rad, steering +-0.4189 rad at 3.2 rad/s, a_max 9.51 m/s^2,
  v_switch 7.319 m/s, v in [-5, 20] m/s); use it with ``VehicleConfig(model="linear")``.
* ``forzaeth_nuc2`` (alias ``forzaeth``): ForzaETH's NUC2 car as their public race stack
  identified it (github.com/ForzaETH/race_stack at abb40902, MIT licence):
  ``stack_master/config/NUC2/NUC2_pacejka.yaml`` (m 3.54 kg, I_z 0.05797 kg m^2, l_f 0.162,
  l_r 0.145 m, h_cg 0.014 m, mu 1, Pacejka front B/C/D/E 4.7985/2.1640/0.6502/0.3732, rear
  20.0/1.5/0.6184/0, tau_steer 0.1578 s, a_max 3, a_min -3 m/s^2) and ``car_model.yaml``
  (steering +-0.4189 rad at 3.2 rad/s, v_max 10 m/s). The tyres' B and C are refitted to
  their steering lookup table ``NUC2_pacejka_lookup_table.csv`` (kept in
  ``tests/data/forzaeth``) by ``rrjax identify --lut``: its steady states then match the
  table within 5 % below 90 % of the car's lateral limit (the yaml's own B and C, preset
  ``forzaeth_nuc2_yaml``, are within 6.5 %). Not in their files, so rrjax's defaults: the speed
  loop (kp 4, no integral, 50 ms lag, no power limit below v_max), the dead time (5 ticks),
  the footprint (0.31 x 0.58 m),
  noiseless sensors.
* ``paper`` (the default virtual car): calibrated to the regime of Piccinini et al. 2026:
  RoboRacer geometry (wheelbase 0.33 m), m 3.5 kg, Iz 0.05 kg m^2, h 0.08 m; Magic-Formula
  tyres B 8.0, C 1.6, D 0.98 (front) / 1.0 (rear), E 0, mu 1.0, so the steady lateral
  acceleration saturates near ``mu D g`` ~ 9.6 m/s^2 (the paper executes up to 9.05);
  traction 3.2 m/s^2 and braking -3.5 m/s^2 (the paper's |ax| ~ 3), power-limited above
  3 m/s, top speed 5 m/s (the paper reaches 4.52); steering: 8 ticks (53 ms) of dead time,
  a 90 ms first-order lag and 4 rad/s rate limit: 63 % of the steady yaw response
  0.15 s after a steering step, an effective delay near 0.2 s (set from the MS-NN's FIR
  peak in the paper, at 0.2 s: so ``rrjax reproduce``'s FIR-peak finding is circular).
  Its speed loop (PI, kp 5 1/s, ki 0.5 1/s^2, 80 ms lag) is an rrjax assumption; the
  report's execution-error experiment runs the paper's claim over kp 0.5-20.
  ``rrjax plant report --preset paper`` measures these numbers. Its onboard computer
  (``VehicleConfig.overruns``): the module compute times of the paper's Sec. V-D (see
  :data:`PAPER_COMPUTE`), so a tick past the 6.7 ms budget holds the last commands.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from statistics import NormalDist

from rrjax.dynamics.vehicle import VehicleConfig, make_params


def f1tenth_gym():
    return make_params(m=3.74, Iz=0.04712, lf=0.15875, lr=0.17145, h=0.074, mu=1.0489,
                       C_Sf=4.718, C_Sr=5.4562, delta_max=0.4189, delta_rate_max=3.2,
                       a_max=9.51, a_min=-9.51, v_switch=7.319, v_max=20.0)


# ForzaETH's identified NUC2 tyres (NUC2_pacejka.yaml): front and rear B, C, D, E
NUC2_PACEJKA = {"B_f": 4.798521440254997, "C_f": 2.1640281784621833, "D_f": 0.6502296853018044,
                "E_f": 0.3732212044732381, "B_r": 19.999999999999996, "C_r": 1.4999999999999998,
                "D_r": 0.6184183350099146, "E_r": 0.0}
# B and C refitted to their steering lookup table in rrjax's single-track model (rrjax identify
# --lut tests/data/forzaeth/NUC2_pacejka_lookup_table.csv --preset forzaeth_nuc2_yaml): their
# model drops the cos(delta) of the front force, so the same tyres steer a little differently
NUC2_LUT_FIT = {"B_f": 3.3937, "C_f": 3.0313, "B_r": 23.5895, "C_r": 1.3016}


def forzaeth_nuc2_yaml():
    """The NUC2 car with the tyres exactly as ForzaETH's yaml gives them."""
    return _nuc2(**NUC2_PACEJKA)


def forzaeth_nuc2():
    return _nuc2(**{**NUC2_PACEJKA, **NUC2_LUT_FIT})


def _nuc2(**tyres):
    return make_params(m=3.54, Iz=0.05797, lf=0.162, lr=0.145, h=0.014, mu=1.0, **tyres,
                       delta_max=0.4189, delta_rate_max=3.2,
                       steer_tau=0.15779476, a_max=3.0, a_min=-3.0, v_switch=10.0, v_max=10.0,
                       speed_kp=4.0)


def lognormal_spread(mean: float, peak: float, n: int) -> float:
    """The sigma of a log-normal time with this ``mean`` whose expected largest of ``n``
    samples (its ``1 - 1/n`` quantile) is ``peak``: ``z s - s^2 / 2 = ln(peak / mean)``,
    the smaller root."""
    z = NormalDist().inv_cdf(1.0 - 1.0 / n)
    r = math.log(peak / mean)
    if not (peak > mean > 0 and z * z > 2.0 * r):
        raise ValueError(f"no log-normal has mean {mean} and a peak of {peak} in {n} samples")
    return z - math.sqrt(z * z - 2.0 * r)


# The Jetson Orin Nano's module times in Piccinini et al. 2026, Sec. V-D (Fig. 12), over three
# laps: PP and CL ~0.5 ms mean; MS-NN inference 2.3 ms mean "with rare peaks up to 5.5 ms";
# FBGA ~1.4 ms mean with PP, 2-4.5 ms with CL (rrjax: the middle, 3.25 ms). The one module
# given with both a mean and a peak fixes the spread of all: three laps of ~6.5 s at 150 Hz
# are ~2900 calls.
PAPER_COMPUTE = dict(compute_track=0.5e-3, compute_fbga_pp=1.4e-3, compute_fbga_cl=3.25e-3,
                     compute_msnn=2.3e-3,
                     compute_spread=lognormal_spread(2.3e-3, 5.5e-3, 3 * 975))


def paper():
    return make_params(m=3.5, Iz=0.05, lf=0.16, lr=0.17, h=0.08, mu=1.0,
                       B_f=8.0, C_f=1.6, D_f=0.98, E_f=0.0, B_r=8.0, C_r=1.6, D_r=1.0, E_r=0.0,
                       delta_max=0.4, delta_rate_max=4.0, steer_tau=0.09, a_max=3.2, a_min=-3.5,
                       v_switch=3.0, v_max=5.0, speed_kp=5.0, speed_ki=0.5, accel_tau=0.08,
                       pos_noise=0.002, yaw_noise=0.002, speed_noise=0.02, gyro_noise=0.01,
                       accel_noise=0.05, **PAPER_COMPUTE)


# Where each imperfection of the ``paper`` car comes from: (fields, source). "paper" means a
# number derived from Piccinini et al. 2026; "rrjax" an assumption no published figure backs
# (the sensitivity study of ``rrjax reproduce`` varies these at 0 and 2x).
PAPER_PROVENANCE = (
    ("steer_delay_ticks, steer_tau", "paper: an effective steering delay near 0.2 s, the "
     "MS-NN's FIR taps peak at 0.20 s (Sec. IV-B); split into 8 ticks of dead time and a "
     "90 ms lag by rrjax"),
    ("delta_rate_max", "rrjax: 4 rad/s (ForzaETH's NUC2 servo smoother limits at 3.2 rad/s, "
     "race_stack vesc.yaml)"),
    ("a_max, a_min", "paper: executed abs(ax) up to ~3 m/s^2 (Table IV, max 3.018)"),
    ("v_max", "paper: top speed reached 4.52 m/s (Table IV); 5 m/s by rrjax"),
    ("mu, B, C, D (tyres)", "paper: executed abs(ay) up to 9.05 m/s^2 (Table IV): the tyres "
     "saturate near 9.6; the curve shape (B, C) is rrjax's"),
    ("m, Iz, lf, lr, h", "paper: the RoboRacer's 0.33 m wheelbase; mass, inertia and "
     "centre of gravity are rrjax's (the 1:10 class)"),
    ("speed_kp, speed_ki, accel_tau", "rrjax: a PI speed loop with an 80 ms lag (the paper's "
     "VESC tracks the speed; no gains published; the sensitivity study runs the gain at "
     "0.5x-4x, and PP + FBGA's lap and top-speed findings turn on it). A current-limited VESC as ForzaETH's NUC2 "
     "configures it (race_stack vesc.yaml: 65 A / 50 A, current = 8.938 a + 3.693 v, a 50 ms "
     "current time constant) allows 5.3-7.3 m/s^2 of drive and 8.4 of braking below 4.8 m/s: "
     "above a_max / a_min, so its limit would not bind on this car"),
    ("pos_noise, yaw_noise", "rrjax: 2 mm, 2 mrad (an OptiTrack-class mocap pose)"),
    ("speed_noise, gyro_noise, accel_noise", "rrjax: 0.02 m/s, 0.01 rad/s, 0.05 m/s^2 (an "
     "onboard IMU and the mocap speed)"),
    ("sensor_delay_ticks", "rrjax: one tick"),
    ("compute_track, compute_fbga_pp, compute_fbga_cl, compute_msnn", "paper: the module "
     "means on the Jetson Orin Nano, Sec. V-D: PP / CL 0.5 ms, FBGA 1.4 ms with PP and 2-4.5 "
     "ms with CL (rrjax: 3.25), MS-NN 2.3 ms; the paper's overrun hold and 10 ms skip"),
    ("compute_spread", "paper + rrjax: log-normal module times, independent, one spread "
     "(sigma 0.27) from the MS-NN's 5.5 ms peak over three laps (~2900 calls); the paper "
     "gives no distribution"),
)

PRESETS = {"paper": (paper, VehicleConfig(model="mf", steer_delay_ticks=8, sensor_delay_ticks=1,
                                          overruns=True)),
           "forzaeth_nuc2": (forzaeth_nuc2, VehicleConfig(model="mf", steer_delay_ticks=5)),
           "forzaeth_nuc2_yaml": (forzaeth_nuc2_yaml, VehicleConfig(model="mf",
                                                                    steer_delay_ticks=5)),
           "f1tenth_gym": (f1tenth_gym, VehicleConfig(model="linear", steer_delay_ticks=2))}
PRESETS["forzaeth"] = PRESETS["forzaeth_nuc2"]


def preset(name):
    """``(params, config)`` of a preset: a name (``"paper"``, the default car;
    ``"forzaeth_nuc2"`` / ``"forzaeth"``; ``"f1tenth_gym"``) or a preset file (``.json``, as
    ``rrjax identify`` writes it: ``{"params": {field: value}, "config": {...}}``)."""
    name = str(name)
    if name in PRESETS:
        make, config = PRESETS[name]
        return make(), config
    if name.endswith(".json") or Path(name).is_file():
        return _preset_file(Path(name))
    raise ValueError(f"unknown vehicle preset {name!r}: expected one of {sorted(PRESETS)} or "
                     "a preset .json file (rrjax identify writes one)")


_FILES: dict = {}


def _preset_file(path: Path):
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such preset file")
    key = (str(path.resolve()), path.stat().st_mtime_ns)
    if key not in _FILES:
        try:
            doc = json.loads(path.read_text())
            params, cfg = dict(doc["params"]), dict(doc.get("config", {}))
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
            raise ValueError(f"{path}: not a preset file ({type(e).__name__}: {e}); expected "
                             '{"params": {...}, "config": {...}}') from None
        fields = {f.name for f in dataclasses.fields(VehicleConfig)} - {"mjx"}
        unknown = sorted(set(cfg) - fields)
        if unknown:
            raise ValueError(f"{path}: config has unknown field(s) {unknown}; expected some "
                             f"of {sorted(fields)}")
        try:
            vp = make_params(**{k: float(v) for k, v in params.items()})
            vc = VehicleConfig(**cfg)
        except (ValueError, TypeError) as e:
            raise ValueError(f"{path}: {e}") from None
        _FILES[key] = (vp, vc)
    return _FILES[key]
