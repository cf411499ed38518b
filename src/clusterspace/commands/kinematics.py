"""``clusterspace info``: describe a cluster (variables, kinds, DOF, singularities)."""

from __future__ import annotations

import argparse


def _info(args: argparse.Namespace) -> int:
    from clusterspace.kinematics.builtins import cluster, cluster_names, cluster_summaries

    if args.name is None:
        for name, summary in cluster_summaries().items():
            print(f"{name:<16} {summary}")
        return 0
    params = {"n": args.n} if args.n is not None else {}
    if args.name == "planar" and not params:
        params = {"n": 3}
    if args.name not in cluster_names():
        raise ValueError(f"unknown cluster {args.name!r}; expected one of {list(cluster_names())}")
    cl = cluster(args.name, **params)
    print(cl.describe())
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``info`` subcommand."""
    p = sub.add_parser(
        "info",
        help="describe a built-in cluster",
        description="Print a cluster's variables, kinds, DOF table and known singularities; "
        "without NAME, list the built-ins.",
    )
    p.add_argument("name", nargs="?", metavar="NAME", help="built-in cluster name")
    p.add_argument("-n", type=int, default=None, help="number of robots (planar only; default 3)")
    p.set_defaults(func=_info)
