"""Like for like: the paper's loop against our best loop, on the same robots, sensors, motion and
seeds, under the paper's white GPS noise and under a time-correlated, partly common GPS error.

For each of paper-fig6 and paper-fig7 and each GPS model, three loops run on seeds 0 .. N-1:

- **faithful**: the bundled scenario (the paper's loop: raw GPS and compass, P control);
- **best**: its ``-tuned`` twin (fused estimator, PD with feed-forward);
- **best+odometry**: the same with wheel odometry at Amigobot-like figures fused in
  (``--odometry-sigma`` m/s and ``--odometry-turn-deg`` deg/s at 10 Hz), the filter trusting
  its prediction more (``q_xy`` ``--q-xy``);
- **cluster+odometry**: that odometry with the cluster-space estimator instead
  (:class:`clusterspace.models.ClusterEstimator`: one filter of the cluster vector, the shape
  held by a small process noise, the commanded formation at the start as a prior).

**white**: the scenario's GPS as it is (the paper's 0.95 m CEP). **correlated**: the same
per-axis variance split into a Gauss-Markov part (``--sigma`` m, ``--tau`` s, ``--common`` of
it common to every receiver) and white noise for the rest (docs/sensors.md).

Prints the seed means of the sensed MSE (estimate against desired: what the paper measured)
and the true MSE (the robots against desired), the gain ``faithful true / best true`` per
variable, and for paper-fig7 under white noise the faithful sensed MSE over the paper's
published figure. Writes everything to JSON.

Usage::

    PYTHONPATH=src python benchmarks/like_for_like.py [--seeds 16] [--out like_for_like.json]
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from clusterspace.models.sensors import CEP_TO_SIGMA
from clusterspace.scenario.schema import Scenario, load_scenario
from clusterspace.sim.runner import PAPER_FIG7_MSE, simulate

FIGURES = ("paper-fig6", "paper-fig7")
LOOPS = ("faithful", "best", "best+odometry", "cluster+odometry")


def scenario(figure: str, loop: str, noise: str, args: argparse.Namespace) -> Scenario:
    """The scenario of one cell of the study."""
    d = load_scenario(figure if loop == "faithful" else f"{figure}-tuned").model_dump(mode="json")
    # every loop starts from the same robots, put down as well as a tape measure allows
    d["initial"].update(placement_sigma_m=args.placement_m, placement_sigma_deg=args.placement_deg)
    if noise == "correlated":
        gps = d["sensors"]["gps"]
        total = gps["cep_m"] * CEP_TO_SIGMA
        if not 0 <= args.sigma < total:
            raise SystemExit(f"--sigma: expected a value in [0, {total:.3f}) m for {figure}")
        gps.update(cep_m=math.sqrt(total**2 - args.sigma**2) / CEP_TO_SIGMA,
                   correlated_sigma_m=args.sigma, correlation_time_s=args.tau,
                   common_fraction=args.common)
    if loop in ("best+odometry", "cluster+odometry"):
        d["sensors"]["odometry"] = {"rate_hz": 10.0, "speed_sigma": args.odometry_sigma,
                                    "turn_sigma_deg": args.odometry_turn_deg}
        d["estimator"]["params"] = {**d["estimator"].get("params", {}), "q_xy": args.q_xy}
    if loop == "cluster+odometry":
        d["estimator"] = {"type": "cluster", "timeout_s": d["estimator"]["timeout_s"],
                          "formation_prior": True,
                          "params": {"q_position": args.q_xy, "q_orientation": args.q_xy / 10,
                                     "q_relative": args.q_xy / 10, "q_shape": args.q_shape}}
    return Scenario.model_validate(d)


def seed_means(sc: Scenario, seeds: int) -> dict[str, dict[str, float]]:
    runs = [simulate(sc, seed=s)[1]["variables"] for s in range(seeds)]
    return {v: {kind: float(np.mean([r[v][f"mse_{kind}"] for r in runs]))
                for kind in ("estimated", "true")} for v in sc.controlled}


def table(figure: str, noise: str, cells: dict) -> list[str]:
    f, b, o, c = (cells[loop] for loop in LOOPS)
    paper = figure == "paper-fig7" and noise == "white"
    head = (f"  {'var':5} {'sensed':>9} {'sensed':>9} {'true':>9} {'true':>9} {'true':>9}"
            f" {'true':>9} {'gain':>7} {'gain':>7} {'gain':>7}"
            + (f" {'sensed':>8}" if paper else ""))
    sub = (f"  {'':5} {'faithful':>9} {'best':>9} {'faithful':>9} {'best':>9} {'best+odo':>9}"
           f" {'clus+odo':>9} {'best':>7} {'+odo':>7} {'clus':>7}"
           + (f" {'/paper':>8}" if paper else ""))
    lines = [f"{figure}, GPS {noise}:", head, sub]
    for v in f:
        row = (f"  {v:5} {f[v]['estimated']:9.4f} {b[v]['estimated']:9.4f} {f[v]['true']:9.4f}"
               f" {b[v]['true']:9.4f} {o[v]['true']:9.4f} {c[v]['true']:9.4f}"
               f" {f[v]['true'] / b[v]['true']:6.1f}x {f[v]['true'] / o[v]['true']:6.1f}x"
               f" {f[v]['true'] / c[v]['true']:6.1f}x")
        if paper:
            row += f" {f[v]['estimated'] / PAPER_FIG7_MSE[v]:8.2f}"
        lines.append(row)
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=16, help="seeds 0 .. N-1 of every cell")
    ap.add_argument("--sigma", type=float, default=0.7, help="correlated GPS part per axis, m")
    ap.add_argument("--tau", type=float, default=120.0, help="its correlation time, s")
    ap.add_argument("--common", type=float, default=0.8, help="its share common to all")
    ap.add_argument("--odometry-sigma", type=float, default=0.01, help="speed noise, m/s")
    ap.add_argument("--odometry-turn-deg", type=float, default=1.0, help="turn noise, deg/s")
    ap.add_argument("--q-xy", type=float, default=1e-4,
                    help="position process noise of the filter with odometry, m^2/s")
    ap.add_argument("--q-shape", type=float, default=2e-6,
                    help="shape process noise of the cluster-space estimator, m^2/s")
    ap.add_argument("--placement-m", type=float, default=0.05,
                    help="how well each robot is put at its start, per axis, m")
    ap.add_argument("--placement-deg", type=float, default=2.0,
                    help="how well each robot's heading is set at the start, deg")
    ap.add_argument("--figures", nargs="+", choices=FIGURES, default=list(FIGURES))
    ap.add_argument("--out", type=Path, default=Path("benchmarks/like_for_like.json"))
    args = ap.parse_args()
    t0 = time.perf_counter()
    res: dict = {"settings": {k: v for k, v in vars(args).items() if k not in ("out", "figures")}}
    for figure in args.figures:
        for noise in ("white", "correlated"):
            cells = {loop: seed_means(scenario(figure, loop, noise, args), args.seeds)
                     for loop in LOOPS}
            res[f"{figure}/{noise}"] = cells
            print("\n".join(table(figure, noise, cells)), flush=True)
    res["wall_s"] = time.perf_counter() - t0
    print(f"seed means over seeds 0-{args.seeds - 1}; sensed: estimate vs desired; true: robots "
          f"vs desired; gain: faithful true / best true ({res['wall_s']:.0f} s)")
    args.out.write_text(json.dumps(res, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
