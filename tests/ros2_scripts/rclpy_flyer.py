"""A stock rclpy node flying one 3-D robot: a 3-D ``Twist`` out, 3-D ``Odometry`` in.

Runs with the rclpy virtualenv's Python (no clusterspace import). Usage::

    rclpy_flyer.py NAMESPACE SECONDS VX VZ WX WY WZ

Once the robot subscribes ``NAMESPACE/cmd_vel`` and its odometry arrives, publishes
``geometry_msgs/Twist`` (linear ``(VX, 0, VZ)``, angular ``(WX, WY, WZ)``, body frame) at
10 Hz for SECONDS with ROS's default QoS, then a zero twist; reads ``NAMESPACE/odom``
(``nav_msgs/Odometry``, default QoS) throughout and prints one JSON line: the first and last
odometry (position, quaternion ``x, y, z, w``, linear and angular twist, frames, pose
covariance diagonal) and the largest twist seen while commanding.
"""

import json
import sys
import time

import rclpy
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rclpy.node import Node


def _odom(m):
    if m is None:
        return None
    p, q = m.pose.pose.position, m.pose.pose.orientation
    tl, ta = m.twist.twist.linear, m.twist.twist.angular
    return {"position": [p.x, p.y, p.z], "quaternion": [q.x, q.y, q.z, q.w],
            "linear": [tl.x, tl.y, tl.z], "angular": [ta.x, ta.y, ta.z],
            "frame_id": m.header.frame_id, "child_frame_id": m.child_frame_id,
            "pose_cov_diag": [m.pose.covariance[7 * i] for i in range(6)],
            "stamp": m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec}


def main() -> None:
    ns, seconds = sys.argv[1], float(sys.argv[2])
    vx, vz, wx, wy, wz = (float(a) for a in sys.argv[3:8])
    rclpy.init()
    node = Node("flyer")
    pub = node.create_publisher(Twist, f"{ns}/cmd_vel", 10)
    got = []
    node.create_subscription(Odometry, f"{ns}/odom", got.append, 10)
    deadline = time.monotonic() + 90
    while (pub.get_subscription_count() == 0 or not got) and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    first = got[-1] if got else None
    n0 = len(got)
    msg = Twist()
    msg.linear.x, msg.linear.z = vx, vz
    msg.angular.x, msg.angular.y, msg.angular.z = wx, wy, wz
    t_end = time.monotonic() + seconds
    next_pub = time.monotonic()
    while time.monotonic() < t_end:
        if time.monotonic() >= next_pub:
            pub.publish(msg)
            next_pub += 0.1
        rclpy.spin_once(node, timeout_sec=0.01)
    commanded = got[n0:]
    pub.publish(Twist())  # stop
    t_settle = time.monotonic() + 1.0
    while time.monotonic() < t_settle:
        rclpy.spin_once(node, timeout_sec=0.05)
    last = got[-1] if got else None
    peak = {"linear_z": max((m.twist.twist.linear.z for m in commanded), default=None),
            "angular_x": max((m.twist.twist.angular.x for m in commanded), default=None),
            "angular_z": max((m.twist.twist.angular.z for m in commanded), default=None)}
    print(json.dumps({"matched": pub.get_subscription_count(), "count": len(commanded),
                      "first": _odom(first), "last": _odom(last), "peak": peak}), flush=True)
    node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()
