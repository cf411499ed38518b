"""Scenario files: validation names the field; bundled scenarios load; conventions convert."""

from __future__ import annotations

import math
import tomllib
from importlib import resources

import numpy as np
import pytest

from clusterspace.scenario.build import cluster_rates, cluster_values, initial_poses, make_cluster
from clusterspace.scenario.schema import (
    ScenarioError,
    bundled_scenarios,
    load_scenario,
    parse_scenario,
)


def _fig7() -> dict:
    text = (resources.files("clusterspace.scenario") / "scenarios" / "paper-fig7.toml").read_text()
    return tomllib.loads(text)


def test_bundled_scenarios_load():
    names = bundled_scenarios()
    for name in ("paper-fig6", "paper-fig7", "paper-fig6-tuned", "paper-fig7-tuned"):
        assert name in names
        sc = load_scenario(name)
        assert sc.name == name
        assert sc.heading_convention == "compass"
    assert load_scenario("paper-fig7").controlled == ("xc", "yc", "thc", "p", "q", "beta")
    assert load_scenario("paper-fig6").controlled == ("thc", "d")


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (lambda d: d["robots"].update(wheels=4), "robots.wheels: unknown key"),
        (lambda d: d.update(colour="red"), "colour: unknown key"),
        (lambda d: d["sensors"]["gps"].update(rate_hz="fast"), "sensors.gps.rate_hz"),
        (lambda d: d["sensors"]["gps"].update(rate_hz="5"), "sensors.gps.rate_hz"),
        (lambda d: d["sensors"]["gps"].update(rate_hz=-5.0), "sensors.gps.rate_hz"),
        (lambda d: d.update(servo_rate_hz=0), "servo_rate_hz"),
        (lambda d: d.update(duration=-3.0), "duration"),
        (lambda d: d.update(cluster="hexagon"), "cluster: unknown cluster 'hexagon'"),
        (lambda d: d["controller"]["kp"].update(size=1.0), "controller.kp.size"),
        (lambda d: d["controller"].update(law="Q"), "controller.law"),
        (lambda d: d["controller"].update(kd={"xc": 1.0}), "controller"),
        (lambda d: d["desired"].update(type="spiral"), "desired"),
        (lambda d: d["desired"].update(diameter="ten"), "desired.circle.diameter"),
        (lambda d: d["estimator"].update(type="magic"), "estimator.type"),
        (lambda d: d["initial"]["cluster"].pop("p"), "initial.cluster: missing ['p']"),
        (lambda d: d.update(seed=1.5), "seed"),
        (lambda d: d["scoring"].update(start=1000.0), "scoring.start"),
        (lambda d: d["controller"]["limits"].update(robot_speed=-1.0),
         "controller.limits.robot_speed"),
        (lambda d: d.pop("heading_convention"), "heading_convention"),
    ],
)
def test_malformed_scenario_names_the_field(edit, field):
    data = _fig7()
    edit(data)
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(data, "bad.toml")
    assert field in str(exc.value)
    assert isinstance(exc.value, ValueError)


def test_bad_file_and_bad_name(tmp_path):
    with pytest.raises(ScenarioError, match=r"neither a scenario file nor a bundled .*paper-fig7"):
        load_scenario("paper-fig99")
    p = tmp_path / "broken.toml"
    p.write_text("cluster = [")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(p)


def test_compass_conversion_of_angles():
    cl = make_cluster(load_scenario("paper-fig7"))
    v = cluster_values(cl, {"thc": 0.0, "beta": 90.0, "phi1": 30.0, "p": 10.0}, "compass")
    assert v["thc"] == pytest.approx(math.pi / 2)  # compass north is ENU +90 deg
    assert v["beta"] == pytest.approx(-math.pi / 2)
    assert v["phi1"] == pytest.approx(-math.radians(30))
    assert v["p"] == 10.0
    e = cluster_values(cl, {"thc": 0.0, "beta": 90.0}, "enu")
    assert e["thc"] == 0.0 and e["beta"] == pytest.approx(math.pi / 2)
    r = cluster_rates(cl, {"thc": 1.5, "xc": 0.2}, "compass")
    assert r["thc"] == pytest.approx(-math.radians(1.5)) and r["xc"] == 0.2


def test_initial_poses_match_the_papers_fig6_start():
    sc = load_scenario("paper-fig6")
    cl = make_cluster(sc)
    R0 = initial_poses(sc, cl)
    # thc = 90 deg compass: robot 1 east of the centroid; d is half the robots' distance
    # (docs/design.md §3), so they start 8 m apart.
    assert R0[0] == pytest.approx(4.0) and R0[3] == pytest.approx(-4.0)
    assert R0[1] == pytest.approx(0.0) and R0[4] == pytest.approx(0.0)
    # Facing north: ENU yaw 90 deg.
    assert np.allclose([R0[2], R0[5]], math.pi / 2)


def _base_holonomic() -> dict:
    d = _fig7()
    d["robots"]["model"] = "holonomic"
    d["duration"] = 30.0
    d["scoring"]["start"] = 1.0
    return d


def test_waypoint_scenario_builds_and_follows_the_segments():
    from clusterspace.sim import simulate

    d = _base_holonomic()
    d["desired"] = {"type": "waypoints", "points": [[5.0, 0.0], [5.0, 5.0], [0.0, 5.0]],
                    "speed": 0.4, "fixed": {"thc": 0.0, "p": 10.0, "q": 10.0, "beta": 90.0}}
    d["initial"]["cluster"]["phi1"] = 0.0
    rec, metrics, session = simulate(parse_scenario(d))
    cl = session.cluster
    end = rec.C_true[-1]
    assert end[cl.index("xc")] == pytest.approx(0.0, abs=0.7)
    assert end[cl.index("yc")] == pytest.approx(5.0, abs=0.7)
    assert set(metrics["variables"]) == {"xc", "yc", "thc", "p", "q", "beta"}


def test_timetable_scenario_reads_its_csv_next_to_the_file(tmp_path):
    from clusterspace.sim import simulate

    text = (resources.files("clusterspace.scenario") / "scenarios" / "paper-fig7.toml").read_text()
    a, b = text.index("[desired]"), text.index("[scoring]")
    text = text[:a] + '[desired]\ntype = "timetable"\ncsv = "table.csv"\n\n' + text[b:]
    text = text.replace('model = "differential_drive"', 'model = "holonomic"')
    text = text.replace("duration = 105.0", "duration = 30.0")
    (tmp_path / "table.csv").write_text("t,xc,yc,p,thc_deg\n0,5,0,10,0\n20,5,3,11,30\n")
    (tmp_path / "s.toml").write_text(text)
    sc = load_scenario(tmp_path / "s.toml")
    assert sc.desired.csv == str(tmp_path / "table.csv")
    rec, _, session = simulate(sc)
    cl = session.cluster
    k = int(np.searchsorted(rec.t, 25.0))
    assert rec.C_des[k, cl.index("yc")] == 3.0 and rec.C_des[k, cl.index("p")] == 11.0
    # thc_deg is compass (the scenario's convention): 30 deg compass = 60 deg ENU
    assert rec.C_des[k, cl.index("thc")] == pytest.approx(math.radians(60))
    # variables without a column keep their initial value (here q = 10 m)
    assert rec.C_des[k, cl.index("q")] == pytest.approx(10.0)
    # the robots followed it (raw GPS noise jitters the true p by a few tenths)
    late = rec.t >= 22.0
    assert abs(rec.C_true[late, cl.index("p")].mean() - 11.0) < 0.4


def test_a_planar_scenario_turned_3d_is_told_what_a_3d_scenario_needs():
    from clusterspace.scenario.schema import ScenarioError, load_scenario, parse_scenario

    data = load_scenario("paper-fig7").model_dump(mode="json")
    data["cluster"] = "triangle3_4dof"
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(data, "drones.toml")
    msg = str(exc.value)
    for part in ("heading_convention: 'triangle3_4dof' is a 3-D cluster",
                 "robots.model: 'differential_drive' is a planar robot",
                 "sensors.attitude: 3-D robots need an attitude sensor",
                 "controller.kp.thc: unknown cluster variable"):
        assert part in msg, msg
