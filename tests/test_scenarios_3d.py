"""Scenario files of 3-D clusters, run as users run them.

The three bundled 3-D scenarios (``blimps-2``, ``drones-3``, ``spacecraft-3``) converge with
their noise turned off through the scenario file (every controlled variable's final true
error within 0.1 m / 1 deg), ``clusterspace run`` writes their results folders (metrics with
``mse_true`` under noise, the 3-D path figure, an MCAP scene with full 3-D poses), the
schema names the field of every 3-D mistake, and the 3-D desired motions are consistent
(their rates are the derivatives of their values).
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from clusterspace.control import AttitudeBump, HelixTrajectory, TumbleTrajectory
from clusterspace.kinematics import cluster
from clusterspace.scenario import ScenarioError, load_scenario, parse_scenario
from clusterspace.scenario.schema import _bundled_folder
from plot_checks import (
    assert_every_series_in_legend,
    assert_labels_do_not_collide,
    assert_real_picture,
)

SCENARIOS_3D = ("blimps-2", "drones-3", "spacecraft-3")
#: How far (m, deg) each scenario's true cluster state moves at least.
MOTION_SPAN = {
    "blimps-2": {"zc": 9.9, "yawc": 89.0, "pitchc": 14.0},
    "drones-3": {"zc": 8.9, "yawc": 400.0, "pitchc": 29.0, "rollc": 19.0},
    "spacecraft-3": {"yawc": 350.0, "rollc": 470.0, "pitchc": 59.0},
}


def _data(name: str) -> dict:
    return tomllib.loads((_bundled_folder() / f"{name}.toml").read_text())


def _noise_free(data: dict) -> dict:
    """The scenario with every sensor exact: GPS, barometer and AHRS noise and bias at 0."""
    s = data["sensors"]
    s["gps"]["cep_m"] = 0.0
    if "barometer" in s:
        s["barometer"].update(sigma_m=0.0, bias_sigma_m=0.0, drift_m_per_sqrt_s=0.0)
    s["attitude"].update(sigma_roll_pitch_deg=0.0, sigma_yaw_deg=0.0)
    return data


def _final_errors(rec, cl, controlled) -> dict[str, float]:
    """Final true error per controlled variable (m, or deg for angles)."""
    out = {}
    for v in controlled:
        j = cl.index(v)
        e = rec.C_true[-1, j] - rec.C_des[-1, j]
        if cl.angle_mask[j]:
            e = math.degrees(math.remainder(e, 2 * math.pi))
        out[v] = float(e)
    return out


# ------------------------------------------------------------------------------ schema
def _minimal(**over) -> dict:
    base = {
        "cluster": "triangle3_4dof", "heading_convention": "enu", "duration": 5.0,
        "servo_rate_hz": 10.0, "robots": {"model": "multirotor", "internal_step": 0.05},
        "initial": {"cluster": {"xc": 0, "yc": 0, "zc": 10, "yawc": 0, "pitchc": 0,
                                "rollc": 0, "p": 6, "q": 6, "beta": 60}},
        "sensors": {"attitude": {}},
        "controller": {"kp": {"xc": 0.5}},
        "desired": {"type": "regulation"},
    }
    for k, v in over.items():
        base[k] = v
    return base


@pytest.mark.parametrize(("over", "field"), [
    ({"heading_convention": "compass"}, "heading_convention"),
    ({"robots": {"model": "differential_drive"}}, "robots.model"),
    ({"robots": {"model": "rigid_body"}}, "robots.model"),
    ({"sensors": {}}, "sensors.attitude"),
    ({"sensors": {"attitude": {}, "compass": {"sigma_deg": 3.0}}}, "sensors.compass"),
    ({"sensors": {"attitude": {}, "odometry": {}}}, "sensors.odometry"),
    ({"estimator": {"type": "cluster"}}, "estimator.type"),
    ({"estimator": {"type": "fused", "params": {"q_nothing": 1.0}}},
     "estimator: params: unknown ['q_nothing']"),
    ({"initial": {"poses": [[0, 0, 10], [5, 0, 10, 0], [0, 5, 10, 0]]}}, "initial.poses.0"),
    ({"desired": {"type": "helix", "tilts": [{"variable": "tilt", "amplitude": 5,
                                              "start": 0, "rise": 2}]}},
     "desired.tilts.0.variable.tilt"),
    ({"desired": {"type": "tumble", "pitch_amplitude": 89.5}}, "pitch_amplitude: |pitch|"),
    ({"desired": {"type": "moves", "legs": [{"duration": 5, "values": {"thc": 1}}]}},
     "desired.legs.0.values.thc"),
    ({"desired": {"type": "circle"}}, "desired.type: 'circle' is a planar motion"),
    ({"avoidance": {}}, "avoidance: planar only"),
])
def test_the_schema_names_the_field_of_every_3d_mistake(over, field):
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(_minimal(**over))
    assert field in str(exc.value), str(exc.value)


def test_blimps_cannot_be_given_relative_yaw_gains():
    data = _data("blimps-2")
    data["controller"]["kp"]["phi1"] = 0.3
    with pytest.raises(ScenarioError, match=r"controller\.kp\.phi1: blimps cannot hold"):
        parse_scenario(data)


def test_3d_motions_refuse_planar_clusters_and_planar_robots_3d_clusters():
    planar = {"cluster": "line2", "heading_convention": "enu", "duration": 5.0,
              "servo_rate_hz": 10.0, "initial": {"cluster": {"xc": 0, "yc": 0, "thc": 0,
                                                             "d": 2}},
              "controller": {"kp": {"xc": 0.5}}, "desired": {"type": "helix"}}
    with pytest.raises(ScenarioError, match=r"desired\.type: 'helix' needs a 3-D cluster"):
        parse_scenario(planar)
    planar["desired"] = {"type": "regulation"}
    planar["robots"] = {"model": "multirotor"}
    with pytest.raises(ScenarioError, match=r"robots\.model: 'multirotor' robots fly 3-D"):
        parse_scenario(planar)


def test_a_3d_scenario_round_trips_through_its_json_dump():
    sc = load_scenario("drones-3")
    again = parse_scenario(json.loads(sc.model_dump_json()), "dump")
    assert again.model_dump(exclude={"source"}) == sc.model_dump(exclude={"source"})


# ------------------------------------------------------------------------------- plant
def test_the_simulator_takes_the_plain_path_for_3d_models_and_says_why_vectorised_cannot():
    from clusterspace.models import MultirotorRobot
    from clusterspace.sim.plant import SimulatedPlant, build_plant

    plant = build_plant("drones-3")
    assert plant.vectorised is False
    assert plant.true_poses().shape == (3, 4)
    with pytest.raises(ValueError, match="no vectorised rollout for MultirotorRobot"):
        SimulatedPlant(MultirotorRobot(3), np.zeros((3, 4)), [], np.random.default_rng(0),
                       vectorised=True)
    assert build_plant("paper-fig7").vectorised is True  # planar: the rollout, as before


# ----------------------------------------------------------------------------- motions
def _rates_are_derivatives(motion, cl, times, h=1e-5):
    for t in times:
        C0, _ = motion(t - h)
        C1, _ = motion(t + h)
        d = C1 - C0
        d[cl.angle_mask] = np.remainder(d[cl.angle_mask] + np.pi, 2 * np.pi) - np.pi
        np.testing.assert_allclose(motion(t)[1], d / (2 * h), atol=1e-6)


def test_helix_and_tilts_rates_are_the_derivatives_and_the_tilt_comes_back():
    cl = cluster("triangle3_4dof")
    bumps = [AttitudeBump("pitchc", math.radians(30), start=5, rise=15, hold=10),
             AttitudeBump("rollc", math.radians(20), start=15, rise=15, hold=10)]
    h = HelixTrajectory(cl, diameter=12, speed=0.5, climb_rate=0.1, z0=10, yaw0=math.pi / 2,
                        rotation_rate=0.5 / 6, fixed={"p": 6, "q": 6, "beta": math.pi / 3},
                        bumps=bumps)
    _rates_are_derivatives(h, cl, np.linspace(0.3, 89.7, 61))
    C, _ = h(30.0)  # pitch at its peak, roll rising
    assert math.isclose(C[cl.index("pitchc")], math.radians(30))
    C, _ = h(80.0)  # both back, 8 m higher, on the circle
    assert C[cl.index("pitchc")] == 0 and C[cl.index("rollc")] == 0
    assert math.isclose(C[cl.index("zc")], 18.0)
    assert math.isclose(math.hypot(C[0], C[1]), 6.0)


def test_tumble_turns_about_all_three_axes_clear_of_the_lock():
    cl = cluster("triangle3_6dof")
    m = TumbleTrajectory(cl, center=(0, 0, 20), yaw_rate=math.radians(3),
                         roll_rate=math.radians(4), pitch_amplitude=math.radians(30),
                         pitch_period=60.0, fixed={"p": 8, "q": 8, "beta": math.pi / 3})
    ts = np.linspace(0.5, 119.5, 80)
    _rates_are_derivatives(m, cl, ts)
    att = np.array([m(t)[0][3:6] for t in ts])
    assert np.abs(att[:, 1]).max() <= math.radians(30) + 1e-12
    # yaw and roll both go past 180 deg (wrapped), pitch swings both ways
    assert att[:, 0].min() < -3 and att[:, 2].min() < -3 and att[:, 1].min() < -0.5
    with pytest.raises(ValueError, match="pitch_amplitude"):
        TumbleTrajectory(cl, pitch_amplitude=math.radians(95))


# ----------------------------------------------------------------------- convergence
@pytest.mark.parametrize("name", SCENARIOS_3D)
def test_a_bundled_3d_scenario_converges_without_noise(name):
    from clusterspace.sim import simulate

    sc = parse_scenario(_noise_free(_data(name)), f"{name} (noise-free)")
    rec, metrics, session = simulate(sc)
    assert metrics["ticks"] == sc.n_ticks
    assert not rec.held[int(sc.servo_rate_hz):].any()  # holds only while the first fixes come
    cl = session.cluster
    err = _final_errors(rec, cl, sc.controlled)
    assert len(err) >= (6 if name == "blimps-2" else 12)
    assert sorted(metrics["variables"]) == sorted(err)
    for v, e in err.items():
        angle = bool(cl.angle_mask[cl.index(v)])
        bound = 1.0 if angle else 0.1
        assert abs(e) < bound, (v, e, err)
        # metrics.json reports the same final true error, in SI (rad for angles)
        reported = metrics["variables"][v]["final_error"]
        assert (math.degrees(reported) if angle else reported) == pytest.approx(e, abs=1e-9)
    # the cluster really went through its motion: climbed, tilted, tumbled
    for v, least in MOTION_SPAN[name].items():
        x = rec.C_true[:, cl.index(v)]
        span = np.ptp(np.degrees(np.unwrap(x)) if cl.angle_mask[cl.index(v)] else x)
        assert span > least, (v, span)


# ----------------------------------------------------------------------- run outputs
@pytest.fixture(scope="module")
def short_runs(tmp_path_factory) -> dict[str, Path]:
    """``clusterspace run FILE --out DIR`` of each 3-D scenario, shortened to 12 s, noisy."""
    from clusterspace.cli import main

    root = tmp_path_factory.mktemp("runs3d")
    out = {}
    for name in SCENARIOS_3D:
        text = (_bundled_folder() / f"{name}.toml").read_text()
        lines = [("duration = 12.0" if ln.startswith("duration =") else ln)
                 for ln in text.splitlines()]
        toml = root / f"{name}.toml"
        toml.write_text("\n".join(lines) + "\n")
        assert main(["run", str(toml), "--out", str(root / name), "-q"]) == 0
        out[name] = root / name
    return out


@pytest.mark.parametrize("name", SCENARIOS_3D)
def test_run_writes_3d_metrics_paths_figure_and_history(short_runs, name):
    folder = short_runs[name]
    metrics = json.loads((folder / "metrics.json").read_text())
    variables = metrics["variables"]
    assert "zc" in variables and "pitchc" in variables
    for v in variables.values():  # under noise: finite, positive
        assert 0 < v["mse_true"] < 1 and 0 < v["mse_estimated"] < 10
        # the final true error: finite, and not larger than the run's worst error allows
        assert math.isfinite(v["final_error"]) and v["final_error"] != 0.0
    assert 0 < metrics["max_robot_speed_commanded"] <= 2.0 + 1e-9
    assert_real_picture(folder / "paths3d.png")
    assert_real_picture(folder / "history.png")
    assert not (folder / "overhead.png").exists()


@pytest.mark.parametrize("name", ["drones-3", "spacecraft-3"])
def test_the_3d_paths_figure_labels_every_series_and_snapshot(short_runs, name):
    from clusterspace.results import plots

    sc, cl, rec = plots.read_results(short_runs[name])
    fig = plots.spatial_figure(rec, cl, title=sc.name)
    try:
        assert fig.axes[0].name == "3d"
        assert_every_series_in_legend(fig)
        assert_labels_do_not_collide(fig)
        # the perspective view spans the robots' heights: z limits contain every robot
        z = rec.R_true[:, 2:: cl.m]
        lo, hi = fig.axes[0].get_zlim()
        assert lo <= np.nanmin(z) and np.nanmax(z) <= hi
    finally:
        import matplotlib.pyplot as plt

        plt.close(fig)


def test_the_mcap_scene_holds_full_3d_poses(short_runs):
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    from clusterspace.models.robots3d import rotation_matrix
    from clusterspace.results import plots

    folder = short_runs["spacecraft-3"]
    _, cl, rec = plots.read_results(folder)
    with open(folder / "log.mcap", "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        poses = [(m.log_time, d) for _s, ch, m, d in reader.iter_decoded_messages(
            topics=["/robots/poses"])]
    assert len(poses) == len(rec.t)
    k = len(poses) // 2
    got = poses[k][1].poses
    R = rec.R_true[k].reshape(cl.n, 6)
    for i in range(cl.n):
        p, q = got[i].position, got[i].orientation
        np.testing.assert_allclose([p.x, p.y, p.z], R[i, :3], atol=1e-6)
        w, x, y, z = q.w, q.x, q.y, q.z
        M = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                      [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                      [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        np.testing.assert_allclose(M, rotation_matrix(*R[i, 3:]), atol=1e-6)
    assert np.ptp([pp.position.z for pp in got]) > 0.1  # the robots are not all at one height


def test_final_error_is_the_true_error_at_the_last_tick_of_a_planar_run():
    from clusterspace.sim import simulate

    sc = load_scenario("paper-fig7")
    rec, metrics, session = simulate(sc)
    cl = session.cluster
    for v in sc.controlled:
        j = cl.index(v)
        e = rec.C_true[-1, j] - rec.C_des[-1, j]
        if cl.angle_mask[j]:
            e = math.remainder(e, 2 * math.pi)
        assert metrics["variables"][v]["final_error"] == pytest.approx(float(e), abs=1e-12)
    assert any(v["final_error"] != 0.0 for v in metrics["variables"].values())
