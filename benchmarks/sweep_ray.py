"""``clusterspace sweep --engine ray`` against the local engine, in the same run.

Starts a Ray head on loopback (``--cpus`` CPUs, dashboard off, its own ports, temp dir and
auth token), times its start (from ``ray start`` to "Ray runtime started", and to the first
driver connected), then times the whole commands ``python -m clusterspace sweep SCENARIO
--seeds 0:RUNS --set duration=D -q`` with ``--engine ray --ray-address ...`` and with the local
engine on ``--cpus`` workers, alternately ``--repeat`` times (the machine's load changes),
checks that both give the same rows (every column but ``compute_time.*``) and prints the
figures, also as JSON. The head is stopped (its process group) at the end, even on failure.

Usage::

    PYTHONPATH=src python benchmarks/sweep_ray.py [--runs 50] [--duration 20] [--cpus 2]
        [--repeat 1] [--out benchmarks/sweep_ray.json]
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rows(folder: Path) -> list[dict[str, str]]:
    with open(folder / "runs.csv") as f:
        return [{k: v for k, v in r.items() if not k.startswith("compute_time.")}
                for r in csv.DictReader(f)]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=50)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--cpus", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--scenario", default="paper-fig7")
    ap.add_argument("--out", default="benchmarks/sweep_ray.json")
    args = ap.parse_args()

    tmp = Path(tempfile.mkdtemp(prefix="cs-ray-bench-", dir="/tmp"))
    port = _free_port()
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    env.update(PYTHONPATH=str(SRC), RAY_AUTH_TOKEN=secrets.token_hex(32),
               RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0")
    ray_bin = Path(sys.executable).with_name("ray")
    cmd = [str(ray_bin) if ray_bin.exists() else "ray", "start", "--head", "--block",
           "--node-ip-address=127.0.0.1", f"--port={port}", f"--num-cpus={args.cpus}",
           "--include-dashboard=false", "--disable-usage-stats", f"--temp-dir={tmp / 'ray'}",
           f"--node-manager-port={_free_port()}", f"--object-manager-port={_free_port()}",
           f"--dashboard-agent-listen-port={_free_port()}",
           f"--dashboard-agent-grpc-port={_free_port()}",
           f"--metrics-export-port={_free_port()}", f"--runtime-env-agent-port={_free_port()}"]
    address = f"127.0.0.1:{port}"
    log = open(tmp / "head.log", "w")  # (closed at the end)
    t0 = time.perf_counter()
    head = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True, cwd=tmp)
    out: dict = {"scenario": args.scenario, "runs": args.runs, "duration": args.duration,
                 "cpus": args.cpus, "machine": platform.node(), "load_before": os.getloadavg(),
                 "ray": [], "local": []}
    try:
        while "Ray runtime started" not in (tmp / "head.log").read_text():
            if head.poll() is not None or time.perf_counter() - t0 > 300:
                raise SystemExit((tmp / "head.log").read_text()[-3000:])
            time.sleep(0.2)
        out["head_start_s"] = time.perf_counter() - t0
        probe = ("import ray, time; t = time.perf_counter(); "
                 f"ray.init(address='{address}', _node_ip_address='127.0.0.1', "
                 "logging_level='WARNING'); ray.get(ray.remote(lambda: 1).remote()); "
                 "print(time.perf_counter() - t)")
        t1 = time.perf_counter()
        got = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True,
                             text=True, timeout=300, check=True)
        out["first_task_process_s"] = time.perf_counter() - t1
        out["first_task_in_driver_s"] = float(got.stdout.strip().splitlines()[-1])
        sweep = [sys.executable, "-m", "clusterspace", "sweep", args.scenario, "--seeds",
                 f"0:{args.runs}", "--set", f"duration={args.duration}", "-q", "--out"]
        rows = {}
        for k in range(args.repeat):
            for name, extra in (("ray", ["--engine", "ray", "--ray-address", address]),
                                ("local", ["--workers", str(args.cpus)])):
                folder = tmp / f"{name}{k}"
                t = time.perf_counter()
                subprocess.run([*sweep, str(folder), *extra], env=env, check=True,
                               timeout=3600, capture_output=True)
                out[name].append(time.perf_counter() - t)
                summary = json.loads((folder / "summary.json").read_text())
                out[f"{name}_sweep_wall_s"] = summary["wall_s"]  # (runs only, last repeat)
                rows[name] = _rows(folder)
        out["same_rows"] = rows["ray"] == rows["local"]
        out["load_after"] = os.getloadavg()
    finally:
        for sig in (signal.SIGTERM, signal.SIGKILL):
            try:
                os.killpg(head.pid, sig)
                head.wait(10)
            except (ProcessLookupError, subprocess.TimeoutExpired):
                continue
        log.close()
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"{args.scenario}, {args.runs} seeds, duration {args.duration} s, {args.cpus} CPUs")
    print(f"Ray head start (ray start to 'Ray runtime started'): {out['head_start_s']:.1f} s")
    print(f"first task on it (fresh driver: connect + one task): "
          f"{out['first_task_process_s']:.1f} s process, {out['first_task_in_driver_s']:.1f} s "
          "in ray.init + get")
    for name in ("ray", "local"):
        print(f"sweep --engine {name}: " + ", ".join(f"{t:.1f}" for t in out[name])
              + f" s whole command; {out[f'{name}_sweep_wall_s']:.1f} s of runs (last)")
    print(f"same rows: {out['same_rows']}; load {out['load_before']} -> {out['load_after']}")
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    return 0 if out["same_rows"] else 1


if __name__ == "__main__":
    sys.exit(main())
