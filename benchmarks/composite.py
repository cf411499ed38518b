"""Composite clusters and small ``planar``: build time and one configuration's KIN + J^-1 dC,
against the plain numpy reference measured in the same run.

* Build: ``cs.compose`` of a 12-robot nested tree ``((2,2),(2,2),(2,2))`` and of 4 triangles
  ``(3,3,3,3)``, in fresh processes right after ``import clusterspace`` (the first build,
  which also loads the built-ins' stored kernels; wall and CPU time) and warm (median of
  repeated builds). A cold process also pays the import and, on the first compiled call, the
  kernels' load from numba's cache: printed too.
* Per tick: ``forward(R)`` then ``robot_velocity(C, dC)`` of one configuration through
  ``cl.one_configuration()`` (one compiled call per map over buffers allocated once), the
  two as one compiled call (``kin.forward_robot_velocity(R, dC)``), through the cluster's own
  methods (the same kernels behind the general methods' checks and a fresh output array),
  and through the numpy reference (the chain rule over the tree through the parts' batched
  numpy maps, ``CompositeCluster._forwardn`` and ``_robot_velocityn``) that the tests
  compare them with.
* ``planar(n)``, n = 2 ... 12: the same four, the reference being
  ``PlanarCluster(n, backend="numpy")``.

Run:  PYTHONPATH=src python benchmarks/composite.py [--json benchmarks/composite.json] [--quick]

Each path is a tight loop of its calls (3000 a batch, 20 for the reference); the figures are
medians over interleaved batches (the paths alternate, so that load on the shared machine
hits them alike) of the CPU time of this thread per call (the cost without the waits for a
core) and of the wall time, each with its fastest batch; compare the columns of one run, not
runs with each other. The compiled kernels are compiled on a machine's first use (seconds)
and loaded from numba's cache afterwards; the benchmark warms them up before timing.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

TREES = {"((2,2),(2,2),(2,2))": ((2, 2), (2, 2), (2, 2)), "(3,3,3,3)": (3, 3, 3, 3)}


def timed(loop, number: int) -> tuple[float, float]:
    """(wall, CPU) seconds per call of ``loop(number)``, a tight loop of ``number`` calls. The
    CPU time is this thread's (``time.thread_time``): on a shared machine, the cost without
    the waits for a core."""
    c0 = time.thread_time()
    t0 = time.perf_counter()
    loop(number)
    wall = (time.perf_counter() - t0) / number
    return wall, (time.thread_time() - c0) / number


def interleaved(loops: dict, repeat: int, numbers: dict) -> dict:
    """Per name of ``loops``: per-call wall and CPU seconds of ``repeat`` batches of
    ``numbers[name]`` calls, the loops alternating batch by batch (so that load on the
    machine hits them alike): ``{"wall": [...], "cpu": [...]}``."""
    got: dict = {k: {"wall": [], "cpu": []} for k in loops}
    for _ in range(repeat):
        for k, loop in loops.items():
            wall, cpu = timed(loop, numbers[k])
            got[k]["wall"].append(wall)
            got[k]["cpu"].append(cpu)
    return got


def summary(t: dict) -> dict:
    """Median and fastest batch of the wall and CPU times per call, us."""
    return {"cpu": statistics.median(t["cpu"]) * 1e6, "cpu_fastest": min(t["cpu"]) * 1e6,
            "wall": statistics.median(t["wall"]) * 1e6, "wall_fastest": min(t["wall"]) * 1e6}


def fresh_process(tree: tuple) -> dict:
    """A fresh process's costs, ms: the import, the first ``compose(*tree)`` (wall and CPU),
    and the first ``one_configuration()`` + forward + J^-1 dC (kernels loaded from numba's
    cache)."""
    code = ("import time, json\n"
            "t0 = time.perf_counter()\n"
            "import clusterspace as cs, numpy as np\n"
            "t1 = time.perf_counter(); c1 = time.process_time()\n"
            f"cl = cs.compose(*{tree!r})\n"
            "t2 = time.perf_counter(); c2 = time.process_time()\n"
            "kin = cl.one_configuration(); R = np.arange(cl.size, dtype=float)\n"
            "kin.robot_velocity(kin.forward(R), np.ones(cl.size))\n"
            "t3 = time.perf_counter()\n"
            "print(json.dumps({'import': (t1 - t0) * 1e3, 'first_build': (t2 - t1) * 1e3, "
            "'first_build_cpu': (c2 - c1) * 1e3, 'first_tick': (t3 - t2) * 1e3}))")
    src = Path(__file__).resolve().parents[1] / "src"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, env={"PYTHONPATH": str(src)})
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", default="benchmarks/composite.json", help="output file")
    parser.add_argument("--quick", action="store_true", help="fewer repetitions")
    args = parser.parse_args()
    import clusterspace as cs
    from clusterspace.kinematics.planar import PlanarCluster

    repeat, number = (5, 300) if args.quick else (11, 3000)
    rng = np.random.default_rng(0)
    results: dict = {"machine": platform.machine(), "python": platform.python_version(),
                     "load_average_1min_at_start": os.getloadavg()[0],
                     "build_ms": {}, "tick_us": {}, "planar_tick_us": {}}
    print(f"load average (1 min) at start: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")

    print("build of a composite (ms)      first: wall median (fastest; CPU)   warm (median of "
          "50)")
    fresh = {}
    for label, tree in TREES.items():
        runs = [fresh_process(tree) for _ in range(3 if args.quick else 5)]
        fresh[label] = runs
        first = statistics.median(r["first_build"] for r in runs)
        fastest = min(r["first_build"] for r in runs)
        first_cpu = statistics.median(r["first_build_cpu"] for r in runs)
        warm = []
        for _ in range(50):
            t0 = time.perf_counter()
            cs.compose(*tree)
            warm.append((time.perf_counter() - t0) * 1e3)
        results["build_ms"][label] = {"first_in_process": first, "first_fastest": fastest,
                                      "first_cpu": first_cpu,
                                      "warm": statistics.median(warm)}
        print(f"  {label:<28} {first:7.2f} ({fastest:5.2f}; {first_cpu:5.2f})"
              f"                {statistics.median(warm):6.3f}")
    runs = fresh["((2,2),(2,2),(2,2))"]
    cold = {k: statistics.median(r[k] for r in runs) for k in ("import", "first_tick")}
    results["cold_process_ms"] = cold
    print(f"  a cold process, ((2,2),(2,2),(2,2)): import clusterspace {cold['import']:.0f} ms, "
          f"first one_configuration() + forward + J^-1 dC {cold['first_tick']:.0f} ms "
          "(kernels from numba's cache)")

    print("\none configuration, forward + J^-1 dC, us per call: CPU median (fastest batch) / "
          "wall median (fastest batch)\n  two calls: C = kin.forward(R); kin.robot_velocity(C, "
          "dC)   one call: kin.forward_robot_velocity(R, dC)\n  methods: cl.forward, "
          "cl.robot_velocity   reference: the numpy chain rule (CPU median)\n  target < 8 us at "
          "12 robots and for planar(n <= 12) (clusterbuilder: 9.3 + 75.5)")
    head = (f"  {'':<20} {'two calls':>25} {'one call':>25} {'methods':>9} {'reference':>10}"
            "  ratio")

    def row(label, cl, ref_fwd, ref_rv, R, dC, key):
        kin = cl.one_configuration()
        assert kin.backend == "numba"
        # the same values on every path before timing them
        C = cl.forward(R)
        want = ref_rv(C, dC)
        np.testing.assert_allclose(kin.robot_velocity(kin.forward(R), dC), want, atol=1e-9)
        np.testing.assert_allclose(kin.forward_robot_velocity(R, dC)[1], want, atol=1e-9)
        np.testing.assert_allclose(cl.robot_velocity(C, dC), want, atol=1e-9)

        # each path a tight loop of its calls, as a control loop makes them
        def two(number, fwd=kin.forward, rv=kin.robot_velocity):
            for _ in range(number):
                rv(fwd(R), dC)

        def one(number, both=kin.forward_robot_velocity):
            for _ in range(number):
                both(R, dC)

        def methods(number, fwd=cl.forward, rv=cl.robot_velocity):
            for _ in range(number):
                rv(fwd(R), dC)

        def reference(number):
            for _ in range(number):
                ref_rv(ref_fwd(R), dC)

        got = interleaved({"two_calls": two, "one_call": one, "methods": methods,
                           "reference": reference}, repeat,
                          {"two_calls": number, "one_call": number, "methods": number,
                           "reference": 20})
        res = {k: summary(v) for k, v in got.items()}
        results[key][label] = res
        a, b = res["two_calls"], res["one_call"]
        print(f"  {label:<20} {a['cpu']:5.2f} ({a['cpu_fastest']:5.2f}) / {a['wall']:5.2f} "
              f"({a['wall_fastest']:5.2f})  {b['cpu']:5.2f} ({b['cpu_fastest']:5.2f}) / "
              f"{b['wall']:5.2f} ({b['wall_fastest']:5.2f})  {res['methods']['cpu']:7.2f}  "
              f"{res['reference']['cpu']:10.1f}  {res['reference']['cpu'] / a['cpu']:5.0f}x")

    print(head)
    for label, tree in TREES.items():
        cl = cs.compose(*tree)
        R = rng.normal(0.0, 10.0, cl.size)
        dC = rng.normal(size=cl.size)
        row(label, cl, lambda R, cl=cl: cl._forwardn(R[None])[0],
            lambda C, dC, cl=cl: cl._robot_velocityn(C[None], dC[None])[0], R, dC, "tick_us")
    for n in (2, 3, 4, 6, 8, 12):
        fast, ref = PlanarCluster(n), PlanarCluster(n, backend="numpy")
        R = rng.normal(0.0, 10.0, 3 * n)
        dC = rng.normal(size=3 * n)
        row(f"planar({n})", fast, ref.forward, ref.robot_velocity, R, dC, "planar_tick_us")

    worst = {path: max(r[path]["cpu"] for part in ("tick_us", "planar_tick_us")
                       for r in results[part].values()) for path in ("two_calls", "one_call")}
    results["worst_cpu_us"] = worst
    results["load_average_1min_at_end"] = os.getloadavg()[0]
    print(f"\nslowest case, CPU median per forward + J^-1 dC: two calls {worst['two_calls']:.2f} "
          f"us, one call {worst['one_call']:.2f} us (target 8 us); load average (1 min) at "
          f"end: {os.getloadavg()[0]:.1f}")

    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(results, indent=1) + "\n")
    print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
