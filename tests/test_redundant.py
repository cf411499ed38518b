"""The redundant triangle (three sides and three angles): its 12 x 9 map, the weighted
pseudo-inverse, the projection onto consistent shapes, its conditioning where triangle3 is
singular, the controller on it, the side-by-side condition maps, and the bundled scenario that
drives a triangle through triangle3's singular configuration on both parameterizations."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import clusterspace as cs
from clusterspace.base import SingularConfigurationError
from clusterspace.control import ClusterController, CommandLimits, Gains
from clusterspace.kinematics.redundant import RedundantTriangle
from kinematics_helpers import angle_diff, numjac

TRI = cs.cluster("triangle3")
RED = cs.cluster("triangle3_redundant")
SRC = str(Path(__file__).resolve().parents[1] / "src")


def random_triangles(n: int, seed: int) -> np.ndarray:
    """Robot poses of ``n`` random triangles whose sides are at least 1 m."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        R = rng.uniform(-15, 15, 9)
        P = R.reshape(3, 3)[:, :2]
        d = [np.linalg.norm(P[i] - P[j]) for i, j in ((0, 1), (1, 2), (2, 0))]
        if min(d) > 1.0:
            out.append(R)
    return np.array(out)


def singular_line(p: float = 8.0) -> np.ndarray:
    """Robots in a line with robot 1 at the centroid: triangle3's singular configuration."""
    return np.array([0.0, 0.0, 0.3, 0.0, p, -0.2, 0.0, -p, 1.0])


# ----------------------------------------------------------------------------- the map
def test_redundant_cluster_has_twelve_variables_for_nine_dof():
    assert (RED.size, RED.cluster_size, RED.redundant) == (9, 12, True)
    assert RED.cluster_vars[6:] == ("a", "b", "c", "alpha1", "alpha2", "alpha3")
    assert RED.dof.total == 9 and RED.dof.shape == 3
    assert RED.forward(random_triangles(1, 0)[0]).shape == (12,)
    assert RED.jacobian(random_triangles(4, 1)).shape == (4, 12, 9)
    assert (TRI.redundant, TRI.cluster_size) == (False, 9)


@pytest.mark.parametrize("convention", ["enu", "compass"])
def test_jacobian_matches_finite_differences_on_random_configurations(convention):
    cl = RED.with_convention(convention)
    for R in random_triangles(25, 2):
        J = cl.jacobian(R)
        Jn = numjac(cl.forward, R, cl.angle_mask)
        np.testing.assert_allclose(J, Jn, atol=2e-7, rtol=1e-6)


def test_jacobian_matches_finite_differences_at_triangle3s_singular_configuration():
    R = singular_line()
    np.testing.assert_allclose(RED.jacobian(R), numjac(RED.forward, R, RED.angle_mask),
                               atol=2e-7)
    # triangle3 has no J there at all
    with pytest.raises(SingularConfigurationError):
        TRI.jacobian(R)


def test_batched_maps_equal_the_single_ones():
    Rs = random_triangles(6, 3)
    C = RED.forward(Rs)
    for k in range(6):
        np.testing.assert_allclose(C[k], RED.forward(Rs[k]))
        np.testing.assert_allclose(RED.jacobian(Rs)[k], RED.jacobian(Rs[k]))
    np.testing.assert_allclose(RED.inverse_jacobian(C)[2], RED.inverse_jacobian(C[2]))


def test_forward_obeys_the_triangle_identities():
    C = RED.forward(random_triangles(50, 4))
    a, b, c, a1, a2, a3 = C[:, 6:].T
    np.testing.assert_allclose(a**2, b**2 + c**2 - 2 * b * c * np.cos(a1), rtol=1e-9)
    np.testing.assert_allclose(b**2, a**2 + c**2 - 2 * a * c * np.cos(a2), rtol=1e-9)
    total = a1 + a2 + a3
    np.testing.assert_allclose(np.abs(total), np.pi, atol=1e-9)
    assert ((np.sign(a1) == np.sign(a2)) & (np.sign(a2) == np.sign(a3))).all()


def test_alpha1_is_triangle3s_beta_and_thc_agrees_for_isosceles_triangles():
    for beta in (0.4, 1.5, 2.9, -2.0):
        Ct = np.array([3.0, -2.0, 0.7, 0.1, 0.2, 0.3, 9.0, 9.0, beta])
        Cr = RED.forward(TRI.inverse(Ct))
        assert Cr[9] == pytest.approx(beta, abs=1e-12)
        np.testing.assert_allclose(Cr[:2], Ct[:2], atol=1e-12)
        if beta > 0:  # the base normal points at robot 1: triangle3's thc
            assert Cr[2] == pytest.approx(0.7, abs=1e-12)


def test_inverse_recovers_the_robots_of_consistent_shapes():
    Rs = random_triangles(30, 5)
    back = RED.inverse(RED.forward(Rs))
    mask = RED.robot_angle_mask
    np.testing.assert_allclose(angle_diff(back, Rs, mask), 0.0, atol=1e-9)
    # at triangle3's singular configuration too
    R = singular_line()
    np.testing.assert_allclose(angle_diff(RED.inverse(RED.forward(R)), R, mask), 0, atol=1e-9)


# ----------------------------------------------------------------------------- pseudo-inverse
def test_pseudo_inverse_is_a_left_inverse_and_exact_on_consistent_velocities():
    rng = np.random.default_rng(6)
    for R in random_triangles(10, 7):
        C = RED.forward(R)
        J, P = RED.jacobian(R), RED.inverse_jacobian(C)
        assert P.shape == (9, 12)
        np.testing.assert_allclose(P @ J, np.eye(9), atol=1e-9)
        dR = rng.normal(size=9)
        np.testing.assert_allclose(RED.robot_velocity(C, J @ dR), dR, atol=1e-9)


def test_weighted_pseudo_inverse_solves_the_weighted_least_squares():
    w = {"alpha1": 40.0, "a": 0.2, "thc": 5.0}
    cl = RedundantTriangle(w)
    W = np.ones(12)
    for k, v in w.items():
        W[cl.index(k)] = v
    rng = np.random.default_rng(8)
    R = random_triangles(1, 9)[0]
    J = cl.jacobian(R)
    dC = rng.normal(size=12)  # inconsistent: not in the range of J
    dR = cl.robot_velocity(cl.forward(R), dC)
    ref, *_ = np.linalg.lstsq(np.sqrt(W)[:, None] * J, np.sqrt(W) * dC, rcond=None)
    np.testing.assert_allclose(dR, ref, atol=1e-10)
    # and it differs from the unweighted one: the weights matter
    assert not np.allclose(dR, RED.robot_velocity(RED.forward(R), dC), atol=1e-3)


def test_condition_is_the_singular_value_ratio_of_the_rectangular_jacobian():
    for R in random_triangles(5, 10):
        s = np.linalg.svd(RED.jacobian(R), compute_uv=False)
        assert RED.condition(RED.forward(R)) == pytest.approx(s[0] / s[-1], rel=1e-9)
        assert RED.jacobian_condition(R) == pytest.approx(s[0] / s[-1], rel=1e-9)


# ----------------------------------------------------------------------------- conditioning
@pytest.mark.parametrize("gap", [1e-2, 1e-4, 1e-8, 0.0])
def test_redundant_triangle_stays_well_conditioned_where_triangle3_is_singular(gap):
    # robots in a line with robot 1 at (or ``gap`` from) the centroid, p = q = 8 m
    R = singular_line()
    R[0] = gap
    kt = TRI.condition(TRI.forward(R))
    kr = RED.condition(RED.forward(R))
    assert kt > 1e3
    assert kr < 100
    assert RED.condition(RED.forward(R)) == pytest.approx(RED.jacobian_condition(R), rel=1e-6)


def test_condition_is_inf_only_where_robots_coincide():
    R = singular_line()
    R[3:5] = R[6:8] = (0.0, 5.0)  # robots 2 and 3 on top of each other
    assert RED.condition(RED.forward(R)) == math.inf
    with pytest.raises(SingularConfigurationError):
        RED.jacobian(R)


# ----------------------------------------------------------------------------- projection
def test_projection_keeps_consistent_shapes_and_mends_inconsistent_ones():
    C = RED.forward(TRI.inverse([1, 2, 0.5, 0, 0, 0, 8, 8, 1.0]))
    np.testing.assert_allclose(RED.project(C), C, atol=1e-12)
    assert RED.inconsistency(C) < 1e-12
    bad = C.copy()
    bad[9] += 0.3   # alpha1 alone
    bad[6] += 0.5   # and side a
    fixed = RED.project(bad)
    assert RED.inconsistency(bad) > 0.1
    assert RED.inconsistency(fixed) < 1e-10
    a, b, c, a1, a2, a3 = fixed[6:]
    assert a**2 == pytest.approx(b**2 + c**2 - 2 * b * c * math.cos(a1), rel=1e-9)
    assert a1 + a2 + a3 == pytest.approx(math.pi, abs=1e-9)


def test_projection_is_the_weighted_nearest_consistent_shape():
    C = RED.forward(random_triangles(1, 11)[0])
    bad = C + np.random.default_rng(12).normal(scale=0.2, size=12)
    for cl in (RED, RedundantTriangle({"alpha1": 50.0, "b": 0.1})):
        R = cl.inverse(bad)
        W = cl.weights

        def dist(Rx, cl=cl, W=W):
            d = angle_diff(bad, cl.forward(Rx), cl.angle_mask)
            return float(np.sum(W * d * d))

        best = dist(R)
        rng = np.random.default_rng(13)
        for _ in range(200):  # every nearby consistent shape is farther
            assert dist(R + rng.normal(scale=1e-3, size=9)) >= best - 1e-12
    # weighting alpha1 heavily keeps it nearer its setpoint
    heavy = RedundantTriangle({"alpha1": 50.0}).project(bad)
    light = RED.project(bad)
    assert abs(heavy[9] - bad[9]) < abs(light[9] - bad[9])


def test_setpoint_projection_puts_the_velocity_on_the_tangent():
    R = random_triangles(1, 14)[0]
    C = RED.forward(R)
    dC = np.random.default_rng(15).normal(size=12)
    Cp, dCp = RED.project_setpoint(C, dC)
    J = RED.jacobian(R)
    # dCp is J dR for the least-squares dR, and projecting twice changes nothing
    dR, *_ = np.linalg.lstsq(J, dC, rcond=None)
    np.testing.assert_allclose(dCp, J @ dR, atol=1e-10)
    np.testing.assert_allclose(RED.project_setpoint(Cp, dCp)[1], dCp, atol=1e-10)
    # no input passes unchanged (the controller's input check handles it)
    nan = np.full(12, np.nan)
    assert RED.project_setpoint(nan, None)[0] is nan


def test_bad_input_names_the_field():
    C = RED.forward(random_triangles(1, 16)[0])
    C[7] = -1.0
    with pytest.raises(ValueError, match=r"\['b'\].*side length > 0"):
        RED.inverse(C)
    assert RED.condition(C) == math.inf
    with pytest.raises(ValueError, match=r"expected .*12"):
        RED.inverse(np.zeros(9))
    with pytest.raises(ValueError, match=r"weights\['alpha1'\]"):
        RedundantTriangle({"alpha1": -1.0})
    with pytest.raises(ValueError, match="unknown cluster variable 'beta'"):
        RedundantTriangle({"beta": 1.0})
    with pytest.raises(ValueError, match="expected weights"):
        cs.cluster("triangle3_redundant", n=3)


# ----------------------------------------------------------------------------- control
def test_controller_drives_robots_onto_the_projected_setpoint():
    ctrl = ClusterController(RED, Gains.uniform(RED.cluster_vars, kp=1.0),
                             limits=CommandLimits(robot_speed=2.0))
    R = TRI.inverse([0, 0, -0.4, 0.1, -0.1, 0.2, 9, 6, 0.8])  # counter-clockwise, as the goal
    goal = RED.forward(TRI.inverse([2, 1, 0.3, 0, 0, 0, 7, 9, 1.2]))
    asked = goal.copy()
    asked[9] += 0.2  # an inconsistent request: alpha1 alone changed
    target = RED.project(asked)
    state = ctrl.initial_state()
    for _ in range(100):
        dR, state, info = ctrl.step(state, RED.forward(R), asked, None, 0.1)
        assert dR.shape == (9,) and info.dC_cmd.shape == (12,) and np.isfinite(dR).all()
        R = R + dR * 0.1
    # the error the controller reports is against the projected setpoint: it goes to zero
    assert np.abs(info.error).max() < 1e-3
    np.testing.assert_allclose(angle_diff(RED.forward(R), target, RED.angle_mask), 0,
                               atol=1e-3)
    # lost inputs: zero robot command of the robots' size
    dR, _, info = ctrl.step(state, np.full(12, np.nan), asked, None, 0.1)
    assert dR.shape == (9,) and not dR.any() and info.reason == "no input"
    # two robots on top of each other: no J^+, zero command, never an exception
    Rc = R.copy()
    Rc[6:8] = Rc[3:5]
    dR, _, info = ctrl.step(ctrl.initial_state(), RED.forward(Rc), asked, None, 0.1)
    assert dR.shape == (9,) and not dR.any() and info.reason == "singular"
    with pytest.raises(ValueError, match=r"C_des: expected shape \(12,\)"):
        ctrl.step(state, RED.forward(R), np.zeros(9), None, 0.1)


# ------------------------------------------------------ the bundled passage scenario
PASSAGE = "triangle-through-singularity"
T_CROSS = 25.0  # robot 1 passes the base's midpoint (the file's key times 5 s and 45 s)


def short_passage(tmp_path: Path, duration: float) -> Path:
    """The bundled passage scenario cut to ``duration`` seconds, as a file."""
    text = (Path(SRC) / "clusterspace/scenario/scenarios" / f"{PASSAGE}.toml").read_text()
    f = tmp_path / "short.toml"
    f.write_text(text.replace("duration = 60.0", f"duration = {duration}"))
    return f


@pytest.fixture(scope="module")
def passage_runs():
    """The bundled scenario run through the servo loop on each parameterization."""
    from clusterspace.scenario.schema import load_scenario, with_cluster
    from clusterspace.sim.runner import simulate

    sc = load_scenario(PASSAGE)
    return {name: (with_cluster(sc, name), *simulate(with_cluster(sc, name)))
            for name in ("triangle3", "triangle3_redundant")}


def test_bundled_scenario_drives_robot_1_through_triangle3s_singular_configuration():
    from clusterspace.scenario.build import make_robot_path
    from clusterspace.scenario.schema import load_scenario

    sc = load_scenario(PASSAGE)
    assert sc.cluster == "triangle3"
    path = make_robot_path(sc, TRI)
    R, _ = path.robots(T_CROSS)
    C = TRI.forward(R)  # p = q, beta = pi: robot 1 at the centroid
    assert C[6] == pytest.approx(C[7]) and abs(abs(C[8]) - math.pi) < 1e-9
    assert np.linalg.norm(R[:2] - (R[3:5] + R[6:8]) / 2) < 1e-9
    assert np.allclose(path.robots(0.0)[0], np.array(sc.initial.poses).ravel()
                       * np.tile([1, 1, math.pi / 180], 3))
    assert math.isinf(TRI.condition(C)) or TRI.condition(C) > 1e6
    assert RED.condition(RED.forward(R)) < 100


@pytest.mark.parametrize("name", ["triangle3", "triangle3_redundant"])
def test_robot_path_feed_forward_is_the_derivative_of_the_desired_pose(name):
    from clusterspace.scenario.build import make_robot_path
    from clusterspace.scenario.schema import load_scenario

    cl = cs.cluster(name)
    path = make_robot_path(load_scenario(PASSAGE), cl)
    for t in (2.0, 15.0, 33.0, 50.0):
        C, dC = path(t)
        h = 1e-5
        num = angle_diff(path(t + h)[0], path(t - h)[0], cl.angle_mask) / (2 * h)
        assert np.allclose(dC, num, atol=1e-6), (t, dC, num)
        assert C.shape == (cl.cluster_size,)


def test_redundant_run_passes_where_triangle3s_recorded_condition_exceeds_1e3(passage_runs):
    (_, rec3, m3, _), (_, recr, mr, sr) = passage_runs.values()
    near = np.abs(rec3.t - T_CROSS) <= 5.0
    # the condition numbers the controller recorded, tick by tick, in the same window
    assert np.nanmax(rec3.condition[near]) > 1e3
    assert np.nanmax(recr.condition) < 100
    assert np.nanmax(recr.condition[near]) < 100
    # tracking error reported for both, on every cluster variable of each
    assert set(m3["variables"]) == set(TRI.cluster_vars)
    assert set(mr["variables"]) == set(RED.cluster_vars)
    for m in (m3, mr):
        assert all(math.isfinite(v["mse_true"]) for v in m["variables"].values())
    # the redundant run tracks the desired robot motion to centimetres; triangle3 does not
    R_des = np.array([sr.desired.robots(float(t))[0] for t in recr.t])
    err = np.abs(recr.R_true - R_des).reshape(len(recr.t), 3, 3)[:, :, :2].max()
    assert err < 0.1
    assert mr["variables"]["thc"]["mse_true"] < 1e-4 < m3["variables"]["thc"]["mse_true"]


def test_a_redundant_runs_records_are_twelve_wide_and_consistent(passage_runs):
    sc, rec, metrics, _ = passage_runs["triangle3_redundant"]
    assert rec.C_des.shape == rec.C_hat.shape == rec.C_true.shape == (sc.n_ticks, 12)
    assert rec.R_true.shape == rec.dR_cmd.shape == (sc.n_ticks, 9)
    # the desired state is consistent (a robot path's KIN): its projection leaves it
    for k in range(0, sc.n_ticks, 50):
        assert np.allclose(RED.project(rec.C_des[k]), rec.C_des[k], atol=1e-9)
    assert np.allclose(rec.C_true[10], RED.forward(rec.R_true[10]))
    assert metrics["max_robot_speed_commanded"] <= sc.controller.limits.robot_speed + 1e-9


def test_passage_rows_compare_both_parameterizations_in_one_table(passage_runs, tmp_path):
    from clusterspace.analysis.passage import passage_row, write_passage

    rows = [passage_row(*run) for run in passage_runs.values()]
    tri, red = rows
    assert tri["peak_condition"] > 1e3 > 100 > red["peak_condition"]
    assert tri["over_limit_ticks"] > 0 and red["over_limit_ticks"] == 0
    assert red["max_error_m"] < 0.1 < tri["max_error_m"]
    assert set(red["variables"]) == set(RED.cluster_vars)
    assert all(r["peak_speed_mps"] <= 1.0 + 1e-9 for r in rows)
    sc = passage_runs["triangle3"][0]
    paths = write_passage(sc, rows, tmp_path)
    table = paths["md"].read_text()
    assert "`triangle3`" in table and "`triangle3_redundant`" in table
    assert "| `alpha1` | - |" in table and "| `beta` |" in table
    data = json.loads(paths["json"].read_text())
    assert [r["cluster"] for r in data["rows"]] == ["triangle3", "triangle3_redundant"]
    with paths["csv"].open() as f:
        head = f.readline().strip().split(",")
    assert "rms_alpha1" in head and "rms_beta" in head and "peak_condition" in head
    assert paths["png"].stat().st_size > 10_000


def test_run_writes_a_redundant_clusters_results_folder(tmp_path):
    from clusterspace.cli import main

    out = tmp_path / "run"
    code = main(["run", str(short_passage(tmp_path, 3.0)), "--cluster", "triangle3_redundant",
                 "--out", str(out), "-q"])
    assert code == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics["variables"]) == set(RED.cluster_vars)
    with (out / "timeseries.csv").open() as f:
        head = f.readline().strip().split(",")
        row = f.readline().strip().split(",")
    assert len(row) == len(head)
    assert [h for h in head if h.startswith("des_") and not h.startswith("des_rate")] == [
        f"des_{v}" for v in RED.cluster_vars]
    sc = json.loads((out / "scenario.json").read_text())
    assert sc["cluster"] == "triangle3_redundant"
    assert (out / "log.mcap").stat().st_size > 0 and (out / "history.png").exists()


def test_analyze_compare_writes_both_condition_maps_and_the_passage_table(tmp_path, capsys):
    from clusterspace.cli import main

    out = tmp_path / "cmp"
    code = main(["analyze", "triangle3", "--compare", "triangle3_redundant",
                 "--x", "beta:170:190:5", "--y", "q/p:0.8:1.2:5",
                 "--passage", str(short_passage(tmp_path, 4.0)), "--out", str(out)])
    assert code == 0
    data = json.loads((out / "condition_compare.json").read_text())
    assert data["clusters"] == ["triangle3", "triangle3_redundant"]
    assert data["singular_points"] == {"triangle3": 1, "triangle3_redundant": 0}
    assert data["max_finite"]["triangle3_redundant"] < 100
    assert data["max_finite"]["triangle3"] > 1e2
    assert len(data["condition"]["triangle3"]) == 5
    assert (out / "condition_compare.png").stat().st_size > 10_000
    table = (out / "passage.md").read_text()
    assert "`triangle3_redundant`" in table and "`alpha2`" in table
    passage = json.loads((out / "passage.json").read_text())
    assert [len(r["series"]["t"]) for r in passage["rows"]] == [40, 40]
    assert "triangle3_redundant: " in capsys.readouterr().out


def test_passage_refuses_a_scenario_without_a_robot_path():
    from clusterspace.analysis.passage import load_passage

    with pytest.raises(ValueError, match=r"desired\.type: expected 'robot_path'"):
        load_passage("paper-fig7")
    with pytest.raises(ValueError, match=PASSAGE):
        load_passage("no-such-passage")


def test_analyze_compare_on_the_command_line_rejects_an_unknown_passage(tmp_path):
    env = {**os.environ, "PYTHONPATH": SRC}
    proc = subprocess.run(
        [sys.executable, "-m", "clusterspace", "analyze", "triangle3", "--compare",
         "triangle3_redundant", "--passage", "no-such", "--out", str(tmp_path / "o")],
        capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode != 0
    assert PASSAGE in proc.stderr
    assert not (tmp_path / "o").exists()


def test_a_redundant_scenario_refuses_what_it_cannot_run_by_name():
    import tomllib

    from clusterspace.scenario.schema import ScenarioError, parse_scenario

    path = Path(SRC) / "clusterspace/scenario/scenarios/line-up.toml"
    data = tomllib.loads(path.read_text())
    data["cluster"] = "triangle3_redundant"
    with pytest.raises(ScenarioError) as err:
        parse_scenario(data)
    msg = str(err.value)
    assert "desired.type: a redundant cluster (triangle3_redundant) takes 'robot_path'" in msg
    assert "initial.poses: a redundant cluster" in msg
    assert "templates: not supported with a redundant cluster" in msg


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (lambda d: d.update(times=[0.0, 5.0, 5.0, 60.0]), "times: key times must increase"),
        (lambda d: d.update(times=[0.0, 60.0]), "poses: expected one list of poses per key"),
        (lambda d: d["poses"][1].pop(), "same number of robots at every key time"),
        (lambda d: [p.pop() for p in d["poses"]], "desired.poses: expected 3 poses per key"),
        (lambda d: d["poses"][0][0].append(1.0), "desired.robot_path.poses.0.0"),
    ],
)
def test_robot_path_errors_name_the_field(edit, field):
    import tomllib

    from clusterspace.scenario.schema import ScenarioError, parse_scenario

    text = (Path(SRC) / "clusterspace/scenario/scenarios" / f"{PASSAGE}.toml").read_text()
    data = tomllib.loads(text)
    edit(data["desired"])
    with pytest.raises(ScenarioError, match=field):
        parse_scenario(data)


def test_run_on_a_cluster_that_does_not_fit_names_the_field(tmp_path):
    from clusterspace.cli import main

    code = main(["run", "paper-fig7", "--cluster", "triangle3_redundant",
                 "--out", str(tmp_path / "o"), "-q"])
    assert code != 0 and not (tmp_path / "o").exists()


def test_docstring_examples_of_the_redundant_triangle_run():
    import doctest
    import importlib

    result = doctest.testmod(importlib.import_module("clusterspace.kinematics.redundant"),
                             optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0
