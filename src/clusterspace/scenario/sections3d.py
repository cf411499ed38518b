"""Scenario sections for 3-D clusters: the extra sensors and the 3-D desired motions.

A scenario whose cluster is 3-D (``line2_4dof``, ``line2_6dof``, ``triangle3_4dof``,
``triangle3_6dof``, ``spatial``) flies 3-D robots (``robots.model``: ``"multirotor"`` or
``"blimp"`` for 4-DOF clusters, ``"rigid_body"`` for 6-DOF ones), reads GPS with a vertical
error, an attitude sensor (AHRS) and optionally a barometer, and runs the ``raw`` or
``fused`` estimator in 3-D (:mod:`clusterspace.models.estimator3d`). Angles are degrees in
ENU (``heading_convention = "enu"``: the compass convention is a planar one). Initial poses
are ``[x, y, z, yaw]`` (4-DOF) or ``[x, y, z, roll, pitch, yaw]`` (6-DOF) per robot.

.. code-block:: toml

    heading_convention = "enu"
    cluster = "triangle3_4dof"
    [robots]
    model = "multirotor"          # fields not given take the model's own defaults
    max_speed = 2.0
    [sensors.gps]
    cep_m = 0.95
    vdop = 1.5                    # vertical sigma = sqrt(2) (vdop / hdop) horizontal sigma
    [sensors.barometer]
    sigma_m = 0.1
    [sensors.attitude]
    sigma_yaw_deg = 2.0
    [desired]
    type = "helix"                # or "tumble", "moves"
    diameter = 12
    speed = 0.5
    climb_rate = 0.1
    shape = { p = 6, q = 6, beta = 60 }
    tilts = [ { variable = "pitchc", amplitude = 30, start = 10, rise = 15, hold = 10 } ]

:func:`spatial_problems` holds the checks that only 3-D scenarios need;
:mod:`clusterspace.scenario.build` builds the parts (docs/robots-3d.md).
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

__all__ = [
    "ATTITUDE_MODELS",
    "AttitudeConfig",
    "BarometerConfig",
    "HelixConfig",
    "MoveLegConfig",
    "MovesConfig",
    "TiltConfig",
    "TumbleConfig",
    "spatial_problems",
]

_F = Annotated[float, Field(allow_inf_nan=False)]
PosFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]
Pair = Annotated[list[_F], Field(min_length=2, max_length=2)]
Triple = Annotated[list[_F], Field(min_length=3, max_length=3)]

#: The robot models of 3-D clusters, by the robot-space block size they fly.
ATTITUDE_MODELS = {"multirotor": 4, "blimp": 4, "rigid_body": 6}


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


# ------------------------------------------------------------------------------ sensors
class BarometerConfig(_Strict):
    """A barometric altimeter per robot (:class:`clusterspace.models.Barometer`)."""

    rate_hz: PosFloat = 25.0
    sigma_m: NonNegFloat = 0.1
    """White noise, m."""
    bias_m: Finite = 0.0
    """Mean of each robot's initial bias, m."""
    bias_sigma_m: NonNegFloat = 0.5
    """Standard deviation of the initial bias, m."""
    drift_m_per_sqrt_s: NonNegFloat = 0.02
    """Random-walk density of the bias, m/sqrt(s)."""
    latency_s: NonNegFloat = 0.0
    dropout: Annotated[float, Field(ge=0, lt=1)] = 0.0
    synchronized: bool = False


class AttitudeConfig(_Strict):
    """An attitude and heading reference system (AHRS) per robot
    (:class:`clusterspace.models.AttitudeSensor`): roll, pitch and ENU yaw."""

    rate_hz: PosFloat = 50.0
    sigma_roll_pitch_deg: NonNegFloat = 0.5
    sigma_yaw_deg: NonNegFloat = 2.0
    yaw_bias_deg: Finite = 0.0
    latency_s: NonNegFloat = 0.0
    dropout: Annotated[float, Field(ge=0, lt=1)] = 0.0
    synchronized: bool = False


# ------------------------------------------------------------------------------ desired
class TiltConfig(_Strict):
    """An excursion of one variable and back (:class:`clusterspace.control.AttitudeBump`):
    half-cosine rise over ``rise`` s from ``start``, hold ``hold`` s, half-cosine return."""

    variable: str
    amplitude: Finite
    """Peak offset (deg for angles, m otherwise)."""
    start: NonNegFloat
    rise: PosFloat
    hold: NonNegFloat = 0.0


class HelixConfig(_Strict):
    """The centre on a helix (:class:`clusterspace.control.HelixTrajectory`)."""

    type: Literal["helix"]
    center: Pair = Field(default_factory=lambda: [0.0, 0.0])
    diameter: PosFloat = 10.0
    speed: NonNegFloat = 0.5
    """Horizontal speed of the centre along the circle, m/s."""
    climb_rate: Finite = 0.0
    """Vertical speed of the centre, m/s."""
    altitude: Finite | None = None
    """Altitude of the centre at t = 0, m (default: the initial one)."""
    direction: Literal["ccw", "cw"] = "ccw"
    start_angle: Finite = 0.0
    """Where on the circle the centre starts, deg counter-clockwise from east."""
    heading: Finite = 0.0
    """Cluster heading ``yawc`` at t = 0, deg."""
    rotation_rate: Finite = 0.0
    """Rate of the cluster heading, deg/s."""
    shape: dict[str, Finite] = Field(default_factory=dict)
    """Fixed values of the other variables (attitude, relative orientations, shape)."""
    tilts: list[TiltConfig] = Field(default_factory=list)
    """Excursions added to named variables (the plane tilting in pitch or roll and back)."""


class TumbleConfig(_Strict):
    """A slow tumble about all three axes at a fixed place
    (:class:`clusterspace.control.TumbleTrajectory`): yaw and roll turn at constant rates,
    pitch swings sinusoidally (clear of +-90 deg)."""

    type: Literal["tumble"]
    center: Triple | None = None
    """Where the centre holds, m (default: the initial one)."""
    heading: Finite = 0.0
    """``yawc`` at t = 0, deg."""
    pitch: Finite = 0.0
    """Mean of ``pitchc``, deg."""
    roll: Finite = 0.0
    """``rollc`` at t = 0, deg."""
    yaw_rate: Finite = 0.0
    """deg/s."""
    roll_rate: Finite = 0.0
    """deg/s."""
    pitch_amplitude: NonNegFloat = 0.0
    """deg; with ``|pitch|`` below 90."""
    pitch_period: PosFloat = 120.0
    """s."""
    shape: dict[str, Finite] = Field(default_factory=dict)
    """Fixed values of the other variables (relative orientations, shape)."""

    @model_validator(mode="after")
    def _clear_of_the_lock(self) -> TumbleConfig:
        if abs(self.pitch) + self.pitch_amplitude >= 89.0:
            raise ValueError("pitch_amplitude: |pitch| + pitch_amplitude must stay under 89 "
                             "deg (the cluster attitude's gimbal lock is at 90)")
        return self


class MoveLegConfig(_Strict):
    duration: PosFloat
    """s."""
    values: dict[str, Finite]
    """Targets by variable (angles in degrees); unnamed variables hold."""


class MovesConfig(_Strict):
    """Smooth (quintic) moves from the initial configuration through targets, leg after leg
    (:class:`clusterspace.control.templates.SmoothMoves`); the last targets hold."""

    type: Literal["moves"]
    start_time: NonNegFloat = 0.0
    """When the first leg starts, s."""
    legs: list[MoveLegConfig] = Field(min_length=1)


# ------------------------------------------------------------------------------- checks
def spatial_problems(sc: Any, cl: Any) -> list[str]:
    """What a scenario of the 3-D cluster ``cl`` gets wrong (each naming its field)."""
    problems: list[str] = []
    m = cl.m
    model = sc.robots.model
    if sc.heading_convention != "enu":
        problems.append(f"heading_convention: {sc.cluster!r} is a 3-D cluster; its angles are "
                        "given in 'enu' (the compass convention is planar)")
    need = ATTITUDE_MODELS.get(model)
    fit = [k for k, v in ATTITUDE_MODELS.items() if v == m]
    if need is None:
        problems.append(f"robots.model: {model!r} is a planar robot; the {m}-DOF robots of "
                        f"{sc.cluster!r} are {fit}")
    elif need != m:
        problems.append(f"robots.model: {model!r} robots have {need} DOF, {sc.cluster!r} "
                        f"takes {m}-DOF robots ({fit})")
    if sc.initial.poses is not None:
        for i, pose in enumerate(sc.initial.poses):
            if len(pose) != m:
                what = "[x, y, z, yaw]" if m == 4 else "[x, y, z, roll, pitch, yaw]"
                problems.append(f"initial.poses.{i}: expected {what} ({m} numbers), got "
                                f"{len(pose)}")
    s = sc.sensors
    if s.attitude is None:
        problems.append("sensors.attitude: 3-D robots need an attitude sensor (AHRS); add "
                        "[sensors.attitude]")
    if s.compass is not None and s.compass != type(s.compass)():
        # (the default compass every scenario has is not used; one the file sets is an error)
        problems.append("sensors.compass: 3-D robots read their heading from "
                        "sensors.attitude (the AHRS); remove [sensors.compass]")
    if s.odometry is not None:
        problems.append("sensors.odometry: not modelled for 3-D robots; remove it")
    if s.gps is not None and s.gps.common_fraction > 0:
        problems.append("sensors.gps.common_fraction: the 3-D GPS has no common error part")
    e = sc.estimator
    if e.type == "cluster":
        problems.append("estimator.type: 3-D clusters take 'raw' or 'fused'")
    if e.type == "fused" and e.params:
        import inspect

        from clusterspace.models import FusedEstimator, FusedEstimator3D

        own = {"n", "dof", "robot", "backend", "gps_sigma", "gps_vertical_sigma",
               "barometer_sigma", "attitude_sigma_roll_pitch", "attitude_sigma_yaw",
               "max_position_sigma", "heading_timeout", "position_timeout",
               "horizontal_options", "compass_sigma", "odometry_sigma_v",
               "odometry_sigma_omega", "odometry_timeout"}
        # the horizontal filter's own (q_xy, q_yaw, ...) go to it (horizontal_options)
        known = (set(inspect.signature(FusedEstimator3D).parameters)
                 | set(inspect.signature(FusedEstimator).parameters)) - own
        bad = sorted(set(e.params) - known)
        if bad:
            problems.append(f"estimator.params: unknown {bad} for the 3-D fused estimator; "
                            f"expected some of {sorted(known)}")
    for section in ("obstacles", "avoidance", "templates", "shape_policy"):
        if getattr(sc, section):
            problems.append(f"{section}: planar only so far (2-D obstacles, fields and "
                            "templates); remove it for a 3-D cluster")
    if sc.desired.type in ("circle", "waypoints"):
        problems.append(f"desired.type: {sc.desired.type!r} is a planar motion; 3-D clusters "
                        "take 'helix', 'tumble', 'moves', 'regulation' or 'timetable'")
    if model == "blimp":
        rel = {v.name for v in cl.cluster_variables if v.kind == "relative"}
        for g in ("kp", "kd", "ki"):
            for k in getattr(sc.controller, g):
                if k in rel:
                    problems.append(
                        f"controller.{g}.{k}: blimps cannot hold relative orientations (their "
                        "heading follows their motion); leave it uncontrolled")
    return problems


def desired_names(d: Any) -> list[tuple[str, Any]]:
    """``(field, names)`` pairs of the 3-D desired motions, for the variable-name check."""
    if isinstance(d, HelixConfig):
        return [("desired.shape", d.shape),
                *((f"desired.tilts.{i}.variable", [t.variable]) for i, t in enumerate(d.tilts))]
    if isinstance(d, TumbleConfig):
        return [("desired.shape", d.shape)]
    if isinstance(d, MovesConfig):
        return [(f"desired.legs.{i}.values", leg.values) for i, leg in enumerate(d.legs)]
    return []
