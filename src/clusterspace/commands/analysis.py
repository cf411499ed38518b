"""``clusterspace analyze``: map sensor-noise amplification over a cluster's shape space."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from clusterspace.arguments import seed


def _analyze(args: argparse.Namespace) -> int:
    from clusterspace.analysis.noise import Axis, default_axes, noise_map, save_noise_map
    from clusterspace.kinematics.builtins import cluster
    from clusterspace.results.folder import results_folder

    params = {"n": args.n} if args.n is not None else {}
    if args.cluster == "planar" and not params:
        params = {"n": 3}  # as `clusterspace info planar`
    if args.cluster == "line3" or "[" in args.cluster:
        from clusterspace.kinematics import cluster as make_cluster

        cl = make_cluster(args.cluster)  # built-ins and relabelled clusters
    else:
        cl = cluster(args.cluster, **params)
    if args.compare or args.passage:
        return _compare(args, cl)
    dx, dy = default_axes(cl) if (args.x is None or args.y is None) else (None, None)
    x = Axis.parse(args.x, cl) if args.x else dx
    y = Axis.parse(args.y, cl) if args.y else dy
    if args.samples < 2:
        raise ValueError(f"--samples: expected at least 2, got {args.samples}")
    # Check the output folder before the (long) computation, and write it atomically.
    with results_folder(args.out, args.force, label="--out", tool="clusterspace analyze") as tmp:
        nm = noise_map(cl, x, y, gps_sigma=args.gps_sigma,
                       compass_sigma=math.radians(args.compass_sigma),
                       samples=args.samples, seed=args.seed)
        written = save_noise_map(nm, tmp)
    paths = {key: Path(args.out) / p.name for key, p in written.items()}
    finite = nm.condition[nm.condition < 1e3]
    print(f"{cl.name}: {len(nm.x_values)} x {len(nm.y_values)} grid over {x.name} and {y.name}, "
          f"{args.samples} draws per point (seed {args.seed})")
    for k, v in enumerate(nm.cluster_vars):
        unit = nm.units[k]
        scale = math.degrees(1) if unit == "rad" else 1.0
        lo, hi = nm.std_monte_carlo[..., k].min() * scale, nm.std_monte_carlo[..., k].max() * scale
        print(f"  std({v}) Monte Carlo: {lo:.3g} .. {hi:.3g} {'deg' if unit == 'rad' else unit}")
    if finite.size:
        print(f"  condition: {nm.condition.min():.3g} .. {nm.condition.max():.3g}")
    for key, p in paths.items():
        print(f"wrote {key}: {p}")
    return 0


def _compare(args: argparse.Namespace, cl) -> int:
    """``--compare`` / ``--passage``: condition maps side by side and the passage table."""
    import numpy as np

    from clusterspace.analysis.conditioning import (
        compare_axes,
        condition_maps,
        save_condition_maps,
    )
    from clusterspace.analysis.noise import Axis
    from clusterspace.analysis.passage import load_passage, passage_row, write_passage
    from clusterspace.kinematics import cluster as make_cluster
    from clusterspace.results.folder import results_folder

    others = [make_cluster(name.strip()) for name in (args.compare or "").split(",")
              if name.strip()]
    passage = load_passage(args.passage) if args.passage else None  # errors before any work
    clusters = [cl.name] + [o.name for o in others]
    if passage is not None:
        from clusterspace.scenario.schema import with_cluster

        for name in clusters:  # a parameterization the scenario cannot run: before any work
            with_cluster(passage, name)
    dx, dy = compare_axes(cl) if (args.x is None or args.y is None) else (None, None)
    x = Axis.parse(args.x, cl) if args.x else dx
    y = Axis.parse(args.y, cl) if args.y else dy
    with results_folder(args.out, args.force, label="--out", tool="clusterspace analyze") as tmp:
        written = {}
        if others:
            cm = condition_maps(cl, others, x, y)
            written.update(save_condition_maps(cm, tmp, cl))
            print(f"condition over {len(cm.x_values)} x {len(cm.y_values)} robot poses "
                  f"(grid over {cl.name}'s {x.name} and {y.name}):")
            for name in cm.clusters:
                c = cm.condition[name]
                fin = c[np.isfinite(c)]
                print(f"  {name}: {fin.min():.3g} .. {fin.max():.3g}, "
                      f"{int((~np.isfinite(c)).sum())} singular points")
        if passage is not None:
            from clusterspace.sim.runner import simulate

            rows = []
            for name in clusters:  # the same scenario on each parameterization, in the loop
                run_sc = with_cluster(passage, name)
                rows.append(passage_row(run_sc, *simulate(run_sc)))
            written.update({f"passage {k}": p
                            for k, p in write_passage(passage, rows, tmp).items()})
            print((Path(tmp) / "passage.md").read_text().rstrip())
    for key, p in written.items():
        print(f"wrote {key}: {Path(args.out) / p.name}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``analyze`` subcommand."""
    p = sub.add_parser(
        "analyze",
        help="map how sensor noise is amplified across a cluster's shape space",
        description="Propagate robot-space sensor noise (GPS per axis, compass) into the "
        "cluster-space estimate over a grid of two shape variables, to first order through J "
        "(Sigma_C = J Sigma_R J^T) and by seeded Monte Carlo; write noise_map.png/.csv/.json.",
    )
    p.add_argument("cluster", metavar="CLUSTER",
                   help="built-in cluster name (e.g. triangle3, line3), or NAME[perm]")
    p.add_argument("--out", required=True, help="results folder (written when complete)")
    p.add_argument("--force", action="store_true",
                   help="replace an earlier results folder (never a file or a folder "
                        "clusterspace did not write)")
    p.add_argument("--x", default=None, metavar="NAME:LO:HI:NUM",
                   help="first axis (angles in deg; NAME may be a ratio like q/p)")
    p.add_argument("--y", default=None, metavar="NAME:LO:HI:NUM", help="second axis")
    p.add_argument("--gps-sigma", type=float, default=0.81,
                   help="GPS standard deviation per axis, m (default 0.81: 0.95 m CEP)")
    p.add_argument("--compass-sigma", type=float, default=5.0,
                   help="compass standard deviation, deg (default 5)")
    p.add_argument("--samples", type=int, default=2000, help="Monte Carlo draws per point")
    p.add_argument("--seed", type=seed, default=0, help="random seed")
    p.add_argument("-n", type=int, default=None, help="number of robots (planar only; default 3)")
    p.add_argument("--compare", default=None, metavar="CLUSTER[,CLUSTER]",
                   help="instead of the noise map: condition maps of CLUSTER and these "
                        "clusters at the same robot poses, side by side "
                        "(condition_compare.png/.csv/.json), e.g. triangle3_redundant")
    p.add_argument("--passage", default=None, metavar="NAME|FILE",
                   help="also run this scenario (bundled name or TOML file; its desired "
                        "motion a robot_path, e.g. triangle-through-singularity) through the "
                        "servo loop once on CLUSTER and once on each --compare cluster, and "
                        "write one table: tracking error per variable, peak robot commands, "
                        "peak condition number (passage.md/.csv/.json/.png)")
    p.set_defaults(func=_analyze)
