"""Like-for-like gains of the tuned Fig. 7 loop over the faithful rerun, over seeds.

For each seed, both ``paper-fig7`` (the paper's loop) and ``paper-fig7-tuned`` run with that
seed (same robots, sensors, motion); the figure is the faithful run's true mean square error
over the tuned run's, per variable. Prints the range over the seeds and writes
``benchmarks/demo_seeds.json``.

    python benchmarks/demo_seeds.py [--seeds 8]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from clusterspace.sim.runner import PAPER_FIG7_MSE, simulate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=8, help="seeds 0 .. N-1 (default 8)")
    args = ap.parse_args()
    gains: dict[int, dict[str, float]] = {}
    for seed in range(args.seeds):
        _, raw, _ = simulate("paper-fig7", seed=seed)
        _, tuned, _ = simulate("paper-fig7-tuned", seed=seed)
        gains[seed] = {v: raw["variables"][v]["mse_true"] / tuned["variables"][v]["mse_true"]
                       for v in PAPER_FIG7_MSE}
        print(f"seed {seed}: " + ", ".join(f"{v} {g:.1f}x" for v, g in gains[seed].items()))
    summary = {v: {"min": min(g[v] for g in gains.values()),
                   "max": max(g[v] for g in gains.values())} for v in PAPER_FIG7_MSE}
    print("over seeds: " + ", ".join(f"{v} {r['min']:.1f}-{r['max']:.1f}x"
                                     for v, r in summary.items()))
    out = Path(__file__).with_name("demo_seeds.json")
    out.write_text(json.dumps({"gains": gains, "range": summary}, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
