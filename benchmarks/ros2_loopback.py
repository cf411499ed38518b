"""ROS 2 over DDS on loopback: CDR encoding cost and one-way latency between processes.

Prints figures and writes ``benchmarks/ros2_loopback.json``. Baselines in the same run:
the ``rosbags`` CDR serialiser (a pure-Python ROS 2 implementation) for the encoding, and the
servo period (10 Hz) and watchdog timeout (0.5 s) for the latency.

    PYTHONPATH=src python benchmarks/ros2_loopback.py [--samples 400]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

PUBLISHER = r"""
import sys, time
from cyclonedds.pub import DataWriter
from cyclonedds.topic import Topic
from clusterspace.io.ros2 import msgs
from clusterspace.io.ros2.conventions import dds_topic, default_qos
from clusterspace.io.ros2.transport import participant
dp = participant(int(sys.argv[1])); q = default_qos()
w = DataWriter(dp, Topic(dp, dds_topic("bench", "odom"), msgs.Odometry, qos=q), qos=q)
while not w.get_matched_subscriptions():
    time.sleep(0.01)
time.sleep(0.5)
for i in range(int(sys.argv[2])):
    m = msgs.Odometry(msgs.Header(msgs.stamp_from_seconds(time.time()), "map"), "base_link")
    m.pose.pose.position.x = float(i)
    w.write(m)
    time.sleep(0.01)
time.sleep(0.5)
"""


def encoding(samples: int) -> dict:
    from rosbags.typesys import Stores, get_typestore

    from clusterspace.io.ros2 import msgs

    ts = get_typestore(Stores.ROS2_HUMBLE)
    m = msgs.Odometry(msgs.Header(msgs.Time(1, 2), "map"), "base_link")
    data = m.serialize()
    rb = ts.deserialize_cdr(data, "nav_msgs/msg/Odometry")
    out = {}
    for name, fn in (
        ("cyclonedds serialize", m.serialize),
        ("cyclonedds deserialize", lambda: msgs.Odometry.deserialize(data)),
        ("rosbags serialize (baseline)", lambda: ts.serialize_cdr(rb, "nav_msgs/msg/Odometry")),
        ("rosbags deserialize (baseline)",
         lambda: ts.deserialize_cdr(data, "nav_msgs/msg/Odometry")),
    ):
        t = []
        for _ in range(samples):
            t0 = time.perf_counter()
            fn()
            t.append(time.perf_counter() - t0)
        out[name] = {"median_us": float(np.median(t) * 1e6),
                     "p99_us": float(np.percentile(t, 99) * 1e6)}
    return out


def latency(samples: int) -> dict:
    from clusterspace.io.ros2.config import dds_environment, ensure_dds_config, loopback_config_path

    ensure_dds_config(loopback_config_path())
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic

    from clusterspace.io.ros2 import msgs
    from clusterspace.io.ros2.conventions import dds_topic, sensor_data_qos
    from clusterspace.io.ros2.transport import participant

    domain = 200 + os.getpid() % 30
    dp = participant(domain)
    q = sensor_data_qos()
    r = DataReader(dp, Topic(dp, dds_topic("bench", "odom"), msgs.Odometry, qos=q), qos=q)
    env = dds_environment(config=loopback_config_path())
    env["PYTHONPATH"] = str(ROOT / "src")
    pub = subprocess.Popen([sys.executable, "-c", PUBLISHER, str(domain), str(samples)], env=env)
    lat = []
    deadline = time.monotonic() + 60 + samples * 0.02
    try:
        while len(lat) < samples and time.monotonic() < deadline and pub.poll() is None:
            for s in r.take(N=32):
                if type(s).__name__ == "InvalidSample":  # the writer left
                    continue
                lat.append(time.time() - msgs.stamp_to_seconds(s.header.stamp))
            time.sleep(0.0005)
    finally:
        pub.terminate()
        pub.wait(10)
    a = np.array(lat)
    return {
        "received": len(lat), "sent": samples,
        "median_ms": float(np.median(a) * 1e3), "p99_ms": float(np.percentile(a, 99) * 1e3),
        "max_ms": float(a.max() * 1e3),
        "baseline_servo_period_ms": 100.0, "baseline_watchdog_timeout_ms": 500.0,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=400)
    args = ap.parse_args()
    enc = encoding(2000)
    print("CDR encoding of nav_msgs/Odometry (732 bytes):")
    for k, v in enc.items():
        print(f"  {k:<32} median {v['median_us']:8.1f} us   p99 {v['p99_us']:8.1f} us")
    lat = latency(args.samples)
    print(f"one-way latency, another process -> this one over loopback DDS, "
          f"{lat['received']}/{lat['sent']} samples (includes this reader's 0.5 ms poll):")
    print(f"  median {lat['median_ms']:.2f} ms, p99 {lat['p99_ms']:.2f} ms, "
          f"max {lat['max_ms']:.2f} ms  (servo period 100 ms, watchdog timeout 500 ms)")
    out = ROOT / "benchmarks" / "ros2_loopback.json"
    out.write_text(json.dumps({"encoding": enc, "latency": lat}, indent=2) + "\n")
    print(f"wrote {out.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
