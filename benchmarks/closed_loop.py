"""Closed-loop servo tick against the number of robots, with a per-stage breakdown.

One :meth:`clusterspace.sim.Session.step` of a ``planar`` scenario (holonomic robots on a
circle, GPS + compass at the paper's rates, the fused estimator, P control, regulation to
the initial shape shifted by 1 m) for n = 10, 100, 1000, 10000 robots. The parts of the
session are wrapped in timers, so each tick is split into its stages:

- ``sense``: ``plant.sense`` (collecting what the sensors delivered),
- ``estimate``: ``estimator.update``, ``fault``, ``ready`` and ``command``,
- ``controller``: ``cluster.forward`` (KIN) and ``controller.step`` (law, J^-1, monitor,
  limits) and the robot adapter,
- ``plant``: ``plant.actuate`` and ``plant.advance`` (integration at the 5 ms internal step
  and sampling every sensor at its own rate),
- ``tick``: the whole ``Session.step`` (including the record it returns),
- ``tick_cpu``: the same tick's CPU time (``time.thread_time``): on a shared machine the
  wall time includes the time other processes held the core, the CPU time does not.

Usage::

    PYTHONPATH=src python benchmarks/closed_loop.py [--sizes 10 100 1000 10000] \
        [--ticks 60] [--out benchmarks/closed_loop.json]

Prints median and 90th percentile per stage in ms and writes them to JSON. Timings on a
shared machine vary with its load; compare sizes measured in the same run.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import time
from pathlib import Path

import numpy as np

from clusterspace.loop.session import Session
from clusterspace.scenario.schema import Scenario
from clusterspace.sim import build_session

_perf = time.perf_counter
# CPU time of the measuring thread: on a shared machine the wall time of a tick includes the
# time other processes held the core, its CPU time does not
_cpu = time.thread_time


def planar_scenario(n: int) -> Scenario:
    """Holonomic robots on a circle of radius ``n / (2 pi)`` m (1 m apart), fused estimator."""
    radius = max(2.0, n / (2.0 * math.pi))
    poses = [[radius * math.cos(2 * math.pi * i / n), radius * math.sin(2 * math.pi * i / n),
              0.0] for i in range(n)]
    return Scenario.model_validate({
        "name": f"planar-{n}",
        "cluster": "planar",
        "cluster_params": {"n": n},
        "heading_convention": "enu",
        "duration": 1000.0,
        "servo_rate_hz": 50.0,
        "seed": 1,
        "robots": {"model": "holonomic", "max_speed": 1.0, "max_turn_rate": 90.0,
                   "velocity_time_constant": 0.2, "internal_step": 0.005},
        "initial": {"poses": poses},
        "sensors": {"gps": {"rate_hz": 5.0, "cep_m": 0.95},
                    "compass": {"rate_hz": 10.0, "sigma_deg": 5.0}},
        "estimator": {"type": "fused"},
        "controller": {"law": "P", "kp": {"xc": 0.4, "yc": 0.4}},
        "desired": {"type": "regulation", "values": {"xc": 1.0, "yc": 0.0}},
    })


class _Timed:
    """Wraps an object; calls of the named methods add their time to ``stages[stage]``."""

    def __init__(self, obj, stages: dict, methods: dict[str, str]) -> None:
        self._obj, self._stages, self._methods = obj, stages, methods

    def __getattr__(self, name):
        attr = getattr(self._obj, name)
        stage = self._methods.get(name)
        if stage is None or not callable(attr):
            return attr
        stages = self._stages

        def timed(*a, **k):
            t0 = _perf()
            try:
                return attr(*a, **k)
            finally:
                stages[stage] += _perf() - t0

        return timed


def timed_session(n: int) -> tuple[Session, dict]:
    """The planar session with every part wrapped in a stage timer."""
    base = build_session(planar_scenario(n))
    st = {"sense": 0.0, "estimate": 0.0, "controller": 0.0, "plant": 0.0}
    est = _Timed(base.estimator, st, {"update": "estimate", "fault": "estimate",
                                      "command": "estimate", "max_age": "estimate"})
    plant = _Timed(base.plant, st, {"sense": "sense", "actuate": "plant", "advance": "plant"})
    ctrl = _Timed(base.controller, st, {"step": "controller"})
    cl = _Timed(base.cluster, st, {"forward": "controller"})
    adapter = base.adapter

    def timed_adapter(poses, dR):
        t0 = _perf()
        try:
            return adapter(poses, dR)
        finally:
            st["controller"] += _perf() - t0

    s = Session(cl, ctrl, est, plant, base.desired, servo_rate_hz=base.servo_rate_hz,
                adapter=timed_adapter, command_names=base.command_names)
    return s, st


def measure(n: int, ticks: int, warmup: int) -> dict:
    t_build = _perf()
    s, st = timed_session(n)
    build_s = _perf() - t_build
    for _ in range(warmup):
        s.step()
    rows = {k: [] for k in (*st, "tick", "tick_cpu")}
    held = 0
    for _ in range(ticks):
        for k in st:
            st[k] = 0.0
        c0 = _cpu()
        t0 = _perf()
        rec = s.step()
        rows["tick"].append(_perf() - t0)
        rows["tick_cpu"].append(_cpu() - c0)
        held += bool(rec.held)
        for k, v in st.items():
            rows[k].append(v)
    s.close()
    out = {"n": n, "ticks": ticks, "warmup": warmup, "build_s": build_s, "held_ticks": held}
    for k, v in rows.items():
        a = np.array(v) * 1e3
        out[k] = {"median_ms": float(np.median(a)), "p90_ms": float(np.percentile(a, 90))}
    return out


def measure_plant_side(n: int, ticks: int, warmup: int) -> dict:
    """Only the sensing/estimation/plant side of a tick: sense, estimate (update, fault,
    command), the robot adapter on a fixed world-frame velocity, actuate and advance.

    No KIN and no controller: a size at which they are still slow can be measured here.
    """
    base = build_session(planar_scenario(n))
    plant, est, adapter = base.plant, base.estimator, base.adapter
    dt = base.dt
    dR = np.tile([0.1, 0.05, 0.0], (n, 1))
    rows = {k: [] for k in ("sense", "estimate", "adapter", "plant", "tick")}
    t = 0.0
    for k in range(warmup + ticks):
        t0 = _perf()
        ms = plant.sense(t)
        t1 = _perf()
        R = est.update(t, ms)
        est.fault(t)
        t2 = _perf()
        cmd = adapter(np.nan_to_num(R).reshape(n, 3), dR)
        est.command(t, cmd)
        t3 = _perf()
        plant.actuate(t, cmd)
        t = (k + 1) * dt
        plant.advance(t)
        t4 = _perf()
        if k >= warmup:
            for name, v in (("sense", t1 - t0), ("estimate", t2 - t1), ("adapter", t3 - t2),
                            ("plant", t4 - t3), ("tick", t4 - t0)):
                rows[name].append(v)
    out = {"n": n, "ticks": ticks, "warmup": warmup, "stages": "plant side only"}
    for k, v in rows.items():
        a = np.array(v) * 1e3
        out[k] = {"median_ms": float(np.median(a)), "p90_ms": float(np.percentile(a, 90))}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[10, 100, 1000, 10000])
    ap.add_argument("--ticks", type=int, default=60, help="timed ticks per size")
    ap.add_argument("--warmup", type=int, default=55,
                    help="untimed ticks first (the fused estimator is ready after ~1 s)")
    ap.add_argument("--max-seconds", type=float, default=120.0,
                    help="fewer ticks for a size whose first ticks show it would take longer")
    ap.add_argument("--plant-side-only", action="store_true",
                    help="time only sense, estimate, adapter and plant (no KIN, no controller)")
    ap.add_argument("--out", default="benchmarks/closed_loop.json")
    args = ap.parse_args()
    results = []
    if args.plant_side_only:
        print(f"{'n':>6} {'stage':>10} {'median ms':>10} {'p90 ms':>9}   (plant side only)")
        for n in args.sizes:
            r = measure_plant_side(n, args.ticks, args.warmup)
            results.append(r)
            for k in ("sense", "estimate", "adapter", "plant", "tick"):
                print(f"{n:>6} {k:>10} {r[k]['median_ms']:>10.3f} {r[k]['p90_ms']:>9.3f}")
        out = Path(args.out)
        out.write_text(json.dumps({"machine": platform.platform(), "results": results},
                                  indent=2))
        print(f"wrote {out}")
        return
    hdr = f"{'n':>6} {'stage':>10} {'median ms':>10} {'p90 ms':>9}"
    print(hdr)
    for n in args.sizes:
        # a probe to keep a slow size within --max-seconds
        probe = measure(n, 3, 1)
        per_tick = probe["tick"]["median_ms"] / 1e3
        budget = max(5, int(args.max_seconds / max(per_tick, 1e-6)))
        ticks = min(args.ticks, budget)
        warmup = min(args.warmup, max(1, budget - ticks))
        r = measure(n, ticks, warmup)
        results.append(r)
        for k in ("sense", "estimate", "controller", "plant", "tick", "tick_cpu"):
            print(f"{n:>6} {k:>10} {r[k]['median_ms']:>10.3f} {r[k]['p90_ms']:>9.3f}")
        print(f"{'':>6} ({r['ticks']} ticks after {r['warmup']} warm-up, "
              f"{r['held_ticks']} held)")
    by_n = {r["n"]: r["tick"]["median_ms"] for r in results}
    summary = {}
    if 100 in by_n and 10000 in by_n:
        summary["tick_10000_over_100"] = by_n[10000] / by_n[100]
    if 1000 in by_n:
        summary["tick_1000_ms"] = by_n[1000]
        summary["tick_cpu_1000_ms"] = next(r["tick_cpu"]["median_ms"] for r in results
                                           if r["n"] == 1000)
    if summary:
        print("summary:", {k: round(v, 2) for k, v in summary.items()})
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"machine": platform.platform(), "python": platform.python_version(),
                               "results": results, "summary": summary}, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
