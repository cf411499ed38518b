"""Force-level control through scenario files and the command line: the ``[dynamics]``,
``[environment]`` and ``[controller.dynamic]`` sections, the rigid-body plant, the bundled
boat and rover scenarios and ``clusterspace compare`` (docs/dynamics.md).

Durations are short: the decoupling and convergence figures need tens of simulated seconds,
the command-line runs a few.
"""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from clusterspace.scenario import ScenarioError, load_scenario, parse_scenario
from clusterspace.scenario.build import make_body
from clusterspace.sim import build_session
from clusterspace.sim.compare import compare, parse_laws, parse_step
from clusterspace.sim.dynamic_plant import DynamicPlant, GustProcess
from clusterspace.sim.plant import SimulatedPlant, build_plant

ROOT = Path(__file__).resolve().parents[1]
BUNDLED = ROOT / "src" / "clusterspace" / "scenario" / "scenarios"


def _data(name: str) -> dict:
    return tomllib.loads((BUNDLED / f"{name}.toml").read_text())


def _with(data: dict, path: str, value) -> dict:
    """A deep copy of ``data`` with the dotted ``path`` set (``None`` deletes it)."""
    out = json.loads(json.dumps(data))
    *head, last = path.split(".")
    node = out
    for k in head:
        node = node.setdefault(k, {})
    if value is None:
        node.pop(last, None)
    else:
        node[last] = value
    return out


def _boats(**changes) -> dict:
    data = _data("boats-2")
    data["desired"]["csv"] = str(BUNDLED / "boats-2.csv")
    for k, v in changes.items():
        data = _with(data, k.replace("__", "."), v)
    return data


# ------------------------------------------------------------------------------- schema
@pytest.mark.parametrize(("edit", "field"), [
    (lambda d: _with(d, "dynamics", None), "controller.law"),
    (lambda d: _with(d, "robots.model", "differential_drive"), "robots.model"),
    (lambda d: _with(_with(d, "dynamics", None), "controller.law", "P"), "environment"),
    (lambda d: _with(d, "dynamics.preset", "amigobot"), "environment"),
    (lambda d: _with(d, "estimator.type", "fused"), "estimator.type"),
    (lambda d: _with(d, "dynamics", {"kind": "vessel", "mass": 50.0}), "dynamics.inertia"),
    (lambda d: _with(d, "dynamics", {"preset": "otter", "kind": "rover"}), "dynamics.kind"),
    (lambda d: _with(d, "dynamics.force_max", [100.0, -1.0, 10.0]), "dynamics.force_max"),
    (lambda d: _with(d, "controller.dynamic.bandwidths", {"dd": 1.0}),
     "controller.dynamic.bandwidths.dd"),
    (lambda d: _with(d, "controller.dynamic.mismatch.mass", -0.3),
     "controller.dynamic.mismatch.mass"),
    (lambda d: _with(d, "controller.dynamic.observer_bandwidth", 0), "observer_bandwidth"),
    (lambda d: _with(d, "environment.gust_sigma", -1.0), "environment.gust_sigma"),
    (lambda d: _with(d, "controller.law", "computed_torque"), "controller.law"),
    (lambda d: _with(d, "dynamics.payload_kg", 5.0), "dynamics.payload_kg"),
])
def test_a_malformed_dynamics_section_names_the_field(edit, field):
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(edit(_boats()), "boats-2 (edited)")
    assert field in str(exc.value)


def test_scenarios_without_dynamics_keep_the_kinematic_plant_and_the_velocity_law():
    sc = load_scenario("paper-fig7")
    assert sc.dynamics is None and sc.environment is None and sc.controller.law == "P"
    assert isinstance(build_plant(sc), SimulatedPlant)
    # "velocity" names the velocity-level law its gains make: the same run as "P"
    data = _with(_with(_data("paper-fig7"), "duration", 3.0), "scoring.start", 0.0)
    runs = []
    for law in ("P", "velocity"):
        session = build_session(parse_scenario(_with(data, "controller.law", law)))
        runs.append([r.commands.copy() for r in session.run(30)])
    assert all(np.array_equal(a, b) for a, b in zip(*runs, strict=True))
    assert np.abs(runs[0][-1]).max() > 0


def test_presets_and_mismatch_build_the_stated_bodies():
    sc = parse_scenario(_boats(controller__dynamic__mismatch={"mass": 1.3, "drag": 0.5,
                                                               "environment": "calm"}))
    plant_body, model = make_body(sc), make_body(sc, model_of_controller=True)
    assert plant_body.name == "Otter USV" and plant_body.mass == pytest.approx(80.0)
    assert plant_body.actuation.upper.tolist() == pytest.approx([239.4, 239.4, 73.6])
    assert plant_body.environment.current.tolist() == [0.0, 0.3]
    assert model.mass == pytest.approx(1.3 * plant_body.mass)
    assert model.added_mass == pytest.approx(1.3 * plant_body.added_mass)
    assert model.linear_damping == pytest.approx(0.5 * plant_body.linear_damping)
    assert model.environment.calm and not plant_body.environment.calm
    rover = make_body(load_scenario("rovers-3-dynamic"))
    assert rover.mass == pytest.approx(3.6) and rover.environment.calm
    assert rover.actuation.names == ("X", "Y", "N")


# ------------------------------------------------------------------------------- plant
def test_the_robots_velocity_loop_holds_the_commanded_velocity_in_a_current():
    body = make_body(parse_scenario(_boats()))  # Otter, 0.3 m/s current to the north
    plant = DynamicPlant(body, [[0.0, 0.0, 0.0]], [], np.random.default_rng(0),
                         mode="velocity", internal_step=0.05, velocity_bandwidth=2.0)
    plant.actuate(0.0, np.array([[1.0, 0.0, 0.0]]))
    for t in (20.0, 30.0):
        plant.advance(t)
        u, v, r = plant.true_velocities()[0]  # body axes, over the ground (not the water)
        # the integral holds the sway velocity at zero against the current
        assert u == pytest.approx(1.0, abs=0.01) and abs(v) < 0.01 and abs(r) < 0.01
    assert np.hypot(*plant.true_poses()[0, :2]) > 25.0
    assert plant.effort["energy_J"] > 0 and plant.effort["peak"][0] > 0


def test_the_force_mode_plant_integrates_the_rigid_body_model():
    from clusterspace.models.dynamics import step

    body = make_body(parse_scenario(_boats()))
    X0 = np.zeros((2, 6))
    X0[1, :3] = [0.0, 10.0, 1.0]
    plant = DynamicPlant(body, X0[:, :3], [], np.random.default_rng(0), mode="force",
                         internal_step=0.05)
    u = np.array([[100.0, 20.0, 5.0], [400.0, -30.0, -5.0]])  # the second beyond X's limit
    plant.actuate(0.0, u)
    plant.advance(2.0)
    X = X0.copy()
    for _ in range(40):
        X = step(body, X, body.actuation.saturate(u), 0.05)
    assert np.allclose(plant.X, X, atol=1e-12)
    assert plant.effort["peak"][0] == pytest.approx(239.4)  # saturated: the limit
    with pytest.raises(ValueError, match="commands"):
        plant.actuate(2.0, np.zeros((2, 2)))


def test_gusts_have_the_stated_spread_and_repeat_with_the_seed():
    a = GustProcess(1.5, 4.0, np.random.default_rng([3, 1]))
    b = GustProcess(1.5, 4.0, np.random.default_rng([3, 1]))
    xa = np.array([a.advance(0.5).copy() for _ in range(20000)])
    xb = np.array([b.advance(0.5).copy() for _ in range(20000)])
    assert np.array_equal(xa, xb)
    assert xa.std(axis=0) == pytest.approx([1.5, 1.5], rel=0.15)
    lag = round(4.0 / 0.5)  # correlation exp(-1) one correlation time apart
    rho = np.corrcoef(xa[:-lag, 0], xa[lag:, 0])[0, 1]
    assert rho == pytest.approx(math.exp(-1), abs=0.1)


def test_a_force_law_commands_zero_forces_when_its_desired_motion_turns_non_finite():
    sc = parse_scenario(_boats(duration=3.0, scoring={"start": 0.0}))
    session = build_session(sc)
    recs = session.run(20)
    assert np.abs(recs[-1].commands).max() > 0
    C_hold = recs[-1].C_des
    session.desired = lambda t: (np.full(6, np.nan) if t > 2.05 else C_hold, np.zeros(6))
    assert not session.step().held  # t = 2.0: still finite
    rec = session.step()
    assert rec.held and rec.reason == "controller: no input"
    assert not np.abs(rec.commands).any()


def test_a_force_law_refuses_a_plant_that_takes_velocities():
    from clusterspace.models import HolonomicRobot
    from clusterspace.scenario.build import build_session as build_on

    sc = parse_scenario(_boats())
    kinematic = SimulatedPlant(HolonomicRobot(2), np.zeros((2, 3)), [],
                               np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"controller\.law: 'partitioned' sends actuator forces"):
        build_on(sc, kinematic)


# --------------------------------------------------------------------- acceptance figures
def test_partitioned_control_decouples_a_step_in_d_against_the_jacobian_transpose():
    """Exact model (it knows the 0.3 m/s current): a 1 m step in d moves xc, yc and thc by
    less than 2% of the step; the Jacobian-transpose law's figure, from the same run, is
    larger."""
    sc = parse_scenario(_boats())
    cmp = compare(sc, ["jacobian_transpose", "partitioned"], step=("d", 1.0), step_time=10.0,
                  step_duration=15.0, duration=2.0)
    rows = {r["law"]: r for r in cmp.rows}
    near = {law: max(r[f"coupling_{v}"] for v in ("xc", "yc", "thc"))
            for law, r in rows.items()}
    print("decoupling (largest of xc, yc, thc / step in d):", near)
    assert near["partitioned"] < 0.02
    assert near["partitioned"] < near["jacobian_transpose"]
    assert rows["partitioned"]["step_reached"] == pytest.approx(1.0, abs=0.05)


@pytest.mark.parametrize("mass", [1.3, 0.7])
def test_partitioned_control_converges_with_a_30_percent_mass_error_in_a_current(mass):
    """The model is 30% heavier (or lighter) and knows no current; the 0.3 m/s current
    pushes the line across; integral action brings every variable to its setpoint."""
    data = _boats(duration=40.0, controller__dynamic__mismatch={"mass": mass,
                                                                "environment": "calm"},
                  desired={"type": "regulation", "steps": [{"t": 3.0, "values": {"d": 8.0}}]})
    session = build_session(parse_scenario(data))
    cl = session.cluster
    recs = session.run(400)
    C = np.array([cl.forward(r.R_true) for r in recs[-50:]])  # the last 5 s
    want = recs[-1].C_des
    err = np.abs(C - want)
    err[:, cl.angle_mask] = np.abs(np.mod(C - want + np.pi, 2 * np.pi) - np.pi)[:, cl.angle_mask]
    print(f"mass x{mass}: largest error over the last 5 s:",
          dict(zip(cl.cluster_vars, err.max(axis=0).round(4).tolist(), strict=True)))
    assert err[:, cl.index("d")].max() < 0.1
    assert err[:, [cl.index("xc"), cl.index("yc")]].max() < 0.15
    assert err[:, [cl.index("thc"), cl.index("phi1"), cl.index("phi2")]].max() < math.radians(3)


# --------------------------------------------------------------------- command line
def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"))
    return subprocess.run([sys.executable, "-m", "clusterspace", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=600)


def _short_copy(tmp_path: Path, name: str, duration: float) -> Path:
    text = (BUNDLED / f"{name}.toml").read_text()
    text = text.replace(f"duration = {load_scenario(name).duration}", f"duration = {duration}")
    text = text.replace("\n[scoring]\nstart = ", "\n[scoring]\nstart = 0.0 # ")
    if name == "boats-2":
        text = text.replace('csv = "boats-2.csv"', f'csv = "{BUNDLED / "boats-2.csv"}"')
    path = tmp_path / f"{name}-short.toml"
    path.write_text(text)
    assert load_scenario(path).duration == duration
    return path


def test_a_dynamic_scenario_runs_from_the_command_line_with_the_usual_outputs(tmp_path):
    path = _short_copy(tmp_path, "kayaks-3", 6.0)
    out = tmp_path / "run"
    p = _cli("run", str(path), "--out", str(out), "-q", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    for f in ("metrics.json", "timeseries.csv", "log.mcap", "overhead.png", "history.png",
              "scenario.json"):
        assert (out / f).stat().st_size > 0, f
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics["effort"]["peak"]) == {"X", "Y", "N"}
    assert metrics["effort"]["energy_J"] > 0 and "max_robot_force_commanded" in metrics
    with open(out / "timeseries.csv") as f:
        head = next(csv.reader(f))
    assert {"robot1_X", "robot3_N"} <= set(head)


def test_compare_writes_one_table_and_one_plot(tmp_path):
    path = _short_copy(tmp_path, "boats-2", 3.0)
    out = tmp_path / "cmp"
    p = _cli("compare", str(path), "--laws", "velocity,partitioned", "--out", str(out),
             "--step", "d=1", "--step-time", "2", "--step-duration", "3", "-q", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    with open(out / "compare.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["law"] for r in rows] == ["velocity", "partitioned"]
    for col in ("mse_xc", "mse_d", "peak_X", "peak_Y", "peak_N", "energy_J", "coupling_xc",
                "coupling_thc", "coupling_max", "step_reached"):
        assert all(math.isfinite(float(r[col])) for r in rows), col
    assert "coupling_d" not in rows[0]  # the stepped variable is not its own coupling
    data = json.loads((out / "compare.json").read_text())
    assert data["step"]["variable"] == "d" and data["step"]["size"] == 1.0
    assert "| partitioned |" in (out / "compare.md").read_text()
    assert (out / "compare.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "| velocity |" in p.stdout


def test_compare_refuses_bad_laws_and_force_laws_on_kinematic_robots(tmp_path):
    p = _cli("compare", "paper-fig7", "--laws", "velocity,pid", "--out", "x", cwd=tmp_path)
    assert p.returncode != 0 and "--laws" in p.stderr and "pid" in p.stderr
    p = _cli("compare", "paper-fig7", "--laws", "partitioned", "--out", "x", cwd=tmp_path)
    assert p.returncode != 0 and "controller.law" in p.stderr and "[dynamics]" in p.stderr
    assert not (tmp_path / "x").exists()
    with pytest.raises(ValueError, match="--step"):
        parse_step("d=0")
    with pytest.raises(ValueError, match="twice"):
        parse_laws("velocity,velocity")
