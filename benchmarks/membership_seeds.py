"""The bundled ``five-lose-one`` over seeds: when the stopped robot is found, and how well the
four that carry on hold the formation.

For each seed: the time from the fault (robot 3 stops dead at 30 s) to its detachment, the
largest true error ``|C_true - C_des|`` over the scoring window (45-90 s) of every controlled
variable of the four robots' cluster, and whether all are within the README's tolerance
(0.3 m, 5 deg). Then the same scenario without sensor noise, for the transfer itself: the
largest tick-to-tick change of the four robots' commands at the switch against the largest in
the 3 s before. Prints both and writes ``benchmarks/membership_seeds.json``.

    python benchmarks/membership_seeds.py [--seeds 10]
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np

from clusterspace.scenario import parse_scenario
from clusterspace.sim import simulate

TOL_LENGTH_M, TOL_ANGLE_RAD = 0.3, math.radians(5.0)


def worst(metrics: dict) -> dict[str, float]:
    return metrics["membership"]["max_abs_error_true"]


def within(w: dict[str, float]) -> bool:
    return all(v <= (TOL_ANGLE_RAD if k == "thc" else TOL_LENGTH_M) for k, v in w.items())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10, help="seeds 0 .. N-1 (default 10)")
    args = ap.parse_args()
    runs = {}
    for seed in range(args.seeds):
        _, metrics, _ = simulate("five-lose-one", seed=seed)
        ev = metrics["membership"]["events"]
        w = worst(metrics)
        runs[seed] = {"events": ev, "max_abs_error_true": w, "within_tolerance": within(w)}
        found = ", ".join(f"robot {e['robot']} {e['action']}s at {e['t']:.1f} s" for e in ev)
        print(f"seed {seed}: {found}; worst true error "
              + ", ".join(f"{k} {math.degrees(v) if k == 'thc' else v:.3f}"
                          for k, v in w.items())
              + f" (thc in deg); within tolerance: {runs[seed]['within_tolerance']}")
    data = tomllib.loads((resources.files("clusterspace.scenario") / "scenarios"
                          / "five-lose-one.toml").read_text())
    quiet = copy.deepcopy(data)
    quiet["sensors"] = {"gps": {"rate_hz": 5.0, "cep_m": 0.0},
                        "compass": {"rate_hz": 10.0, "sigma_deg": 0.0}}
    rec, metrics, session = simulate(parse_scenario(quiet, "<noise-free>"))
    (ev,) = session.membership.events
    k = int(np.searchsorted(rec.t, ev.t - 1e-9))
    keep = [r - 1 for r in ev.members]
    jump = np.abs(np.diff(rec.commands[:, keep], axis=0)).max(axis=(1, 2))
    bump = {"switch_t": ev.t, "command_change_at_switch": float(jump[k - 1]),
            "largest_command_change_3s_before": float(jump[k - 30:k - 1].max()),
            "max_abs_error_true": worst(metrics)}
    print(f"noise-free: switch at {ev.t:.1f} s; command change at the switch "
          f"{bump['command_change_at_switch']:.4f} against at most "
          f"{bump['largest_command_change_3s_before']:.4f} a tick in the 3 s before")
    delays = [e["t"] - 30.0 for r in runs.values() for e in r["events"]]
    print(f"detection delay {min(delays):.1f}-{max(delays):.1f} s over {len(runs)} seeds; "
          f"all within tolerance: {all(r['within_tolerance'] for r in runs.values())}")
    out = Path(__file__).with_suffix(".json")
    out.write_text(json.dumps({"seeds": runs, "noise_free": bump}, indent=1) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
