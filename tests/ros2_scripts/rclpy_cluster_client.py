"""A stock rclpy node that watches and commands the cluster through clusterspace's topics.

Runs with the rclpy virtualenv's Python (no clusterspace import). Prints one JSON line per
step (``{"step": ..., "wall": ...}``) so the test can line the steps up with what the robots
received:

1. ``graph``: ``/clusterspace`` is in the ROS graph; which topics it publishes and subscribes;
2. ``state``: the first ``/cluster/estimated_pose`` and ``/cluster/estimated_state``;
3. ``bad_goal``: a goal in frame ``odom`` (to be refused);
4. ``goal_reached``: a goal ``/goal_pose`` in ``map`` and the estimated pose reaching it;
5. ``estop``, ``resume``: e-stop, then resume 2 s later; then 2 s of watching;
6. ``goal2_sent``, ``moving_again``: a fresh goal, and the cluster moving towards it.
"""

import json
import math
import sys
import time

import rclpy
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool

GOAL = (-2.0, 3.0, math.radians(45.0))
GOAL2 = (3.0, -1.0, 0.0)


def say(step: str, **kw) -> None:
    print(json.dumps({"step": step, "wall": time.time(), **kw}), flush=True)


def main() -> None:
    rclpy.init()
    node = Node("cluster_client")
    pose: list = []
    state: list = []
    desired: list = []
    node.create_subscription(PoseStamped, "/cluster/estimated_pose", pose.append, 10)
    node.create_subscription(JointState, "/cluster/estimated_state", state.append, 10)
    node.create_subscription(JointState, "/cluster/desired_state", desired.append, 10)
    goal_pub = node.create_publisher(PoseStamped, "/goal_pose", 10)
    estop_pub = node.create_publisher(Bool, "/cluster/estop", 10)
    resume_pub = node.create_publisher(Bool, "/cluster/resume", 10)

    def spin_until(cond, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if cond():
                return True
            rclpy.spin_once(node, timeout_sec=0.05)
        return bool(cond())

    def names():
        return {f"{ns.rstrip('/')}/{n}" for n, ns in node.get_node_names_and_namespaces()}

    if not spin_until(lambda: "/clusterspace" in names(), 60):
        say("graph", ok=False, nodes=sorted(names()))
        sys.exit(1)
    spin_until(lambda: goal_pub.get_subscription_count() > 0 and estop_pub.
               get_subscription_count() > 0 and resume_pub.get_subscription_count() > 0, 30)
    pubs = node.get_publisher_names_and_types_by_node("clusterspace", "/")
    subs = node.get_subscriber_names_and_types_by_node("clusterspace", "/")
    say("graph", ok=True, nodes=sorted(names()), publishes={t: ty for t, ty in pubs},
        subscribes={t: ty for t, ty in subs})

    if not spin_until(lambda: pose and state and desired, 60):
        say("state", ok=False)
        sys.exit(1)
    s = state[-1]
    say("state", ok=True, frame_id=pose[-1].header.frame_id, names=list(s.name),
        values=list(s.position), desired_names=list(desired[-1].name))

    def goal_msg(g, frame="map") -> PoseStamped:
        m = PoseStamped()
        m.header.frame_id = frame
        m.header.stamp = node.get_clock().now().to_msg()
        m.pose.position.x, m.pose.position.y = g[0], g[1]
        m.pose.orientation.z, m.pose.orientation.w = math.sin(g[2] / 2), math.cos(g[2] / 2)
        return m

    def here():
        p = pose[-1].pose
        return p.position.x, p.position.y, 2 * math.atan2(p.orientation.z, p.orientation.w)

    goal_pub.publish(goal_msg((50.0, 50.0, 0.0), frame="odom"))
    say("bad_goal")
    goal_pub.publish(goal_msg(GOAL))

    def reached(g):
        x, y, th = here()
        return math.hypot(x - g[0], y - g[1]) < 0.4 and \
            abs(math.remainder(th - g[2], 2 * math.pi)) < 0.15

    ok = spin_until(lambda: reached(GOAL), 60)
    say("goal_reached", ok=ok, pose=here())
    if not ok:
        sys.exit(1)

    estop_pub.publish(Bool(data=True))
    say("estop")
    spin_until(lambda: False, 2.0)
    resume_pub.publish(Bool(data=True))
    say("resume")
    spin_until(lambda: False, 2.0)
    at_resume = here()
    say("held_after_resume", pose=at_resume)
    say("goal2_sent")  # stamped before publishing: nothing may move before this time
    goal_pub.publish(goal_msg(GOAL2))
    ok = spin_until(lambda: math.hypot(here()[0] - at_resume[0], here()[1] - at_resume[1]) > 0.3,
                    30)
    say("moving_again", ok=ok, pose=here())
    node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()
