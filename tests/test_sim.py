"""The closed loop in simulation: the paper's experiments, faithfully and beaten.

Each bundled scenario is simulated once per test session (module-scope fixtures) at its
natural duration.
"""

from __future__ import annotations

import math
import tomllib
from importlib import resources

import numpy as np
import pytest

from clusterspace.base import wrap_angle
from clusterspace.loop.session import NO_FRESH_INPUT
from clusterspace.sim import (
    PAPER_FIG7_MSE,
    Session,
    build_session,
    load_scenario,
    parse_scenario,
    simulate,
)


def _data(name: str) -> dict:
    text = (resources.files("clusterspace.scenario") / "scenarios" / f"{name}.toml").read_text()
    return tomllib.loads(text)


@pytest.fixture(scope="module")
def fig7():
    return simulate("paper-fig7")


@pytest.fixture(scope="module")
def fig7_tuned():
    return simulate("paper-fig7-tuned")


@pytest.fixture(scope="module")
def fig6():
    return simulate("paper-fig6")


def _err(rec, cl, name, which="C_true"):
    j = cl.index(name)
    e = getattr(rec, which)[:, j] - rec.C_des[:, j]
    return np.asarray(wrap_angle(e)) if cl.angle_mask[j] else e


# ------------------------------------------------------------------------------ regulation
@pytest.mark.parametrize(("model", "tol"), [("holonomic", 1e-3), ("differential_drive", 0.05)])
def test_regulation_converges_without_noise(model, tol):
    # Holonomic robots converge to the setpoint exactly. Differential-drive robots, whose
    # look-ahead adapter drives a point ahead of the GPS-tracked centre, end in a small
    # wiggle instead: no smooth static feedback can stabilise a unicycle's centre at a point
    # (Brockett's condition), so they are held to a few centimetres, not to 1e-3.
    d = _data("paper-fig6")
    d["robots"]["model"] = model
    d["sensors"]["gps"]["cep_m"] = 0.0
    d["sensors"]["compass"]["sigma_deg"] = 0.0
    d["duration"] = 90.0
    d["servo_rate_hz"] = 10.0
    sc = parse_scenario(d)
    rec, _metrics, session = simulate(sc)
    cl = session.cluster
    late = rec.t >= 80.0
    for name in ("d", "thc"):
        assert np.abs(_err(rec, cl, name)[late]).max() < tol, name
    # It really moved there: d from 4 m to 10 m, thc from compass 90 deg to compass 0 deg.
    assert rec.C_true[0, cl.index("d")] == pytest.approx(4.0)
    assert rec.C_true[-1, cl.index("d")] == pytest.approx(10.0, abs=tol)
    assert rec.C_true[-1, cl.index("thc")] == pytest.approx(math.pi / 2, abs=tol)


def test_paper_fig6_holds_size_within_1m_after_the_transient(fig6):
    rec, metrics, session = fig6
    cl = session.cluster
    after = rec.t >= 40.0
    e_d = _err(rec, cl, "d")
    assert np.abs(e_d[after]).max() < 1.0
    assert np.abs(_err(rec, cl, "thc")[after]).max() < math.radians(15)
    # Before the step the setpoint was the start: a real transient happened.
    assert np.abs(e_d[(rec.t > 10) & (rec.t < 12)]).max() > 4.0
    v = metrics["variables"]["d"]
    assert v["settling_time"] is not None and 0 < v["settling_time"] < 30
    assert abs(v["steady_state_error"]) < 0.5
    assert metrics["max_robot_speed_commanded"] <= 1.0 + 1e-9


# ----------------------------------------------------------------------------- trajectory
def test_paper_fig7_tracking_errors_stay_bounded(fig7):
    rec, metrics, session = fig7
    cl = session.cluster
    scored = rec.t >= 5.0
    for name, bound in [("xc", 1.5), ("yc", 1.5), ("p", 1.5), ("q", 1.5),
                        ("thc", math.radians(20)), ("beta", math.radians(20))]:
        assert np.abs(_err(rec, cl, name)[scored]).max() < bound, name
    # The cluster went round the circle: the centroid covered every quadrant.
    ang = np.arctan2(rec.C_true[:, cl.index("yc")], rec.C_true[:, cl.index("xc")])
    assert np.histogram(ang, bins=4, range=(-math.pi, math.pi))[0].min() > 0
    assert metrics["max_robot_speed_commanded"] <= 1.0 + 1e-9


def test_differential_drive_robots_never_move_sideways(fig7):
    rec, _, session = fig7
    n = session.cluster.n
    for i in range(n):
        x, y, th = (rec.R_true[:, 3 * i + k] for k in range(3))
        dx, dy = np.diff(x), np.diff(y)
        mid = th[:-1] + 0.5 * np.asarray(wrap_angle(np.diff(th)))
        lateral = -np.sin(mid) * dx + np.cos(mid) * dy
        forward = np.cos(mid) * dx + np.sin(mid) * dy
        # Sideways motion per 0.1 s tick is only the chord error of a turning arc.
        assert np.abs(lateral).max() < 2e-3
        assert np.abs(forward).max() > 0.01


# ------------------------------------------------------------------- faithful and beaten
def test_faithful_paper_fig7_mse_estimated_within_1_5x_of_the_paper(fig7):
    _, metrics, _ = fig7
    for name, paper in PAPER_FIG7_MSE.items():
        ours = metrics["variables"][name]["mse_estimated"]
        assert paper / 1.5 <= ours <= paper * 1.5, (name, ours, paper)


def test_beat_paper_fig7_tuned_mse_true_at_most_a_tenth_of_the_paper(fig7_tuned, fig7):
    _, tuned, _ = fig7_tuned
    _, raw, _ = fig7
    for name, paper in PAPER_FIG7_MSE.items():
        ours = tuned["variables"][name]["mse_true"]
        assert ours <= paper / 10, (name, ours, paper)
        assert ours < raw["variables"][name]["mse_true"]


def test_tuned_scenarios_use_the_same_robots_and_sensors():
    for base in ("paper-fig6", "paper-fig7"):
        a, b = load_scenario(base), load_scenario(base + "-tuned")
        assert a.robots == b.robots and a.sensors == b.sensors and a.initial == b.initial
        assert a.desired == b.desired and a.servo_rate_hz == b.servo_rate_hz
        assert b.estimator.type == "fused" and b.controller.feedforward


# ---------------------------------------------------------------------------- determinism
def test_same_seed_gives_identical_results():
    d = _data("paper-fig7")
    d["duration"] = 20.0
    sc = parse_scenario(d)
    r1, m1, _ = simulate(sc)
    r2, m2, _ = simulate(sc)
    r3, _, _ = simulate(sc, seed=sc.seed + 1)
    for f in ("R_true", "R_hat", "C_hat", "dR_cmd", "commands"):
        assert np.array_equal(getattr(r1, f), getattr(r2, f), equal_nan=True), f
    for name in m1["variables"]:
        assert m1["variables"][name] == m2["variables"][name]
    assert not np.array_equal(r1.R_hat, r3.R_hat, equal_nan=True)


# ------------------------------------------------------------------------ session safety
def _fig7_session(**edits) -> Session:
    d = _data("paper-fig7")
    d["duration"] = 30.0
    d.update(edits)
    return build_session(parse_scenario(d))


def test_hold_latches_zero_commands_until_release():
    s = _fig7_session()
    for _ in range(10):
        rec = s.step()
    assert not rec.held and np.abs(rec.commands).max() > 0
    s.hold("e-stop")
    s.hold("second reason is ignored")
    recs = s.run(15)
    assert all(r.held and r.reason == "e-stop" for r in recs)
    assert all(not np.any(r.commands) and not np.any(r.dR_cmd) for r in recs)
    # The robots slow to a stop under zero commands (first-order velocity loop).
    p0, p1 = recs[-2].R_true, recs[-1].R_true
    assert np.abs(p1 - p0).max() < 0.02
    s.release()
    rec = s.step()
    assert not rec.held and rec.reason == "" and np.abs(rec.commands).max() > 0
    s.close()


def test_desired_is_replaceable_live_and_checked():
    s = _fig7_session()
    s.run(5)
    C = s.step().C_hat.copy()
    C[s.cluster.index("p")] = 12.0
    s.desired = C  # a constant setpoint
    rec = s.step()
    assert rec.C_des[s.cluster.index("p")] == 12.0 and not np.any(rec.dC_des)
    old = s.desired
    with pytest.raises(ValueError, match="desired"):
        s.desired = lambda t: (np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="desired"):
        s.desired = lambda t: (np.full(9, np.nan), np.zeros(9))
    assert s.desired is old
    # A motion that is fine when set but turns non-finite later stops the robots.
    t_bad = s.t + 0.5
    s.desired = lambda t: (C if t < t_bad else np.full(9, np.nan), np.zeros(9))
    recs = s.run(10)
    assert not recs[0].held
    assert all(r.held and r.reason == "controller: no input" and not np.any(r.commands)
               for r in recs if r.t >= t_bad)
    s.close()


class _CutLink:
    """A simulated plant whose sensor link is dead from ``t_from`` to ``t_to`` (a real
    failure mode: the radio drops; measurements taken meanwhile are lost)."""

    def __init__(self, plant, t_from: float, t_to: float = math.inf) -> None:
        self.plant, self.t_from, self.t_to, self.n = plant, t_from, t_to, plant.n

    def sense(self, t):
        got = self.plant.sense(t)
        return [] if self.t_from <= t < self.t_to else got

    def actuate(self, t, commands):
        self.plant.actuate(t, commands)

    def advance(self, t_next):
        self.plant.advance(t_next)

    def true_poses(self):
        return self.plant.true_poses()

    def close(self):
        self.plant.close()


def test_lost_inputs_command_zero_velocity_then_control_resumes():
    from clusterspace.sim import build_plant

    sc = load_scenario("paper-fig7")
    timeout = sc.estimator.timeout_s
    s = build_session(sc, _CutLink(build_plant(sc), 5.0, 9.0))
    recs = s.run(120)
    live = [r for r in recs if 0.5 <= r.t < 5.0]  # every robot seen by t = 0.2 s
    dead = [r for r in recs if 5.0 + timeout + 1e-9 < r.t < 9.0]
    back = [r for r in recs if r.t >= 9.5]
    assert live and not any(r.held for r in live)
    assert dead and all(r.held and r.reason.startswith(NO_FRESH_INPUT + ": robot ")
                        for r in dead)
    assert all(not np.any(r.commands) for r in dead)
    assert back and not any(r.held for r in back)
    assert max(np.abs(r.commands).max() for r in back) > 0.05
    s.close()


def test_nothing_is_commanded_before_any_measurement():
    from clusterspace.sim import build_plant

    sc = load_scenario("paper-fig7")
    s = build_session(sc, _CutLink(build_plant(sc), 0.0))
    recs = s.run(20)
    assert all(r.held and r.reason == NO_FRESH_INPUT + ": robot 1: no position fix yet"
               and r.R_hat is None for r in recs)
    assert all(not np.any(r.commands) for r in recs)
    s.close()


def test_vectorised_plant_gives_the_same_run_as_stepping_the_models(jit_on):
    from clusterspace.sim import build_plant

    d = _data("paper-fig7")
    d["duration"] = 15.0
    sc = parse_scenario(d)
    runs = []
    plants = [build_plant(sc, vectorised=False), build_plant(sc, backend="numpy"),
              build_plant(sc, backend="numba")]
    assert [p._rollout(0.005, 20) is None for p in plants] == [False, False, False]
    assert [p._rollout(0.005, 20).backend for p in plants[1:]] == ["numpy", "numba"]
    for plant in plants:
        s = build_session(sc, plant)
        runs.append(s.run(sc.n_ticks))
        s.close()
    for a, b in [*zip(runs[0], runs[1], strict=True), *zip(runs[0], runs[2], strict=True)]:
        assert np.allclose(a.R_true, b.R_true, atol=1e-9, rtol=0)
        # the same measurements at the same times, from the same random draws
        assert (a.R_hat is None) == (b.R_hat is None)
        if a.R_hat is not None:
            assert np.allclose(a.R_hat, b.R_hat, atol=1e-9, rtol=0, equal_nan=True)


def test_plant_backend_choice(jit_on, jit_off):
    from clusterspace.models import DifferentialDriveRobot
    from clusterspace.models.sensors import GPS
    from clusterspace.sim import SimulatedPlant

    robot = DifferentialDriveRobot(2, max_step=0.005)
    P0 = [[0, 0, 0], [1, 0, 0]]
    with pytest.raises(ValueError, match="backend"):
        SimulatedPlant(robot, P0, [GPS()], np.random.default_rng(0), backend="cuda")
    # an internal step the rollout cannot take is an error naming it, never a silent switch
    # to stepping the model; the plain path is chosen explicitly
    with pytest.raises(ValueError, match=r"internal_step: 0\.02 exceeds the robot model.s"):
        SimulatedPlant(robot, P0, [GPS()], np.random.default_rng(0), internal_step=0.02,
                       backend="numba")
    p = SimulatedPlant(robot, P0, [GPS()], np.random.default_rng(0), internal_step=0.02,
                       vectorised=False)
    p.actuate(0.0, np.array([[0.5, 0.0], [0.5, 0.0]]))
    p.advance(0.1)
    assert p.true_poses()[0, 0] > 0.0
    # and "numba" without numba says so when the plant is built
    jit_off()
    with pytest.raises(ValueError, match="numba"):
        SimulatedPlant(robot, P0, [GPS()], np.random.default_rng(0), backend="numba")
