"""Publish fixed Twist and Odometry samples on rt/wire/cmd_vel and rt/wire/odom until killed.

Used by tests/test_ros2_wire.py: the test's reader captures the bytes that arrive.
"""

import sys
import time

from clusterspace.io.ros2 import msgs
from clusterspace.io.ros2.conventions import dds_topic, default_qos
from clusterspace.io.ros2.transport import participant

sys.path.insert(0, __file__.rsplit("/", 1)[0])
from cyclonedds.pub import DataWriter
from cyclonedds.topic import Topic
from samples import odometry_sample, twist_sample

dp = participant(int(sys.argv[1]))
q = default_qos()
tw = DataWriter(dp, Topic(dp, dds_topic("wire", "cmd_vel"), msgs.Twist, qos=q), qos=q)
od = DataWriter(dp, Topic(dp, dds_topic("wire", "odom"), msgs.Odometry, qos=q), qos=q)
deadline = time.monotonic() + 60
while time.monotonic() < deadline:
    tw.write(twist_sample())
    od.write(odometry_sample())
    time.sleep(0.05)
