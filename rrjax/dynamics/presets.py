"""Vehicle presets.

* ``f1tenth_gym``: the community simulator's default car (f1tenth_gym ``F110Env`` params:
  m 3.74 kg, Iz 0.04712 kg m^2, lf 0.15875 m, lr 0.17145 m, h 0.074 m, mu 1.0489,
  C_Sf 4.718, C_Sr 5.4562 1/rad, steering +-0.4189 rad at 3.2 rad/s, a_max 9.51 m/s^2,
  v_switch 7.319 m/s, v in [-5, 20] m/s); use it with ``VehicleConfig(model="linear")``.
* ``forzaeth``: a 1:10 car with an identified Pacejka tyre in the style of ForzaETH's
  race stack (m 3.5 kg, Iz 0.05 kg m^2, lf 0.162 m, lr 0.145 m; front B/C/D/E
  4.8/2.16/0.65/0.37, rear 20/1.5/0.62/0). These are representative values of a
  ForzaETH-identified car, not the figures of one specific published table: identify your own
  car and pass its numbers to :func:`~rrjax.dynamics.vehicle.make_params`.
* ``paper`` (the default virtual car): calibrated to the regime of Piccinini et al. 2026:
  RoboRacer geometry (wheelbase 0.33 m), m 3.5 kg, Iz 0.05 kg m^2, h 0.08 m; Magic-Formula
  tyres B 6.0, C 1.5, D 0.98 (front) / 1.0 (rear), E 0, mu 1.0, so the steady lateral
  acceleration saturates near ``mu D g`` ~ 9.6 m/s^2 (the paper executes up to 9.05);
  traction 3.2 m/s^2 and braking -3.5 m/s^2 (the paper's |ax| ~ 3), power-limited above
  3 m/s, top speed 5 m/s (the paper reaches 4.52); steering: 8 ticks (53 ms) of dead time,
  a 90 ms first-order lag and 4 rad/s rate limit: 63 % of the steady yaw response
  0.15 s after a steering step, an effective delay near 0.2 s (the MS-NN's FIR peak in the paper is at 0.2 s).
  ``rrjax plant report --preset paper`` measures these numbers.
"""

from __future__ import annotations

from rrjax.dynamics.vehicle import VehicleConfig, make_params


def f1tenth_gym():
    return make_params(m=3.74, Iz=0.04712, lf=0.15875, lr=0.17145, h=0.074, mu=1.0489,
                       C_Sf=4.718, C_Sr=5.4562, delta_max=0.4189, delta_rate_max=3.2,
                       a_max=9.51, a_min=-9.51, v_switch=7.319, v_max=20.0)


def forzaeth():
    return make_params(m=3.5, Iz=0.05, lf=0.162, lr=0.145, h=0.08, mu=1.0,
                       B_f=4.8, C_f=2.16, D_f=0.65, E_f=0.37, B_r=20.0, C_r=1.5, D_r=0.62,
                       E_r=0.0, delta_max=0.4, delta_rate_max=4.0, steer_tau=0.05,
                       a_max=5.0, a_min=-6.0, v_switch=5.0, v_max=10.0, speed_kp=4.0)


def paper():
    return make_params(m=3.5, Iz=0.05, lf=0.16, lr=0.17, h=0.08, mu=1.0,
                       B_f=8.0, C_f=1.6, D_f=0.98, E_f=0.0, B_r=8.0, C_r=1.6, D_r=1.0, E_r=0.0,
                       delta_max=0.4, delta_rate_max=4.0, steer_tau=0.09, a_max=3.2, a_min=-3.5,
                       v_switch=3.0, v_max=5.0, speed_kp=5.0, speed_ki=0.5, accel_tau=0.08,
                       pos_noise=0.002, yaw_noise=0.002, speed_noise=0.02, gyro_noise=0.01,
                       accel_noise=0.05)


PRESETS = {"paper": (paper, VehicleConfig(model="mf", steer_delay_ticks=8, sensor_delay_ticks=1)),
           "forzaeth": (forzaeth, VehicleConfig(model="mf", steer_delay_ticks=5)),
           "f1tenth_gym": (f1tenth_gym, VehicleConfig(model="linear", steer_delay_ticks=2))}


def preset(name: str):
    """``(params, config)`` of a preset: ``"paper"`` (default car), ``"forzaeth"``, ``"f1tenth_gym"``."""
    if name not in PRESETS:
        raise ValueError(f"unknown vehicle preset {name!r}: expected one of {sorted(PRESETS)}")
    make, config = PRESETS[name]
    return make(), config
