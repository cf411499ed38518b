"""Speed of ``clusterspace sweep`` (the whole command) against sequential in-memory runs.

**Baseline**: ``simulate(scenario, seed=s)`` one after another in this warm process, no
output files: a sample of ``--sample`` runs (half before the sweep, half after, so that a
change in the machine's load between them shows in both), scaled to ``--runs``. **Sweep**:
the command ``python -m clusterspace sweep SCENARIO --seeds 0:RUNS --out DIR -q`` in a fresh
process, timed from start to exit (imports, worker start-up, the batched engine, writing
``runs.csv``, ``summary.json`` and the plots). Checked here: the sweep's rows equal the
baseline's runs seed by seed, and (for paper-fig7) the seed mean of each sensed mean square
error is within 1.5x of the paper's Fig. 7 figure. Prints the speed-up (wall and CPU time),
robot-servo-ticks per second (robots x ticks x runs / wall time) and writes them to JSON.

Usage::

    PYTHONPATH=src python benchmarks/sweep_speed.py [--runs 1000] [--sample 20]
        [--scenario paper-fig7] [--out benchmarks/sweep_speed.json] [--profile]

``--profile`` also prints where a batched tick's time goes: the batch loop's CPU time per
tick against the kernels it calls, each timed alone in a compiled loop, and the Python per
run around it (random streams, KIN of the true poses, the batch's metrics, and all of
``simulate_batch`` but the loop).

On a machine shared with other work both wall times stretch; the CPU-time ratio (this
process's CPU time per baseline run against the command's, its workers included) is the
steadier figure.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from clusterspace.scenario.schema import load_scenario
from clusterspace.sim import PAPER_FIG7_MSE, simulate

SRC = Path(__file__).resolve().parents[1] / "src"


def _baseline(sc, seeds: list[int]) -> tuple[float, float, dict[int, dict]]:
    """Wall and CPU seconds of ``simulate`` for each seed in turn, and their metrics."""
    w, c = time.perf_counter(), time.process_time()
    out = {s: simulate(sc, seed=s)[1] for s in seeds}
    return time.perf_counter() - w, time.process_time() - c, out


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper-fig7")
    ap.add_argument("--runs", type=int, default=1000, help="the sweep's seeds: 0 .. RUNS-1")
    ap.add_argument("--sample", type=int, default=20, help="baseline runs actually timed")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/sweep_speed.json"))
    ap.add_argument("--profile", action="store_true",
                    help="also time the batch loop per tick against its parts alone")
    args = ap.parse_args()
    sc = load_scenario(args.scenario)
    prof = profile(args.scenario) if args.profile else None
    sample = list(range(min(args.sample, args.runs)))
    half = len(sample) // 2
    simulate(sc, seed=sample[0])  # warm: imports, compiled kernels
    w1, c1, ref = _baseline(sc, sample[:half])

    env = {**os.environ, "PYTHONPATH": f"{SRC}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    with tempfile.TemporaryDirectory() as tmp:
        out_dir = Path(tmp) / "sweep"
        cmd = [sys.executable, "-m", "clusterspace", "sweep", args.scenario,
               "--seeds", f"0:{args.runs}", "--out", str(out_dir), "-q"]
        if args.workers is not None:
            cmd += ["--workers", str(args.workers)]
        cpu0 = _children_cpu()
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
        t_sweep = time.perf_counter() - t0
        cpu_sweep = _children_cpu() - cpu0
        if proc.returncode:
            raise SystemExit(f"sweep failed ({proc.returncode}):\n{proc.stderr}")
        summary = json.loads((out_dir / "summary.json").read_text())
        with open(out_dir / "runs.csv") as f:
            rows = {int(r["seed"]): r for r in csv.DictReader(f)}

    w2, c2, ref2 = _baseline(sc, sample[half:])
    ref.update(ref2)
    t_seq, cpu_seq = (w1 + w2) / len(sample), (c1 + c2) / len(sample)  # per run
    # the same numbers as the runs one by one
    worst = 0.0
    for s, metrics in ref.items():
        for v, m in metrics["variables"].items():
            for key in ("mse_true", "mse_estimated"):
                got = float(rows[s][f"variables.{v}.{key}"])
                worst = max(worst, abs(got - m[key]) / max(abs(m[key]), 1e-300))
    assert worst <= 1e-9, f"sweep rows differ from simulate by {worst:.3g} (relative)"

    stats = summary["points"][0]["metrics"]
    sensed = {v: stats[f"variables.{v}.mse_estimated"]["mean"] for v in PAPER_FIG7_MSE
              if f"variables.{v}.mse_estimated" in stats}
    vs_paper = {v: x / PAPER_FIG7_MSE[v] for v, x in sensed.items()}
    n_robots = _robots(sc)
    ticks = sc.n_ticks
    rst = n_robots * ticks * args.runs
    base_total = t_seq * args.runs
    out = {
        "scenario": sc.name, "runs": args.runs, "baseline_sample": len(sample),
        "engine": summary.get("engine"), "workers": summary["workers"], "cores": os.cpu_count(),
        "baseline_s_per_run": t_seq, "baseline_cpu_s_per_run": cpu_seq,
        "baseline_s_total_estimated": base_total,
        "sweep_command_s": t_sweep, "sweep_command_cpu_s": cpu_sweep,
        "sweep_runs_s": summary["wall_s"],
        "speedup_wall": base_total / t_sweep,
        "speedup_cpu": cpu_seq * args.runs / cpu_sweep if cpu_sweep > 0 else math.inf,
        "robot_servo_ticks_per_s": {"sweep_command": rst / t_sweep,
                                    "baseline": n_robots * ticks / t_seq},
        "max_relative_difference_vs_simulate": worst,
        "sensed_mse_seed_mean": sensed, "sensed_mse_vs_paper": vs_paper,
        "within_1_5x_of_paper": bool(vs_paper) and all(1 / 1.5 <= r <= 1.5
                                                       for r in vs_paper.values()),
        "load_average": os.getloadavg(),
        "profile": prof,
        "machine": {"python": platform.python_version(),
                    "processor": platform.processor() or platform.machine()},
    }
    print(f"{sc.name}: {args.runs} runs, {n_robots} robots x {ticks} ticks each "
          f"(load average {out['load_average'][0]:.1f} on {os.cpu_count()} cores)")
    print(f"  baseline: simulate one by one  {t_seq * 1e3:8.1f} ms/run wall, "
          f"{cpu_seq * 1e3:.1f} ms CPU ({len(sample)} timed) -> {base_total:.1f} s for "
          f"{args.runs}")
    print(f"  sweep command ({out['engine']} engine, {out['workers']} workers)  "
          f"{t_sweep:7.1f} s wall, {cpu_sweep:.1f} s CPU (runs alone {summary['wall_s']:.1f} s)")
    print(f"  speed-up: {out['speedup_wall']:.1f}x wall, {out['speedup_cpu']:.1f}x CPU "
          "(target 30x wall)")
    print(f"  robot-servo-ticks per second: {rst / t_sweep:.3g} (target 1e6; one by one: "
          f"{out['robot_servo_ticks_per_s']['baseline']:.3g})")
    print(f"  rows equal simulate's to {worst:.1g} (relative)")
    if vs_paper:
        print("  seed-mean sensed MSE / paper Fig. 7: "
              + ", ".join(f"{v} {r:.2f}" for v, r in vs_paper.items())
              + f" (within 1.5x: {out['within_1_5x_of_paper']})")
    if prof is not None:
        print(f"  where a batched tick goes (CPU us; {sc.name}, one run):"
              f" the batch loop {prof['per_tick_batch_loop_s'] * 1e6:.1f} us a tick")
        for name, v in prof["parts_per_tick_s"].items():
            print(f"    {name:<52} {v * 1e6:6.1f} us")
        print("  and per run, in Python: " + ", ".join(
            f"{k} {v * 1e3:.2f} ms" for k, v in prof["per_run_python_s"].items()))
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.out}")


def profile(scenario: str, runs: int = 100) -> dict:
    """Where a batched run's time goes: the batch loop per tick against its parts' kernels
    timed alone in compiled loops, and the Python around it (streams, KIN of the true poses,
    the batch's metrics, all of ``simulate_batch`` but the loop).
    CPU seconds of this process; the parts are timed at one configuration of the run."""
    import math as m

    import numba
    import numpy as np

    from clusterspace.control.controller import compiled_condition
    from clusterspace.kinematics.cluster import jit_kernel
    from clusterspace.models.rollout import _kernel_args, compiled_kernel
    from clusterspace.results.run import score
    from clusterspace.sim import build_session
    from clusterspace.sim.batch import BatchPlan
    from clusterspace.sim.runner import _batch_scores, simulate_batch

    def cpu(fn, reps: int = 1) -> float:
        c = time.process_time()
        fn()
        return (time.process_time() - c) / reps

    plan = BatchPlan.build(scenario)
    seeds = list(range(runs))
    plan.run(seeds[:1])  # loaded from numba's cache (or compiled) here
    T = plan.n_ticks
    streams = cpu(lambda: plan.streams(seeds), runs)
    box = {}
    loop = cpu(lambda: box.update(out=plan.run(seeds)), runs) - streams
    out = box["out"]
    kin_s = cpu(lambda: plan.true_cluster(out), runs)
    ns = type("S", (), {"cluster": plan.cluster})
    sc = plan.scenario
    first = score(sc, plan.recording(out, 0), ns)[1]
    metrics_s = cpu(lambda: _batch_scores(plan, out, first), runs)
    chunk_s = cpu(lambda: simulate_batch(sc, seeds, plan=plan), runs)
    # the parts alone, at the session's state after 30 ticks
    s = build_session(scenario)
    for _ in range(30):
        s.step()
    c, cl = s.controller, s.cluster
    N = cl.size
    C = cl.forward(np.ascontiguousarray(s.plant.state.pose.reshape(-1)))
    Cd, dCd = s.desired(s.t)
    tick, cond = c._tick, compiled_condition(cl)
    ij = jit_kernel(cl._inverse_jacobian1, error_model="numpy")
    roll = compiled_kernel("diff_drive")
    fwd, ang = cl._compiled_forward, np.array(cl._c_angles, dtype=np.int64)
    steps = round(s.dt / s.plant.internal_step)
    args = _kernel_args(s.plant.robot, s.dt / steps, steps)

    @numba.njit
    def tick_loop(reps, law, config, C, Cd, dCd, layout):
        out = np.empty((N + 5, N))
        z = np.zeros(N)
        Ji = np.zeros((N, N))
        for _ in range(reps):
            tick(law, config, C, Cd, dCd, z, z, z, False, 0.1, Ji, m.inf, True, layout, out)

    @numba.njit
    def cond_loop(reps, Ji):
        for _ in range(reps):
            cond(Ji)

    @numba.njit
    def ij_loop(reps, C):
        for _ in range(reps):
            ij(C)

    @numba.njit
    def roll_loop(reps, pose, vel, cmd, h, k, g, av, aw, vm, wm):
        for _ in range(reps):
            roll(pose, vel, cmd, np.empty((2, k, pose.shape[0], 3)), h, k, g, av, aw, vm, wm)

    @numba.njit
    def fwd_loop(reps, R, ang):
        out = np.empty(R.size)
        for _ in range(reps):
            fwd(R, out, ang)

    Ji = np.ascontiguousarray(cl.inverse_jacobian(C))
    pose, vel = s.plant.state.pose.copy(), s.plant.state.velocity.copy()
    cmd = np.full((cl.n, 2), 0.3)
    R = np.ascontiguousarray(s.plant.state.pose.reshape(-1))
    reps = 20000
    parts = {}
    for name, fn, a in (("control tick (law, J^-1, condition, guard, limits)", tick_loop,
                         (c.law, c._config, C, Cd, dCd, c._layout)),
                        ("  of which the condition number", cond_loop, (Ji,)),
                        ("  of which the generated J^-1", ij_loop, (C,)),
                        ("robot model, one servo period of internal steps", roll_loop,
                         (pose, vel, cmd, *args)),
                        ("KIN", fwd_loop, (R, ang))):
        fn(10, *a)
        parts[name] = cpu(lambda fn=fn, a=a: fn(reps, *a), reps)
    s.close()
    return {"per_tick_batch_loop_s": loop / T, "parts_per_tick_s": parts,
            "per_run_python_s": {"random streams": streams, "true poses' KIN": kin_s,
                                 "metrics (batch)": metrics_s,
                                 "the whole batch less the loop": chunk_s - loop}}


def _robots(sc) -> int:
    from clusterspace.scenario.build import make_cluster

    return make_cluster(sc).n


if __name__ == "__main__":
    main()
