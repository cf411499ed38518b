"""The fixed messages of the wire test, built with clusterspace's IDL types."""

import math

from clusterspace.io.ros2 import msgs


def twist_sample() -> msgs.Twist:
    return msgs.Twist(msgs.Vector3(0.75, -0.125, 0.0), msgs.Vector3(0.0, 0.0, -0.4))


def odometry_sample() -> msgs.Odometry:
    return msgs.Odometry(
        msgs.Header(msgs.Time(1_700_000_123, 456_789_000), "map"),
        "robot1/base_link",
        msgs.PoseWithCovariance(
            msgs.Pose(msgs.Point(12.5, -3.25, 0.0), msgs.quaternion_from_yaw(math.radians(30))),
            [0.01 * i for i in range(36)],
        ),
        msgs.TwistWithCovariance(
            msgs.Twist(msgs.Vector3(0.5, 0.0, 0.0), msgs.Vector3(0.0, 0.0, 0.1)),
            [0.0] * 35 + [0.02],
        ),
    )
