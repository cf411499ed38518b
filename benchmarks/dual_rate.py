"""Dual-rate control (paper Sec. VIII-C): accuracy against compute when J^-1 is held.

The controller re-evaluates J^-1 (and its condition number) every ``k`` servo ticks and holds
it in between (``ClusterController(jacobian_every=k)``, scenario key
``controller.jacobian_every``). Two measurements, both against ``k = 1`` in the same run:

1. ``paper-fig7`` (10 Hz servo, raw GPS/compass, P control), several seeds: mean square errors
   of the true and of the sensed cluster state, the wall time per tick of the whole control
   computation, and the time spent evaluating J^-1.
2. The controller alone on clusters of growing size (``triangle3``, ``planar`` n = 10, 20),
   where J^-1 is a dense 3n x 3n matrix with an SVD for its condition number: wall time per
   ``step``.

Run: ``PYTHONPATH=src python benchmarks/dual_rate.py`` (writes ``benchmarks/dual_rate.json``).
"""

from __future__ import annotations

import json
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np

DIVISORS = (1, 2, 5, 10, 20, 50)
SEEDS = (7, 8, 9)


class TimedInverse:
    """Wraps an inverse strategy and accumulates the time of its evaluations."""

    def __init__(self, inner):
        self.inner = inner
        self.name = inner.name
        self.times: list[float] = []

    def evaluate(self, cluster, C):
        t = time.perf_counter()
        out = self.inner.evaluate(cluster, C)
        self.times.append(time.perf_counter() - t)
        return out


def fig7(k: int, seed: int) -> dict:
    from clusterspace.loop.record import Recording
    from clusterspace.results.metrics import compute_metrics
    from clusterspace.scenario.schema import load_scenario
    from clusterspace.sim import build_session

    sc = load_scenario("paper-fig7")
    sc = sc.model_copy(update={"seed": seed, "controller": sc.controller.model_copy(
        update={"jacobian_every": k})})
    session = build_session(sc)
    timed = TimedInverse(session.controller.inverse)
    session.controller.inverse = timed
    ticks = [session.step() for _ in range(sc.n_ticks)]
    session.close()
    rec = Recording.from_ticks(ticks, session.cluster.size)
    m = compute_metrics(rec, session.cluster, sc.controlled, (sc.scoring.start, float(rec.t[-1])))
    return {
        "mse_true": {v: d["mse_true"] for v, d in m["variables"].items()},
        "mse_estimated": {v: d["mse_estimated"] for v, d in m["variables"].items()},
        # median: robust to the scheduler preempting a tick on a shared machine
        "tick_us": 1e6 * float(np.median(rec.compute_time)),
        # median cost of one evaluation times the evaluations per tick
        "inverse_us_per_tick": 1e6 * float(np.median(timed.times)) * len(timed.times)
        / len(ticks),
        "inverse_calls": len(timed.times),
    }


def controller_only(name: str, n: int | None, k: int, steps: int = 1000) -> float:
    import clusterspace as cs
    from clusterspace.control import ClusterController, Gains

    cl = cs.cluster(name, n=n) if n else cs.cluster(name)
    rng = np.random.default_rng(0)
    R = np.zeros(cl.size)
    ang = 2 * np.pi * np.arange(cl.n) / cl.n
    R[0::3], R[1::3] = 5 * np.cos(ang), 5 * np.sin(ang)
    C = cl.forward(R)
    ctrl = ClusterController(cl, gains=Gains(kp={v: 0.5 for v in cl.cluster_vars}),
                             jacobian_every=k)
    st = ctrl.initial_state()
    noise = 0.01 * rng.standard_normal((steps, cl.size))
    t = time.perf_counter()
    for i in range(steps):
        _, st, _ = ctrl.step(st, C + noise[i], C, None, 0.1)
    return 1e6 * (time.perf_counter() - t) / steps


def main() -> int:
    out: dict = {"python": sys.version.split()[0], "machine": platform.machine(),
                 "divisors": DIVISORS, "seeds": SEEDS, "fig7": {}, "controller_only": {}}
    print("paper-fig7, J^-1 every k ticks (10 Hz servo), mean over seeds", SEEDS)
    runs = {k: [fig7(k, s) for s in SEEDS] for k in DIVISORS}
    base = runs[1]
    names = list(base[0]["mse_true"])
    head = (f"{'k':>3} {'J^-1 rate':>9} {'tick us':>8} {'J^-1 us':>8} | "
            + " ".join(f"{v + ' true':>10}" for v in names) + " | worst est")
    print(head)
    print("-" * len(head))
    for k, rs in runs.items():
        row = {"tick_us": float(np.mean([r["tick_us"] for r in rs])),
               "inverse_us_per_tick": float(np.mean([r["inverse_us_per_tick"] for r in rs]))}
        ratio_t, ratio_e = {}, {}
        for v in names:
            mt = np.mean([r["mse_true"][v] for r in rs])
            me = np.mean([r["mse_estimated"][v] for r in rs])
            bt = np.mean([r["mse_true"][v] for r in base])
            be = np.mean([r["mse_estimated"][v] for r in base])
            ratio_t[v], ratio_e[v] = float(mt / bt), float(me / be)
            row.setdefault("mse_true", {})[v] = float(mt)
            row.setdefault("mse_estimated", {})[v] = float(me)
        row["ratio_true"], row["ratio_estimated"] = ratio_t, ratio_e
        worst_e = max(ratio_e.values(), key=lambda x: abs(x - 1))
        out["fig7"][str(k)] = row
        print(f"{k:>3} {10 / k:>7.2f}Hz {row['tick_us']:>8.1f} {row['inverse_us_per_tick']:>8.1f}"
              " | " + " ".join(f"{ratio_t[v]:>10.3f}" for v in names) + f" | {worst_e:.3f}")
    print("(tick us: median wall time of the control computation per tick; J^-1 us: median")
    print(" cost of evaluating J^-1 and its condition number, per tick; true columns: MSE of")
    print(" the true state / the k = 1 MSE; worst est: the same ratio for the sensed state,")
    print(" furthest from 1)")
    print()
    print("controller step alone, us per step")
    cases = (("triangle3", None), ("planar", 10), ("planar", 20))
    print(f"{'cluster':<12} " + " ".join(f"{'k=' + str(k):>8}" for k in (1, 5, 20)))
    for name, n in cases:
        label = name if n is None else f"{name} n={n}"
        # best of 5: the least disturbed measurement on a shared machine
        times = {str(k): min(controller_only(name, n, k, 1000) for _ in range(5))
                 for k in (1, 5, 20)}
        out["controller_only"][label] = times
        print(f"{label:<12} " + " ".join(f"{times[str(k)]:>8.1f}" for k in (1, 5, 20)))
    print()
    print("markdown (docs/hard-parts.md):")
    print("| k | J^-1 rate | tick, us | J^-1 per tick, us | " + " | ".join(names)
          + " | sensed, worst |")
    print("|---" * (len(names) + 5) + "|")
    for k in DIVISORS:
        row = out["fig7"][str(k)]
        worst = max(row["ratio_estimated"].values(), key=lambda x: abs(x - 1))
        print(f"| {k} | {10 / k:g} Hz | {row['tick_us']:.1f} | {row['inverse_us_per_tick']:.1f} | "
              + " | ".join(f"{row['ratio_true'][v]:.3f}" for v in names) + f" | {worst:.3f} |")
    path = Path(__file__).with_name("dual_rate.json")
    path.write_text(json.dumps(out, indent=1, allow_nan=True))
    print(f"wrote {path}")
    ok = all(abs(r - 1) <= 0.10 for r in out["fig7"]["5"]["ratio_true"].values())
    print(f"k = 5 keeps every true-state MSE within 10% of full rate: {ok}")
    return 0 if math.isfinite(out["fig7"]["1"]["tick_us"]) else 1


if __name__ == "__main__":
    raise SystemExit(main())
