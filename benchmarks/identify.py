"""Identification benchmark: ``rrjax identify`` on 60 s of 150 Hz logs made by the plant itself
(grip -15 %, steering lag +30 %, dead time 10 instead of 8 ticks, speed gain -30 %, front B +20 %,
rear B -15 %, the paper preset's sensor noise), wall time with compilation, recovery of each
parameter, 1-s prediction error against the untouched preset; and the steering-lookup-table
fit of ForzaETH's NUC2 car. No peer identifies the whole plant (ForzaETH's on-track
identification fits a tyre model; f1tenth_gym and TUM take parameters by hand), so the
comparison row is the untouched preset.

    python benchmarks/identify.py [--seconds 60]
    python benchmarks/identify.py --plant mjx    # the MuJoCo multibody car's single-track
                                                 # equivalent (the tuner's randomisation)

With ``--plant mjx`` the logs come from the multibody car (``rrjax.dynamics.mjx_car``) of the
untouched preset: the "true" column is the preset and the fit says what single-track car the
multibody one behaves like (it has no single-track parameters of its own).
"""

from __future__ import annotations

import argparse
import dataclasses
import time

p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
p.add_argument("--seconds", type=float, default=60.0, help="training log length [s]")
p.add_argument("--val-seconds", type=float, default=15.0)
p.add_argument("--plant", default="mf", choices=["mf", "mjx"],
               help="the car that drives the logs (default: the single track, altered)")
ARGS = p.parse_args()

import rrjax  # noqa: E402
rrjax.use_fast_cpu_reductions()  # the rrjax command's XLA setting (rrjax/_xla.py)
import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

from rrjax.dynamics import preset  # noqa: E402
from rrjax.dynamics.identify import IdentifySettings, identify  # noqa: E402
from rrjax.dynamics.lut import fit_lut  # noqa: E402
from rrjax.dynamics.synthetic import excitation, simulated_log  # noqa: E402

p0, c0 = preset("paper")
if ARGS.plant == "mjx":
    true, ct = p0, dataclasses.replace(c0, model="mjx")
else:
    true = p0.replace(mu=p0.mu * 0.85, steer_tau=p0.steer_tau * 1.3,
                      speed_kp=p0.speed_kp * 0.7, B_f=p0.B_f * 1.2, B_r=p0.B_r * 0.85)
    ct = dataclasses.replace(c0, steer_delay_ticks=10)
s, v = excitation(ARGS.seconds, c0.dt, seed=1)
train = simulated_log(true, ct, s, v, seed=2, source=ARGS.plant)
s, v = excitation(ARGS.val_seconds, c0.dt, seed=5)
val = simulated_log(true, ct, s, v, seed=6, source=ARGS.plant)
dev = jax.devices()[0]
print(f"jax {jax.__version__} on {dev.platform}; {ARGS.seconds:g} s of training logs, "
      f"{ARGS.val_seconds:g} s of validation logs at 150 Hz")
t0 = time.perf_counter()
res = identify([train], [val], "paper", IdentifySettings(), progress=False)
wall = time.perf_counter() - t0
first = res["fit"]["candidates"][0]["wall_s"]

print("\n| parameter | true | preset (start) | identified | error | std (Gauss-Newton) |")
print("|---|---:|---:|---:|---:|---:|")
for k, val_k in res["params"].items():
    if k == "steer_delay_s":
        tv, pv = ct.steer_delay_ticks * c0.dt, c0.steer_delay_ticks * c0.dt
        print(f"| steer dead time [ticks] | {round(tv / c0.dt)} | {round(pv / c0.dt)} | "
              f"{round(val_k / c0.dt)} | {round((val_k - tv) / c0.dt):+d} | - |")
        continue
    tv, pv = float(getattr(true, k)), float(getattr(p0, k))
    print(f"| {k} | {tv:.4g} | {pv:.4g} | {val_k:.4g} | {100 * (val_k / tv - 1):+.1f} % | "
          f"{res['std'][k]:.2g} |")
m = res["val"]
print("\n| car | 1-s position RMSE [cm] | over the horizon [cm] | yaw at 1 s [rad] | "
      "speed at 1 s [m/s] | yaw rate at 1 s [rad/s] |")
print("|---|---:|---:|---:|---:|---:|")
for name, pre in (("identified", ""), ("untouched preset", "baseline_")):
    print(f"| {name} | {100 * m[pre + 'pos_rmse_1s_m']:.2f} | "
          f"{100 * m[pre + 'pos_rmse_mean_1s_m']:.2f} | {m[pre + 'yaw_rmse_1s_rad']:.3f} | "
          f"{m[pre + 'speed_rmse_1s_mps']:.3f} | {m[pre + 'yaw_rate_rmse_1s_radps']:.3f} |")
fits = res["fit"]["candidates"]
print(f"\nidentify: {wall:.1f} s wall, compilation included (the first fit, compile + "
      f"{fits[0]['steps']} steps: {first:.1f} s; {len(fits)} fits on the dead-time profile, "
      f"{res['fit']['training_windows']} windows of 0.5 s)")

if ARGS.plant == "mf":     # the lookup-table fit is of ForzaETH's car, not of the plant
    t0 = time.perf_counter()
    lut = fit_lut("tests/data/forzaeth/NUC2_pacejka_lookup_table.csv", "forzaeth_nuc2_yaml",
                  progress=False)
    print(f"\nlookup-table fit (ForzaETH NUC2, {lut['cells']} cells below 90 % of the car's "
          f"{lut['lateral_limit']:.2f} m/s^2): max relative error {100 * lut['max_rel_err']:.2f} %, "
          f"RMS {100 * lut['rms_rel_err']:.2f} %, {time.perf_counter() - t0:.1f} s; fitted "
          + ", ".join(f"{k} {v:.4g}" for k, v in lut["params"].items()))
