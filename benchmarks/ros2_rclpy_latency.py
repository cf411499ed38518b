"""clusterspace against real rclpy robots: command latency and tick jitter under a stalled client.

Everything runs on one host in a private network namespace holding only ``lo`` (as the tests
do, ``tests/ros2_support.RosHost``), rclpy robots with ROS's default environment (Fast DDS).

1. **Latency** with 3 and 20 rclpy unicycle robots (``tests/ros2_scripts/rclpy_unicycle.py``
   with ``geometry_msgs/TwistStamped`` commands):

   - *tick to robot*: a 10 Hz loop publishes a command to every robot through clusterspace's
     ``ControllerEndpoints``, stamped just before the write; latency = the robot's rclpy
     callback time minus the stamp (one way, clusterspace -> rclpy);
   - *round trip*: for every ``nav_msgs/Odometry`` a robot publishes, the controller side
     answers at once with a command carrying the odometry's stamp; latency = the robot's
     callback time minus that stamp (rclpy -> clusterspace -> rclpy).

2. **Tick jitter** of ``clusterspace control --transport ros2`` (3 rclpy robots, 10 Hz):
   how late each tick starts against its schedule (max and p99, from the run's
   ``metrics.json``), in the same run (a) undisturbed and (b) with a stalled client: an rclpy
   node subscribed reliably (keep last 1000) to ``/tf`` and the cluster state, frozen with
   SIGSTOP, while ``control``'s stdout and stderr go to a pipe nobody reads.

Prints the figures and writes ``benchmarks/ros2_rclpy_latency.json``::

    python benchmarks/ros2_rclpy_latency.py [--seconds 15] [--jitter-seconds 40]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))
sys.path.insert(0, str(ROOT / "tests"))
SCENARIO = ROOT / "tests" / "data" / "ros2-triangle.toml"


# ----------------------------------------------------------------------------- worker
def worker(n: int, seconds: float) -> None:
    """The controller side (in the namespace): ticks at 10 Hz and echoes every odometry."""
    from clusterspace.io.ros2.config import ensure_dds_config

    ensure_dds_config()
    from clusterspace.io.ros2 import msgs
    from clusterspace.io.ros2.transport import ControllerEndpoints

    names = [f"/robot{i + 1}" for i in range(n)]
    ep = ControllerEndpoints(names, 0, topics=("odom",), cmd_types=("twist_stamped",) * n)
    deadline = time.monotonic() + 120
    while not all(ep.matched_robots()) and time.monotonic() < deadline:
        time.sleep(0.05)
    print(f"matched {sum(ep.matched_robots())} of {n}", flush=True)
    time.sleep(1.0)
    t_end = time.monotonic() + seconds
    next_tick = time.monotonic()
    zero = msgs.Twist()
    while time.monotonic() < t_end:
        for robot, _topic, m in ep.poll():  # round trip: answer with the odometry's stamp
            ep._writers[robot].write(msgs.TwistStamped(msgs.Header(m.header.stamp, "echo"),
                                                       zero))
        if time.monotonic() >= next_tick:
            for i in range(n):  # tick to robot: stamped just before the write
                ep._writers[i].write(msgs.TwistStamped(
                    msgs.Header(msgs.stamp_from_seconds(time.time()), "tick"), zero))
            next_tick += 0.1
        time.sleep(0.0005)
    ep.close()
    print("done", flush=True)


# ----------------------------------------------------------------------------- driver
def _stats(values: list[float]) -> dict:
    a = np.asarray(values) * 1e3
    return {"samples": int(a.size), "median_ms": float(np.median(a)),
            "p99_ms": float(np.percentile(a, 99)), "max_ms": float(a.max())}


def _jsonl(path: Path) -> list[dict]:
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            pass
    return out


def latency(n: int, seconds: float, tmp: Path) -> dict:
    from ros2_support import RosHost, loopback_env

    host = RosHost()
    logs = tmp / f"lat{n}"
    logs.mkdir()
    try:
        for i in range(n):
            host.start_rclpy("rclpy_unicycle.py", [f"/robot{i + 1}", str(3.0 * i), "0", "90",
                                                   str(logs / f"robot{i + 1}.jsonl"),
                                                   "--stamped", "--timeout", "1e9"],
                             logs / f"unicycle{i + 1}.log")
        w = host.procs.start_cmd(host._prefix() + [sys.executable, __file__, "--worker", str(n),
                                                   "--seconds", str(seconds)],
                                 logs / "worker.log", loopback_env())
        w.wait(seconds + 180)
        time.sleep(0.5)
    finally:
        host.close()
    tick, echo = [], []
    for i in range(n):
        for d in _jsonl(logs / f"robot{i + 1}.jsonl"):
            if "stamp" in d:
                (tick if d["frame_id"] == "tick" else echo).append(d["wall"] - d["stamp"])
    return {"robots": n, "isolated_netns": host.isolated, "tick_to_robot": _stats(tick),
            "round_trip": _stats(echo)}


def jitter(seconds: float, tmp: Path, stalled: bool) -> dict:
    from ros2_support import RosHost, loopback_env

    host = RosHost()
    d = tmp / ("jitter-stalled" if stalled else "jitter-baseline")
    d.mkdir()
    watcher = None
    try:
        for i, (x, y, yaw) in enumerate(((5.5, 1.0, 90.0), (1.0, 4.5, 90.0), (0.0, -2.5, 90.0))):
            host.start_rclpy("rclpy_unicycle.py", [f"/robot{i + 1}", str(x), str(y), str(yaw),
                                                   str(d / f"robot{i + 1}.jsonl")],
                             d / f"unicycle{i + 1}.log")
        cmd = host._prefix() + [sys.executable, "-m", "clusterspace", "control", str(SCENARIO),
                                "--transport", "ros2", "--out", str(d / "out"), "--no-stdin",
                                "--duration", str(seconds), "--timeout", "1.0",
                                "--auto-resume"]
        if stalled:
            watcher = host.start_rclpy("rclpy_stalled_watcher.py", [], d / "watcher.log")
        # stdout and stderr into a pipe that is never read: a stalled log sink.
        ctrl = subprocess.Popen(cmd, env=loopback_env(), stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, start_new_session=True)
        host.procs.procs.append(ctrl)
        ctrl._log_handle = open(os.devnull, "w")  # type: ignore[attr-defined]
        if stalled:
            deadline = time.monotonic() + 60
            while "subscribed" not in (d / "watcher.log").read_text() \
                    and time.monotonic() < deadline:
                time.sleep(0.1)
            os.kill(watcher.pid, signal.SIGSTOP)
        out = d / "out" / "metrics.json"
        deadline = time.monotonic() + seconds + 120
        while not out.exists() and time.monotonic() < deadline:
            time.sleep(0.2)  # the pipe is never read; wait for the results instead
        m = json.loads(out.read_text())["ros2"]
    finally:
        if watcher is not None and watcher.poll() is None:
            os.kill(watcher.pid, signal.SIGCONT)
        host.close()
    return {"stalled_client_and_log_pipe": stalled, "ticks": m["ticks"],
            "tick_lateness_max_ms": 1e3 * m["tick_lateness_max"],
            "tick_lateness_p99_ms": 1e3 * m["tick_lateness_p99"],
            "tick_dds_time_max_ms": 1e3 * m["tick_dds_time_max"],
            "tick_dds_time_p99_ms": 1e3 * m["tick_dds_time_p99"],
            "servo_overruns": m["servo_overruns"], "log_lines_dropped": m["log_lines_dropped"],
            "cluster_ticks_published": m["cluster_ticks_published"]}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=15.0, help="latency run length, s")
    p.add_argument("--jitter-seconds", type=float, default=40.0, help="control run length, s")
    p.add_argument("--worker", type=int, default=None, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.worker is not None:
        worker(args.worker, args.seconds)
        return
    from ros2_support import rclpy_python

    rclpy_python()  # build the cached rclpy virtualenv first
    result = {"latency": [], "jitter": [], "machine": f"{os.cpu_count()} cores",
              "load_average_at_start": os.getloadavg()[0], "seconds": args.seconds,
              "jitter_seconds": args.jitter_seconds}
    with tempfile.TemporaryDirectory() as tmp:
        for n in (3, 20):
            r = latency(n, args.seconds, Path(tmp))
            result["latency"].append(r)
            for k in ("tick_to_robot", "round_trip"):
                s = r[k]
                print(f"{n:2d} robots {k:13s}: median {s['median_ms']:.2f} ms, "
                      f"p99 {s['p99_ms']:.2f} ms, max {s['max_ms']:.2f} ms "
                      f"({s['samples']} samples)", flush=True)
        for stalled in (False, True):
            j = jitter(args.jitter_seconds, Path(tmp), stalled)
            result["jitter"].append(j)
            print(f"tick lateness {'stalled client + unread log pipe' if stalled else 'baseline'}"
                  f": max {j['tick_lateness_max_ms']:.1f} ms, p99 {j['tick_lateness_p99_ms']:.1f}"
                  f" ms over {j['ticks']} ticks; DDS calls in a tick: max "
                  f"{j['tick_dds_time_max_ms']:.1f} ms, p99 {j['tick_dds_time_p99_ms']:.1f} ms "
                  f"(log lines dropped {j['log_lines_dropped']}, "
                  f"cluster ticks published {j['cluster_ticks_published']})", flush=True)
    path = Path(__file__).with_suffix(".json")
    path.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
