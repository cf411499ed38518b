"""Closed-loop Fig. 7 study of the control and models layers alone (no sim layer).

Three differential-drive robots on the paper's circle (10 m diameter, 1.5 deg/s rotation,
p = q = 10 m, beta = 90 deg), GPS 5 Hz 0.95 m CEP, compass 10 Hz 5 deg, 10 Hz servo. Prints,
for each configuration, the true-state mean-square errors divided by one tenth of the paper's
published figures (so <= 1 means "beats the paper by ten") and the sensed-state errors divided
by the paper's figures (so ~1 means "as the paper"). Writes the numbers to JSON.

Usage::

    PYTHONPATH=src python benchmarks/fig7_models.py [--duration 200] [--out fig7_models.json]
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

import clusterspace as cs
from clusterspace.control import CircleTrajectory, ClusterController, Gains
from clusterspace.models import (
    GPS,
    Compass,
    DifferentialDriveRobot,
    FusedEstimator,
    Odometry,
    RawEstimator,
    uncontrollable_variables,
)

PAPER = np.array([0.504, 0.464, 0.038, 1.589, 1.224, 0.031])  # xc yc thc p q beta
SCORED = ("xc", "yc", "thc", "p", "q", "beta")


def run(*, estimator="fused", kp=0.5, feedforward=True, speed=0.2, duration=200.0, seed=1,
        lookahead=0.3, tau=0.15, odometry=None, gps=None, feed_command=False,
        score_from=30.0, servo_hz=10.0, substeps=10):
    """One closed-loop run; returns (mse_true, mse_sensed) over SCORED."""
    cl = cs.cluster("triangle3")
    rng = np.random.default_rng(seed)
    circ = CircleTrajectory(cl, diameter=10, speed=speed, rotation_rate=math.radians(1.5),
                            fixed={"p": 10, "q": 10, "beta": math.pi / 2})
    robot = DifferentialDriveRobot(3, lookahead=lookahead, tau=tau)
    ctrl = ClusterController(cl, Gains(kp={v: kp for v in SCORED}), feedforward=feedforward,
                             uncontrolled=uncontrollable_variables(cl, robot))
    C0, dC0 = circ(0.0)
    R0 = cl.inverse(C0).reshape(3, 3)
    v0 = cl.robot_velocity(C0, dC0).reshape(3, 3)
    R0[:, 2] = np.arctan2(v0[:, 1], v0[:, 0])  # start facing the direction of travel
    s = robot.initial_state(R0)
    sensors = [gps or GPS(5, 0.95), Compass(10, math.radians(5))]
    if odometry is not False:
        sensors.append(odometry or Odometry(20, 0.02, 0.02))
    est = RawEstimator(3) if estimator == "raw" else FusedEstimator(3)
    cst = ctrl.initial_state()
    dt = 1.0 / servo_hz
    idx = [cl.index(v) for v in SCORED]
    e_true, e_est, meas = [], [], []
    for k in range(int(duration * servo_hz)):
        t = k * dt
        R_hat = est.update(t, meas)
        meas = []
        C_des, dC_des = circ(t)
        C_hat = cl.forward(R_hat) if est.ready else np.full(9, np.nan)
        dR, cst, _ = ctrl.step(cst, C_hat, C_des, dC_des, dt)
        cmd = robot.command(R_hat.reshape(3, 3) if est.ready else s.pose, dR)
        if feed_command:
            est.command(t, cmd)
        if t >= score_from and est.ready:
            for store, C in ((e_true, cl.forward(s.R())), (e_est, C_hat)):
                e = C_des - C
                e[cl.angle_mask] = cs.wrap_angle(e[cl.angle_mask])
                store.append(e[idx])
        for j in range(substeps):
            s = robot.step(s, cmd, dt / substeps)
            tj = t + (j + 1) * dt / substeps
            for sensor in sensors:
                meas += sensor.poll(tj, s.pose, s.velocity, rng)
    return np.mean(np.square(e_true), axis=0), np.mean(np.square(e_est), axis=0)


CASES = {
    "paper: raw, P (kp 0.3), no FF": dict(estimator="raw", kp=0.3, feedforward=False),
    "tuned: fused, P+FF kp 0.5": dict(),
    "tuned, kp 0.3": dict(kp=0.3),
    "tuned, kp 1.0": dict(kp=1.0),
    "tuned, 0.35 m/s": dict(speed=0.35),
    "tuned, look-ahead 0.5 m": dict(lookahead=0.5),
    "tuned, biased odometry": dict(odometry=Odometry(20, 0.02, 0.02, scale=1.03,
                                                     omega_bias=0.01)),
    "tuned, no odometry, commands": dict(odometry=False, feed_command=True),
    "tuned, GPS 1 s late, 20% lost": dict(gps=GPS(5, 0.95, latency_s=1.0, dropout=0.2)),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=200.0)
    ap.add_argument("--out", type=Path, default=Path("fig7_models.json"))
    args = ap.parse_args()
    out = {}
    print(f"{'case':34s} {'true MSE / (paper/10)':>44s}   {'sensed MSE / paper':>40s}")
    print(f"{'':34s} " + " ".join(f"{v:>6s}" for v in SCORED) + "   "
          + " ".join(f"{v:>6s}" for v in SCORED))
    for name, kw in CASES.items():
        mt, me = run(duration=args.duration, **kw)
        rt, re_ = mt / (PAPER / 10), me / PAPER
        out[name] = {"mse_true": dict(zip(SCORED, mt.tolist(), strict=True)),
                     "mse_sensed": dict(zip(SCORED, me.tolist(), strict=True)),
                     "true_over_paper_tenth_max": float(rt.max())}
        print(f"{name:34s} " + " ".join(f"{x:6.3f}" for x in rt) + "   "
              + " ".join(f"{x:6.3f}" for x in re_), flush=True)
    args.out.write_text(json.dumps({"duration_s": args.duration, "cases": out}, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
