"""Time one control tick for 3 robots: estimate, KIN, law, J^-1, limits.

Prints the median and p99 per-tick wall time, and writes them to JSON. The baseline, timed in
the same run, is the same tick written plainly on the public kinematics API (validated
``cluster.inverse_jacobian`` and ``numpy.linalg.cond``), so the figure shows what the
controller's fast path buys on this machine, whatever its speed.

Usage::

    PYTHONPATH=src python benchmarks/control_tick.py [--ticks 20000] [--out control_tick.json]
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

import clusterspace as cs
from clusterspace.control import ClusterController, CommandLimits, Gains
from clusterspace.models import GPS, Compass, FusedEstimator, Odometry, RawEstimator

CONTROLLED = ("xc", "yc", "thc", "p", "q", "beta")


def measurements(ticks: int, seed: int = 0):
    """Pre-drawn sensor batches (the sensors are not part of the tick)."""
    cl = cs.cluster("triangle3")
    R = cl.inverse([0, 0, 0.3, 0, 0, 0, 10, 10, 1.5]).reshape(3, 3)
    V = np.full((3, 3), 0.1)
    rng = np.random.default_rng(seed)
    sensors = [GPS(), Compass(), Odometry()]
    return [(k * 0.1, [m for s in sensors for m in s.poll(k * 0.1, R, V, rng)])
            for k in range(ticks)]


def baseline_tick(cl, kp, C_des, R_hat):
    """The tick on the public API, no fast path."""
    C = cl.forward(R_hat)
    e = C_des - C
    e[cl.angle_mask] = cs.wrap_angle(e[cl.angle_mask])
    u = kp * e
    Ji = cl.inverse_jacobian(C)
    kappa = np.linalg.cond(Ji)
    dR = Ji @ u
    if kappa > 1e3:
        dR *= 1e3 / kappa
    v = np.hypot(dR[0::3], dR[1::3]).max()
    if v > 1.0:
        dR /= v
    return dR


def time_ticks(fn, batches) -> np.ndarray:
    out = np.empty(len(batches))
    for k, (t, meas) in enumerate(batches):
        t0 = time.perf_counter()
        fn(t, meas)
        out[k] = time.perf_counter() - t0
    return out[len(out) // 20:]  # drop the warm-up


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=20000)
    ap.add_argument("--out", type=Path, default=Path("control_tick.json"))
    args = ap.parse_args()
    cl = cs.cluster("triangle3")
    C_des = np.array([0.5, 0.2, 0.35, 0, 0, 0, 10, 10, math.pi / 2])
    batches = measurements(args.ticks)
    kp = np.array([0.5 if v in CONTROLLED else 0.0 for v in cl.cluster_vars])
    results = {}
    for est_name, make in (("raw", lambda: RawEstimator(3)), ("fused", lambda: FusedEstimator(3))):
        ctrl = ClusterController(cl, Gains(kp={v: 0.5 for v in CONTROLLED}),
                                 limits=CommandLimits(robot_speed=1.0),
                                 uncontrolled=("phi1", "phi2", "phi3"))
        est = make()
        box = {"s": ctrl.initial_state()}

        def tick(t, meas, est=est, ctrl=ctrl, box=box):
            R_hat = est.update(t, meas)
            if est.ready:
                _, box["s"], _ = ctrl.step(box["s"], cl.forward(R_hat), C_des, None, 0.1)

        est_b = make()

        def base(t, meas, est=est_b):
            R_hat = est.update(t, meas)
            if est.ready:
                baseline_tick(cl, kp, C_des, R_hat)

        for name, fn in ((f"{est_name}", tick), (f"{est_name}-baseline", base)):
            dts = time_ticks(fn, batches)
            results[name] = {"median_us": float(np.median(dts) * 1e6),
                             "p99_us": float(np.percentile(dts, 99) * 1e6)}
            print(f"{name:16s} median {results[name]['median_us']:7.1f} us   "
                  f"p99 {results[name]['p99_us']:7.1f} us")
    args.out.write_text(json.dumps({"ticks": args.ticks, "robots": 3, "results": results},
                                   indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
