"""paper-fig7 under white GPS noise against a time-correlated, partly common GPS error of the
same per-axis variance.

Both runs use the paper's loop (raw GPS and compass, P control, 10 Hz); only the GPS error
model differs. **White**: the paper's 0.95 m CEP (0.81 m per axis), independent from fix to
fix and from receiver to receiver. **Correlated**: the same 0.81 m per axis split into a
Gauss-Markov part (``--sigma`` m per axis, correlation time ``--tau`` s, a share ``--common``
of its variance common to every receiver) and white noise for the rest. Prints, for each
controlled variable, the seed-mean sensed and true MSE under each model, and writes them to
JSON.

What it shows: with common-mode errors, relative positions (the shape p, q, beta) are sensed
better than absolute ones (the centroid xc, yc), as on a real field; with slow errors the
sensed error no longer averages out within a run.

Usage::

    PYTHONPATH=src python benchmarks/correlated_gps.py [--seeds 8] [--sigma 0.7] [--tau 120] \
        [--common 0.8] [--out benchmarks/correlated_gps.json]
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from clusterspace.models.sensors import CEP_TO_SIGMA
from clusterspace.scenario.schema import Scenario, load_scenario
from clusterspace.sim.runner import simulate

PAPER_SIGMA = 0.95 * CEP_TO_SIGMA  # per axis, m


def variant(sigma: float, tau: float, common: float) -> Scenario:
    """paper-fig7 with the GPS error split into a correlated part and the white rest."""
    if not 0 <= sigma < PAPER_SIGMA:
        raise SystemExit(f"--sigma: expected a value in [0, {PAPER_SIGMA:.3f}) m")
    d = load_scenario("paper-fig7").model_dump(mode="json")
    white = math.sqrt(PAPER_SIGMA**2 - sigma**2)
    d["name"] = "paper-fig7-correlated-gps"
    d["sensors"]["gps"].update(cep_m=white / CEP_TO_SIGMA, correlated_sigma_m=sigma,
                               correlation_time_s=tau, common_fraction=common)
    return Scenario.model_validate(d)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=8, help="seeds 0 .. N-1 of each model")
    ap.add_argument("--sigma", type=float, default=0.7, help="correlated part per axis, m")
    ap.add_argument("--tau", type=float, default=120.0, help="its correlation time, s")
    ap.add_argument("--common", type=float, default=0.8, help="its share common to all")
    ap.add_argument("--out", type=Path, default=Path("benchmarks/correlated_gps.json"))
    args = ap.parse_args()
    models = {"white": load_scenario("paper-fig7"),
              "correlated": variant(args.sigma, args.tau, args.common)}
    res: dict = {"seeds": args.seeds, "sigma_m": args.sigma, "tau_s": args.tau,
                 "common_fraction": args.common, "per_axis_sigma_m": PAPER_SIGMA}
    for name, sc in models.items():
        runs = [simulate(sc, seed=s)[1]["variables"] for s in range(args.seeds)]
        res[name] = {
            v: {kind: float(np.mean([r[v][f"mse_{kind}"] for r in runs]))
                for kind in ("estimated", "true")}
            for v in sc.controlled
        }
    print(f"paper-fig7, seed mean of {args.seeds} seeds; GPS {PAPER_SIGMA:.2f} m per axis: "
          f"white, or {args.sigma} m correlated (tau {args.tau:g} s, {args.common:.0%} common) "
          "+ white rest")
    print(f"  {'var':5} {'sensed white':>13} {'sensed corr':>12} {'true white':>11} "
          f"{'true corr':>10}")
    for v in models["white"].controlled:
        w, c = res["white"][v], res["correlated"][v]
        print(f"  {v:5} {w['estimated']:13.4f} {c['estimated']:12.4f} {w['true']:11.4f} "
              f"{c['true']:10.4f}")
    args.out.write_text(json.dumps(res, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
