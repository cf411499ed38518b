"""Large swarms: avoidance kernels equal to their plain references, formations given by their
layout, and the bundled ``swarm-100`` / ``swarm-1000`` scenarios through ``clusterspace run``.

Speed is shown by ``benchmarks/swarm.py`` (figures + JSON), never asserted here.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

import clusterspace
from clusterspace.control.avoidance import (
    Circle,
    Polygon,
    RepulsiveField,
    SafetyFilter,
    neighbour_pairs,
    shape_keeping_command,
)
from clusterspace.kinematics.planar import PlanarCluster
from clusterspace.results import plots
from clusterspace.scenario import ScenarioError, parse_scenario
from clusterspace.scenario.build import initial_poses, make_cluster, make_desired
from plot_checks import (
    assert_every_series_in_legend,
    assert_labels_do_not_collide,
    assert_real_picture,
)

SRC = Path(clusterspace.__file__).resolve().parents[1]


def _random_case(rng, k: int, spread: float):
    P = rng.uniform(-spread, spread, size=(k, 2))
    R = np.c_[P, rng.uniform(-np.pi, np.pi, k)].ravel()
    dR = rng.normal(scale=rng.uniform(0.1, 3.0), size=3 * k)
    return R, dR


# ------------------------------------------------------------------ avoidance references
def test_safety_filter_neighbours_equal_all_pairs_on_random_and_crowded_swarms():
    rng = np.random.default_rng(7)
    walls = [Circle((0.0, 0.0), 1.0), Polygon(((3.0, -1.0), (5.0, -1.0), (5.0, 1.0)))]
    corrected = 0
    for trial in range(48):
        k = int(rng.integers(17, 40))
        # crowded (robots closer than the minimum distance, fast) to sparse
        spread = [0.8, 2.0, 4.0, 12.0][trial % 4]
        R, dR = _random_case(rng, k, spread)
        obs = walls if trial % 3 == 0 else []
        kw = dict(min_distance=1.5, gamma=float(rng.uniform(0.3, 3.0)), passes=4 + trial % 5)
        ref = SafetyFilter(obs, method="all-pairs", **kw)
        fast = SafetyFilter(obs, method="neighbours", **kw)
        v_ref, v_fast = ref.apply(R, dR), fast.apply(R, dR)
        assert fast.active == ref.active, trial
        np.testing.assert_allclose(v_fast, v_ref, rtol=0, atol=1e-12, err_msg=str(trial))
        corrected += ref.active
    assert corrected > 300  # the cases exercised the corrections, not only free motion
    # "auto" takes the neighbours above the threshold and gives the same velocities
    R, dR = _random_case(rng, 40, 2.0)
    np.testing.assert_allclose(SafetyFilter().apply(R, dR),
                               SafetyFilter(method="all-pairs").apply(R, dR), atol=1e-12)
    with pytest.raises(ValueError, match="method"):
        SafetyFilter(method="fast")


def test_pair_radius_covers_every_pair_the_filter_corrects():
    # a pair the filter corrects is closer than pair_radius(largest speed during the passes)
    rng = np.random.default_rng(3)
    sf = SafetyFilter(min_distance=1.0, gamma=0.7, buffer=0.2)
    for _ in range(40):
        R, dR = _random_case(rng, 30, 3.0)
        P = R.reshape(-1, 3)[:, :2]
        speed = float(np.hypot(*dR.reshape(-1, 3)[:, :2].T).max())
        near = {tuple(p) for p in neighbour_pairs(P, sf.pair_radius(speed)).tolist()}
        every = {(i, j) for i in range(30) for j in range(i + 1, 30)}
        far = every - near
        d = {(i, j): math.dist(P[i], P[j]) for i, j in far}
        assert all(v > sf.min_distance + sf.buffer + 2 * speed / sf.gamma for v in d.values())
    order = neighbour_pairs(P, 100.0)
    assert order.tolist() == sorted(order.tolist())  # the all-pairs loop's order


def test_repulsive_field_neighbours_equal_all_pairs():
    rng = np.random.default_rng(11)
    field = RepulsiveField([Circle((1.0, 1.0), 0.7)], min_distance=1.0, pair_influence=2.0)
    pushed = 0
    for trial in range(60):
        R, _ = _random_case(rng, int(rng.integers(17, 80)), [1.5, 4.0, 10.0][trial % 3])
        v_ref, room_ref = field.robot_velocity(R, method="all-pairs")
        v_nb, room_nb = field.robot_velocity(R, method="neighbours")
        np.testing.assert_allclose(v_nb, v_ref, rtol=1e-12, atol=1e-13)
        assert room_nb == room_ref
        pushed += int(np.count_nonzero(v_ref))
    assert pushed > 0


def test_planar_sparse_inverse_jacobian_equals_dense():
    rng = np.random.default_rng(5)
    for n in (2, 3, 4, 9, 50):
        cl = PlanarCluster(n)
        C = cl.forward(rng.normal(scale=4.0, size=3 * n))
        np.testing.assert_allclose(cl.inverse_jacobian_sparse(C).toarray(),
                                   cl.inverse_jacobian(C), rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="d = 0"):
        C = np.zeros(9)
        PlanarCluster(3).inverse_jacobian_sparse(C)


@pytest.mark.parametrize("n", [2, 3, 10, 50])
def test_shape_keeping_sparse_solve_equals_dense(n):
    rng = np.random.default_rng(n)
    cl = PlanarCluster(n)
    shape = np.array([k == "shape" for k in cl.kinds])
    for mu in (0.0, 0.3, 20.0):
        R = np.c_[rng.uniform(-6, 6, size=(n, 2)), rng.uniform(-3, 3, n)].ravel()
        C = cl.forward(R)
        v = rng.normal(size=cl.size)
        dense = shape_keeping_command(cl, C, v, shape, mu, "dense")
        sparse = shape_keeping_command(cl, C, v, shape, mu, "sparse")
        np.testing.assert_allclose(sparse, dense, rtol=0,
                                   atol=1e-8 * max(1.0, float(np.abs(dense).max())))
    with pytest.raises(ValueError, match="solver"):
        shape_keeping_command(clusterspace.cluster("triangle3"), np.ones(9), np.ones(9),
                              np.zeros(9, bool), 1.0, "sparse")


# ------------------------------------------------------------------------------ formation
def _swarm_dict(n: int = 12, **desired) -> dict:
    return {
        "name": "formation-check", "cluster": "planar", "cluster_params": {"n": n},
        "heading_convention": "enu", "duration": 5.0, "servo_rate_hz": 10.0,
        "robots": {"model": "holonomic"},
        "initial": {"cluster": {"xc": 3.0, "yc": -2.0},
                    "formation": {"type": "grid", "spacing": 2.0, "columns": 4}},
        "controller": {"kp": {"xc": 0.5, "yc": 0.5, "thc": 0.5, "shape": 0.5}},
        "desired": {"type": "regulation", "values": {"xc": 5.0}, **desired},
    }


def _relative_layout(R: np.ndarray) -> np.ndarray:
    P = R.reshape(-1, 3)[:, :2]
    return P - P.mean(axis=0)


def test_formation_layouts_become_the_clusters_shape():
    sc = parse_scenario(_swarm_dict(
        formation={"type": "ring", "radius": 5.0, "heading": 90.0},
        steps=[{"t": 2.0, "formation": {"type": "poses", "heading": 0.0,
                                        "positions": [[i, (i % 3) * 1.5] for i in range(12)]}}]))
    cl = make_cluster(sc)
    R0 = initial_poses(sc, cl)
    # the grid: 4 columns 2 m apart along x, rows 2 m apart along -y, centred at (3, -2)
    k = np.arange(12)
    grid = np.c_[(k % 4) * 2.0, -(k // 4) * 2.0]
    np.testing.assert_allclose(_relative_layout(R0), grid - grid.mean(axis=0), atol=1e-12)
    np.testing.assert_allclose(R0.reshape(-1, 3)[:, :2].mean(axis=0), [3.0, -2.0], atol=1e-12)
    desired = make_desired(sc, cl, cl.forward(R0))
    C, _ = desired(0.0)
    Rd = cl.inverse(C)
    a = np.pi / 2 + 2 * np.pi * k / 12  # the ring turned to 90 deg: robot 1 due north
    np.testing.assert_allclose(_relative_layout(Rd), 5.0 * np.c_[np.cos(a), np.sin(a)],
                               atol=1e-9)
    assert C[cl.index("xc")] == 5.0 and C[cl.index("yc")] == -2.0  # yc held from the start
    C2, _ = desired(3.0)
    pos = np.c_[k, (k % 3) * 1.5].astype(float)
    np.testing.assert_allclose(_relative_layout(cl.inverse(C2)), pos - pos.mean(axis=0),
                               atol=1e-9)
    # gains by kind: every shape variable gets the shape gain
    assert set(sc.controlled) == {"xc", "yc", "thc"} | {
        v.name for v in cl.cluster_variables if v.kind == "shape"}


@pytest.mark.parametrize("change, field", [
    ({"desired": {"type": "regulation", "values": {"thc": 10.0},
                  "formation": {"type": "ring", "radius": 3.0}}}, "desired.values.thc"),
    ({"desired": {"type": "regulation",
                  "formation": {"type": "poses", "positions": [[0, 0], [1, 0]]}}},
     "desired.formation.positions"),
    ({"desired": {"type": "regulation", "formation": {"type": "ring"}}}, "radius"),
    ({"desired": {"type": "regulation",
                  "formation": {"type": "ring", "radius": 2.0, "spacing": 1.0}}}, "spacing"),
    ({"desired": {"type": "regulation", "steps": [
        {"t": 1.0, "formation": {"type": "poses", "positions": [[0, 0]] * 12}}]}},
     "desired.steps.0.formation.positions"),
    ({"initial": {"cluster": {"xc": 0.0}, "formation": {"type": "grid", "spacing": 1.0}}},
     "initial.cluster: missing"),
    ({"controller": {"kp": {"xc": 1.0, "shapes": 0.5}}}, "controller.kp.shapes"),
])
def test_formation_errors_name_the_field(change, field):
    data = {**_swarm_dict(), **change}
    with pytest.raises(ScenarioError, match=field.replace(".", r"\.")):
        parse_scenario(data)


# ------------------------------------------------------------------ bundled scenarios
def _cli_run(toml: Path, out: Path) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(SRC))
    return subprocess.Popen([sys.executable, "-m", "clusterspace", "run", str(toml), "--out",
                             str(out), "-q"], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _bundled_text(name: str) -> str:
    folder = resources.files("clusterspace.scenario") / "scenarios"
    return (folder / f"{name}.toml").read_text()


@pytest.fixture(scope="module")
def swarm_runs(tmp_path_factory) -> dict[str, Path]:
    """swarm-100 over its whole run and swarm-1000 for 3 s, through ``clusterspace run``."""
    tmp = tmp_path_factory.mktemp("swarms")
    text = _bundled_text("swarm-1000")
    assert "\nduration = 60.0\n" in text and "\nlog_every = 100 " in text
    short = tmp / "short-1000.toml"
    short.write_text(text.replace("\nduration = 60.0\n", "\nduration = 3.0\n")
                     .replace("\nlog_every = 100 ", "\nlog_every = 20 "))
    jobs = {
        "swarm-100": _cli_run(Path("swarm-100"), tmp / "swarm-100"),
        "swarm-1000": _cli_run(short, tmp / "swarm-1000"),
    }
    for name, job in jobs.items():
        _, err = job.communicate(timeout=900)
        assert job.returncode == 0, (name, err)
    return {name: tmp / name for name in jobs}


@pytest.mark.parametrize("name", ["swarm-100", "swarm-1000"])
def test_swarm_runs_give_small_outputs_and_readable_plots(swarm_runs, name):
    out = swarm_runs[name]
    metrics = json.loads((out / "metrics.json").read_text())
    sc = parse_scenario(json.loads((out / "scenario.json").read_text()))
    rows = (out / "timeseries.csv").read_text().count("\n") - 1
    assert rows == math.ceil(metrics["ticks"] / sc.log_every)  # decimated logs
    size = sum(p.stat().st_size for p in out.iterdir())
    assert size < 20e6, size
    assert metrics["held_ticks"] <= 0.05 * metrics["ticks"]
    for png in ("overhead.png", "history.png"):
        assert_real_picture(out / png)
    _, cl, rec = plots.read_results(out)
    fig = plots.overhead_figure(rec, cl, title=name)
    ax = fig.axes[0]
    assert "formation snapshots" in ax.get_title()
    assert len(ax.lines) < 20  # no trail per robot: two centroid paths and frame origins
    dots = [c for c in ax.collections if len(c.get_offsets()) == cl.n]
    assert 1 <= len(dots) <= plots.SWARM_SNAPSHOTS
    assert_every_series_in_legend(fig)
    assert_labels_do_not_collide(fig)
    hist = plots.history_figure(rec, cl, sc.controlled, sc.heading_convention, name)
    assert len(hist.axes) <= 8
    assert_every_series_in_legend(hist)


def test_swarm_100_keeps_its_minimum_distance_while_the_formation_changes(swarm_runs):
    out = swarm_runs["swarm-100"]
    metrics = json.loads((out / "metrics.json").read_text())
    safety = metrics["safety"]
    assert metrics["ticks"] == 600  # the whole run
    assert safety["min_robot_distance_m"] >= safety["min_distance_required_m"] == 1.0
    # the robots did crowd: the closest pair came well inside the 3 m grid spacing
    assert safety["min_robot_distance_m"] < 2.0
