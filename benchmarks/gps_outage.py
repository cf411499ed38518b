"""GPS outages in the closed loop: how long each estimator keeps the robots moving.

Runs the bundled Fig. 7 circle (3 differential-drive robots, GPS 5 Hz 0.95 m CEP, compass
10 Hz 5 deg, 10 Hz servo) with a GPS outage starting at ``--start`` (the compass keeps
running), once with the raw estimator (``paper-fig7``) and once with the fused one
(``paper-fig7-tuned``), for several outage lengths. Prints, per run: when the loop first held
after the outage began and why, the formation error (RMS distance of the true robot positions
from where the desired cluster puts them) over the 10 s before the outage and over the outage
while the loop was still moving, the largest reported one-sigma position uncertainty and the
largest true position error of the estimate while coasting. Writes the numbers to JSON.

Usage::

    PYTHONPATH=src python benchmarks/gps_outage.py [--start 40] [--lengths 5 10 20 30]
        [--seed 7] [--out gps_outage.json]
"""

from __future__ import annotations

import argparse
import json
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np

from clusterspace.sim import build_session, parse_scenario


def _data(name: str) -> dict:
    text = (resources.files("clusterspace.scenario") / "scenarios" / f"{name}.toml").read_text()
    return tomllib.loads(text)


def run(name: str, start: float, length: float, seed: int | None) -> dict:
    d = _data(name)
    d["sensors"]["gps"]["outages"] = [[start, start + length]]
    if seed is not None:
        d["seed"] = seed
    sc = parse_scenario(d)
    s = build_session(sc)
    cl = s.cluster
    pre, moving, sigma, est_err = [], [], [], []
    first = None
    for _ in range(round((start + length + 5.0) * sc.servo_rate_hz)):
        r = s.step()
        want = cl.inverse(r.C_des).reshape(-1, 3)[:, :2]
        true = r.R_true.reshape(-1, 3)[:, :2]
        err = float(np.sqrt(((true - want) ** 2).sum(axis=1).mean()))
        if start - 10.0 <= r.t < start:
            pre.append(err)
        elif start <= r.t < start + length:
            if r.held and first is None:
                first = r
            if first is None:
                moving.append(err)
                est_err.append(float(np.linalg.norm(
                    (r.R_hat - r.R_true).reshape(-1, 3)[:, :2], axis=1).max()))
                if hasattr(s.estimator, "position_sigma"):
                    sigma.append(float(s.estimator.position_sigma().max()))
    s.close()

    def rms(v):
        return float(np.sqrt(np.mean(np.square(v)))) if v else float("nan")

    return {
        "scenario": name, "outage_s": length,
        "first_hold_after_s": None if first is None else round(first.t - start, 2),
        "reason": "" if first is None else first.reason,
        "formation_rms_before_m": rms(pre), "formation_rms_moving_m": rms(moving),
        "max_sigma_moving_m": max(sigma) if sigma else None,
        "max_true_error_moving_m": max(est_err) if est_err else None,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--start", type=float, default=40.0)
    ap.add_argument("--lengths", type=float, nargs="+", default=[5.0, 10.0, 20.0, 30.0])
    ap.add_argument("--seed", type=int, default=None, help="default: the scenario's")
    ap.add_argument("--out", default="gps_outage.json")
    a = ap.parse_args()
    rows = []
    for length in a.lengths:
        for name in ("paper-fig7", "paper-fig7-tuned"):
            row = run(name, a.start, length, a.seed)
            rows.append(row)
            hold = ("never" if row["first_hold_after_s"] is None
                    else f"after {row['first_hold_after_s']:.1f} s")
            sig = row["max_sigma_moving_m"]
            print(f"{name:17s} outage {length:4.0f} s: held {hold:13s} formation RMS "
                  f"{row['formation_rms_before_m']:.3f} m before, "
                  f"{row['formation_rms_moving_m']:.3f} m while moving; "
                  f"sigma max {'-' if sig is None else f'{sig:.2f} m'}, true estimate error "
                  f"max {row['max_true_error_moving_m']:.2f} m  {row['reason']}")
    Path(a.out).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
