"""``clusterspace info``: describe a cluster (variables, kinds, DOF, singularities)."""

from __future__ import annotations

import argparse
from typing import Any


def _info(args: argparse.Namespace) -> int:
    from clusterspace.kinematics.builtins import cluster, cluster_names, cluster_summaries

    if args.name is None:
        for name, summary in cluster_summaries().items():
            print(f"{name:<16} {summary}")
        return 0
    params = {"n": args.n} if args.n is not None else {}
    if args.name in ("planar", "spatial") and not params:
        params = {"n": 3}
    if args.name == "composite":
        import json

        try:
            params = {"parts": json.loads(args.parts or "[3, 3]")}
        except ValueError:
            raise ValueError(f"--parts: expected a JSON list such as [[2, 2], [2, 2]], got "
                             f"{args.parts!r}") from None
    if args.name not in cluster_names():
        raise ValueError(f"unknown cluster {args.name!r}; expected one of {list(cluster_names())}")
    cl = cluster(args.name, **params)
    print(cl.describe())
    print()
    print("\n".join(table_i_comparison(cl)))
    return 0


def table_i_comparison(cl: Any) -> list[str]:
    """Lines setting a cluster's DOF counts and variables against the paper's Table I.

    Parameters
    ----------
    cl : Cluster
        Any cluster.

    Returns
    -------
    list of str
        The matching row of Table I (same n, m, p, r) with its variable names beside the
        cluster's, kind by kind, and whether the counts agree; without a matching row, the
        general formula (Eq. 4-5) that gives the counts.
    """
    from clusterspace.kinematics.dof import KINDS, TABLE_I

    rows = [r for r in TABLE_I if (r.n, r.m, r.p, r.r) == (cl.n, cl.m, cl.p, cl.r)]
    if not rows:
        d = cl.dof
        return [f"paper Table I: no row for n = {cl.n} robots with m = {cl.m} (p = {cl.p}, "
                f"r = {cl.r}); the general row (Eq. 4-5): orientation {d.orientation}, "
                f"shape p (n - 1) - o = {cl.p} * {cl.n - 1} - {d.orientation} = {d.shape}"]
    row = rows[0]
    out = [f"paper Table I: {row.cluster_type} (n = {row.n}, m = {row.m}):"]
    ours = {k: [v.name for v in cl.cluster_variables if v.kind == k] for k in KINDS}
    agree = True
    for k in KINDS:
        paper = getattr(row, k)
        agree = agree and len(paper) == len(ours[k])
        out.append(f"  {k:<11} {len(paper)}: paper ({', '.join(paper)}); "
                   f"here ({', '.join(ours[k])})")
    if getattr(cl, "redundant", False):
        extra = {k: len(ours[k]) - getattr(cl.dof, k) for k in KINDS if len(ours[k]) !=
                 getattr(cl.dof, k)}
        out.append("  DOF agree with Table I; redundant: " + ", ".join(
            f"{k} by {len(ours[k])} variables for {getattr(cl.dof, k)} DOF" for k in extra))
        return out
    out.append("  counts agree with Table I" if agree else "  counts DIFFER from Table I")
    return out


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``info`` subcommand."""
    p = sub.add_parser(
        "info",
        help="describe a built-in cluster",
        description="Print a cluster's variables, kinds, DOF table and known singularities; "
        "without NAME, list the built-ins.",
    )
    p.add_argument("name", nargs="?", metavar="NAME", help="built-in cluster name")
    p.add_argument("-n", type=int, default=None,
                   help="number of robots (planar and spatial only; default 3)")
    p.add_argument("--parts", default=None, metavar="TREE",
                   help='composite only: the tree as JSON, e.g. "[[2, 2], [2, 2], [2, 2]]" '
                        '(default [3, 3])')
    p.set_defaults(func=_info)
