"""Composite clusters and small ``planar``: build time and one configuration's KIN + J^-1 dC,
against the plain numpy reference measured in the same run.

* Build: ``cs.compose`` of a 12-robot nested tree ``((2,2),(2,2),(2,2))`` and of 4 triangles
  ``(3,3,3,3)``, in a fresh process right after ``import clusterspace`` (the first build, which
  also loads the built-ins' stored kernels) and warm (median of repeated builds).
* Per tick: ``forward(R)`` + ``robot_velocity(C, dC)`` of one configuration through the
  compiled path (one loop over the tree's nodes calling the parts' compiled kernels), against
  the numpy reference (the chain rule over the tree through the parts' batched numpy maps,
  ``CompositeCluster._forwardn`` and ``_robot_velocityn``) that the tests compare it with.
* ``planar(n)``, n = 2 ... 12: the same two calls through its compiled one-configuration path,
  against ``PlanarCluster(n, backend="numpy")``.

Run:  PYTHONPATH=src python benchmarks/composite.py [--json benchmarks/composite.json] [--quick]

Figures are medians of interleaved batches (ours and the reference alternate, so that load on
the shared machine hits both alike); compare the columns of one run, not runs with each other.
The compiled kernels are compiled on a machine's first use (seconds) and loaded from numba's
cache afterwards; the benchmark warms them up before timing.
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


BEST: dict[str, float] = {}


def interleaved(fn, baseline, repeat: int, number: int,
                base_number: int = 100) -> tuple[float, float]:
    """Median seconds per call of ``fn`` and of ``baseline``, in alternating batches of
    ``number`` and ``base_number`` calls (the fastest batch of each in ``BEST``: the figure
    least touched by the other jobs on a shared machine)."""
    ours, base, cpu = [], [], []
    for _ in range(repeat):
        ours.append(per_call(fn, number))
        cpu.append(CPU[-1])
        base.append(per_call(baseline, base_number))
    BEST["ours"], BEST["base"], BEST["cpu"] = min(ours), min(base), statistics.median(cpu)
    return statistics.median(ours), statistics.median(base)


def first_build_ms(tree: tuple) -> float:
    """Milliseconds of the first ``compose(*tree)`` in a fresh process after the import."""
    code = ("import time, clusterspace as cs\n"
            f"t = time.perf_counter(); cs.compose(*{tree!r})\n"
            "print((time.perf_counter() - t) * 1e3)")
    src = Path(__file__).resolve().parents[1] / "src"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, env={"PYTHONPATH": str(src)})
    return float(out.stdout.strip())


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

    print("build of a composite (ms)                first   warm (median of 50)")
    for label, tree in TREES.items():
        first = statistics.median(first_build_ms(tree) for _ in range(3))
        warm = []
        for _ in range(50):
            t0 = time.perf_counter()
            cs.compose(*tree)
            warm.append((time.perf_counter() - t0) * 1e3)
        results["build_ms"][label] = {"first_in_process": first, "warm": statistics.median(warm)}
        print(f"  {label:<38} {first:6.2f}  {statistics.median(warm):6.3f}")

    print("\none configuration: forward + J^-1 dC (us)  compiled (fastest batch)   "
          "numpy reference   ratio")
    for label, tree in TREES.items():
        cl = cs.compose(*tree)
        assert cl.backend == "numba"
        R = rng.normal(0.0, 10.0, cl.size)
        C = cl.forward(R)
        dC = rng.normal(size=cl.size)
        R1, C1, dC1 = R[None], C[None], dC[None]
        # the same values on both paths before timing them
        np.testing.assert_allclose(cl.robot_velocity(C, dC), cl._robot_velocityn(C1, dC1)[0],
                                   atol=1e-9)
        ours, base = interleaved(lambda cl=cl, R=R, C=C, dC=dC: (cl.forward(R),
                                                                 cl.robot_velocity(C, dC)),
                                 lambda cl=cl, R1=R1, C1=C1, dC1=dC1: (
                                     cl._forwardn(R1), cl._robot_velocityn(C1, dC1)),
                                 repeat, number, 20)
        best, cpu = BEST["ours"], BEST["cpu"]
        f_only, _ = interleaved(lambda cl=cl, R=R: cl.forward(R), lambda: None, repeat, number,
                                1)
        results["tick_us"][label] = {"compiled": ours * 1e6, "compiled_fastest": best * 1e6,
                                     "compiled_cpu": cpu * 1e6,
                                     "numpy_reference": base * 1e6,
                                     "forward_compiled": f_only * 1e6}
        print(f"  {label:<38} {ours * 1e6:7.2f} ({best * 1e6:5.2f})   {base * 1e6:12.1f}"
              f"   {base / ours:6.1f}x   (CPU {cpu * 1e6:.2f}; forward alone {f_only * 1e6:.2f})")

    print("\nplanar(n), forward + J^-1 dC (us)           compiled (fastest batch)   "
          "numpy reference   ratio")
    for n in (2, 3, 4, 6, 8, 12):
        fast, ref = PlanarCluster(n), PlanarCluster(n, backend="numpy")
        assert fast.backend == "numba"
        R = rng.normal(0.0, 10.0, 3 * n)
        C = fast.forward(R)
        dC = rng.normal(size=3 * n)
        np.testing.assert_allclose(fast.robot_velocity(C, dC), ref.robot_velocity(C, dC),
                                   atol=1e-9)
        ours, base = interleaved(lambda f=fast, R=R, C=C, dC=dC: (f.forward(R),
                                                                  f.robot_velocity(C, dC)),
                                 lambda r=ref, R=R, C=C, dC=dC: (r.forward(R),
                                                                 r.robot_velocity(C, dC)),
                                 repeat, number)
        results["planar_tick_us"][str(n)] = {"compiled": ours * 1e6,
                                             "compiled_fastest": BEST["ours"] * 1e6,
                                             "compiled_cpu": BEST["cpu"] * 1e6,
                                             "numpy_reference": base * 1e6}
        print(f"  n = {n:<34} {ours * 1e6:7.2f} ({BEST['ours'] * 1e6:5.2f})   "
              f"{base * 1e6:12.1f}   {base / ours:6.1f}x   (CPU {BEST['cpu'] * 1e6:.2f})")

    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(results, indent=1) + "\n")
    print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
