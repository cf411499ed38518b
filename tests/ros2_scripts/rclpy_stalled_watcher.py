"""A ROS 2 client that will stall: subscribes to everything clusterspace publishes, reliably.

Runs with the rclpy virtualenv's Python. Subscribes (reliable, keep last 1000) to ``/tf`` and
the cluster state topics, prints ``subscribed`` once matched, then spins. The benchmark
freezes it with SIGSTOP: its DDS threads stop acknowledging, as a client on a dropped Wi-Fi
link does, and clusterspace's reliable writers see a reader that never catches up.
"""

import rclpy
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

try:
    from tf2_msgs.msg import TFMessage
except ImportError:  # no tf2_msgs wheel: watch the other topics only
    TFMessage = None


def main() -> None:
    rclpy.init()
    node = Node("stalled_watcher")
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    subs = [node.create_subscription(PoseStamped, f"/cluster/{t}_pose", lambda m: None, qos)
            for t in ("estimated", "desired")]
    subs += [node.create_subscription(JointState, f"/cluster/{t}_state", lambda m: None, qos)
             for t in ("estimated", "desired")]
    if TFMessage is not None:
        subs.append(node.create_subscription(TFMessage, "/tf", lambda m: None, qos))
    while rclpy.ok() and not all(s.get_publisher_count() for s in subs):
        rclpy.spin_once(node, timeout_sec=0.1)
    print("subscribed", flush=True)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass


if __name__ == "__main__":
    import rclpy.executors

    main()
