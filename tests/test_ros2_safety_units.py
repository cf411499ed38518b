"""Validator, watchdog, velocity bounds and geodetic conversion, without DDS."""

from __future__ import annotations

import math

import numpy as np
import pytest

from clusterspace.io.ros2.geo import GeoOrigin
from clusterspace.io.ros2.transport import VelocityBounds
from clusterspace.io.ros2.validate import PlausibilityLimits, StateValidator
from clusterspace.io.ros2.watchdog import Watchdog

NOW = 1_700_000_000.0
Q0 = (0.0, 0.0, 0.0, 1.0)


def stamp(t: float) -> tuple[int, int]:
    return math.floor(t), round((t - math.floor(t)) * 1e9)


def odom_check(v: StateValidator, t: float, x: float, y: float, **kw):
    args = dict(now_wall=t, stamp=stamp(t), position=(x, y), quaternion=Q0, speeds=(0.5, 0.1),
                covariances=(([0.0] * 36, 6, False),))
    args.update(kw)
    return v.check(0, "odom", **args)


def test_validator_accepts_plausible_and_rejects_each_absurd_field():
    v = StateValidator(PlausibilityLimits(max_speed=2.0, max_jump=5.0))
    assert odom_check(v, NOW, 1.0, 2.0) is None
    assert odom_check(v, NOW + 0.1, 1.05, 2.0) is None
    t = NOW + 0.2
    assert "not finite" in odom_check(v, t, math.nan, 2.0)
    assert "not finite" in odom_check(v, t, 1.0, 2.0, quaternion=(0, 0, math.inf, 1))
    assert "jumped" in odom_check(v, t, 100.0, 2.0)
    assert "from the origin" in odom_check(StateValidator(), t, 5e6, 0.0)
    assert "|v|" in odom_check(v, t, 1.0, 2.0, speeds=(30.0, 0.0))
    assert "|omega|" in odom_check(v, t, 1.0, 2.0, speeds=(0.0, 100.0))
    assert "velocity not finite" in odom_check(v, t, 1.0, 2.0, speeds=(math.nan, 0.0))
    assert "norm" in odom_check(v, t, 1.0, 2.0, quaternion=(0, 0, 0, 0))
    bad_cov = [0.0] * 36
    bad_cov[0] = -1.0
    assert "negative" in odom_check(v, t, 1.0, 2.0, covariances=((bad_cov, 6, False),))
    asym = [0.0] * 36
    asym[1] = 1.0
    assert "symmetric" in odom_check(v, t, 1.0, 2.0, covariances=((asym, 6, False),))
    assert "not finite" in odom_check(v, t, 1.0, 2.0,
                                      covariances=(([math.nan] * 36, 6, False),))
    assert "future" in odom_check(v, t + 10, 1.0, 2.0, now_wall=t)
    assert "stale" in odom_check(v, t - 60, 1.0, 2.0, now_wall=t)
    assert "not after" in odom_check(v, NOW + 0.1, 1.0, 2.0, now_wall=t)
    assert "nanosec" in odom_check(v, t, 1.0, 2.0, stamp=(int(t), 2_000_000_000))
    # None of the rejected ones moved the reference: a plausible next message passes.
    assert odom_check(v, t, 1.1, 2.0) is None
    # A long silence widens the jump bound with max_speed * dt.
    assert odom_check(v, t + 4.0, 9.0, 2.0, now_wall=t + 4.0) is None


def test_validator_navsat_and_imu_rules():
    v = StateValidator()
    assert "no GPS fix" in v.check(1, "fix", now_wall=NOW, stamp=stamp(NOW), fix_status=-1,
                                   latlon=(37.0, -122.0))
    assert "out of range" in v.check(1, "fix", now_wall=NOW, stamp=stamp(NOW), fix_status=0,
                                     latlon=(137.0, -122.0))
    # Imu: -1 in the first element means "covariance not provided" in ROS.
    unknown = [-1.0] + [0.0] * 8
    assert v.check(1, "imu", now_wall=NOW, stamp=stamp(NOW), quaternion=Q0,
                   covariances=((unknown, 3, True),)) is None


def test_watchdog_trips_names_the_silent_robot_and_latches_until_released():
    wd = Watchdog(3, timeout=0.5, names=("/r1", "/r2", "/r3"))
    wd.update(0.0)
    assert wd.state == "waiting" and not wd.commands_allowed
    for i in range(3):
        wd.feed(i, 0.0)
    wd.update(0.1)
    assert wd.state == "ok" and wd.commands_allowed
    for t in np.arange(0.1, 2.0, 0.1):
        wd.feed(0, t)
        wd.feed(2, t)
        if t < 0.45:
            wd.feed(1, t)
        wd.update(t)
    assert wd.state == "tripped" and not wd.commands_allowed
    tripped = [e for e in wd.events if e.kind == "tripped"]
    assert tripped and tripped[0].robots == (1,) and "/r2" in tripped[0].message
    assert 0.9 <= tripped[0].t <= 1.01  # last state at 0.4 s, timeout 0.5 s
    assert not wd.release(2.0)  # robot 1 still silent: operator cannot resume
    for i in range(3):
        wd.feed(i, 2.1)
    wd.update(2.1)
    assert wd.state == "tripped"  # back, but latched until the operator allows
    assert any(e.kind == "back" and e.robots == (1,) for e in wd.events)
    assert wd.release(2.15) and wd.commands_allowed


def test_watchdog_auto_resume():
    wd = Watchdog(2, timeout=0.5, auto_resume=True)
    wd.feed(0, 0.0)
    wd.feed(1, 0.0)
    wd.update(0.0)
    wd.update(0.7)
    assert wd.state == "tripped"
    wd.feed(0, 0.8)
    wd.feed(1, 0.8)
    wd.update(0.8)
    assert wd.state == "ok"


def test_velocity_bounds_clamp_and_zero_on_nan():
    b = VelocityBounds(linear=1.0, angular=0.5)
    assert b.clamp(3.0, 4.0, -2.0) == pytest.approx((0.6, 0.8, -0.5, True))
    assert b.clamp(0.3, 0.0, 0.1) == (0.3, 0.0, 0.1, False)
    assert b.clamp(math.nan, 0.0, 0.1) == (0.0, 0.0, 0.0, True)
    with pytest.raises(ValueError, match="linear"):
        VelocityBounds(linear=-1.0)


def test_geodetic_to_local_enu_round_trip_and_scale():
    o = GeoOrigin(37.3496, -121.9390, 20.0)
    lat, lon, alt = o.to_geodetic(30.0, -40.0, 0.0)
    e, n, u = o.to_enu(lat, lon, alt)
    assert (e, n, u) == pytest.approx((30.0, -40.0, 0.0), abs=1e-6)
    # 1e-4 deg of latitude is about 11.1 m north; of longitude about 8.85 m east here.
    assert o.to_enu(37.3497, -121.9390, 20.0)[1] == pytest.approx(11.09, abs=0.02)
    assert o.to_enu(37.3496, -121.9389, 20.0)[0] == pytest.approx(8.85, abs=0.02)
    with pytest.raises(ValueError, match="latitude"):
        GeoOrigin(95.0, 0.0)


def test_plant_config_from_scenario_and_origin_parsing():
    from pathlib import Path

    from clusterspace.io.ros2.geo import DEFAULT_ORIGIN, parse_origin
    from clusterspace.io.ros2.plant import Ros2PlantConfig
    from clusterspace.sim import load_scenario

    sc = load_scenario(Path(__file__).parent / "data" / "ros2-triangle.toml")
    cfg = Ros2PlantConfig.from_scenario(sc, domain_id=7)
    assert cfg.namespaces == ("/robot1", "/robot2", "/robot3")
    assert cfg.state == "gps" and cfg.topics == ("fix", "imu") and cfg.domain_id == 7
    assert cfg.bounds.linear == 1.0 and cfg.bounds.angular == pytest.approx(math.radians(120))
    assert Ros2PlantConfig.from_scenario(sc, state="odom").topics == ("odom",)
    with pytest.raises(ValueError, match="3 robots"):
        Ros2PlantConfig.from_scenario(sc, ["/a"])
    with pytest.raises(ValueError, match="state"):
        Ros2PlantConfig.from_scenario(sc, state="lidar")
    assert parse_origin(None) == DEFAULT_ORIGIN
    assert parse_origin("10.5,20.25") == GeoOrigin(10.5, 20.25, 0.0)
    with pytest.raises(ValueError, match="origin"):
        parse_origin("north")
