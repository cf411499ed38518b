"""Publish a fixed sequence of good and bad nav_msgs/Odometry on rt/<ns>/odom, then exit.

Usage: inject_state.py DOMAIN NAMESPACE [planar|3d]. Each message carries its x position; the
test tells by it which ones reached the estimator. ``planar`` (the default) breaks the planar
fields, stamps, covariance and frames one by one; ``3d`` sends good poses at roll 0.2, pitch
-0.3, yaw 0.1 rad, 5 m up, and bad ones that each break one 3-D field.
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


def odom(x, y=0.0, z=0.0, q=None, linear=(0.2, 0.0, 0.0), angular=(0.0, 0.0, 0.0), cov=None,
         dt_stamp=0.0, nanosec=None, frame="map", child="bot/base_link"):
    stamp = msgs.stamp_from_seconds(time.time() + dt_stamp)
    if nanosec is not None:
        stamp = msgs.Time(stamp.sec, nanosec)
    return msgs.Odometry(
        msgs.Header(stamp, frame), child,
        msgs.PoseWithCovariance(
            msgs.Pose(msgs.Point(x, y, z), q or msgs.quaternion_from_yaw(0.1)),
            cov or [0.0] * 36),
        msgs.TwistWithCovariance(msgs.Twist(msgs.Vector3(*linear), msgs.Vector3(*angular)),
                                 [0.0] * 36))


def planar_sequence():
    neg = [0.0] * 36
    neg[7] = -0.5
    return [
        odom(1.0),                                          # good
        odom(NAN),                                          # position NaN
        odom(1.1, q=msgs.Quaternion(0, 0, NAN, 1)),         # orientation NaN
        odom(900.0),                                        # position jump
        odom(1.2, linear=(50.0, 0.0, 0.0)),                 # speed out of bounds
        odom(1.2, angular=(0.0, 0.0, NAN)),                 # turn rate NaN
        odom(1.2, cov=neg),                                 # negative covariance
        odom(1.2, dt_stamp=30.0),                           # stamp in the future
        odom(1.2, nanosec=1_500_000_000),                   # nanosec out of range
        odom(1.3, q=msgs.Quaternion(0, 0, 0, 0)),           # zero quaternion
        odom(1.3, frame="odom"),                            # wrong pose frame
        odom(1.3, child="camera_link"),                     # wrong child frame
        odom(1.4),                                          # good
    ]


def sequence_3d():
    level = msgs.quaternion_from_euler(*ATTITUDE)

    def odom3(x, z=5.0, linear=(0.2, 0.0, 0.3), angular=(0.1, 0.1, 0.1), q=level):
        return odom(x, z=z, q=q, linear=linear, angular=angular)

    return [
        odom3(1.0),                                         # good
        odom3(1.1, z=NAN),                                  # altitude NaN
        odom3(1.1, z=900.0),                                # altitude jump
        odom3(1.1, linear=(0.0, 0.0, 40.0)),                # climb rate out of bounds
        odom3(1.1, angular=(30.0, 0.0, 0.0)),               # roll rate out of bounds
        odom3(1.1, angular=(0.0, NAN, 0.0)),                # pitch rate NaN
        odom3(1.1, q=msgs.Quaternion(NAN, 0.0, 0.0, 1.0)),  # orientation NaN
        odom3(1.4, z=5.2),                                  # good
    ]


def main():
    domain, ns = int(sys.argv[1]), sys.argv[2]
    kind = sys.argv[3] if len(sys.argv) > 3 else "planar"
    seq = {"planar": planar_sequence, "3d": sequence_3d}[kind]()
    dp = participant(domain)
    q = default_qos()
    w = DataWriter(dp, Topic(dp, dds_topic(ns, "odom"), msgs.Odometry, qos=q), qos=q)
    deadline = time.monotonic() + 20
    while not w.get_matched_subscriptions() and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.3)
    for m in seq:
        w.write(m)
        time.sleep(0.05)
    time.sleep(0.5)


if __name__ == "__main__":
    main()
