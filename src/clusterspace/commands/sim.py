"""``clusterspace run``, ``demo``, ``sweep``, ``compare`` and ``scenarios``."""

from __future__ import annotations

import argparse
import json

from clusterspace.arguments import seed


def _run(args: argparse.Namespace) -> int:
    from clusterspace.sim.runner import run

    scenario = args.scenario
    if args.cluster is not None:  # another parameterization of the same robots
        from clusterspace.scenario.build import as_scenario
        from clusterspace.scenario.schema import with_cluster

        scenario = with_cluster(as_scenario(scenario), args.cluster)
    metrics = run(scenario, args.out, progress=not args.quiet, force=args.force,
                  seed=args.seed)
    if not args.quiet:
        summary = {
            k: {m: v[m] for m in ("mse_true", "mse_estimated") if m in v}
            for k, v in metrics["variables"].items()
        }
        print(json.dumps(summary, indent=1))
    print(f"wrote {args.out}")
    return 0


def _demo(args: argparse.Namespace) -> int:
    from clusterspace.sim.runner import demo

    table, folder = demo(args.out, progress=not args.quiet)
    print(table)
    print(f"outputs in {folder}")
    return 0


def _sweep(args: argparse.Namespace) -> int:
    from clusterspace.results.folder import results_folder
    from clusterspace.sim.sweep import Painter, parse_seeds, parse_set, run_sweep, write_sweep

    seeds = parse_seeds(args.seeds) if args.seeds is not None else None
    sets = [parse_set(s) for s in args.set]
    from clusterspace.scenario.build import as_scenario
    from clusterspace.sim.sweep import sweep_points

    sc = as_scenario(args.scenario)
    sweep_points(sc, sets)  # a bad --set fails before anything is written or run
    if args.engine == "ray":  # no cluster to run on fails before anything is written
        from clusterspace.sim.ray_engine import resolve_address

        resolve_address(args.ray_address)
    # the plots' process, started now: it imports their libraries while the runs start
    painter = Painter.start()
    try:
        with results_folder(args.out, args.force, label="--out",
                            tool="clusterspace sweep") as tmp:
            result = run_sweep(sc, seeds, sets, workers=args.workers, progress=not args.quiet,
                               engine=args.engine, ray_address=args.ray_address)
            write_sweep(result, tmp, painter=painter)
    finally:
        if painter is not None:
            painter.close()
    failed = sum(1 for r in result.rows if r["error"])
    rate = len(result.rows) / result.wall_s if result.wall_s > 0 else float("inf")
    print(f"{len(result.rows)} runs ({failed} failed) in {result.wall_s:.1f} s "
          f"({rate:.1f} runs/s on {result.workers} worker(s), {result.engine} engine"
          f"{' on the Ray cluster at ' + result.ray_address if result.ray_address else ''}); "
          f"wrote {args.out}")
    return 1 if failed else 0


def _compare(args: argparse.Namespace) -> int:
    from clusterspace.results.folder import results_folder
    from clusterspace.scenario.build import as_scenario
    from clusterspace.sim.compare import compare, markdown_table, parse_laws, parse_step, with_law

    laws = parse_laws(args.laws)
    step = parse_step(args.step) if args.step is not None else None
    sc = as_scenario(args.scenario)
    for law in laws:  # a law the scenario cannot run fails before anything is written
        with_law(sc, law)
    with results_folder(args.out, args.force, label="--out", tool="clusterspace compare") as tmp:
        from clusterspace.sim.compare import write_comparison

        result = compare(sc, laws, step=step, step_time=args.step_time,
                         step_duration=args.step_duration, duration=args.duration,
                         progress=not args.quiet)
        write_comparison(result, tmp)
    print(markdown_table(result))
    print(f"wrote {args.out}")
    return 0


def _list(args: argparse.Namespace) -> int:
    from clusterspace.scenario.schema import bundled_scenarios, load_scenario

    for name in bundled_scenarios():
        print(f"{name:<18} {load_scenario(name).description}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``run``, ``demo``, ``sweep`` and ``scenarios`` subcommands."""
    p = sub.add_parser(
        "run",
        help="simulate a scenario and write its results folder",
        description="Simulate SCENARIO (a TOML file or a bundled name: see 'clusterspace "
        "scenarios') and write scenario.json, timeseries.csv, log.mcap (Foxglove), "
        "overhead.png (3-D clusters: paths3d.png), history.png, obstacles.png (scenarios with "
        "obstacles) and metrics.json "
        "into OUT. The folder appears only when complete.",
    )
    p.add_argument("scenario", metavar="SCENARIO", help="TOML file or bundled scenario name")
    p.add_argument("--out", required=True, metavar="DIR", help="results folder")
    p.add_argument("--force", action="store_true",
                   help="replace an earlier results folder (never a file or a folder "
                        "clusterspace did not write)")
    p.add_argument("--seed", type=seed, default=None, help="override the scenario's seed")
    p.add_argument("--cluster", default=None, metavar="NAME",
                   help="run on another cluster definition of the same robots (e.g. "
                        "triangle3_redundant for a triangle3 scenario whose desired motion "
                        "is a robot_path); the scenario is validated again")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar or summary")
    p.set_defaults(func=_run)

    p = sub.add_parser(
        "demo",
        help="rerun the paper's Fig. 7 experiment, raw and tuned, against its numbers",
        description="Run paper-fig7 (raw GPS/compass, P control, as the paper) and "
        "paper-fig7-tuned (fused estimator, PD + feed-forward) and print their mean square "
        "errors beside the paper's published figures.",
    )
    p.add_argument("--out", default="out/demo", metavar="DIR",
                   help="folder for both runs' results (default ./out/demo; an earlier demo's "
                        "folder is replaced, any other non-empty folder is refused)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_demo)

    p = sub.add_parser(
        "sweep",
        help="run a scenario over many seeds and a grid of parameter values",
        description="Simulate SCENARIO once per seed and grid point (every combination of "
        "the --set lists) on worker processes, and write runs.csv (one row a run: seed, "
        "swept values, every metric; runs.parquet too with pyarrow), summary.json (mean, "
        "std and quantiles per grid point), sweep.png and distributions.png into OUT. The "
        "folder appears only when complete. Exit status 1 if any run failed (its error is "
        "in runs.csv).",
    )
    p.add_argument("scenario", metavar="SCENARIO", help="TOML file or bundled scenario name")
    p.add_argument("--out", required=True, metavar="DIR", help="results folder")
    p.add_argument("--seeds", default=None, metavar="SEEDS",
                   help="'A:B' (A to B-1), 'A:B:STEP' or '1,5,9' (default: the scenario's "
                        "seed)")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=V1,V2,...",
                   help="sweep a scenario field (dotted path, values as in TOML), e.g. "
                        "controller.kp.p=0.25,0.5,1; several make a grid")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="worker processes (default: one per core; 1: in this process; "
                        "--engine ray: tasks in flight, default the cluster's CPUs)")
    p.add_argument("--engine", choices=("auto", "batched", "per-run", "ray"), default="auto",
                   help="auto (default): the batched engine where it supports the scenario, "
                        "else one simulate a run; batched: refuse what it does not support; "
                        "per-run: one simulate a run; ray: auto's chunks as tasks on a running "
                        "Ray cluster (--ray-address), the same rows")
    p.add_argument("--ray-address", default=None, metavar="HOST:PORT",
                   help="the Ray cluster of --engine ray (default: $RAY_ADDRESS; neither is "
                        "an error: a sweep never starts a cluster). Needs the 'ray' extra")
    p.add_argument("--force", action="store_true",
                   help="replace an earlier results folder (never a file or a folder "
                        "clusterspace did not write)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_sweep)

    p = sub.add_parser(
        "compare",
        help="run several control laws on one scenario and seed, and compare them",
        description="Run SCENARIO once per law (velocity: the velocity-level law its gains "
        "make, on the robots' own velocity loops; jacobian_transpose, partitioned: the force "
        "laws, which need a [dynamics] section), then a decoupling experiment per law (a step "
        "in one cluster variable's setpoint, against the same run without it), and write "
        "compare.csv, compare.md, compare.json (one table: tracking error per variable, peak "
        "actuator commands, energy, decoupling) and compare.png into OUT. The folder appears "
        "only when complete.",
    )
    p.add_argument("scenario", metavar="SCENARIO", help="TOML file or bundled scenario name")
    p.add_argument("--laws", default="velocity,jacobian_transpose,partitioned",
                   metavar="LAWS", help="comma-separated laws (default: all three)")
    p.add_argument("--out", required=True, metavar="DIR", help="results folder")
    p.add_argument("--step", default=None, metavar="VAR=SIZE",
                   help="the decoupling step, in the file's units (m or deg), e.g. d=1 "
                        "(default: the first shape length, by a fifth of its initial value)")
    p.add_argument("--step-time", type=float, default=15.0, metavar="S",
                   help="when the step comes, s (default 15)")
    p.add_argument("--step-duration", type=float, default=40.0, metavar="S",
                   help="how long the decoupling experiment runs after the step, s "
                        "(default 40)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="run the scenario for this long instead of its duration, s")
    p.add_argument("--force", action="store_true",
                   help="replace an earlier results folder (never a file or a folder "
                        "clusterspace did not write)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=_compare)

    p = sub.add_parser("scenarios", help="list the bundled scenarios")
    p.set_defaults(func=_list)


