"""Kinematics speed, against a naive baseline measured in the same run.

Baseline: sympy ``lambdify`` (numpy module) of the full symbolic KIN and J^-1 matrices of the
same definition, evaluated per call, as a typical hand-rolled implementation does.

Run:  PYTHONPATH=src python benchmarks/bench_kinematics.py [--json benchmarks/kinematics.json]

Prints a table and writes the figures as JSON. Figures are medians of repeated timings;
the machine is shared and noisy, so compare the columns of one run, not runs with each other.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from pathlib import Path

import numpy as np


def per_call(fn, repeat: int = 7, number: int = 2000) -> float:
    """Median seconds per call of ``fn()`` over ``repeat`` batches of ``number`` calls."""
    samples = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        samples.append((time.perf_counter() - t0) / number)
    return statistics.median(samples)


def interleaved(fn, baseline, repeat: int = 9, number: int = 2000) -> tuple[float, float]:
    """Median seconds per call of ``fn`` and of ``baseline``, timed in alternating batches so
    that load changes on a shared machine hit both alike."""
    ours, base = [], []
    slow = max(number // 10, 50)
    for _ in range(repeat):
        ours.append(per_call(fn, repeat=1, number=number))
        base.append(per_call(baseline, repeat=1, number=slow))
    return statistics.median(ours), statistics.median(base)


def lambdify_baseline(name: str):
    """Per-call evaluators of the full symbolic KIN and J^-1 (the naive way)."""
    import sympy as sp

    from clusterspace.kinematics.builtins import BUILTINS

    robot, fwd, inv = BUILTINS[name].sympy_definition()
    csyms = sp.symbols(" ".join(v[0] for v in BUILTINS[name].variables), real=True)
    inv = [sp.sympify(e).xreplace({s: c for s in sp.sympify(e).free_symbols for c in csyms
                                   if str(s) == str(c)}) for e in inv]
    kin = sp.lambdify(robot, sp.Matrix(fwd), "numpy")
    jinv = sp.lambdify(csyms, sp.Matrix(inv).jacobian(sp.Matrix(csyms)), "numpy")
    return kin, jinv


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", default="benchmarks/kinematics.json", help="output file")
    parser.add_argument("--quick", action="store_true", help="fewer repetitions")
    args = parser.parse_args()
    import clusterspace as cs

    number = 300 if args.quick else 2000
    results: dict[str, dict[str, float]] = {}

    # 1. one configuration of triangle3: forward + inverse_jacobian
    cl = cs.cluster("triangle3")
    C = np.array([1.0, 2.0, 0.3, 0.1, -0.2, 0.4, 10.0, 5.0, np.radians(60)])
    R = cl.inverse(C)
    kin, jinv = lambdify_baseline("triangle3")
    np.testing.assert_allclose(np.asarray(kin(*R), float).ravel(), cl.forward(R), atol=1e-9)
    np.testing.assert_allclose(np.asarray(jinv(*C), float), cl.inverse_jacobian(C), atol=1e-9)
    ours, base = interleaved(
        lambda: (cl.forward(R), cl.inverse_jacobian(C)),
        lambda: (np.asarray(kin(*R), float), np.asarray(jinv(*C), float)),
        number=number,
    )
    results["triangle3_forward_plus_inverse_jacobian_one_call"] = {
        "clusterspace_us": ours * 1e6, "baseline_lambdify_us": base * 1e6,
        "speedup": base / ours,
    }

    # 2. batched triangle3: forward + robot_velocity, configurations per second
    rng = np.random.default_rng(0)
    B = 100_000
    Cb = np.tile(C, (B, 1))
    Cb[:, :2] += rng.normal(size=(B, 2))
    Cb[:, 6:8] += rng.uniform(0, 2, size=(B, 2))
    Rb = cl.inverse(Cb)
    dC = rng.normal(size=(B, 9))
    t = per_call(lambda: (cl.forward(Rb), cl.robot_velocity(Cb, dC)), repeat=5, number=3)
    loop = per_call(lambda: (cl.forward(R), cl.robot_velocity(C, dC[0])), number=number)
    results["triangle3_batched_forward_plus_robot_velocity"] = {
        "configurations_per_second": B / t, "batch": B,
        "scalar_loop_configurations_per_second": 1 / loop,
    }

    # 3. planar n = 1000: forward + robot_velocity, against dense J^-1 (n^2 work)
    pl = cs.cluster("planar", n=1000)
    Rp = rng.uniform(-500, 500, pl.size)
    Rp[2::3] = rng.uniform(-3, 3, 1000)
    Cp = pl.forward(Rp)
    dCp = rng.normal(size=pl.size)
    ours_p = per_call(lambda: (pl.forward(Rp), pl.robot_velocity(Cp, dCp)), number=number // 4)
    dense = per_call(lambda: (pl.forward(Rp), pl.inverse_jacobian(Cp) @ dCp), repeat=3, number=2)
    results["planar_n1000_forward_plus_robot_velocity"] = {
        "clusterspace_ms": ours_p * 1e3, "dense_inverse_jacobian_ms": dense * 1e3,
        "speedup": dense / ours_p,
    }

    results["machine"] = {"python": platform.python_version(), "numpy": np.__version__,
                          "processor": platform.processor() or platform.machine()}
    r1 = results["triangle3_forward_plus_inverse_jacobian_one_call"]
    r2 = results["triangle3_batched_forward_plus_robot_velocity"]
    r3 = results["planar_n1000_forward_plus_robot_velocity"]
    print("clusterspace kinematics benchmark (medians; baseline measured in the same run)")
    print(f"  triangle3 forward + inverse_jacobian, one call: {r1['clusterspace_us']:8.2f} us"
          f"   baseline lambdify {r1['baseline_lambdify_us']:8.1f} us   x{r1['speedup']:.0f}")
    print(f"  triangle3 batched forward + robot_velocity:     "
          f"{r2['configurations_per_second']:.3g} configurations/s (batch {B}; scalar loop "
          f"{r2['scalar_loop_configurations_per_second']:.3g}/s)")
    print(f"  planar n=1000 forward + robot_velocity:         {r3['clusterspace_ms']:8.3f} ms"
          f"   dense J^-1 {r3['dense_inverse_jacobian_ms']:8.1f} ms   x{r3['speedup']:.0f}")
    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=2))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
