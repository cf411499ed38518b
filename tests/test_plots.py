"""The figures of ``run``, ``analyze`` and ``demo``, as a user gets them: real runs, real PNGs.

The saved pictures are checked for size and content; the figures, rebuilt from the same
results folders, for what a reader relies on: time labels that never collide (one per
snapshot at most), a legend entry for every plotted series, the obstacles in every overhead
view, and one colour per robot in every figure.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from matplotlib.colors import to_rgba

import clusterspace
from clusterspace.results import plots
from plot_checks import (
    assert_every_series_in_legend,
    assert_labels_do_not_collide,
    assert_real_picture,
)

SRC = Path(clusterspace.__file__).resolve().parents[1]


def _cli(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(SRC))
    return subprocess.run([sys.executable, "-m", "clusterspace", *args], env=env,
                          capture_output=True, text=True, timeout=300, check=False)


@pytest.fixture(scope="module")
def fig6_out(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("plots") / "fig6"
    r = _cli("run", "paper-fig6", "--out", str(out), "-q")
    assert r.returncode == 0, r.stderr
    return out


@pytest.fixture(scope="module")
def passage_out(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("plots") / "passage"
    r = _cli("run", "narrow-passage", "--out", str(out), "-q")
    assert r.returncode == 0, r.stderr
    return out


def _figures(folder: Path) -> tuple:
    sc, cl, rec = plots.read_results(folder)
    figs = {
        "overhead": plots.overhead_figure(rec, cl, obstacles=sc.obstacles, title=sc.name),
        "history": plots.history_figure(rec, cl, sc.controlled, sc.heading_convention,
                                        sc.name),
    }
    if sc.obstacles:
        figs["obstacles"] = plots.footprint_figure(rec, sc)
    return sc, figs


def test_run_paper_fig6_pictures(fig6_out: Path):
    for name in ("overhead.png", "history.png"):
        assert_real_picture(fig6_out / name)


def test_run_narrow_passage_pictures(passage_out: Path):
    for name in ("overhead.png", "history.png", "obstacles.png"):
        assert_real_picture(passage_out / name)


@pytest.mark.parametrize("which", ["fig6", "passage"])
def test_time_labels_never_collide(which, fig6_out, passage_out):
    import matplotlib.pyplot as plt

    folder = {"fig6": fig6_out, "passage": passage_out}[which]
    _sc, figs = _figures(folder)
    for key in ("overhead", "obstacles"):
        if key not in figs:
            continue
        fig = figs[key]
        labels = assert_labels_do_not_collide(fig)
        # at most one label per snapshot, and most snapshots labelled
        n_snap = len(fig.time_labels)
        assert len(labels) <= n_snap and len(labels) >= max(1, n_snap - 2)
        assert all(t.get_text().endswith(" s") for t in labels)
    for fig in figs.values():
        plt.close(fig)


def test_fig6_snapshots_do_not_pile_up_where_the_formation_stands_still(fig6_out):
    import matplotlib.pyplot as plt

    sc, cl, rec = plots.read_results(fig6_out)
    snaps = plots.snapshot_indices(rec.t, rec.R_true, cl.n, target=7, min_step=1.0)
    starts = [rec.t[a] for a, _ in snaps]
    # the formation settles by ~26 s and then stands: no snapshot after 30 s but the last
    assert sum(t > 30 for t in starts) <= 1
    # the first snapshot stands for the wait before the 10 s step
    first, last = snaps[0]
    assert rec.t[first] == 0 and rec.t[last] >= 9.0
    fig = plots.overhead_figure(rec, cl, title=sc.name)
    texts = [t.get_text() for t in fig.time_labels if t is not None]
    assert texts[0].startswith("0-") and len(texts) == len(set(texts))
    plt.close(fig)


@pytest.mark.parametrize("which", ["fig6", "passage"])
def test_every_plotted_series_has_a_legend_entry(which, fig6_out, passage_out):
    import matplotlib.pyplot as plt

    _sc, figs = _figures({"fig6": fig6_out, "passage": passage_out}[which])
    for fig in figs.values():
        assert_every_series_in_legend(fig)
        plt.close(fig)


def test_obstacles_in_every_overhead_view_and_one_colour_per_robot(passage_out):
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Polygon

    sc, figs = _figures(passage_out)
    assert sc.obstacles
    colours = {}
    for key in ("overhead", "obstacles"):
        ax = figs[key].axes[0]
        drawn = [p for p in ax.patches if p.get_label() == "obstacle"]
        assert len(drawn) == len(sc.obstacles), key
        for ob, patch in zip(sc.obstacles, drawn, strict=True):
            if ob.type == "circle":
                assert isinstance(patch, Circle)
                assert patch.center == pytest.approx(ob.center)
                assert patch.radius == pytest.approx(ob.radius)
            else:
                assert isinstance(patch, Polygon)
                np.testing.assert_allclose(patch.get_xy()[: len(ob.vertices)], ob.vertices)
        colours[key] = {ln.get_label(): to_rgba(ln.get_color()) for ln in ax.lines
                        if ln.get_label().endswith("true path")}
    for i in range(3):
        label = f"robot {i + 1} true path"
        assert colours["overhead"][label] == colours["obstacles"][label] \
            == to_rgba(plots.robot_color(i))
    assert len({colours["overhead"][f"robot {i + 1} true path"] for i in range(3)}) == 3
    for fig in figs.values():
        plt.close(fig)


def test_labels_are_placed_apart_when_every_anchor_is_the_same_point():
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 5), dpi=100)
    ax.set_xlim(-10, 10)
    ax.set_ylim(-10, 10)
    fig.canvas.draw()
    # twelve spokes through the origin, each label may sit at the centre or on its spoke
    ang = np.linspace(0, np.pi, 12, endpoint=False)
    anchors = [np.vstack([[0, 0], np.outer(np.linspace(1, 8, 8), [np.cos(a), np.sin(a)])])
               for a in ang]
    fig.time_labels = plots.place_labels(ax, anchors, [f"{k} s" for k in range(12)],
                                         ["k"] * 12)
    labels = assert_labels_do_not_collide(fig)
    assert len(labels) == 12
    plt.close(fig)


def test_analyze_triangle3_picture_marks_noise_and_clipped_ranges(tmp_path):
    out = tmp_path / "noise"
    r = _cli("analyze", "triangle3", "--out", str(out), "--x", "beta:20:179:6",
             "--y", "q/p:0.5:1.5:3", "--samples", "300", "--seed", "2")
    assert r.returncode == 0, r.stderr
    assert_real_picture(out / "noise_map.png")


def test_noise_map_figure_hatches_noise_and_marks_the_clipped_worst_cell():
    import matplotlib.pyplot as plt

    from clusterspace.analysis.noise import Axis, noise_map, noise_map_figure
    from clusterspace.kinematics.builtins import cluster

    cl = cluster("triangle3")
    # beta up to 179 deg at q = p: first order fails there (ratio far above 2)
    nm = noise_map(cl, Axis("beta", np.radians(30), np.radians(179), 6),
                   Axis("q/p", 0.6, 1.0, 3), samples=400, seed=1)
    fig = noise_map_figure(nm)
    axes = {ax.get_title().split("\n")[0]: ax for ax in fig.axes if ax.get_title()}
    ratio = axes["first order vs Monte Carlo"]
    worst = np.nanmax(np.abs(np.log(nm.std_monte_carlo / nm.std_first_order)))
    assert np.exp(worst) > 2
    cbar = ratio.collections[0].colorbar
    assert cbar.extend == "max"
    notes = [t.get_text() for t in ratio.texts if t.get_text().startswith("worst")]
    assert notes == [f"worst {np.exp(worst):.3g}"]
    # p does not depend on the shape: its map is flat within MC error, every cell hatched
    p_ax = next(ax for t, ax in axes.items() if t.startswith("p:"))
    assert "flat within MC error" in p_ax.get_title()
    hatched = [c for c in p_ax.collections if c.get_hatch()]
    assert hatched and len(hatched[0].get_paths()) == 18
    # thc grows 10x toward beta = 180 deg: structure, not noise; its colour range shows it
    thc = next(ax for t, ax in axes.items() if t.startswith("thc:"))
    assert "flat" not in thc.get_title()
    norm = thc.collections[0].norm
    assert norm.vmax / norm.vmin > 5
    plt.close(fig)


def test_noise_dominated_tells_pure_noise_from_structure():
    from clusterspace.analysis.noise import mc_log_std_error, noise_dominated

    rng = np.random.default_rng(5)
    n = 2000
    se = mc_log_std_error(n)
    assert se == pytest.approx(1 / np.sqrt(2 * n))
    # real Monte Carlo std estimates of one sigma: flat
    w = rng.standard_normal((19, 30, n)) * 1.15
    s = np.sqrt((w**2).mean(axis=-1))
    cells, flat = noise_dominated(np.log(s), n)
    assert flat and cells.all()
    # a 20-fold trend across the map: not flat, and its steep part is not noise
    trend = np.log(s) + np.linspace(0, np.log(20), 30)[None, :] ** 2 / np.log(20)
    cells, flat = noise_dominated(trend, n)
    assert not flat
    assert not cells[:, -5:].any()
