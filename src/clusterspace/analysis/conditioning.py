"""Condition maps of two parameterizations of the same robots, side by side.

:func:`condition_maps` takes a grid over a *reference* cluster's shape variables (the axes of
``clusterspace analyze``), turns every grid point into robot poses with the reference's INVKIN
and evaluates every cluster's ``condition`` at those same robots (``other.condition(
other.forward(R))``). The maps therefore compare parameterizations of identical
configurations: for ``triangle3`` and ``triangle3_redundant`` the 2-norm condition number of
the square J^-1 and of the 12 x 9 weighted pseudo-inverse (``sigma_max / sigma_min`` of J with
unit weights).
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from clusterspace.analysis.noise import Axis, _display, default_base
from clusterspace.kinematics.cluster import Cluster

__all__ = ["ConditionMaps", "compare_axes", "condition_maps", "save_condition_maps"]


@dataclass
class ConditionMaps:
    """``condition[name]`` has shape ``(ny, nx)``; ``inf`` where singular."""

    reference: str
    clusters: tuple[str, ...]
    x: Axis
    y: Axis
    x_values: NDArray
    y_values: NDArray
    x_display: NDArray
    y_display: NDArray
    condition: dict[str, NDArray]


def compare_axes(reference: Cluster) -> tuple[Axis, Axis]:
    """The default grid of ``analyze --compare``: for ``triangle3`` beta 90..270 deg by
    q/p 0.2..2, through its singular point (q = p, beta = 180 deg) exactly."""
    if reference.name == "triangle3":
        return (Axis("beta", math.radians(90), math.radians(270), 37),
                Axis("q/p", 0.2, 2.0, 19))
    from clusterspace.analysis.noise import default_axes

    return default_axes(reference)


def condition_maps(reference: Cluster, others: Sequence[Cluster], x: Axis, y: Axis
                   ) -> ConditionMaps:
    """Condition numbers of ``reference`` and ``others`` at the robot poses of a grid over
    ``reference``'s variables (from :func:`~clusterspace.analysis.noise.default_base`)."""
    C0 = default_base(reference)
    xs, ys = x.values(), y.values()
    allc = (reference, *others)
    cond = {cl.name: np.empty((len(ys), len(xs))) for cl in allc}
    for j, yv in enumerate(ys):
        for i, xv in enumerate(xs):
            C = C0.copy()
            y.apply(reference, C, yv)
            x.apply(reference, C, xv)
            R = reference.inverse(C)
            cond[reference.name][j, i] = reference.condition(C)
            for cl in others:
                cond[cl.name][j, i] = cl.condition(cl.forward(R))
    names, units = reference.cluster_vars, reference.units
    return ConditionMaps(
        reference.name, tuple(cl.name for cl in allc), x, y, xs, ys,
        np.array([_display(x, v, names, units) for v in xs]),
        np.array([_display(y, v, names, units) for v in ys]), cond)


def _label(axis: Axis, reference_units: dict[str, str]) -> str:
    if "/" in axis.name:
        return axis.name
    return f"{axis.name} [{'deg' if reference_units[axis.name] == 'rad' else 'm'}]"


def save_condition_maps(cm: ConditionMaps, out_dir: str | Path, reference: Cluster,
                        clip: float = 1e4) -> dict[str, Path]:
    """Write ``condition_compare.png`` (one panel per cluster, one log colour scale clipped at
    ``clip``; red crosses mark cells singular or beyond ``clip``), ``.csv`` and ``.json``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    paths = {k: out / f"condition_compare.{k}" for k in ("png", "csv", "json")}
    units = dict(zip(reference.cluster_vars, reference.units, strict=True))
    xe = _edges(cm.x_display)
    ye = _edges(cm.y_display)
    fig, axes = plt.subplots(1, len(cm.clusters), figsize=(5.2 * len(cm.clusters), 4.4),
                             squeeze=False)
    hi = math.log10(clip)
    im = None
    for ax, name in zip(axes[0], cm.clusters, strict=True):
        c = cm.condition[name]
        lc = np.log10(np.minimum(np.where(np.isfinite(c), c, clip), clip))
        im = ax.pcolormesh(xe, ye, lc, vmin=0.0, vmax=hi, cmap="viridis", shading="flat")
        over = ~np.isfinite(c) | (c >= clip)
        if over.any():
            jj, ii = np.nonzero(over)
            ax.plot(cm.x_display[ii], cm.y_display[jj], "rx", ms=7, mew=1.5,
                    label="singular or beyond the clip")
            ax.legend(loc="upper right", fontsize=7)
        fin = c[np.isfinite(c)]
        worst = "inf" if not np.isfinite(c).all() else f"{fin.max():.3g}"
        ax.set_title(f"{name}: cond {fin.min():.3g} .. {worst}", fontsize=10)
        ax.set_xlabel(_label(cm.x, units))
        ax.set_ylabel(_label(cm.y, units))
    fig.colorbar(im, ax=axes[0].tolist(), extend="max",
                 label=f"log10 cond (clipped at {clip:.0e})")
    fig.suptitle(f"conditioning at the same robot poses (grid over {cm.reference})", fontsize=11)
    fig.savefig(paths["png"], dpi=110)
    plt.close(fig)
    with paths["csv"].open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow([cm.x.name, cm.y.name, *(f"cond_{n}" for n in cm.clusters)])
        for j, yv in enumerate(cm.y_display):
            for i, xv in enumerate(cm.x_display):
                w.writerow([float(xv), float(yv),
                            *(float(cm.condition[n][j, i]) for n in cm.clusters)])
    paths["json"].write_text(json.dumps({
        "reference": cm.reference, "clusters": list(cm.clusters),
        "x": {"name": cm.x.name, "values": cm.x_display.tolist()},
        "y": {"name": cm.y.name, "values": cm.y_display.tolist()},
        "condition": {n: [[float(v) if math.isfinite(v) else None for v in row]
                          for row in cm.condition[n]] for n in cm.clusters},
        "max_finite": {n: float(cm.condition[n][np.isfinite(cm.condition[n])].max())
                       for n in cm.clusters},
        "singular_points": {n: int((~np.isfinite(cm.condition[n])).sum()) for n in cm.clusters},
    }, indent=1, allow_nan=False))
    return paths


def _edges(v: NDArray) -> NDArray:
    v = np.asarray(v, dtype=float)
    if v.size == 1:
        return np.array([v[0] - 0.5, v[0] + 0.5])
    mid = (v[1:] + v[:-1]) / 2
    return np.concatenate([[2 * v[0] - mid[0]], mid, [2 * v[-1] - mid[-1]]])
