"""A stock rclpy teleop: drive ``/robot1`` forward and read its odometry, then report.

Runs with the rclpy virtualenv's Python (no clusterspace import). Usage:
``rclpy_teleop.py SPEED SECONDS``. Publishes ``geometry_msgs/Twist`` on ``/robot1/cmd_vel``
at 10 Hz with ROS's default QoS for SECONDS once the fleet's robot subscribes, subscribes
``/robot1/odom`` twice (default QoS and sensor-data QoS) and prints one JSON line: sample
counts per QoS, first and last odometry position, frames, the pose covariance diagonal and
the nodes the ROS graph shows.
"""

import json
import sys
import time

import rclpy
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data


def main() -> None:
    speed, seconds = float(sys.argv[1]), float(sys.argv[2])
    rclpy.init()
    node = Node("teleop")
    pub = node.create_publisher(Twist, "/robot1/cmd_vel", 10)
    got = {"default": [], "sensor_data": []}
    node.create_subscription(Odometry, "/robot1/odom", got["default"].append, 10)
    node.create_subscription(Odometry, "/robot1/odom", got["sensor_data"].append,
                             qos_profile_sensor_data)
    deadline = time.monotonic() + 60
    while (pub.get_subscription_count() == 0 or not got["default"]) \
            and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    start = {k: len(v) for k, v in got.items()}
    first = got["default"][-1] if got["default"] else None
    t_end = time.monotonic() + seconds
    msg = Twist()
    msg.linear.x = speed
    next_pub = time.monotonic()
    while time.monotonic() < t_end:
        if time.monotonic() >= next_pub:
            pub.publish(msg)
            next_pub += 0.1
        rclpy.spin_once(node, timeout_sec=0.01)
    pub.publish(Twist())  # stop
    t_settle = time.monotonic() + 1.5
    while time.monotonic() < t_settle:
        rclpy.spin_once(node, timeout_sec=0.05)
    last = got["default"][-1] if got["default"] else None

    def pos(m):
        return None if m is None else [m.pose.pose.position.x, m.pose.pose.position.y]

    print(json.dumps({
        "matched": pub.get_subscription_count(),
        "counts": {k: len(v) - start[k] for k, v in got.items()},
        "first": pos(first), "last": pos(last),
        "frame_id": last.header.frame_id if last else None,
        "child_frame_id": last.child_frame_id if last else None,
        "pose_cov_diag": [last.pose.covariance[7 * i] for i in range(6)] if last else None,
        "nodes": [f"{ns.rstrip('/')}/{n}" for n, ns in node.get_node_names_and_namespaces()],
    }), flush=True)
    node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()
