"""Publish a fixed sequence of good and bad nav_msgs/Odometry on rt/<ns>/odom, then exit.

Usage: inject_state.py DOMAIN NAMESPACE. Each message carries its x position; the test tells
by it which ones reached the estimator.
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


def odom(x, y=0.0, q=None, v=0.2, w=0.0, cov=None, dt_stamp=0.0, nanosec=None, label="",
         frame="map", child="bot/base_link"):
    now = time.time() + dt_stamp
    stamp = msgs.stamp_from_seconds(now)
    if nanosec is not None:
        stamp = msgs.Time(stamp.sec, nanosec)
    return msgs.Odometry(
        msgs.Header(stamp, frame), child,
        msgs.PoseWithCovariance(
            msgs.Pose(msgs.Point(x, y, 0.0), q or msgs.quaternion_from_yaw(0.1)),
            cov or [0.0] * 36),
        msgs.TwistWithCovariance(msgs.Twist(msgs.Vector3(v, 0, 0), msgs.Vector3(0, 0, w)),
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
    neg = [0.0] * 36
    neg[7] = -0.5
    seq = [
        odom(1.0, label="good-1"),
        odom(NAN, label="bad-nan-position"),
        odom(1.1, q=msgs.Quaternion(0, 0, NAN, 1), label="bad-nan-orientation"),
        odom(900.0, label="bad-jump"),
        odom(1.2, v=50.0, label="bad-speed"),
        odom(1.2, w=NAN, label="bad-nan-twist"),
        odom(1.2, cov=neg, label="bad-covariance"),
        odom(1.2, dt_stamp=30.0, label="bad-future-stamp"),
        odom(1.2, nanosec=1_500_000_000, label="bad-nanosec"),
        odom(1.3, q=msgs.Quaternion(0, 0, 0, 0), label="bad-zero-quaternion"),
        odom(1.3, frame="odom", label="bad-pose-frame"),
        odom(1.3, child="camera_link", label="bad-child-frame"),
        odom(1.4, label="good-2"),
    ]
    for m in seq:
        w.write(m)
        time.sleep(0.05)
    time.sleep(0.5)


if __name__ == "__main__":
    main()
