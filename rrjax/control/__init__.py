"""Path tracking: Pure Pursuit, G2 clothoids, kinematic steering, look-ahead schedules."""

from rrjax.control.clothoid import G1Curve, G2Curve, g1, g2
from rrjax.control.tracking import (
    CurvatureHorizon, LookaheadSchedule, TrackingTarget, cl_horizon, clothoid_tracking,
    kinematic_steering, lookahead_point, measured_curvature, pp_horizon, pure_pursuit,
)

__all__ = ["g1", "g2", "G1Curve", "G2Curve", "LookaheadSchedule", "TrackingTarget",
           "CurvatureHorizon", "lookahead_point", "pure_pursuit", "clothoid_tracking",
           "pp_horizon", "cl_horizon", "kinematic_steering", "measured_curvature"]
