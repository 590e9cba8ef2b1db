"""A thin ROS 2 node around :class:`rrdeploy.Controller` (optional; rclpy is imported only in
:func:`main`, so the rest of rrdeploy never needs ROS).

    python -m rrdeploy.ros2_node BUNDLE [--odom /pf/pose/odom] [--imu /imu] [--drive /drive]
                                        [--hold-limit 0.1]

Subscribes to the state estimate (``nav_msgs/Odometry``, e.g. the particle filter's or the
motion-capture's) and, optionally, the IMU (``sensor_msgs/Imu``: body accelerations); runs one
controller cycle per estimate; publishes ``ackermann_msgs/AckermannDriveStamped``. A watchdog
timer at the control rate runs a cycle without an estimate when none came (so a silent
estimator holds the command for at most the hold limit, then stops the car), and every cycle
publishes a ``diagnostic_msgs/DiagnosticArray`` on ``/diagnostics`` with the runtime's state
(ok / held / braking / stopped / resuming) and why. Everything between the messages and the
command -- the conversion, the watchdog and the diagnostic below, and ``Controller.step``
with its guards and real-time rules -- is plain Python tested in ``tests/export``.
"""

from __future__ import annotations

import argparse
import math


def yaw_from_quaternion(qx: float, qy: float, qz: float, qw: float) -> float:
    """Heading [rad] (0 = +x, counter-clockwise) of a unit quaternion; NaN if it is not one
    (the controller then holds its last command)."""
    n2 = qx * qx + qy * qy + qz * qz + qw * qw
    if not (abs(n2 - 1.0) < 1e-3):
        return math.nan
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def estimate_from_odometry(px, py, qx, qy, qz, qw, vx, vy, wz, ax=0.0, ay=0.0):
    """The controller's estimate ``(x, y, psi, v, r, ax, ay)`` from odometry fields: position,
    orientation, body-frame twist (``vx`` forward, ``vy`` left, ``wz`` yaw rate) and body
    accelerations. ``v`` is the speed signed by the forward velocity (reversing is negative,
    which the controller flags and treats as 0)."""
    v = math.hypot(vx, vy)
    v = -v if vx < 0 else v
    return (float(px), float(py), yaw_from_quaternion(qx, qy, qz, qw), v, float(wz),
            float(ax), float(ay))


# diagnostic_msgs/DiagnosticStatus levels
OK_LEVEL, WARN_LEVEL, ERROR_LEVEL = 0, 1, 2
_LEVELS = {"ok": OK_LEVEL, "held": WARN_LEVEL, "resuming": WARN_LEVEL, "braking": ERROR_LEVEL,
           "stopped": ERROR_LEVEL}


def watchdog_command(ctrl, t_now: float, t_last_estimate: float | None):
    """The watchdog's cycle: ``None`` while estimates come (within 1.5 control periods of the
    last), else the controller's cycle without an estimate (held, braking or stopped)."""
    if t_last_estimate is not None and t_now - t_last_estimate < 1.5 * ctrl.dt:
        return None
    return ctrl.step(None, t_now)


def diagnostic(cmd, ctrl) -> tuple:
    """``(level, message, values)`` of the cycle that gave ``cmd``: the DiagnosticStatus the
    node publishes (level OK, WARN while held or resuming, ERROR while braking or stopped)."""
    st = ctrl.status
    values = {"state": st["state"], "reason": st["reason"], "since_s": f"{st['since']:.3f}",
              "steer_rad": f"{cmd.steer:.4f}", "speed_mps": f"{cmd.speed:.3f}",
              "hold_limit_s": f"{ctrl.hold_limit_s:g}", "overruns": str(ctrl.overruns),
              "skipped": str(ctrl.skipped)}
    message = st["state"] if not st["reason"] else f"{st['state']}: {st['reason']}"
    return _LEVELS.get(st["state"], ERROR_LEVEL), message, values


def main(argv=None) -> int:  # pragma: no cover - needs a ROS 2 installation
    p = argparse.ArgumentParser(prog="rrdeploy-ros2", description=__doc__.split("\n")[0])
    p.add_argument("bundle")
    p.add_argument("--odom", default="/pf/pose/odom")
    p.add_argument("--imu", default=None)
    p.add_argument("--drive", default="/drive")
    p.add_argument("--hold-limit", dest="hold_limit", type=float, default=None,
                   help="seconds an unusable estimate may hold the last command before the car "
                        "brakes to a stop (default: the bundle's, else 0.1)")
    a = p.parse_args(argv)

    import rclpy
    from ackermann_msgs.msg import AckermannDriveStamped
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from nav_msgs.msg import Odometry
    from rclpy.node import Node
    from sensor_msgs.msg import Imu

    from rrdeploy import load

    class StackNode(Node):
        def __init__(self):
            super().__init__("rrdeploy")
            self.declare_parameter("hold_limit_s", -1.0)
            hold = self.get_parameter("hold_limit_s").value
            hold = a.hold_limit if a.hold_limit is not None else (None if hold < 0 else hold)
            self.ctrl = load(a.bundle, hold_limit_s=hold)
            self.acc = (0.0, 0.0)
            self.t_est = None
            self.pub = self.create_publisher(AckermannDriveStamped, a.drive, 1)
            self.diag = self.create_publisher(DiagnosticArray, "/diagnostics", 1)
            self.create_subscription(Odometry, a.odom, self.on_odom, 1)
            if a.imu:
                self.create_subscription(Imu, a.imu, self.on_imu, 1)
            self.create_timer(self.ctrl.dt, self.on_timer)

        def now(self):
            return self.get_clock().now().nanoseconds * 1e-9

        def publish(self, cmd, stamp):
            out = AckermannDriveStamped()
            out.header.stamp = stamp
            out.drive.steering_angle = cmd.steer
            out.drive.speed = cmd.speed
            self.pub.publish(out)
            level, message, values = diagnostic(cmd, self.ctrl)
            d = DiagnosticArray()
            d.header.stamp = stamp
            d.status = [DiagnosticStatus(level=bytes([level]), name="rrdeploy",
                                         message=message, hardware_id="rrdeploy",
                                         values=[KeyValue(key=k, value=v)
                                                 for k, v in values.items()])]
            self.diag.publish(d)
            if level != OK_LEVEL:
                self.get_logger().warn(message, throttle_duration_sec=1.0)

        def on_timer(self):
            cmd = watchdog_command(self.ctrl, self.now(), self.t_est)
            if cmd is not None:
                self.publish(cmd, self.get_clock().now().to_msg())

        def on_imu(self, m):
            self.acc = (m.linear_acceleration.x, m.linear_acceleration.y)

        def on_odom(self, m):
            q, t = m.pose.pose.orientation, m.twist.twist
            est = estimate_from_odometry(m.pose.pose.position.x, m.pose.pose.position.y,
                                         q.x, q.y, q.z, q.w, t.linear.x, t.linear.y,
                                         t.angular.z, *self.acc)
            self.t_est = self.now()
            cmd = self.ctrl.step(est, self.t_est)
            self.publish(cmd, m.header.stamp)

    rclpy.init()
    node = StackNode()
    try:
        rclpy.spin(node)
    finally:
        node.destroy_node()
        rclpy.shutdown()
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
