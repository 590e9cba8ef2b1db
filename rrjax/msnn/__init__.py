"""MS-NN steering: models (extended, baseline), gates, driving logs and windows, metrics."""

from rrjax.msnn.logs import (
    COLUMNS, DriveLog, Windows, make_windows, measured_rho, read_log_csv, read_rosbag,
    windows_from_signals, write_log_csv,
)
from rrjax.msnn.metrics import aic, fvu, report, rmse
from rrjax.msnn.model import (
    MSNN, MSNNConfig, MSNNParams, describe, features, gate_centres, gates, init_params, predict,
)

__all__ = ["MSNN", "MSNNConfig", "MSNNParams", "init_params", "gate_centres", "gates", "predict",
           "features", "describe", "DriveLog", "Windows", "COLUMNS", "read_log_csv",
           "write_log_csv", "read_rosbag", "make_windows", "windows_from_signals", "measured_rho", "rmse", "fvu", "aic",
           "report"]
