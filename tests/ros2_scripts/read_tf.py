"""Read ``/tf`` over DDS with clusterspace's own types for SECONDS; print the frames seen.

Usage: ``read_tf.py SECONDS`` (run with clusterspace's Python; loopback configuration).
Prints one JSON line: ``{"frames": {child: [parent, x, y, yaw]}, "messages": n}``.
"""

import json
import sys
import time

from cyclonedds.domain import DomainParticipant
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

from clusterspace.io.ros2 import msgs
from clusterspace.io.ros2.config import ensure_dds_config, resolve_domain_id
from clusterspace.io.ros2.conventions import default_qos


def main() -> None:
    ensure_dds_config()
    dp = DomainParticipant(resolve_domain_id(None))
    q = default_qos()
    reader = DataReader(dp, Topic(dp, "rt/tf", msgs.TFMessage, qos=q), qos=q)
    frames, n = {}, 0
    deadline = time.monotonic() + float(sys.argv[1])
    while time.monotonic() < deadline:
        for m in reader.take(N=32):
            if type(m).__name__ == "InvalidSample":
                continue
            n += 1
            for tf in m.transforms:
                tr = tf.transform
                frames[tf.child_frame_id] = [tf.header.frame_id, tr.translation.x,
                                             tr.translation.y, msgs.yaw_from_quaternion(
                                                 tr.rotation)]
        time.sleep(0.05)
    print(json.dumps({"frames": frames, "messages": n}), flush=True)


if __name__ == "__main__":
    main()
