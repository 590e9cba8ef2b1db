"""The paper's published numbers (Piccinini et al. 2026), set beside ours in the report."""

from rrjax.dynamics.presets import PAPER_COMPUTE as _PAPER_COMPUTE

TABLE1 = {  # the MS-NN comparison: RMSE [rad] and FVU, training / validation
    "baseline": {"train": {"rmse": 0.0357, "fvu": 0.0454}, "val": {"rmse": 0.0365, "fvu": 0.0423}},
    "extended": {"train": {"rmse": 0.0327, "fvu": 0.0359}, "val": {"rmse": 0.0326, "fvu": 0.0327}},
}

AIC_GRID = {  # Table II: validation AIC of the extended MS-NN, (n, w) -> AIC
    (3, 14): -411.0, (3, 9): -457.5, (2, 14): -426.8, (2, 9): -469.3, (1, 14): -450.5,
    (1, 9): -486.8}
AIC_BEST = (1, 9)

TABLE3 = {  # Track A, cautious raceline, no replanning
    "CL": {"mean_dev_cm": 5.17, "max_dev_cm": 9.20, "lap_time_s": 7.065, "rms_steer_rate": 0.2146},
    "PP": {"mean_dev_cm": 5.13, "max_dev_cm": 8.23, "lap_time_s": 7.039, "rms_steer_rate": 0.1323},
    "CL + MS-NN": {"mean_dev_cm": 4.09, "max_dev_cm": 8.20, "lap_time_s": 6.923,
                   "rms_steer_rate": 0.0917},
    "PP + MS-NN": {"mean_dev_cm": 4.04, "max_dev_cm": 7.92, "lap_time_s": 6.919,
                   "rms_steer_rate": 0.0841},
}

TABLE4 = {  # Track B: (controller, replanning, envelope) -> max v, max |ax|, max |ay|, lap time
    ("CL + MS-NN", "no", "nominal"): (4.001, 2.096, 5.915, 6.842),
    ("CL + MS-NN", "no", "extended"): (4.120, 2.213, 7.097, None),
    ("CL + MS-NN", "FBGA", "nominal"): (4.277, 2.110, 6.151, 6.626),
    ("CL + MS-NN", "FBGA", "extended"): (4.301, 2.585, 6.345, 6.449),
    ("PP + MS-NN", "no", "nominal"): (4.007, 2.671, 6.639, 6.643),
    ("PP + MS-NN", "no", "extended"): (3.807, 2.815, 7.387, None),
    ("PP + MS-NN", "FBGA", "nominal"): (4.470, 2.838, 8.169, 6.226),
    ("PP + MS-NN", "FBGA", "extended"): (4.522, 3.018, 9.050, 6.089),
}

# Sec. V-D, Fig. 12 (Jetson Orin Nano, module means) [ms]: one figure per module, read from
# the paper car's compute-time model (rrjax.dynamics.presets.PAPER_COMPUTE; FBGA with CL
# "2-4.5 ms": the middle, 3.25)
COMPUTE_MS = {name: round(1e3 * _PAPER_COMPUTE[field], 6) for name, field in (
    ("PP", "compute_track"), ("CL", "compute_track"), ("MS-NN", "compute_msnn"),
    ("FBGA (PP)", "compute_fbga_pp"), ("FBGA (CL)", "compute_fbga_cl"))}
