"""Speed of the sim layer: paper-fig7 against real time.

The control tick (estimate, KIN, law, J^-1, monitor, limits) against a naive implementation
is timed by ``benchmarks/control_tick.py``.

**paper-fig7 simulated speed**: simulated seconds per wall second of the whole closed loop
(building the session, sensors, estimator, controller, adapters, plant at its 5 ms internal
step, recording the ticks and stacking them into a :class:`Recording`), best of ``--repeats``
runs in one process (the first run of a process also imports numba and loads its compiled
rollout, about 0.5 s, or compiles it, about 1.5 s, on a machine's first run). Baselines in the
same run: the same loop with the numpy rollout (``SimulatedPlant(backend="numpy")``, what
``"auto"`` falls back to without numba), and with the plain plant path (one ``robot.step`` and
one poll of every sensor per internal step, ``SimulatedPlant(vectorised=False)``).

Usage::

    PYTHONPATH=src python benchmarks/bench_sim.py [--repeats 3] [--out benchmarks/bench_sim.json]

``simulate("paper-fig7")``, the public path (the loop, the compact recording and the
metrics), is timed the same way, on its reference engine (the session, tick by tick) and with
``engine="auto"`` (the batched engine: the same loop as one compiled kernel, a batch of one
run), each with its CPU time beside the wall time. Prints the figures and writes them to
JSON. Timings on a shared machine vary with its load: compare the figures with their baseline,
measured in the same run.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

import clusterspace as cs
from clusterspace.loop.record import Recording
from clusterspace.sim import build_plant, build_session, load_scenario


def sim_speed(repeats: int, **plant_options) -> dict:
    """Simulated seconds per wall second of paper-fig7 (best of ``repeats``)."""
    sc = load_scenario("paper-fig7")
    walls = []
    build_plant(sc, **plant_options)._rollout(0.005, 20)  # compile / load the rollout first
    for _ in range(repeats):
        t0 = time.perf_counter()
        session = build_session(sc, build_plant(sc, **plant_options))
        ticks = session.run(sc.n_ticks)
        session.close()
        Recording.from_ticks(ticks, session.cluster.size)
        walls.append(time.perf_counter() - t0)
    sim_t = sc.n_ticks / sc.servo_rate_hz
    best = min(walls)
    return {"simulated_s": sim_t, "wall_s_best": best, "wall_s_all": walls,
            "speed_x_real_time": sim_t / best}


def simulate_speed(repeats: int, engine: str = "session") -> dict:
    """Simulated seconds per wall second of ``clusterspace.sim.simulate("paper-fig7",
    engine=engine)``, the public path (building the session, the loop, the compact recording
    and the metrics), best of ``repeats``; with the CPU time of each run (``process_time``:
    on a shared machine, less affected by descheduling than the wall time)."""
    from clusterspace.sim import simulate

    sc = load_scenario("paper-fig7")
    simulate(sc, engine=engine)  # load the compiled parts (and keep the batch plan) first
    walls, cpus = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        simulate(sc, engine=engine)
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    sim_t = sc.n_ticks / sc.servo_rate_hz
    return {"engine": engine, "simulated_s": sim_t, "wall_s_best": min(walls),
            "wall_s_all": walls, "speed_x_real_time": sim_t / min(walls),
            "cpu_s_best": min(cpus), "speed_x_real_time_cpu": sim_t / min(cpus)}


_FIRST_RUN = """
import time
t0 = time.perf_counter()
from clusterspace.sim import Session, build_session, load_scenario
from clusterspace.loop.record import Recording
sc = load_scenario("paper-fig7")
t1 = time.perf_counter()
session = build_session(sc)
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
    ap.add_argument("--repeats", type=int, default=3, help="paper-fig7 runs per variant")
    ap.add_argument("--out", type=Path, default=Path("benchmarks/bench_sim.json"))
    args = ap.parse_args()

    speed = sim_speed(args.repeats)
    speed["rollout_backend"] = build_plant("paper-fig7")._rollout(0.005, 20).backend
    public = simulate_speed(args.repeats)
    batched = simulate_speed(args.repeats, engine="auto")
    numpy_rollout = sim_speed(args.repeats, backend="numpy")
    base = sim_speed(args.repeats, vectorised=False)
    first = first_run()
    result = {
        "machine": {"python": platform.python_version(), "numpy": np.__version__,
                    "processor": platform.processor() or platform.machine()},
        "paper_fig7_speed": speed,
        "paper_fig7_simulate_speed": public,
        "paper_fig7_simulate_speed_batched_engine": batched,
        "paper_fig7_speed_numpy_rollout": numpy_rollout,
        "paper_fig7_speed_baseline_plain_plant": base,
        "paper_fig7_first_run_in_a_fresh_process": first,
        "plant_speedup_vs_baseline": speed["speed_x_real_time"] / base["speed_x_real_time"],
    }
    print(f"paper-fig7: {speed['simulated_s']:.0f} s simulated in {speed['wall_s_best']:.3f} s "
          f"= {speed['speed_x_real_time']:.0f}x real time with the {speed['rollout_backend']} "
          f"rollout (numpy rollout: {numpy_rollout['speed_x_real_time']:.0f}x; "
          f"plain plant: {base['speed_x_real_time']:.0f}x; "
          f"{result['plant_speedup_vs_baseline']:.1f}x faster)")
    for label, f in (("simulate()", public), ('simulate(engine="auto")', batched)):
        print(f"paper-fig7 through {label} (metrics included): {f['wall_s_best']:.3f} s "
              f"= {f['speed_x_real_time']:.0f}x real time (CPU time {f['cpu_s_best']:.3f} s "
              f"= {f['speed_x_real_time_cpu']:.0f}x)")
    print(f"paper-fig7 once in a fresh process (loading numba's cached rollout included): "
          f"{first['wall_s']:.2f} s = {first['speed_x_real_time']:.0f}x real time")
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
