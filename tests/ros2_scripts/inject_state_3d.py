"""Publish a fixed sequence of good and bad 3-D nav_msgs/Odometry on rt/<ns>/odom, then exit.

Usage: inject_state_3d.py DOMAIN NAMESPACE. Each message carries its x position; the test
tells by it which ones reached the estimator side. The good ones are at roll 0.2, pitch -0.3,
yaw 0.1 rad, 5 m up; the bad ones each break one 3-D field.
"""

import math
import sys
import time

from cyclonedds.pub import DataWriter
from cyclonedds.topic import Topic

from clusterspace.io.ros2 import msgs
from clusterspace.io.ros2.conventions import dds_topic, default_qos
from clusterspace.io.ros2.transport import participant

NAN = math.nan
ATTITUDE = (0.2, -0.3, 0.1)


def odom(x, z=5.0, linear=(0.2, 0.0, 0.3), angular=(0.1, 0.1, 0.1), q=None):
    return msgs.Odometry(
        msgs.Header(msgs.stamp_from_seconds(time.time()), "map"), "bot/base_link",
        msgs.PoseWithCovariance(
            msgs.Pose(msgs.Point(x, 0.0, z), q or msgs.quaternion_from_euler(*ATTITUDE)),
            [0.0] * 36),
        msgs.TwistWithCovariance(msgs.Twist(msgs.Vector3(*linear), msgs.Vector3(*angular)),
                                 [0.0] * 36))


def main():
    domain, ns = int(sys.argv[1]), sys.argv[2]
    dp = participant(domain)
    q = default_qos()
    w = DataWriter(dp, Topic(dp, dds_topic(ns, "odom"), msgs.Odometry, qos=q), qos=q)
    deadline = time.monotonic() + 20
    while not w.get_matched_subscriptions() and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.3)
    seq = [
        odom(1.0),                                      # good
        odom(1.1, z=NAN),                               # altitude NaN
        odom(1.1, z=900.0),                             # altitude jump
        odom(1.1, linear=(0.0, 0.0, 40.0)),             # climb rate out of bounds
        odom(1.1, angular=(30.0, 0.0, 0.0)),            # roll rate out of bounds
        odom(1.1, angular=(0.0, NAN, 0.0)),             # pitch rate NaN
        odom(1.1, q=msgs.Quaternion(NAN, 0.0, 0.0, 1.0)),  # orientation NaN
        odom(1.4, z=5.2),                               # good
    ]
    for m in seq:
        w.write(m)
        time.sleep(0.05)
    time.sleep(0.5)


if __name__ == "__main__":
    main()
