"""The figures of a results folder (PNG, matplotlib's Agg backend).

``overhead.png``
    the paper's Fig. 6/7 overhead view: every robot's true path and its position estimates, the
    true and desired centroid path, the obstacles, and the formation (cluster shape with each
    robot's heading) at snapshots, each snapshot coloured by its time and labelled with it next
    to the centroid.
``history.png``
    each controlled variable against time: estimated, true and desired (angles in degrees, in
    the scenario's heading convention).
``paths3d.png``
    3-D clusters, instead of ``overhead.png``: a perspective view of every robot's true path,
    the true and desired centroid paths and the formation (with each robot's forward axis) at
    snapshots, beside its top (x-y) and side (x-z) projections (:func:`spatial_figure`).
``obstacles.png``
    scenarios with obstacles: the obstacles, robot paths and footprints to scale at snapshots.
``demo/history.png``
    the demo's comparison: the faithful and the tuned run side by side, one row per variable,
    both columns on the same y-scale.

One colour per robot everywhere (:data:`ROBOT_COLORS`: robot ``i`` is ``ROBOT_COLORS[i - 1]``);
the cluster's own series (centroid, estimated / true / desired variables) use colours no robot
uses. Time labels are placed by :func:`place_labels`: next to their anchor, never on top of
each other, avoiding the plotted robots and arrows where there is room, and left out when no
free place exists (at most one label per snapshot). Every plotted series has a legend entry
(:func:`legend_with_every_series`).
"""

from __future__ import annotations

import csv
import itertools
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "DESIRED_COLOR",
    "ESTIMATED_COLOR",
    "ROBOT_COLORS",
    "TRUE_COLOR",
    "comparison_history_figure",
    "footprint_figure",
    "history_figure",
    "legend_with_every_series",
    "overhead_figure",
    "place_labels",
    "plot_overhead",
    "read_results",
    "robot_color",
    "snapshot_indices",
    "spatial_figure",
    "write_comparison_history",
    "write_plots",
    "write_run_plots",
]

#: Robot ``i`` (1-based) is drawn in ``ROBOT_COLORS[(i - 1) % len(ROBOT_COLORS)]`` in every figure.
ROBOT_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown",
                "tab:olive", "tab:cyan")
#: The cluster's true state (centroid path, true variables).
TRUE_COLOR = "black"
#: The cluster's estimated state.
ESTIMATED_COLOR = "0.6"
#: The desired cluster state.
DESIRED_COLOR = "#c51b7d"
#: Obstacles.
OBSTACLE_COLOR = "0.55"
#: Snapshot times (formation outlines and their time labels).
SNAPSHOT_CMAP = "viridis"
DPI = 110


def robot_color(i: int) -> str:
    """The colour of robot ``i`` (0-based index) in every figure."""
    return ROBOT_COLORS[i % len(ROBOT_COLORS)]


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


# ------------------------------------------------------------------------------ helpers
def snapshot_indices(
    t: NDArray, R: NDArray, n: int, target: int = 8, min_step: float = 0.0
) -> list[tuple[int, int]]:
    """Ticks at which to draw the formation: spaced by how far the robots moved.

    Walking through the run, a new snapshot is taken once some robot is ``step`` away from
    where it was at the last snapshot (``step`` is the smallest value, at least ``min_step``,
    that gives at most ``target`` snapshots). A formation that stops moving therefore gets no
    pile of snapshots at one place: its last snapshot stands for the rest of the run.

    Parameters
    ----------
    t : ndarray, shape (K,)
        Times.
    R : ndarray, shape (K, 3 n)
        Robot poses ``x, y, theta`` per robot (rows with NaN are skipped).
    n : int
        Number of robots.
    target : int
        Largest number of snapshots.
    min_step : float
        Smallest displacement (m) that counts as motion (jitter below it never triggers one).

    Returns
    -------
    list of (int, int)
        ``(first, last)`` tick index per snapshot: the formation drawn is the one at
        ``t[first]``, and no robot moved ``min_step`` or more from it until ``t[last]``.
    """
    R = np.asarray(R, dtype=float)
    ok = np.flatnonzero(np.isfinite(R).all(axis=1))
    if len(ok) == 0 or target < 1:
        return []
    if len(ok) > 2000:  # a long run: candidate ticks on a grid of at most ~2000
        ok = np.unique(np.r_[ok[:: math.ceil(len(ok) / 2000)], ok[-1]])
    P = R[ok].reshape(len(ok), n, 3)[:, :, :2]

    last = len(P) - 1

    def walk(step: float) -> list[int]:
        picks = [0]
        while len(picks) <= target + 1:  # beyond that the count is all the caller needs
            k = picks[-1]
            moved = np.flatnonzero(np.hypot(*np.moveaxis(P[k + 1:] - P[k], -1, 0)).max(axis=1)
                                   >= step)
            if not len(moved):
                break
            picks.append(k + 1 + int(moved[0]))
        # the end pose gets its own snapshot unless it is close to the last one drawn
        if picks[-1] != last and np.hypot(*(P[last] - P[picks[-1]]).T).max() >= min_step:
            picks.append(last)
        return picks

    spread = float(np.hypot(*(P - P[0]).reshape(-1, 2).T).max())
    lo, hi = max(min_step, 1e-9), max(spread, min_step, 1e-9) * 1.01
    if len(walk(lo)) > target:
        for _ in range(40):  # bisection on the step: the count falls as the step grows
            mid = 0.5 * (lo + hi)
            if len(walk(mid)) > target:
                lo = mid
            else:
                hi = mid
        picks = walk(hi)
    else:
        picks = walk(lo)
    out = []
    for k in picks:  # how long the formation stayed (within min_step) where it was drawn
        moved = np.flatnonzero(np.hypot(*np.moveaxis(P[k:] - P[k], -1, 0)).max(axis=1)
                               >= max(min_step, 1e-9))
        out.append((int(ok[k]), int(ok[k + int(moved[0]) - 1]) if len(moved) else int(ok[last])))
    return out


def _time_text(t: NDArray, first: int, last: int) -> str:
    """``"12 s"``, or ``"0-10 s"`` when the formation stood for 5 % of the run or longer."""
    a, b = float(t[first]), float(t[last])
    still = (b - a) >= 0.05 * (float(t[-1]) - float(t[0])) and round(a) != round(b)
    return f"{a:.0f}-{b:.0f} s" if still else f"{a:.0f} s"


def _overlaps(a: Any, b: Any, pad: float = 1.0) -> bool:
    return not (a.x1 + pad <= b.x0 or b.x1 + pad <= a.x0 or a.y1 + pad <= b.y0
                or b.y1 + pad <= a.y0)


def place_labels(
    ax: Any,
    anchors: NDArray,
    texts: Sequence[str],
    colors: Sequence[Any],
    avoid: NDArray | None = None,
    avoid_weight: NDArray | None = None,
    fontsize: float = 7.0,
) -> list[Any]:
    """Label points without collisions; returns one Text (or None when left out) per anchor.

    Each label goes at the free place nearest its anchor (candidates on rings around it, in
    display coordinates) that overlaps no label placed before it and stays inside the axes;
    among equally near places the one covering the least weight of ``avoid`` points wins.
    A label placed away from its anchor gets a thin leader line to it. When no candidate is
    free the label is left out. Call it once the axes limits and the figure layout are final
    (it measures text in display coordinates).

    Parameters
    ----------
    ax : matplotlib.axes.Axes
    anchors : ndarray, shape (M, 2), or sequence of M arrays of shape (m, 2)
        Data coordinates of the point each label belongs to; or, per label, points in order
        of preference that all identify it (say the centroid first, then points on the
        formation's outline): a farther-down point is used only when the preferred ones
        have no free place near them.
    texts : sequence of str
    colors : sequence of colour
        Text and leader colour per label.
    avoid : ndarray, shape (P, 2), optional
        Data points the labels should not cover (robots, arrows, paths).
    avoid_weight : ndarray, shape (P,), optional
        How much covering each avoid point costs (default 1).
    fontsize : float

    Returns
    -------
    list of matplotlib.text.Annotation or None
    """
    fig = ax.figure
    renderer = fig.canvas.get_renderer()
    box = ax.get_window_extent(renderer)
    if avoid is None or len(avoid) == 0:
        A, W = np.zeros((0, 2)), np.zeros(0)
    else:
        A = ax.transData.transform(np.asarray(avoid, dtype=float))
        W = np.ones(len(A)) if avoid_weight is None else np.asarray(avoid_weight, dtype=float)
    pt = fig.dpi / 72.0  # pixels per point
    # rings of candidate offsets (points) around the anchor (never on it: it stays visible)
    offs = []
    for r in (7.0, 14.0, 22.0, 32.0, 44.0):
        m = 8 if r < 20 else 16
        offs += [(r * math.cos(2 * math.pi * a / m), r * math.sin(2 * math.pi * a / m))
                 for a in range(m)]
    O = np.asarray(offs)
    hx = np.where(np.abs(O[:, 0]) < 1e-9, 0.5, np.where(O[:, 0] > 0, 0.0, 1.0))
    hy = np.where(np.abs(O[:, 1]) < 1e-9, 0.5, np.where(O[:, 1] > 0, 0.0, 1.0))
    placed = np.zeros((0, 4))
    out: list[Any] = []
    pad = 0.05 * fontsize * pt + 1.0  # the label's background box, and a pixel to spare
    if isinstance(anchors, np.ndarray) and anchors.ndim == 2:
        anchors = [a[None, :] for a in anchors]
    anchors = [np.asarray(a, dtype=float).reshape(-1, 2) for a in anchors]
    disp = [ax.transData.transform(a) for a in anchors]
    owner = np.concatenate([np.full(len(a), i) for i, a in enumerate(anchors)]) \
        if anchors else np.zeros(0, int)
    every = np.vstack(disp) if anchors else np.zeros((0, 2))
    for li, (choices, text, col) in enumerate(zip(anchors, texts, colors, strict=True)):
        probe = ax.text(*choices[0], text, fontsize=fontsize)
        ext = probe.get_window_extent(renderer)
        probe.remove()
        w, h = ext.width + 2 * pad, ext.height + 2 * pad
        D = disp[li]
        # an anchor other labels' anchors crowd around would not say which snapshot is meant
        rivals = every[owner != li]
        crowd = (np.hypot(*(D[:, None, :] - rivals[None, :, :]).transpose(2, 0, 1)) < 12.0
                 ).sum(axis=1) if len(rivals) else np.zeros(len(D))
        # every (anchor, offset) pair: anchor-major
        na = len(D)
        Oa = np.tile(O, (na, 1))
        x0 = np.repeat(D[:, 0], len(O)) + Oa[:, 0] * pt - np.tile(hx, na) * ext.width - pad
        y0 = np.repeat(D[:, 1], len(O)) + Oa[:, 1] * pt - np.tile(hy, na) * ext.height - pad
        B = np.c_[x0, y0, x0 + w, y0 + h]
        ok = (B[:, 0] >= box.x0) & (B[:, 2] <= box.x1) & (B[:, 1] >= box.y0) & (B[:, 3] <= box.y1)
        for p in placed:
            ok &= (B[:, 2] <= p[0]) | (p[2] <= B[:, 0]) | (B[:, 3] <= p[1]) | (p[3] <= B[:, 1])
        if not ok.any():
            out.append(None)
            continue
        # nearer is better; each step down the anchor list costs as much as 40 points away
        cost = (np.hypot(Oa[:, 0], Oa[:, 1]) * 0.05 + np.repeat(np.arange(na), len(O)) * 2.0
                + np.repeat(crowd, len(O)) * 4.0)
        if len(A):
            hit = ((A[None, :, 0] >= B[:, None, 0]) & (A[None, :, 0] <= B[:, None, 2])
                   & (A[None, :, 1] >= B[:, None, 1]) & (A[None, :, 1] <= B[:, None, 3]))
            cost = cost + hit.astype(float) @ W
        c = int(np.flatnonzero(ok)[np.argmin(cost[ok])])
        x, y = choices[c // len(O)]
        dx, dy = offs[c % len(O)]
        ha = ("center", "left", "right")[[0.5, 0.0, 1.0].index(hx[c % len(O)])]
        va = ("center", "bottom", "top")[[0.5, 0.0, 1.0].index(hy[c % len(O)])]
        leader = ({"arrowstyle": "-", "color": col, "lw": 0.7, "shrinkA": 0, "shrinkB": 1.5}
                  if math.hypot(dx, dy) > 8 else None)
        ann = ax.annotate(text, (x, y), xytext=(dx, dy), textcoords="offset points", ha=ha,
                          va=va, fontsize=fontsize, color="0.1", arrowprops=leader,
                          bbox={"boxstyle": "square,pad=0.05", "fc": "white", "ec": col,
                                "lw": 0.9, "alpha": 0.85})
        ann.set_in_layout(False)
        placed = np.vstack([placed, B[c]])
        out.append(ann)
    return out


def legend_with_every_series(ax: Any, **kw: Any) -> Any:
    """A legend with one entry per distinct label of the axes' data artists.

    Artists sharing a label share the entry; quivers get an arrow symbol.
    """
    from matplotlib.lines import Line2D
    from matplotlib.quiver import Quiver

    handles, labels = [], []
    for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
        if lab in labels:
            continue
        if isinstance(h, Quiver):
            h = Line2D([], [], color=h.get_facecolor()[0], marker=r"$\rightarrow$",
                       markersize=11, lw=0)
        elif isinstance(h, Line2D) and h.get_linestyle() == "None" and h.get_markersize() < 3:
            # dot clouds: a visible dot in the legend
            h = Line2D([], [], color=h.get_color(), marker=h.get_marker(), markersize=7,
                       lw=0, alpha=0.8)
        handles.append(h)
        labels.append(lab)
    return ax.legend(handles, labels, **kw)


def _draw_obstacles(ax: Any, obstacles: Sequence[Any]) -> None:
    from matplotlib.patches import Circle as CirclePatch
    from matplotlib.patches import Polygon as PolygonPatch

    for ob in obstacles:
        if ob.type == "circle":
            ax.add_patch(CirclePatch(ob.center, ob.radius, color=OBSTACLE_COLOR,
                                     label="obstacle"))
        else:
            ax.add_patch(PolygonPatch(np.asarray(ob.vertices), closed=True,
                                      color=OBSTACLE_COLOR, label="obstacle"))


def _obstacle_points(obstacles: Sequence[Any]) -> NDArray:
    pts = []
    for ob in obstacles:
        if ob.type == "circle":
            a = np.linspace(0, 2 * np.pi, 16, endpoint=False)
            pts.append(np.c_[ob.center[0] + ob.radius * np.cos(a),
                             ob.center[1] + ob.radius * np.sin(a)])
        else:
            pts.append(np.asarray(ob.vertices, dtype=float))
    return np.vstack(pts) if pts else np.zeros((0, 2))


def _snapshot_colors(t: NDArray, snaps: list[tuple[int, int]]) -> tuple[list, Any, Any]:
    import matplotlib as mpl

    # the far yellow end of viridis is too light on white: stop at 0.85
    cmap = mpl.colors.ListedColormap(mpl.colormaps[SNAPSHOT_CMAP](np.linspace(0, 0.85, 256)))
    norm = mpl.colors.Normalize(float(t[0]), float(t[-1]) if len(t) > 1 else float(t[0]) + 1)
    cols = [cmap(norm(t[a])) for a, _ in snaps]
    return cols, cmap, norm


def _edge_samples(P: NDArray, per_edge: int = 6) -> NDArray:
    closed = np.vstack([P, P[:1]])
    s = np.linspace(0, 1, per_edge, endpoint=False)
    return np.vstack([a + s[:, None] * (b - a) for a, b in itertools.pairwise(closed)])


def _finite_rows(a: NDArray) -> NDArray:
    return a[np.isfinite(a).all(axis=1)]


def _freeze_layout(fig: Any) -> None:
    """Lay the figure out once and keep it: labels are placed in display coordinates next."""
    fig.canvas.draw()
    fig.set_layout_engine("none")
    for ax in fig.axes:
        ax.set_xlim(ax.get_xlim())
        ax.set_ylim(ax.get_ylim())


def _fit_to_data(fig: Any, ax: Any, extra_w: float, extra_h: float) -> None:
    """Size the figure so an equal-aspect map of the plotted data fills its axes."""
    ax.relim()
    ax.autoscale_view()
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    r = max(y1 - y0, 1e-9) / max(x1 - x0, 1e-9)
    aw = 6.3
    ah = min(max(aw * r, 2.4), 6.5)
    if aw * r > 6.5:
        aw = max(ah / r, 3.5)
    fig.set_size_inches(aw + extra_w, ah + extra_h)


# ----------------------------------------------------------------------------- overhead
def overhead_figure(
    rec: Any,
    cluster: Any,
    *,
    obstacles: Sequence[Any] = (),
    title: str = "",
    shapes: int = 7,
) -> Any:
    """The overhead view (``overhead.png``): paths, estimates, obstacles, snapshots.

    Returns
    -------
    matplotlib.figure.Figure
        With its layout final and time labels placed (``fig.time_labels``: the Text per
        snapshot, None where it was left out).
    """
    if cluster.n > SWARM_MIN_ROBOTS:
        return swarm_overhead_figure(rec, cluster, obstacles=obstacles, title=title,
                                     shapes=shapes)
    plt = _pyplot()
    n = cluster.n
    R = np.asarray(rec.R_true, dtype=float)
    fig, ax = plt.subplots(figsize=(9.0, 6.2), dpi=DPI, layout="constrained")
    _draw_obstacles(ax, obstacles)
    for i in range(n):
        ax.plot(rec.R_hat[:, 3 * i], rec.R_hat[:, 3 * i + 1], ".", color=robot_color(i),
                ms=1.5, alpha=0.3, label=f"robot {i + 1} estimated position", zorder=1)
    for i in range(n):
        ax.plot(R[:, 3 * i], R[:, 3 * i + 1], color=robot_color(i), lw=1.3,
                label=f"robot {i + 1} true path", zorder=2)
    ix, iy = cluster.index("xc"), cluster.index("yc")
    ax.plot(rec.C_des[:, ix], rec.C_des[:, iy], "--", color=DESIRED_COLOR, lw=1.1,
            label="desired centroid", zorder=3)
    ax.plot(rec.C_true[:, ix], rec.C_true[:, iy], "-", color=TRUE_COLOR, lw=1.0, alpha=0.8,
            label="true centroid", zorder=3)
    ok = _finite_rows(R.reshape(len(R), n, 3)[:, :, :2].reshape(-1, 2))
    extent = float(np.ptp(ok, axis=0).max()) if len(ok) else 1.0
    snaps = snapshot_indices(rec.t, R, n, target=shapes, min_step=0.05 * max(extent, 1.0))
    cols, cmap, norm = _snapshot_colors(rec.t, snaps)
    arrow = 0.06 * max(extent, 5.0)
    avoid, weight, anchors = [], [], []
    for (a, _b), col in zip(snaps, cols, strict=True):
        P = R[a].reshape(n, 3)
        ax.add_patch(plt.Polygon(P[:, :2], closed=True, fill=False, ec=col, lw=1.1,
                                 label="formation at labelled time", zorder=4))
        c = rec.C_true[a, [ix, iy]]
        c = c if np.isfinite(c).all() else P[:, :2].mean(axis=0)
        anchors.append(np.vstack([c, _edge_samples(P[:, :2], 4)[1:]]))
        ax.plot(*c, "o", color=col, ms=3.5, label="centroid at labelled time", zorder=5)
        avoid += [_edge_samples(P[:, :2])]
        weight += [np.full(6 * n, 3.0)]
        for s in (0.0, 0.35, 0.7, 1.0):
            avoid.append(P[:, :2] + s * arrow * np.c_[np.cos(P[:, 2]), np.sin(P[:, 2])])
            weight.append(np.full(n, 10.0))
    for i in range(n):
        P = np.array([R[a, 3 * i: 3 * i + 3] for a, _ in snaps]).reshape(-1, 3)
        ax.quiver(P[:, 0], P[:, 1], arrow * np.cos(P[:, 2]), arrow * np.sin(P[:, 2]),
                  color=robot_color(i), angles="xy", scale_units="xy", scale=1.0,
                  width=0.004, headwidth=4, headlength=5, zorder=6,
                  label=f"robot {i + 1} heading at labelled time")
    for i in range(n):
        pts = _finite_rows(R[:: max(5, len(R) // 400), 3 * i: 3 * i + 2])
        avoid.append(pts)
        weight.append(np.full(len(pts), 1.0))
    ob = _obstacle_points(obstacles)
    avoid.append(ob)
    weight.append(np.full(len(ob), 2.0))
    _fit_to_data(fig, ax, extra_w=3.6, extra_h=1.9)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_title(f"{title}: overhead view of the path" if title else "overhead view")
    ax.grid(True, alpha=0.3)
    legend_with_every_series(ax, fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0),
                             borderaxespad=0.0)
    sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
    cb = fig.colorbar(sm, ax=ax, location="bottom", fraction=0.035, aspect=40, shrink=0.8)
    cb.set_label("snapshot time (s): formation outlines and their time labels")
    _freeze_layout(fig)
    texts = [_time_text(rec.t, a, b) for a, b in snaps]
    fig.time_labels = place_labels(ax, anchors, texts, cols, np.vstack(avoid),
                                   np.concatenate(weight))
    return fig


def history_figure(
    rec: Any, cluster: Any, controlled: Sequence[str], convention: str, title: str
) -> Any:
    """The time history (``history.png``): each controlled variable, estimated/true/desired."""
    if cluster.n > SWARM_MIN_ROBOTS:
        return swarm_history_figure(rec, cluster, controlled, convention, title)
    plt = _pyplot()
    k = len(controlled)
    fig, axes = plt.subplots(k, 1, figsize=(7.5, 1.9 * k + 0.8), sharex=True, squeeze=False,
                             dpi=DPI, layout="constrained")
    for ax, name in zip(axes[:, 0], controlled, strict=True):
        _history_axes(ax, cluster, convention, name, rec.t, rec.C_hat, rec.C_true, rec.C_des)
    legend_with_every_series(axes[0, 0], fontsize=7, loc="lower left",
                             bbox_to_anchor=(0.0, 1.02), ncol=3, borderaxespad=0.0)
    fig.suptitle(f"{title}: controlled variables ({convention} angles)", fontsize=11)
    axes[-1, 0].set_xlabel("t (s)")
    return fig


# ------------------------------------------------------------------------------- swarms
#: Above this many robots the overhead view draws formation snapshots (robots as dots, the
#: cluster frame) instead of every robot's trail, and the history sums the shape up.
SWARM_MIN_ROBOTS = 20
#: Largest number of formation snapshots in a swarm's overhead view.
SWARM_SNAPSHOTS = 4


def swarm_overhead_figure(rec: Any, cluster: Any, *, obstacles: Sequence[Any] = (),
                          title: str = "", shapes: int = 7) -> Any:
    """The overhead view of a swarm: the formation at ``shapes`` evenly spaced times (robots
    as dots, the cluster frame's origin and x axis), the desired and true centroid paths.

    Returns
    -------
    matplotlib.figure.Figure
        As :func:`overhead_figure` (``fig.time_labels``).
    """
    plt = _pyplot()
    n = cluster.n
    R = np.asarray(rec.R_true, dtype=float)
    fig, ax = plt.subplots(figsize=(9.0, 6.2), dpi=DPI, layout="constrained")
    _draw_obstacles(ax, obstacles)
    ix, iy, it = cluster.index("xc"), cluster.index("yc"), cluster.index("thc")
    ax.plot(rec.C_des[:, ix], rec.C_des[:, iy], "--", color=DESIRED_COLOR, lw=1.1,
            label="desired centroid", zorder=3)
    ax.plot(rec.C_true[:, ix], rec.C_true[:, iy], "-", color=TRUE_COLOR, lw=1.0, alpha=0.8,
            label="true centroid", zorder=3)
    ok = np.flatnonzero(np.isfinite(R).all(axis=1))
    shapes = min(shapes, SWARM_SNAPSHOTS)  # each snapshot is n dots: a few stay readable
    picks = np.unique(ok[np.linspace(0, len(ok) - 1, max(1, shapes)).round().astype(int)]) \
        if len(ok) else np.zeros(0, dtype=int)
    snaps = [(int(a), int(a)) for a in picks]
    cols, cmap, norm = _snapshot_colors(rec.t, snaps)
    P_all = R[picks].reshape(len(picks), n, 3)[:, :, :2] if len(picks) else np.zeros((0, n, 2))
    extent = float(np.ptp(P_all.reshape(-1, 2), axis=0).max()) if len(picks) else 1.0
    arrow = 0.08 * max(extent, 5.0)
    dot = float(np.clip(600.0 / n, 1.5, 9.0))
    anchors, avoid, weight = [], [], []
    for (a, _b), col, P in zip(snaps, cols, P_all, strict=True):
        ax.scatter(P[:, 0], P[:, 1], s=dot, color=col, lw=0, zorder=4,
                   label="robots at labelled time")
        c = rec.C_true[a, [ix, iy]]
        th = rec.C_true[a, it]
        if not np.isfinite([*c, th]).all():
            c, th = P.mean(axis=0), 0.0
        ax.plot(*c, "o", color=col, mec="black", mew=0.6, ms=5, zorder=6,
                label="cluster frame origin at labelled time")
        ax.quiver([c[0]], [c[1]], [arrow * np.cos(th)], [arrow * np.sin(th)], color=col,
                  angles="xy", scale_units="xy", scale=1.0, width=0.005, zorder=6,
                  label="cluster frame x axis at labelled time")
        hull = P[np.argsort(np.arctan2(*(P - c).T[::-1]))]
        anchors.append(np.vstack([c, hull[:: max(1, n // 24)]]))
        avoid.append(P)
        weight.append(np.full(n, 2.0))
    ob = _obstacle_points(obstacles)
    avoid.append(ob)
    weight.append(np.full(len(ob), 2.0))
    _fit_to_data(fig, ax, extra_w=3.6, extra_h=1.9)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    head = f"{title}: " if title else ""
    ax.set_title(f"{head}overhead view, {n} robots (formation snapshots)")
    ax.grid(True, alpha=0.3)
    legend_with_every_series(ax, fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0),
                             borderaxespad=0.0)
    sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
    cb = fig.colorbar(sm, ax=ax, location="bottom", fraction=0.035, aspect=40, shrink=0.8)
    cb.set_label("snapshot time (s): robots, cluster frames and their time labels")
    _freeze_layout(fig)
    texts = [_time_text(rec.t, a, b) for a, b in snaps]
    fig.time_labels = place_labels(ax, anchors, texts, cols,
                                   np.vstack(avoid) if avoid else None,
                                   np.concatenate(weight) if weight else None)
    return fig


def _min_robot_distance(R: NDArray, n: int, samples: int = 400) -> tuple[NDArray, NDArray]:
    """Ticks (at most ``samples``, evenly spaced) and the smallest robot-robot distance."""
    from clusterspace.control.avoidance import clearances

    idx = np.unique(np.linspace(0, len(R) - 1, min(samples, len(R))).round().astype(int))
    d = np.array([clearances(R[k], ())[0] if np.isfinite(R[k]).all() else np.nan
                  for k in idx])
    return idx, d


def swarm_history_figure(rec: Any, cluster: Any, controlled: Sequence[str], convention: str,
                         title: str) -> Any:
    """The history of a swarm: each controlled position and orientation variable, the RMS
    error of the controlled relative and shape variables (true and estimated against
    desired), and the smallest distance between any two robots (true poses)."""
    plt = _pyplot()
    kinds = dict(zip(cluster.cluster_vars, cluster.kinds, strict=True))
    single = [v for v in controlled if kinds[v] in ("position", "orientation")]
    groups = [(kind, [cluster.index(v) for v in controlled if kinds[v] == kind])
              for kind in ("relative", "shape")]
    groups = [(kind, idx) for kind, idx in groups if idx]
    k = len(single) + len(groups) + 1
    fig, axes = plt.subplots(k, 1, figsize=(7.5, 1.9 * k + 0.8), sharex=True, squeeze=False,
                             dpi=DPI, layout="constrained")
    for ax, name in zip(axes[:, 0], single, strict=False):
        _history_axes(ax, cluster, convention, name, rec.t, rec.C_hat, rec.C_true, rec.C_des)
    row = len(single)
    for kind, idx in groups:
        ax = axes[row, 0]
        angle = kind == "relative"
        for C, col, lw, lab in ((rec.C_hat, ESTIMATED_COLOR, 0.6, "estimated"),
                                (rec.C_true, TRUE_COLOR, 1.2, "true")):
            e = C[:, idx] - rec.C_des[:, idx]
            if angle:
                e = np.degrees((e + np.pi) % (2 * np.pi) - np.pi)
            ax.plot(rec.t, np.sqrt(np.mean(e**2, axis=1)), color=col, lw=lw, label=lab)
        unit = "deg" if angle else "m"
        ax.set_ylabel(f"{kind} RMS error\n({len(idx)} variables, {unit})")
        ax.grid(True, alpha=0.3)
        row += 1
    ax = axes[row, 0]
    R = np.asarray(rec.R_true, dtype=float)
    idx, dmin = _min_robot_distance(R, cluster.n)
    ax.plot(rec.t[idx], dmin, color=TRUE_COLOR, lw=1.2, label="smallest robot distance (true)")
    ax.set_ylabel("min distance (m)")
    ax.grid(True, alpha=0.3)
    legend_with_every_series(ax, fontsize=7, loc="lower right")
    legend_with_every_series(axes[0, 0], fontsize=7, loc="lower left",
                             bbox_to_anchor=(0.0, 1.02), ncol=3, borderaxespad=0.0)
    fig.suptitle(f"{title}: {cluster.n} robots ({convention} angles)", fontsize=11)
    axes[-1, 0].set_xlabel("t (s)")
    return fig


def _display(cluster: Any, convention: str, j: int, values: NDArray) -> NDArray:
    """A cluster variable for display: degrees in the scenario's convention for angles."""
    if not cluster.angle_mask[j]:
        return values
    rule = cluster.cluster_variables[j].compass
    v = values
    if convention == "compass":
        if rule == "heading":
            v = np.pi / 2 - values
        elif rule == "negate":
            v = -values
    # Unwrap so a heading crossing +-180 deg draws as a continuous line.
    out = np.full_like(v, np.nan)
    ok = np.isfinite(v)
    if ok.any():
        out[ok] = np.degrees(np.unwrap(v[ok]))
    return out


def _history_axes(ax: Any, cluster: Any, convention: str, name: str, t: NDArray,
                  est: NDArray, true: NDArray, des: NDArray) -> None:
    j = cluster.index(name)
    unit = "deg" if cluster.angle_mask[j] else "m"
    ax.plot(t, _display(cluster, convention, j, est[:, j]), color=ESTIMATED_COLOR, lw=0.6,
            label="estimated")
    ax.plot(t, _display(cluster, convention, j, true[:, j]), color=TRUE_COLOR, lw=1.2,
            label="true")
    ax.plot(t, _display(cluster, convention, j, des[:, j]), "--", color=DESIRED_COLOR,
            lw=1.1, label="desired")
    ax.set_ylabel(f"{name} ({unit})")
    ax.grid(True, alpha=0.3)


def footprint_figure(rec: Any, sc: Any, title: str = "", snapshots: int = 9) -> Any:
    """Obstacles, robot paths, and robot footprints to scale at snapshots (``obstacles.png``)."""
    plt = _pyplot()
    from matplotlib.patches import Circle as CirclePatch
    from matplotlib.patches import Polygon as PolygonPatch

    R = np.asarray(rec.R_true, dtype=float)
    n = R.shape[1] // 3
    fig, ax = plt.subplots(figsize=(11, 5.2), dpi=DPI, layout="constrained")
    _draw_obstacles(ax, sc.obstacles)
    for i in range(n):
        ax.plot(R[:, 3 * i], R[:, 3 * i + 1], color=robot_color(i), lw=1.2,
                label=f"robot {i + 1} true path")
    radius = sc.avoidance.robot_radius if sc.avoidance is not None else 0.2
    snaps = snapshot_indices(rec.t, R, n, target=snapshots, min_step=4 * radius)
    cols, _, _ = _snapshot_colors(rec.t, snaps)
    anchors, avoid = [], [_obstacle_points(sc.obstacles)]
    for (a, _b), col in zip(snaps, cols, strict=True):
        P = R[a].reshape(n, 3)[:, :2]
        ax.add_patch(PolygonPatch(P, closed=True, fill=False, ec=col, lw=1.0,
                                  label="formation at labelled time"))
        for i in range(n):
            ax.add_patch(CirclePatch(P[i], radius, color=robot_color(i), alpha=0.8,
                                     label=f"robot {i + 1} footprint at labelled time"))
        anchors.append(np.vstack([P.mean(axis=0), _edge_samples(P, 4)[1:]]))
        avoid += [P, _edge_samples(P)]
    for i in range(n):
        avoid.append(_finite_rows(R[:: max(5, len(R) // 400), 3 * i: 3 * i + 2]))
    _fit_to_data(fig, ax, extra_w=3.8, extra_h=1.0)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    legend_with_every_series(ax, fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0),
                             borderaxespad=0.0)
    ax.set_title(f"{title or sc.name}: footprints to scale (radius {radius:g} m)")
    ax.grid(alpha=0.3)
    _freeze_layout(fig)
    fig.time_labels = place_labels(ax, anchors, [_time_text(rec.t, a, b) for a, b in snaps],
                                   cols, np.vstack(avoid))
    return fig


# ------------------------------------------------------------------------------ writing
def _save(fig: Any, path: Path) -> Path:
    plt = _pyplot()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def write_plots(
    folder: Path,
    rec: Any,
    cluster: Any,
    controlled: tuple[str, ...],
    convention: str,
    title: str,
    shapes: int = 7,
    obstacles: Sequence[Any] = (),
) -> list[Path]:
    """Write ``overhead.png`` (3-D clusters: ``paths3d.png``) and ``history.png`` into
    ``folder``; returns their paths."""
    folder = Path(folder)
    if cluster.p != 2:
        return [_save(spatial_figure(rec, cluster, title=title, shapes=min(shapes, 5)),
                      folder / "paths3d.png"),
                _save(history_figure(rec, cluster, controlled, convention, title),
                      folder / "history.png")]
    return [
        _save(overhead_figure(rec, cluster, obstacles=obstacles, title=title, shapes=shapes),
              folder / "overhead.png"),
        _save(history_figure(rec, cluster, controlled, convention, title),
              folder / "history.png"),
    ]


def plot_overhead(path: Any, rec: Any, sc: Any, title: str = "", snapshots: int = 9) -> None:
    """Write the footprint view (:func:`footprint_figure`) to ``path``."""
    _save(footprint_figure(rec, sc, title, snapshots), Path(path))


def write_run_plots(folder: Path, sc: Any, rec: Any, cluster: Any) -> list[Path]:
    """Every figure of a run's results folder: ``overhead.png``, ``history.png`` and, for a
    scenario with obstacles, ``obstacles.png``."""
    folder = Path(folder)
    paths = write_plots(folder, rec, cluster, sc.controlled, sc.heading_convention, sc.name,
                        obstacles=sc.obstacles)
    if sc.obstacles:
        plot_overhead(folder / "obstacles.png", rec, sc)
        paths.append(folder / "obstacles.png")
    return paths


# --------------------------------------------------------------------------- comparison
def read_results(folder: Path) -> tuple[Any, Any, Any]:
    """A results folder's scenario, cluster and recording, read back from ``scenario.json``
    and ``timeseries.csv`` (what the figures need: times, true and estimated robot poses,
    true, estimated and desired cluster state; the rest is NaN).

    Returns
    -------
    scenario : Scenario
    cluster : Cluster
    rec : Recording
    """
    from clusterspace.loop.record import Recording
    from clusterspace.scenario.build import make_cluster
    from clusterspace.scenario.schema import Scenario

    folder = Path(folder)
    sc = Scenario.model_validate_json((folder / "scenario.json").read_text())
    cl = make_cluster(sc)
    with open(folder / "timeseries.csv", newline="") as fh:
        reader = csv.reader(fh)
        head = next(reader)
        data = np.array([[float(x) if x else np.nan for x in row] for row in reader])
    col = {h: data[:, i] for i, h in enumerate(head)}

    def block(prefix: str, names: Sequence[str]) -> NDArray:
        return np.column_stack([col[f"{prefix}_{v}"] for v in names])

    k, nan = len(data), np.full((len(data), cl.size), np.nan)
    rec = Recording(
        t=col["t"], R_true=block("true", cl.robot_vars), R_hat=block("est", cl.robot_vars),
        C_true=block("true", cl.cluster_vars), C_hat=block("est", cl.cluster_vars),
        C_des=block("des", cl.cluster_vars), dC_des=block("des_rate", cl.cluster_vars),
        dR_cmd=nan, commands=np.full((k, cl.n, 0), np.nan), condition=col["condition"],
        held=col["held"] > 0.5,
    )
    return sc, cl, rec


def comparison_history_figure(folders: Sequence[Path], labels: Sequence[str]) -> Any:
    """Runs side by side (one column each), one row per controlled variable, rows sharing
    their y-scale, read back from each results folder's ``scenario.json`` and
    ``timeseries.csv``."""
    plt = _pyplot()
    runs = [read_results(Path(f)) for f in folders]
    names = list(dict.fromkeys(v for sc, _, _ in runs for v in sc.controlled))
    fig, axes = plt.subplots(len(names), len(runs), figsize=(5.2 * len(runs),
                             1.8 * len(names) + 1.0), sharex=True, sharey="row",
                             squeeze=False, dpi=DPI, layout="constrained")
    for col, ((sc, cl, rec), label) in enumerate(zip(runs, labels, strict=True)):
        for row, name in enumerate(names):
            ax = axes[row, col]
            _history_axes(ax, cl, sc.heading_convention, name, rec.t, rec.C_hat, rec.C_true,
                          rec.C_des)
            if col:
                ax.set_ylabel("")
        axes[0, col].set_title(f"{label} ({sc.heading_convention} angles)", fontsize=10)
        axes[-1, col].set_xlabel("t (s)")
    legend_with_every_series(axes[0, 0], fontsize=7, loc="lower left",
                             bbox_to_anchor=(0.0, 1.18), ncol=3, borderaxespad=0.0)
    fig.suptitle(f"{' vs '.join(labels)}: each row on one y-scale", fontsize=11)
    return fig


def write_comparison_history(path: Path, folders: Sequence[Path], labels: Sequence[str]
                             ) -> Path:
    """Write :func:`comparison_history_figure` to ``path``."""
    return _save(comparison_history_figure(folders, labels), Path(path))


# ------------------------------------------------------------------------------ 3-D runs
def _robot_frames(R: NDArray, n: int) -> tuple[NDArray, NDArray]:
    """Positions ``(K, n, 3)`` and forward (body x) axes ``(K, n, 3)`` of 4-DOF ``(x, y, z,
    yaw)`` or 6-DOF ``(x, y, z, roll, pitch, yaw)`` robots (``R = Rz Ry Rx``)."""
    m = R.shape[1] // n
    B = R.reshape(len(R), n, m)
    P = B[:, :, :3]
    yaw = B[:, :, m - 1]
    pitch = B[:, :, 4] if m == 6 else np.zeros_like(yaw)
    fwd = np.stack([np.cos(yaw) * np.cos(pitch), np.sin(yaw) * np.cos(pitch), -np.sin(pitch)],
                   axis=-1)
    return P, fwd


def spatial_figure(rec: Any, cluster: Any, *, title: str = "", shapes: int = 5) -> Any:
    """The paths of a 3-D run (``paths3d.png``): perspective view, top and side projections.

    The perspective view (left) shows every robot's true path (its estimated path when the
    run has no ground truth, robots over ROS 2), the true and desired centroid
    paths, and the formation at snapshots spaced by how far the robots moved
    (:func:`snapshot_indices`) (outline coloured by time, each
    robot's forward axis as an arrow); the top view (x-y) and side view (x-z) on the right
    show the same paths and outlines, with the snapshot times labelled in the top view.

    Returns
    -------
    matplotlib.figure.Figure
        With its layout final and ``fig.time_labels`` (the Text per snapshot in the top view,
        None where it was left out).
    """
    plt = _pyplot()
    n = cluster.n
    R = np.asarray(rec.R_true, dtype=float)
    source = "true"
    if not np.isfinite(R).all(axis=1).any():  # robots over a network: no ground truth
        R, source = np.asarray(rec.R_hat, dtype=float), "estimated"
    P, fwd = _robot_frames(R, n)
    fig = plt.figure(figsize=(15.0, 8.0), dpi=DPI)
    gs = fig.add_gridspec(2, 3, width_ratios=[1.0, 1.0, 1.3], left=0.02, right=0.98,
                          bottom=0.14, top=0.92, wspace=0.22, hspace=0.3)
    ax3 = fig.add_subplot(gs[:, :2], projection="3d")
    top = fig.add_subplot(gs[0, 2])
    side = fig.add_subplot(gs[1, 2])
    ix, iy, iz = cluster.index("xc"), cluster.index("yc"), cluster.index("zc")
    ok = np.isfinite(P.reshape(len(P), -1)).all(axis=1)
    pts = P[ok].reshape(-1, 3)
    extent = float(np.ptp(pts, axis=0).max()) if len(pts) else 1.0
    arrow = 0.07 * max(extent, 5.0)
    # snapshots spaced by how far the robots moved horizontally, as in the overhead view
    pairs = snapshot_indices(rec.t, P.reshape(len(P), 3 * n), n, target=shapes,
                             min_step=0.05 * max(extent, 1.0))
    snaps = [a for a, _b in pairs]
    cols, cmap, norm = _snapshot_colors(rec.t, pairs)
    views = ((top, 0, 1, "x east (m)", "y north (m)", "top view (x-y)"),
             (side, 0, 2, "x east (m)", "z up (m)", "side view (x-z)"))
    for i in range(n):
        lab = f"robot {i + 1} {source} path"
        ax3.plot(P[:, i, 0], P[:, i, 1], P[:, i, 2], color=robot_color(i), lw=1.2, label=lab)
        for ax, a, b, *_ in views:
            ax.plot(P[:, i, a], P[:, i, b], color=robot_color(i), lw=1.1, label=lab)
    for C, style, col, lab in ((rec.C_des, "--", DESIRED_COLOR, "desired centroid"),
                               (rec.C_true, "-", TRUE_COLOR, "true centroid")):
        ax3.plot(C[:, ix], C[:, iy], C[:, iz], style, color=col, lw=1.0, label=lab)
        for ax, a, b, *_ in views:
            c = C[:, [ix, iy, iz]]
            ax.plot(c[:, a], c[:, b], style, color=col, lw=0.9, label=lab)
    anchors, avoid = [], []
    for k, col in zip(snaps, cols, strict=True):
        loop = np.vstack([P[k], P[k][:1]])
        ax3.plot(loop[:, 0], loop[:, 1], loop[:, 2], color=col, lw=1.2,
                 label="formation at snapshot time")
        ax3.quiver(P[k, :, 0], P[k, :, 1], P[k, :, 2], fwd[k, :, 0], fwd[k, :, 1],
                   fwd[k, :, 2], length=arrow, color=[robot_color(i) for i in range(n)],
                   arrow_length_ratio=0.35, lw=1.0, label="robot forward axis at snapshot")
        for ax, a, b, *_ in views:
            ax.plot(loop[:, a], loop[:, b], color=col, lw=1.0,
                    label="formation at snapshot time")
        # robot 1 first: a cluster tumbling in place keeps its centroid at one point
        c = P[k].mean(axis=0)
        anchors.append(np.vstack([P[k][:1, :2], c[:2], _edge_samples(P[k][:, :2], 4)[1:]]))
        avoid.append(_edge_samples(P[k][:, :2]))
    for i in range(n):
        avoid.append(_finite_rows(P[:: max(5, len(P) // 400), i, :2]))
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    mid, half = (lo + hi) / 2, max(float((hi - lo).max()) / 2, 1.0) * 1.05
    ax3.set_xlim(mid[0] - half, mid[0] + half)
    ax3.set_ylim(mid[1] - half, mid[1] + half)
    ax3.set_zlim(mid[2] - half, mid[2] + half)
    ax3.set_box_aspect((1, 1, 1))
    ax3.view_init(elev=24, azim=-58)
    ax3.set_xlabel("x east (m)")
    ax3.set_ylabel("y north (m)")
    ax3.set_zlabel("z up (m)")
    ax3.set_title(f"{title}: robot paths in 3-D" if title else "robot paths in 3-D")
    for ax, _a, _b, xl, yl, tt in views:
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
        ax.set_title(tt, fontsize=10)
        ax.grid(True, alpha=0.3)
    legend_with_every_series(ax3, fontsize=7, loc="upper left", bbox_to_anchor=(0.0, 1.0))
    sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
    cax = fig.add_axes((0.12, 0.06, 0.45, 0.018), label="<colorbar>")
    cb = fig.colorbar(sm, cax=cax, orientation="horizontal")
    cb.set_label("snapshot time (s): formation outlines and their time labels")
    _freeze_layout(fig)
    texts = [_time_text(rec.t, a, b) for a, b in pairs]
    fig.time_labels = place_labels(top, anchors, texts, cols,
                                   np.vstack(avoid) if avoid else None)
    return fig
# --------------------------------------------------------------------------- membership
def membership_figure(rec: Any, events: Sequence[dict[str, Any]], title: str,
                      faults: Sequence[Any] = ()) -> Any:
    """``membership.png``: every robot's commanded speed over the run, each membership change
    (a robot leaving or joining, and why) marked where it happened, and each injected plant
    fault (a scenario's ``[[faults]]``: ``t``, ``robot``, ``kind``) where it began."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 3.2), dpi=DPI, layout="constrained")
    n = rec.R_true.shape[1] // 3
    dR = np.asarray(rec.dR_cmd, dtype=float)
    for i in range(n):
        ax.plot(rec.t, np.hypot(dR[:, 3 * i], dR[:, 3 * i + 1]), lw=0.9, label=f"robot {i + 1}")
    marks = [(f.t, "red", ":", f"t = {f.t:.1f} s: fault, robot {f.robot} "
              + ("stops dead" if f.kind == "stop" else "goes silent")) for f in faults]
    for e in events:
        why = e["why"].split(" (")[0].split(": ", 1)[-1]
        marks.append((e["t"], "k", "--",
                      f"t = {e['t']:.1f} s: robot {e['robot']} {e['action']}s ({why})"))
    for k, (t, color, ls, text) in enumerate(sorted(marks, key=lambda m: m[0])):
        ax.axvline(t, color=color, ls=ls, lw=0.9)
        ax.annotate(text, xy=(t, 1.0), xycoords=("data", "axes fraction"),
                    xytext=(4, -12 - 11 * k), textcoords="offset points", fontsize=7)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("commanded speed (m/s)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, ncol=min(n, 6), loc="lower right")
    ax.set_title(f"{title}: robots leaving and joining", fontsize=10)
    return fig


def write_membership_plot(folder: Path, rec: Any, events: Sequence[dict[str, Any]],
                          title: str, faults: Sequence[Any] = ()) -> Path:
    """Write :func:`membership_figure` to ``folder / "membership.png"``."""
    return _save(membership_figure(rec, events, title, faults), Path(folder) / "membership.png")
