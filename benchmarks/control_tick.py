"""Time one control tick for 3 robots (estimate, KIN, law, J^-1, monitor, limits) against a naive
implementation of the same tick, both in this process, alternated.

**Ours**: what the paper-fig7 session runs between sensing and actuating, one compiled call
(:class:`clusterspace.loop.servo.FusedServoTick`): its raw estimator's update and health check,
KIN and the controller's step (PID law with feed-forward, cluster-rate limit, J^-1 through the
``"exact"`` strategy with its condition-number monitor and guard, robot speed limits,
anti-windup), on the measurement batches a real paper-fig7 run saw, tick by tick. Each batch
carries its packed form, made where the batch was made (``MeasurementBatch.packed``, in the
sensors), so the tick hands its batches over as one join of their bytes; that packing is timed on
its own and printed beside the figures (it is the sensors' work, not the tick's).

**Naive**, written plainly here as one would from the paper: the latest GPS and compass fix of
each robot in a dict, forward kinematics and J^-1 of ``triangle3`` from ``sympy.lambdify``
(numpy module) of the sympy definition, the P law with angle errors wrapped, ``numpy.linalg.cond``
for the guard, and the robot speed limit in a Python loop.

The two run in alternating passes over the same batches (machine load hits both alike). Prints
the medians, p99s and the ratio, and writes them to JSON; a separate pass times the same tick
part by part through the public calls (``est.update``, ``est.fault``, ``cluster.forward``,
:meth:`ClusterController.step`), stage by stage.

Usage::

    PYTHONPATH=src python benchmarks/control_tick.py [--passes 6] [--out control_tick.json]
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import time
from pathlib import Path

import numpy as np

import clusterspace as cs
from clusterspace.loop.servo import FusedServoTick
from clusterspace.scenario.schema import load_scenario
from clusterspace.sim import build_session


def record_batches(scenario: str = "paper-fig7") -> list[tuple[float, list]]:
    """Measurement batches as a session of ``scenario`` saw them, tick by tick."""
    session = build_session(scenario)
    batches = []
    orig = session.plant.sense

    def sense(t):
        got = orig(t)
        batches.append((t, list(got)))
        return got

    session.plant.sense = sense
    session.run(load_scenario(scenario).n_ticks)
    session.close()
    return batches


def our_tick(scenario: str = "paper-fig7"):
    """``tick(t, meas, C_des, dC_des)`` of a fresh session's fused servo tick (estimate, health
    check, KIN, controller step); its motion and its controller."""
    s = build_session(scenario)
    servo = FusedServoTick(s.estimator, s.cluster, s.controller, s.dt)
    return servo, s.desired, s.controller


def our_stages(tick_parts, motion, batches) -> dict[str, float]:
    """Median time of each stage of our tick called part by part (estimate with its health
    check, KIN, controller step), us, and of their sum: a separate pass, so that the timers do
    not touch the whole-tick figures."""
    est, cl, ctrl, dt = tick_parts
    state = ctrl.initial_state()
    perf = time.perf_counter
    t_est, t_kin, t_step = [], [], []
    for t, meas in batches:
        C_des, dC_des = motion(t)
        t0 = perf()
        R_hat = est.update(t, meas)
        if not est.ready or est.fault(t) is not None:
            continue
        t1 = perf()
        C = cl.forward(R_hat)
        t2 = perf()
        _, state, _ = ctrl.step(state, C, C_des, dC_des, dt)
        t3 = perf()
        t_est.append(t1 - t0)
        t_kin.append(t2 - t1)
        t_step.append(t3 - t2)
    t_all = np.add(np.add(t_est, t_kin), t_step)
    return {k: float(np.median(v) * 1e6) for k, v in
            (("estimate", t_est), ("kin", t_kin), ("step", t_step), ("sum", t_all))}


def packing_where_made(batches) -> float:
    """Median time per tick, us, of packing the tick's batches where they are made
    (``MeasurementBatch.packed``, computed once as each batch is made, by the sensors in a
    session): work that left our tick for the sensors, timed here on its own so that it is
    not lost from sight."""
    from clusterspace.models.sensors import _packed_batch

    perf = time.perf_counter
    out = np.empty(len(batches))
    for k, (_, meas) in enumerate(batches):
        t0 = perf()
        for b in meas:
            _packed_batch(b.kind, b.t, b.robot, b.values)
        out[k] = perf() - t0
    return float(np.median(out) * 1e6)


def naive_tick(ctrl):
    """The same tick written plainly: dict of fixes, lambdified KIN and J^-1, P law, cond."""
    import sympy as sp

    from clusterspace.kinematics.builtins import BUILTINS
    from clusterspace.models.sensors import CompassReading, GPSFix

    b = BUILTINS["triangle3"]
    robot, fwd, inv = b.sympy_definition()
    csyms = sp.symbols(" ".join(v[0] for v in b.variables), real=True)
    by_name = {str(c): c for c in csyms}
    inv = [sp.sympify(e).xreplace({s: by_name[str(s)] for s in sp.sympify(e).free_symbols})
           for e in inv]
    kin = sp.lambdify(robot, fwd, "numpy")
    jinv = sp.lambdify(csyms, sp.Matrix(inv).jacobian(sp.Matrix(csyms)), "numpy")
    angle = np.array([v[2] == "rad" for v in b.variables])
    kp, ff = ctrl.kp.copy(), ctrl.controlled.astype(float)
    vmax, kappa_max, n = ctrl.limits.robot_speed, ctrl.condition_limit, 3
    latest: dict[tuple[int, str], tuple] = {}

    def tick(t, meas, C_des, dC_des):
        for m in meas:
            if isinstance(m, GPSFix):
                latest[(m.robot, "pos")] = (m.x, m.y)
            elif isinstance(m, CompassReading):
                latest[(m.robot, "yaw")] = (m.yaw,)
        if len(latest) < 2 * n:
            return None
        R = [v for i in range(n) for v in (*latest[(i, "pos")], *latest[(i, "yaw")])]
        C = np.array(kin(*R), dtype=float)
        e = C_des - C
        e[angle] = np.pi - np.mod(np.pi - e[angle], 2 * np.pi)
        u = ff * dC_des + kp * e
        Ji = np.array(jinv(*C), dtype=float)
        kappa = np.linalg.cond(Ji)
        dR = Ji @ u
        if kappa > kappa_max:
            dR = dR * (kappa_max / kappa)
        v = max(math.hypot(dR[3 * i], dR[3 * i + 1]) for i in range(n))
        if v > vmax:
            dR = dR * (vmax / v)
        return dR

    return tick


def time_pass(tick, motion, batches) -> np.ndarray:
    out = np.empty(len(batches))
    perf = time.perf_counter
    for k, (t, meas) in enumerate(batches):
        C_des, dC_des = motion(t)
        t0 = perf()
        tick(t, meas, C_des, dC_des)
        out[k] = perf() - t0
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--passes", type=int, default=6, help="alternated passes of each tick")
    ap.add_argument("--out", type=Path, default=Path("benchmarks/control_tick.json"))
    args = ap.parse_args()
    batches = record_batches()
    # the naive tick reads one record per robot and fix, as a plain implementation would; the
    # conversion from the plant's batches happens here, outside its timing
    records = [(t, [r for b in meas for r in (b.records() if hasattr(b, "records") else [b])])
               for t, meas in batches]
    ours_t, naive_t = [], []
    for _ in range(args.passes):
        tick, motion, ctrl = our_tick()  # a fresh estimator and controller state each pass
        time_pass(tick, motion, batches[:50])  # warm-up (loads the compiled law)
        tick, motion, ctrl = our_tick()
        ours_t.append(time_pass(tick, motion, batches))
        naive_t.append(time_pass(naive_tick(ctrl), motion, records))
    ours_a, naive_a = np.concatenate(ours_t), np.concatenate(naive_t)
    s = build_session("paper-fig7")
    parts = (s.estimator, s.cluster, s.controller, s.dt)
    our_stages(parts, s.desired, batches[:50])  # warm-up
    s = build_session("paper-fig7")
    stages = our_stages((s.estimator, s.cluster, s.controller, s.dt), s.desired, batches)
    packing = packing_where_made(batches)
    res = {
        "ticks_timed": int(ours_a.size),
        "law_backend": ctrl.backend,
        "ours_median_us": float(np.median(ours_a) * 1e6),
        "ours_p99_us": float(np.percentile(ours_a, 99) * 1e6),
        "naive_median_us": float(np.median(naive_a) * 1e6),
        "naive_p99_us": float(np.percentile(naive_a, 99) * 1e6),
        "passes_median_us": {"ours": [float(np.median(a) * 1e6) for a in ours_t],
                             "naive": [float(np.median(a) * 1e6) for a in naive_t]},
        "fused_tick": bool(getattr(ctrl, "fused", False)),
        "ours_stages_median_us": stages,
        "packing_where_made_median_us": packing,
        "batches_per_tick": float(np.mean([len(m) for _, m in batches])),
    }
    res["ratio_naive_over_ours"] = res["naive_median_us"] / res["ours_median_us"]
    res["machine"] = {"python": platform.python_version(), "numpy": np.__version__,
                      "processor": platform.processor() or platform.machine()}
    print(f"control tick, 3 robots (estimate, KIN, law, J^-1, monitor, limits), "
          f"{res['ticks_timed']} ticks, law on {res['law_backend']}:")
    print(f"  ours   median {res['ours_median_us']:7.1f} us   p99 {res['ours_p99_us']:7.1f} us")
    print(f"  naive  median {res['naive_median_us']:7.1f} us   p99 {res['naive_p99_us']:7.1f} us"
          "   (sympy lambdify KIN and J^-1, numpy.linalg.cond)")
    print(f"  ratio  {res['ratio_naive_over_ours']:.1f}x")
    print("  ours part by part (separate pass), median: "
          + ", ".join(f"{k} {v:.1f} us" for k, v in stages.items())
          + f"; controller step fused: {res['fused_tick']}")
    print(f"  packing the batches where they are made (the sensors' side, not in ours), "
          f"median {packing:.1f} us a tick ({res['batches_per_tick']:.1f} batches a tick)")
    args.out.write_text(json.dumps(res, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    cs.cluster("triangle3")  # import the kinematics before timing
    main()
