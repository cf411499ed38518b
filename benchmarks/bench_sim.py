"""Speed of the sim layer: one control tick, and paper-fig7 against real time.

1. **Control tick** for 3 robots (estimate, KIN, law, J^-1, limits), exactly the part of
   :meth:`clusterspace.sim.Session.step` that its ``compute_time`` measures minus the robot
   adapter, on measurement batches recorded from a real paper-fig7 run. Baseline in the same
   run: the same tick written naively: the raw estimator as a dict of latest fixes,
   ``cluster.forward``, J^-1 as ``numpy.linalg.inv(cluster.jacobian(R_hat))`` (the numeric
   inverse of the forward Jacobian instead of the analytic J^-1), ``numpy.linalg.cond`` for the
   guard and a Python loop for the speed limits.
2. **paper-fig7 simulated speed**: simulated seconds per wall second of the whole closed loop
   (building the session, sensors, estimator, controller, adapters, plant at its 5 ms internal
   step, recording the ticks and stacking them into a :class:`Recording`), best of
   ``--repeats`` runs in one process (the first run of a process also imports numba and loads
   its compiled rollout, about 0.5 s, or compiles it, about 1.5 s, on a machine's first run).
   Baselines in the same run: the same loop with the numpy rollout
   (``SimulatedPlant(backend="numpy")``, what ``"auto"`` falls back to without numba), and with
   the plain plant path (one ``robot.step`` and one poll of every sensor per internal step,
   ``SimulatedPlant(vectorised=False)``).

Usage::

    PYTHONPATH=src python benchmarks/bench_sim.py [--repeats 3] [--out benchmarks/bench_sim.json]

Prints the figures and writes them to JSON. Timings on a shared machine vary with its load:
compare the figures with their baseline, measured in the same run.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

import clusterspace as cs
from clusterspace.sim import Session, load_scenario
from clusterspace.sim.build import build_plant, build_session
from clusterspace.sim.record import Recording


def record_batches(ticks: int) -> tuple[list, Session]:
    """Measurement batches as the paper-fig7 session saw them, tick by tick."""
    session = build_session("paper-fig7")
    batches = []
    plant = session.plant
    orig = plant.sense

    def sense(t):
        got = orig(t)
        batches.append((t, list(got)))
        return got

    plant.sense = sense
    n = min(ticks, load_scenario("paper-fig7").n_ticks)
    session.run(n)
    session.close()
    return batches, session


def time_fast_tick(session: Session, batches: list) -> np.ndarray:
    """Our tick: the session's estimator, KIN, controller (law, J^-1, guard, limits)."""
    sc = session.scenario
    fresh = build_session(sc)  # a fresh estimator and controller state
    est, cl, ctrl, motion = fresh.estimator, fresh.cluster, fresh.controller, fresh.desired
    state = ctrl.initial_state()
    dt = fresh.dt
    out = np.empty(len(batches))
    perf = time.perf_counter
    for k, (t, meas) in enumerate(batches):
        C_des, dC_des = motion(t)
        t0 = perf()
        R_hat = est.update(t, meas)
        if est.ready:
            C_hat = cl.forward(R_hat)
            _, state, _ = ctrl.step(state, C_hat, C_des, dC_des, dt)
        out[k] = perf() - t0
    return out


def time_naive_tick(session: Session, batches: list) -> np.ndarray:
    """The same tick on the validated public API, no fast paths."""
    from clusterspace.models.sensors import CompassReading, GPSFix

    cl = cs.cluster("triangle3")
    fresh = build_session(session.scenario)
    motion = fresh.desired
    kp = np.zeros(cl.size)
    for name, g in session.scenario.controller.kp.items():
        kp[cl.index(name)] = g
    latest: dict[tuple[int, str], tuple] = {}
    out = np.empty(len(batches))
    perf = time.perf_counter
    for k, (t, meas) in enumerate(batches):
        C_des, _ = motion(t)
        t0 = perf()
        for m in meas:
            if isinstance(m, GPSFix):
                latest[(m.robot, "pos")] = (m.x, m.y)
            elif isinstance(m, CompassReading):
                latest[(m.robot, "yaw")] = (m.yaw,)
        if len(latest) == 2 * cl.n:
            R = np.array([v for i in range(cl.n)
                          for v in (*latest[(i, "pos")], *latest[(i, "yaw")])])
            C = cl.forward(R)
            e = C_des - C
            e[cl.angle_mask] = cs.wrap_angle(e[cl.angle_mask])
            u = kp * e
            Ji = np.linalg.inv(cl.jacobian(R))
            kappa = np.linalg.cond(Ji)
            dR = Ji @ u
            if kappa > 1e3:
                dR = dR * (1e3 / kappa)
            vmax = max(math.hypot(dR[3 * i], dR[3 * i + 1]) for i in range(cl.n))
            if vmax > 1.0:
                dR = dR / vmax
        out[k] = perf() - t0
    return out


def sim_speed(repeats: int, **plant_options) -> dict:
    """Simulated seconds per wall second of paper-fig7 (best of ``repeats``)."""
    sc = load_scenario("paper-fig7")
    walls = []
    build_plant(sc, **plant_options)._rollout(0.005, 20)  # compile / load the rollout first
    for _ in range(repeats):
        t0 = time.perf_counter()
        session = Session.from_scenario(sc, plant=build_plant(sc, **plant_options))
        ticks = session.run(sc.n_ticks)
        session.close()
        Recording.from_ticks(ticks, session.cluster.size)
        walls.append(time.perf_counter() - t0)
    sim_t = sc.n_ticks / sc.servo_rate_hz
    best = min(walls)
    return {"simulated_s": sim_t, "wall_s_best": best, "wall_s_all": walls,
            "speed_x_real_time": sim_t / best}


_FIRST_RUN = """
import time
t0 = time.perf_counter()
from clusterspace.sim import Session, load_scenario
from clusterspace.sim.record import Recording
sc = load_scenario("paper-fig7")
t1 = time.perf_counter()
session = Session.from_scenario(sc)
ticks = session.run(sc.n_ticks)
session.close()
Recording.from_ticks(ticks, session.cluster.size)
print(time.perf_counter() - t1, t1 - t0)
"""


def first_run() -> dict:
    """paper-fig7 once in a fresh process: what a one-off run costs, numba's load included."""
    env = dict(os.environ)
    src = str(Path(cs.__file__).resolve().parents[1])
    env["PYTHONPATH"] = src + os.pathsep + env.get("PYTHONPATH", "")
    out = subprocess.run([sys.executable, "-c", _FIRST_RUN], env=env, capture_output=True,
                         text=True, check=True).stdout.split()
    wall, imports = float(out[0]), float(out[1])
    return {"wall_s": wall, "import_clusterspace_sim_s": imports,
            "speed_x_real_time": load_scenario("paper-fig7").duration / wall}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=1050, help="control ticks to time (<= 1050)")
    ap.add_argument("--repeats", type=int, default=3, help="paper-fig7 runs per variant")
    ap.add_argument("--out", type=Path, default=Path("benchmarks/bench_sim.json"))
    args = ap.parse_args()

    batches, session = record_batches(args.ticks)
    # interleave fast and naive passes so machine load hits both alike
    fast, naive = [], []
    for _ in range(3):
        fast.append(time_fast_tick(session, batches))
        naive.append(time_naive_tick(session, batches))
    fast_a, naive_a = np.concatenate(fast), np.concatenate(naive)
    tick = {
        "ticks_timed": int(fast_a.size),
        "median_us": float(np.median(fast_a) * 1e6),
        "p99_us": float(np.percentile(fast_a, 99) * 1e6),
        "baseline_median_us": float(np.median(naive_a) * 1e6),
        "baseline_p99_us": float(np.percentile(naive_a, 99) * 1e6),
    }
    tick["speedup_vs_baseline"] = tick["baseline_median_us"] / tick["median_us"]
    speed = sim_speed(args.repeats)
    speed["rollout_backend"] = build_plant("paper-fig7")._rollout(0.005, 20).backend
    numpy_rollout = sim_speed(args.repeats, backend="numpy")
    base = sim_speed(args.repeats, vectorised=False)
    first = first_run()
    result = {
        "machine": {"python": platform.python_version(), "numpy": np.__version__,
                    "processor": platform.processor() or platform.machine()},
        "control_tick_3_robots": tick,
        "paper_fig7_speed": speed,
        "paper_fig7_speed_numpy_rollout": numpy_rollout,
        "paper_fig7_speed_baseline_plain_plant": base,
        "paper_fig7_first_run_in_a_fresh_process": first,
        "plant_speedup_vs_baseline": speed["speed_x_real_time"] / base["speed_x_real_time"],
    }
    print(f"control tick, 3 robots (estimate, KIN, law, J^-1, limits): "
          f"median {tick['median_us']:.1f} us, p99 {tick['p99_us']:.1f} us "
          f"(naive baseline: median {tick['baseline_median_us']:.1f} us; "
          f"{tick['speedup_vs_baseline']:.2f}x)")
    print(f"paper-fig7: {speed['simulated_s']:.0f} s simulated in {speed['wall_s_best']:.3f} s "
          f"= {speed['speed_x_real_time']:.0f}x real time with the {speed['rollout_backend']} "
          f"rollout (numpy rollout: {numpy_rollout['speed_x_real_time']:.0f}x; "
          f"plain plant: {base['speed_x_real_time']:.0f}x; "
          f"{result['plant_speedup_vs_baseline']:.1f}x faster)")
    print(f"paper-fig7 once in a fresh process (loading numba's cached rollout included): "
          f"{first['wall_s']:.2f} s = {first['speed_x_real_time']:.0f}x real time")
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
