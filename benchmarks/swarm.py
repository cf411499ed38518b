"""Large scenarios: wall time of the bundled swarms, and the avoidance kernels at scale.

Two parts, measured in the same run:

1. ``swarm-1000`` (1000 holonomic robots, 20 Hz) and ``swarm-100`` (100 differential-drive
   robots with avoidance between robots, 10 Hz): wall time of their simulated duration
   (60 s each) in memory (:func:`clusterspace.sim.simulate`, no output files), after the
   session is built (building, numba's cache loads and the first ticks are timed apart).
   The acceptance figure: swarm-1000's 60 s of simulated time in under 60 s of wall time.
2. The avoidance kernels on a crowded grid of n robots (1.2 m apart, jittered, random
   velocities): :class:`~clusterspace.control.avoidance.SafetyFilter` with the neighbour
   pairs and compiled passes against the plain all-pairs loops (the reference), the
   repulsive field's neighbour pairs against its k x k arrays, and the shape-keeping solve
   with the sparse J^-1 against the dense normal equations; each pair of paths is checked
   to agree (largest difference printed). The all-pairs and dense paths are timed only up
   to ``--reference-max`` robots (the all-pairs filter is pure Python, about 85 s a call at
   1000 robots on this machine).

Usage::

    PYTHONPATH=src python benchmarks/swarm.py [--sizes 100 300 1000] [--reference-max 300]
        [--skip-scenarios] [--out benchmarks/swarm.json]

Timings on a shared machine vary with its load; compare the paths measured in one run.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

from clusterspace.control.avoidance import (
    RepulsiveField,
    SafetyFilter,
    shape_keeping_command,
)
from clusterspace.kinematics.planar import PlanarCluster

_perf = time.perf_counter


def scenario_wall_time(name: str) -> dict:
    """Build, then run the whole scenario in memory; the figures of one run."""
    from clusterspace.loop.record import RecordingBuffer
    from clusterspace.results.run import score
    from clusterspace.scenario import load_scenario
    from clusterspace.sim import build_session

    sc = load_scenario(name)
    t0 = _perf()
    session = build_session(sc)
    session.step()  # the first tick loads every compiled kernel
    build = _perf() - t0
    n = sc.n_ticks - 1
    buf = RecordingBuffer(session.cluster.size, capacity=n)
    t0 = _perf()
    for _ in range(n):
        buf.append(session.step())
    wall = _perf() - t0
    session.close()
    _, metrics = score(sc, buf, session)
    simulated = n / sc.servo_rate_hz
    out = {
        "scenario": name, "robots": session.cluster.n, "servo_rate_hz": sc.servo_rate_hz,
        "simulated_s": simulated, "wall_s": wall, "build_and_first_tick_s": build,
        "real_time_factor": simulated / wall, "tick_ms": 1e3 * wall / n,
        "robot_ticks_per_s": session.cluster.n * n / wall,
        "held_ticks": metrics["held_ticks"],
    }
    if "safety" in metrics:
        out["min_robot_distance_m"] = metrics["safety"]["min_robot_distance_m"]
        out["min_distance_required_m"] = metrics["safety"]["min_distance_required_m"]
    return out


def crowd(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Poses of n robots on a jittered grid 1.2 m apart, and random velocities (N,)."""
    rng = np.random.default_rng(seed)
    cols = int(np.ceil(np.sqrt(n)))
    k = np.arange(n)
    P = np.c_[(k % cols) * 1.2, (k // cols) * 1.2] + rng.normal(scale=0.15, size=(n, 2))
    R = np.c_[P, rng.uniform(-np.pi, np.pi, n)].ravel()
    return R, rng.normal(scale=0.7, size=3 * n)


def best_of(fn, repeat: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeat):
        t0 = _perf()
        out = fn()
        times.append(_perf() - t0)
    return min(times), out


def kernels(n: int, reference_max: int) -> dict:
    R, dR = crowd(n)
    row: dict = {"robots": n}
    ref = n <= reference_max
    fast = SafetyFilter(min_distance=1.0, method="neighbours")
    fast.apply(R, dR)  # compile / load the kernel
    row["filter_neighbours_ms"], v_fast = best_of(lambda: fast.apply(R, dR), 5)
    row["filter_neighbours_ms"] *= 1e3
    row["filter_corrections"] = fast.active
    if ref:
        plain = SafetyFilter(min_distance=1.0, method="all-pairs")
        t, v_ref = best_of(lambda: plain.apply(R, dR), 1)
        row["filter_all_pairs_ms"] = 1e3 * t
        row["filter_max_difference"] = float(np.abs(v_fast - v_ref).max())
        row["filter_same_corrections"] = plain.active == fast.active
    field = RepulsiveField(min_distance=1.0, pair_influence=1.6)
    t, (v_nb, _room) = best_of(lambda: field.robot_velocity(R, method="neighbours"), 5)
    row["field_neighbours_ms"] = 1e3 * t
    if ref:
        t, (v_all, _room) = best_of(lambda: field.robot_velocity(R, method="all-pairs"), 3)
        row["field_all_pairs_ms"] = 1e3 * t
        row["field_max_difference"] = float(np.abs(v_nb - v_all).max())
    cl = PlanarCluster(n)
    C = cl.forward(R)
    shape = np.array([k == "shape" for k in cl.kinds])
    t, u_sp = best_of(lambda: shape_keeping_command(cl, C, v_nb, shape, 5.0, "sparse"), 3)
    row["shape_keeping_sparse_ms"] = 1e3 * t
    if ref:
        t, u_de = best_of(lambda: shape_keeping_command(cl, C, v_nb, shape, 5.0, "dense"), 3)
        row["shape_keeping_dense_ms"] = 1e3 * t
        row["shape_keeping_max_difference"] = float(np.abs(u_sp - u_de).max())
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[100, 300, 1000])
    ap.add_argument("--reference-max", type=int, default=300)
    ap.add_argument("--skip-scenarios", action="store_true")
    ap.add_argument("--out", type=Path, default=Path("benchmarks/swarm.json"))
    args = ap.parse_args()
    report: dict = {"machine": platform.platform(), "python": platform.python_version(),
                    "scenarios": [], "kernels": []}
    if not args.skip_scenarios:
        for name in ("swarm-1000", "swarm-100"):
            r = scenario_wall_time(name)
            report["scenarios"].append(r)
            extra = ""
            if "min_robot_distance_m" in r:
                extra = (f", min distance {r['min_robot_distance_m']:.2f} m "
                         f"(required {r['min_distance_required_m']:.2f} m)")
            print(f"{name}: {r['simulated_s']:.0f} s simulated in {r['wall_s']:.1f} s wall "
                  f"({r['real_time_factor']:.1f}x real time, {r['tick_ms']:.1f} ms a tick, "
                  f"{r['robot_ticks_per_s']:.3g} robot-ticks/s; build + first tick "
                  f"{r['build_and_first_tick_s']:.1f} s){extra}", flush=True)
    for n in args.sizes:
        row = kernels(n, args.reference_max)
        report["kernels"].append(row)
        parts = [f"n={n}:"]
        for key in ("filter", "field", "shape_keeping"):
            fastk = "neighbours" if key != "shape_keeping" else "sparse"
            refk = "all_pairs" if key != "shape_keeping" else "dense"
            s = f"{key} {fastk} {row[f'{key}_{fastk}_ms']:.2f} ms"
            if f"{key}_{refk}_ms" in row:
                s += (f" vs {refk} {row[f'{key}_{refk}_ms']:.2f} ms "
                      f"(x{row[f'{key}_{refk}_ms'] / row[f'{key}_{fastk}_ms']:.0f}, "
                      f"max diff {row[f'{key}_max_difference']:.1e})")
            parts.append(s)
        print("  ".join(parts), flush=True)
    args.out.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
