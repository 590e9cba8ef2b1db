"""A thin ROS 2 node around :class:`rrdeploy.Controller` (optional; rclpy is imported only in
:func:`main`, so the rest of rrdeploy never needs ROS).

    python -m rrdeploy.ros2_node BUNDLE [--odom /pf/pose/odom] [--imu /imu] [--drive /drive]

Subscribes to the state estimate (``nav_msgs/Odometry``, e.g. the particle filter's or the
motion-capture's) and, optionally, the IMU (``sensor_msgs/Imu``: body accelerations); runs one
controller cycle per estimate; publishes ``ackermann_msgs/AckermannDriveStamped``. Everything
between the messages and the command -- the conversion below and ``Controller.step`` with its
guards and real-time rules -- is plain Python tested in ``tests/export``.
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


def main(argv=None) -> int:  # pragma: no cover - needs a ROS 2 installation
    p = argparse.ArgumentParser(prog="rrdeploy-ros2", description=__doc__.split("\n")[0])
    p.add_argument("bundle")
    p.add_argument("--odom", default="/pf/pose/odom")
    p.add_argument("--imu", default=None)
    p.add_argument("--drive", default="/drive")
    a = p.parse_args(argv)

    import rclpy
    from ackermann_msgs.msg import AckermannDriveStamped
    from nav_msgs.msg import Odometry
    from rclpy.node import Node
    from sensor_msgs.msg import Imu

    from rrdeploy import load

    class StackNode(Node):
        def __init__(self):
            super().__init__("rrdeploy")
            self.ctrl = load(a.bundle)
            self.acc = (0.0, 0.0)
            self.pub = self.create_publisher(AckermannDriveStamped, a.drive, 1)
            self.create_subscription(Odometry, a.odom, self.on_odom, 1)
            if a.imu:
                self.create_subscription(Imu, a.imu, self.on_imu, 1)

        def on_imu(self, m):
            self.acc = (m.linear_acceleration.x, m.linear_acceleration.y)

        def on_odom(self, m):
            q, t = m.pose.pose.orientation, m.twist.twist
            est = estimate_from_odometry(m.pose.pose.position.x, m.pose.pose.position.y,
                                         q.x, q.y, q.z, q.w, t.linear.x, t.linear.y,
                                         t.angular.z, *self.acc)
            cmd = self.ctrl.step(est)
            out = AckermannDriveStamped()
            out.header.stamp = m.header.stamp
            out.drive.steering_angle = cmd.steer
            out.drive.speed = cmd.speed
            self.pub.publish(out)
            if cmd.diagnostics.get("held"):
                self.get_logger().warn(f"command held: {cmd.diagnostics.get('reason', '')}",
                                       throttle_duration_sec=1.0)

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
