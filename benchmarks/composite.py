"""Composite clusters and small ``planar``: build time and one configuration's KIN + J^-1 dC,
against the plain numpy reference measured in the same run.

* Build: ``cs.compose`` of a 12-robot nested tree ``((2,2),(2,2),(2,2))`` and of 4 triangles
  ``(3,3,3,3)``, in fresh processes right after ``import clusterspace`` (the first build,
  which also loads the built-ins' stored kernels; wall and CPU time) and warm (median of
  repeated builds). A cold process also pays the import and, on the first compiled call, the
  kernels' load from numba's cache: printed too.
* Per tick: ``forward(R)`` + ``robot_velocity(C, dC)`` of one configuration through
  ``cl.one_configuration()`` (one compiled call per map over buffers allocated once), through
  the cluster's own methods (the same kernels behind the general method's checks and a fresh
  output array), and through the numpy reference (the chain rule over the tree through the
  parts' batched numpy maps, ``CompositeCluster._forwardn`` and ``_robot_velocityn``) that
  the tests compare them with.
* ``planar(n)``, n = 2 ... 12: the same three, the reference being
  ``PlanarCluster(n, backend="numpy")``.

Run:  PYTHONPATH=src python benchmarks/composite.py [--json benchmarks/composite.json] [--quick]

Figures are medians of interleaved batches (the paths alternate, so that load on the shared
machine hits them alike), with the fastest batch and the CPU time of this process per call
(the cost without the waits for a core); compare the columns of one run, not runs with each
other. The compiled kernels are compiled on a machine's first use (seconds) and loaded from
numba's cache afterwards; the benchmark warms them up before timing.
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


CPU: list[float] = []


def per_call(fn, number: int) -> float:
    """Wall seconds per call of ``fn()`` over ``number`` calls (CPU seconds per call of this
    process appended to ``CPU``: on a shared machine, the cost without the waits for a core)."""
    c0 = time.process_time()
    t0 = time.perf_counter()
    for _ in range(number):
        fn()
    wall = (time.perf_counter() - t0) / number
    CPU.append((time.process_time() - c0) / number)
    return wall


def interleaved(fns: dict, repeat: int, numbers: dict) -> dict:
    """Per name of ``fns``: (median, fastest, median CPU) seconds per call, in alternating
    batches of ``numbers[name]`` calls."""
    wall: dict = {k: [] for k in fns}
    cpu: dict = {k: [] for k in fns}
    for _ in range(repeat):
        for k, fn in fns.items():
            wall[k].append(per_call(fn, numbers[k]))
            cpu[k].append(CPU[-1])
    return {k: (statistics.median(wall[k]), min(wall[k]), statistics.median(cpu[k]))
            for k in fns}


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

    head = ("  one_configuration: median (fastest; CPU)   methods: median (CPU)   numpy "
            "reference   ratio")
    print("\none configuration, forward + J^-1 dC (us); target < 8 us at 12 robots "
          "(clusterbuilder: 9.3 + 75.5)")
    print(head)

    def row(label, cl, ref_fwd, ref_rv, R, C, dC, key):
        kin = cl.one_configuration()
        assert kin.backend == "numba"
        # the same values on every path before timing them
        np.testing.assert_allclose(kin.robot_velocity(C, dC), ref_rv(C, dC), atol=1e-9)
        np.testing.assert_allclose(cl.robot_velocity(C, dC), ref_rv(C, dC), atol=1e-9)
        got = interleaved({"one": lambda: (kin.forward(R), kin.robot_velocity(C, dC)),
                           "methods": lambda: (cl.forward(R), cl.robot_velocity(C, dC)),
                           "reference": lambda: (ref_fwd(R), ref_rv(C, dC))},
                          repeat, {"one": number, "methods": number, "reference": 20})
        one, meth, ref = got["one"], got["methods"], got["reference"]
        results[key][label] = {
            "one_configuration": one[0] * 1e6, "one_configuration_fastest": one[1] * 1e6,
            "one_configuration_cpu": one[2] * 1e6, "methods": meth[0] * 1e6,
            "methods_cpu": meth[2] * 1e6, "numpy_reference": ref[0] * 1e6}
        print(f"  {label:<22} {one[0] * 1e6:7.2f} ({one[1] * 1e6:5.2f}; {one[2] * 1e6:5.2f})"
              f"        {meth[0] * 1e6:7.2f} ({meth[2] * 1e6:5.2f})   {ref[0] * 1e6:12.1f}"
              f"   {ref[0] / one[0]:6.0f}x")

    for label, tree in TREES.items():
        cl = cs.compose(*tree)
        R = rng.normal(0.0, 10.0, cl.size)
        C = cl.forward(R)
        dC = rng.normal(size=cl.size)
        row(label, cl, lambda R, cl=cl: cl._forwardn(R[None]),
            lambda C, dC, cl=cl: cl._robot_velocityn(C[None], dC[None])[0], R, C, dC,
            "tick_us")

    print("\nplanar(n), forward + J^-1 dC (us); target < 8 us for n <= 12")
    print(head)
    for n in (2, 3, 4, 6, 8, 12):
        fast, ref = PlanarCluster(n), PlanarCluster(n, backend="numpy")
        R = rng.normal(0.0, 10.0, 3 * n)
        C = fast.forward(R)
        dC = rng.normal(size=3 * n)
        row(f"n = {n}", fast, ref.forward, ref.robot_velocity, R, C, dC, "planar_tick_us")

    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(results, indent=1) + "\n")
    print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
