"""Scenario sections for the paper's Sec. VIII: ``obstacles``, ``avoidance``, ``templates``.

All three are optional; a scenario without them runs exactly as before. Units as in the rest
of a scenario file: SI, angles in degrees in the file's ``heading_convention``.

.. code-block:: toml

    [[obstacles]]                      # circles and polygons, world frame (ENU), m
    type = "polygon"
    vertices = [[10, 1], [20, 1], [20, 5], [10, 5]]
    [[obstacles]]
    type = "circle"
    center = [4, -3]
    radius = 0.6

    [avoidance]                        # repulsive fields + the safety filter
    robot_radius = 0.25                # footprint, m
    min_distance = 1.5                 # robot-robot centre distance that holds, m
    influence = 1.0                    # obstacle clearance where the field starts, m
    pair_influence = 2.5               # robot-robot distance where robots start to repel, m
    gain = 0.02
    shape_penalty = 20.0               # how hard the cluster tries to keep its shape
    gamma = 1.0                        # barrier rate of the safety filter, 1/s
    buffer = 0.1                       # extra distance the filter keeps (lag, noise), m

    [templates]                        # template switching with bumpless transfer
    blend_time = 2.0                   # command cross-fade, s
    accel_limit = 1.0                  # m/s^2 on every robot's commanded velocity
    [[templates.switch]]
    at = 16.0                          # s
    name = "line"
    cluster = "line3"                  # a built-in, "line3", or "triangle3[213]" (relabelled)
    kp = { xc = 0.5, yc = 0.5, thc = 0.5, L = 0.5, a = 0.5, b = 0.5 }
    legs = [ { duration = 10, values = { thc = 0, b = 0, L = 6 } },
             { duration = 55, values = { xc = 27 } } ]

The first phase is the scenario's own cluster, controller and desired motion. Each switch
starts a phase on its template whose desired motion starts from the previous desired pose
re-expressed in the new template (:class:`~clusterspace.control.templates.TemplateSwitcher`)
and moves through the ``legs`` (quintic legs; unnamed variables hold). A switch without
``legs`` re-expresses the scenario's desired motion into the new template instead.

The builders (:func:`clusterspace.scenario.build.supervise`) turn these sections into the
controller the session runs; :func:`clusterspace.results.metrics.safety_metrics` scores a run.
"""

from __future__ import annotations

import itertools
import math
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from clusterspace.control.avoidance import RepulsiveField, SafetyFilter

__all__ = [
    "FORCE_LAWS",
    "AvoidanceConfig",
    "CircleObstacle",
    "DynamicsConfig",
    "EnvironmentConfig",
    "EquivalentGeometryConfig",
    "FaultConfig",
    "ForceControlConfig",
    "FormationConfig",
    "MembershipConfig",
    "MembershipEventConfig",
    "MismatchConfig",
    "PolygonObstacle",
    "ShapePolicyConfig",
    "SwitchConfig",
    "TemplatesConfig",
    "dynamics_problems",
    "expand_kind_gains",
    "formation_positions",
    "formation_problems",
]

PosFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]


_FIELD = RepulsiveField()
_FILTER = SafetyFilter()


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class CircleObstacle(_Strict):
    type: Literal["circle"]
    center: tuple[Finite, Finite]
    radius: PosFloat


class PolygonObstacle(_Strict):
    type: Literal["polygon"]
    vertices: list[tuple[Finite, Finite]] = Field(min_length=3)


ObstacleConfig = Annotated[CircleObstacle | PolygonObstacle, Field(discriminator="type")]


class AvoidanceConfig(_Strict):
    # Defaults are the API's (RepulsiveField, SafetyFilter): one place for each.
    robot_radius: NonNegFloat = _FIELD.robot_radius
    min_distance: PosFloat = _FIELD.min_distance
    influence: PosFloat = _FIELD.influence
    pair_influence: PosFloat = _FIELD.pair_influence
    gain: NonNegFloat = _FIELD.gain
    max_push: PosFloat = _FIELD.max_push
    shape_penalty: NonNegFloat = _FIELD.shape_penalty
    margin: NonNegFloat = _FIELD.margin
    """Clearance kept between a robot's footprint and an obstacle, m."""
    gamma: PosFloat = _FILTER.gamma
    buffer: NonNegFloat = _FILTER.buffer
    """Distance the safety filter keeps on top of min_distance and margin, m (lag, noise)."""
    passes: Annotated[int, Field(ge=1)] = _FILTER.passes
    """Gauss-Seidel passes of the safety filter (crowds of robots need more)."""
    safety_filter: bool = True

    @model_validator(mode="after")
    def _ranges(self) -> AvoidanceConfig:
        if self.pair_influence <= self.min_distance:
            raise ValueError("pair_influence: must be larger than min_distance")
        if self.influence <= self.margin:
            raise ValueError("influence: must be larger than margin")
        return self


class LegConfig(_Strict):
    duration: PosFloat
    values: dict[str, Finite]


class SwitchConfig(_Strict):
    at: NonNegFloat
    """Time of the switch, s."""
    name: str
    cluster: str
    kp: dict[str, NonNegFloat] = Field(min_length=1)
    legs: list[LegConfig] = Field(default_factory=list)
    inverse: Literal["exact", "dls"] = "dls"


class EquivalentGeometryConfig(_Strict):
    """Relabel the robots while the desired shape is near the line with ``middle`` in the
    middle (paper Sec. VIII-B): a phase on ``triangle3[...]`` (an end robot as robot 1) that
    runs the scenario's desired motion re-expressed, entered above ``enter`` and left below
    ``leave`` (condition number of J^-1 at the desired pose)."""

    middle: Literal[1, 2, 3] = 1
    enter: PosFloat = 200.0
    leave: PosFloat = 50.0

    @model_validator(mode="after")
    def _hysteresis(self) -> EquivalentGeometryConfig:
        if not self.enter > self.leave > 1:
            raise ValueError("expected enter > leave > 1")
        return self


class ShapePolicyConfig(_Strict):
    """Limits on cluster variables (m, or degrees in the file's convention) applied to the
    desired motion, and a barrier pushing the estimate back inside a crossed limit."""

    limits: dict[str, tuple[Finite, Finite]] = Field(default_factory=dict)
    barrier_gain: NonNegFloat = 0.5


class TemplatesConfig(_Strict):
    blend_time: NonNegFloat = 2.0
    accel_limit: PosFloat | None = 1.0
    angular_accel_limit: PosFloat | None = None
    """deg/s^2 on every robot's commanded turn rate."""
    switch: list[SwitchConfig] = Field(default_factory=list)
    equivalent_geometry: EquivalentGeometryConfig | None = None

    @model_validator(mode="after")
    def _check(self) -> TemplatesConfig:
        from clusterspace.kinematics import cluster as template_cluster

        times = [s.at for s in self.switch]
        if any(b <= a for a, b in itertools.pairwise(times)):
            raise ValueError("switch: times must increase")
        problems = []
        for i, s in enumerate(self.switch):
            try:
                cl = template_cluster(s.cluster)
            except ValueError as exc:
                problems.append(f"switch.{i}.cluster: {exc}")
                continue
            names = set(cl.cluster_vars)
            for k in s.kp:
                if k not in names:
                    problems.append(f"switch.{i}.kp.{k}: unknown cluster variable of {s.cluster}")
            for j, leg in enumerate(s.legs):
                for k in leg.values:
                    if k not in names:
                        problems.append(f"switch.{i}.legs.{j}.values.{k}: unknown cluster "
                                        f"variable of {s.cluster}")
        if problems:
            raise ValueError("; ".join(problems))
        return self


# ------------------------------------------------------------- robot dynamics, force laws
# ``[dynamics]``, ``[environment]`` and ``[controller.dynamic]`` (docs/dynamics.md): robots
# integrated as rigid bodies with force inputs, the water and air they move in, and the
# force-level laws' settings. Without ``[dynamics]`` a scenario runs the kinematic robots.

#: The force-level values of ``controller.law`` (the others are the velocity-level law).
FORCE_LAWS = ("jacobian_transpose", "partitioned")

Triple3 = Annotated[list[Finite], Field(min_length=3, max_length=3)]
Pair2 = Annotated[list[Finite], Field(min_length=2, max_length=2)]


class _StrictTyped(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class DynamicsConfig(_StrictTyped):
    """Every robot's dynamic model (one for all): a named preset, or a kind and parameters.

    Presets (fully actuated, as the force laws need; docs/dynamics.md gives the sources):
    ``"otter"``, the Maritime Robotics Otter USV with azimuthing thrusters
    (:func:`~clusterspace.models.dynamics.otter_usv` with ``fully_actuated = true``);
    ``"amigobot"``, the paper's AmigoBot's mass, inertia and rolling losses on omni wheels,
    twice its wheel force along each axis. Parameters given beside a preset replace its own.

    4-DOF presets (``(x, y, z, yaw)`` robots, 4-DOF clusters; no parameter overrides):
    ``"bluerov2"``, the BlueROV2 Heavy ROV, fully actuated
    (:func:`~clusterspace.models.dynamics.bluerov2_heavy`; ``robots.model = "multirotor"``,
    whose body-frame ``(vx, vy, vz, yaw_rate)`` the velocity law sends); ``"blimp"``, a small
    indoor blimp with no sideways thrust (:func:`~clusterspace.models.dynamics.indoor_blimp`;
    ``robots.model = "blimp"``, the velocity law through the look-ahead adapter only: the
    force laws need sway force).
    """

    preset: Literal["otter", "amigobot", "bluerov2", "blimp"] | None = None
    kind: Literal["rover", "vessel"] | None = None
    """``rover``: no added mass, no current or wind load; ``vessel``: Fossen's 3-DOF form."""
    mass: PosFloat | None = None
    """Rigid-body mass, kg."""
    inertia: PosFloat | None = None
    """Yaw moment of inertia, kg m^2."""
    added_mass: Triple3 | None = None
    """``(-X_udot, -Y_vdot, -N_rdot)`` >= 0 (vessel)."""
    linear_damping: Triple3 | None = None
    """``(-X_u, -Y_v, -N_r)`` >= 0, N s/m and N m s."""
    quadratic_damping: Triple3 | None = None
    """``(-X_|u|u, -Y_|v|v, -N_|r|r)`` >= 0 (vessel)."""
    force_max: Triple3 | None = None
    """Largest surge force, sway force (N) and yaw moment (N m), each > 0."""
    payload: NonNegFloat | None = None
    """``otter`` only: payload mass, kg (default 25)."""
    wind_area: Triple3 | None = None
    """Vessel: ``(A_F, A_L, L_oa)``, frontal and lateral areas above water (m^2) and length
    overall (m), for the wind load."""
    velocity_bandwidth: PosFloat = 2.0
    """The robots' own velocity loop (a PI autopilot tracking the velocity law's body-frame
    ``(vx, vy, omega)`` commands at the integration step), rad/s; unused by the force laws."""

    def problems(self) -> list[str]:
        """What is missing or wrong, each naming its field (``dynamics.mass: ...``)."""
        problems = []
        if self.preset is None:
            if self.kind is None:
                problems.append("kind: give a preset ('otter', 'amigobot') or a kind "
                                "('rover', 'vessel') with its parameters")
            for k in ("mass", "inertia", "linear_damping", "force_max"):
                if getattr(self, k) is None:
                    problems.append(f"{k}: required without a preset")
        elif self.kind is not None and self.kind != self.kind_of_preset:
            problems.append(f"kind: preset {self.preset!r} is a {self.kind_of_preset}, got "
                            f"{self.kind!r}")
        if self.payload is not None and self.preset != "otter":
            problems.append("payload: only the 'otter' preset takes a payload")
        if self.kind_of_preset == "4dof":
            for k in ("mass", "inertia", "added_mass", "linear_damping", "quadratic_damping",
                      "force_max", "wind_area"):
                if getattr(self, k) is not None:
                    problems.append(f"{k}: the 4-DOF presets ('bluerov2', 'blimp') take no "
                                    "parameter overrides")
        for k in ("added_mass", "linear_damping", "quadratic_damping", "wind_area"):
            v = getattr(self, k)
            if v is not None and min(v) < 0:
                problems.append(f"{k}: expected values >= 0, got {v}")
        if self.force_max is not None and min(self.force_max) <= 0:
            problems.append(f"force_max: expected values > 0, got {self.force_max}")
        if self.kind_of_preset == "rover":
            for k in ("added_mass", "quadratic_damping", "wind_area"):
                if getattr(self, k) is not None:
                    problems.append(f"{k}: a rover has none (kind 'vessel' has)")
        return [f"dynamics.{p}" for p in problems]

    @property
    def kind_of_preset(self) -> str:
        """The model kind: the preset's (``"4dof"`` for the 4-DOF ones), else ``kind``."""
        if self.preset is not None:
            return {"otter": "vessel", "amigobot": "rover"}.get(self.preset, "4dof")
        return self.kind or "rover"


class EnvironmentConfig(_StrictTyped):
    """The water and air the robots move in (vessels; the 4-DOF presets take the current
    only, the fluid they move in): constant current, wind, gusts.

    Vectors are world-frame ``[east, north]`` velocities, m/s, where the water or air goes
    (whatever the ``heading_convention``)."""

    current: Pair2 = Field(default_factory=lambda: [0.0, 0.0])
    wind: Pair2 = Field(default_factory=lambda: [0.0, 0.0])
    """Mean wind."""
    gust_sigma: NonNegFloat = 0.0
    """Standard deviation of the gusts on each wind axis, m/s (a first-order Gauss-Markov
    process per axis, the same for every robot, seeded by the scenario's seed)."""
    gust_time_s: PosFloat = 5.0
    """Correlation time of the gusts, s."""

    @property
    def calm(self) -> bool:
        """No current, wind or gusts."""
        return not (any(self.current) or any(self.wind) or self.gust_sigma > 0)


class MismatchConfig(_StrictTyped):
    """How the force laws' model of the robots differs from the plant's robots."""

    mass: PosFloat = 1.0
    """Factor on mass, inertia and added mass (1.3: the model is 30% heavier)."""
    drag: PosFloat = 1.0
    """Factor on linear and quadratic damping."""
    environment: Literal["known", "calm"] = "known"
    """``known``: the model has the scenario's current and mean wind (not the gusts);
    ``calm``: it knows no current or wind (integral action then removes their offset)."""


class ForceControlConfig(_StrictTyped):
    """``[controller.dynamic]``: the force laws' bandwidths, integral action and model."""

    bandwidth: PosFloat = 0.5
    """Closed-loop bandwidth of every cluster variable, rad/s (critically damped)."""
    bandwidths: dict[str, PosFloat] = Field(default_factory=dict)
    """Per-variable bandwidths replacing ``bandwidth``, rad/s."""
    integral: bool = False
    """Integral action in the partitioned law (poles ``(s + w)^3``)."""
    observer_bandwidth: PosFloat = 4.0
    """The velocity observer's bandwidth, rad/s (the loop hands the law poses only)."""
    mismatch: MismatchConfig = Field(default_factory=MismatchConfig)


def dynamics_problems(sc: object, cluster_vars: tuple[str, ...]) -> list[str]:
    """What is wrong with a scenario's dynamics, environment and force-law settings, each
    naming its field (called by the scenario's validator)."""
    problems: list[str] = []
    c = sc.controller  # type: ignore[attr-defined]
    dyn: DynamicsConfig | None = sc.dynamics  # type: ignore[attr-defined]
    env: EnvironmentConfig | None = sc.environment  # type: ignore[attr-defined]
    force = c.law in FORCE_LAWS
    for k in c.dynamic.bandwidths:
        if k not in cluster_vars:
            problems.append(f"controller.dynamic.bandwidths.{k}: unknown cluster variable; "
                            f"expected one of {list(cluster_vars)}")
    if force and dyn is None:
        problems.append(f"controller.law: {c.law!r} commands forces; it needs a [dynamics] "
                        "section (the robots' dynamic model)")
    if env is not None and dyn is None:
        problems.append("environment: needs a [dynamics] section (kinematic robots feel no "
                        "current or wind)")
    if dyn is not None:
        problems += dyn.problems()
        # the kinematic model whose body-frame commands the velocity law sends the bodies
        want = {"bluerov2": "multirotor", "blimp": "blimp"}.get(dyn.preset or "", "holonomic")
        if sc.robots.model != want:  # type: ignore[attr-defined]
            what = ("fully actuated planar robots" if want == "holonomic" else
                    f"the {dyn.preset!r} preset's robots")
            problems.append(f"robots.model: {what} take the {want!r} model's body-frame "
                            f"commands; expected {want!r}, got {sc.robots.model!r}")  # type: ignore[attr-defined]
        if force and dyn.preset == "blimp":
            problems.append(f"controller.law: {c.law!r} needs every robot's force in every "
                            "direction, and a blimp has no sideways thrust; use the velocity "
                            "law (look-ahead adapter) or a fully actuated preset ('bluerov2')")
        if env is not None and dyn.kind_of_preset == "4dof" and (any(env.wind)
                                                                 or env.gust_sigma > 0):
            problems.append("environment.wind: a 4-DOF body has no separate wind load; give "
                            "the air's or water's motion as environment.current")
        if env is not None and not env.calm and dyn.kind_of_preset == "rover":
            problems.append("environment: a rover has no current or wind load; expected a "
                            "vessel (kind 'vessel' or preset 'otter')")
    if force:
        if sc.estimator.type != "raw":  # type: ignore[attr-defined]
            problems.append(f"estimator.type: the {sc.estimator.type!r} estimator "  # type: ignore[attr-defined]
                            "predicts with commanded velocities, and force laws command "
                            "forces; expected 'raw'")
        if (sc.obstacles or sc.avoidance is not None  # type: ignore[attr-defined]
                or sc.templates is not None or sc.shape_policy is not None):  # type: ignore[attr-defined]
            problems.append(f"controller.law: {c.law!r} runs without obstacles, avoidance, "
                            "templates or shape_policy (velocity-level sections)")
    return problems
# --------------------------------------------------------------------------- membership
class MembershipEventConfig(_Strict):
    """A robot leaving or joining the cluster at a given time (by command)."""

    t: NonNegFloat
    """When, s."""
    robot: Annotated[int, Field(ge=1)]
    """Which robot, 1-based (as the scenario's robots and the estimators' messages count)."""
    action: Literal["leave", "join"]


class MembershipConfig(_Strict):
    """Robots leaving and joining the running cluster (docs/membership.md).

    .. code-block:: toml

        [membership]
        members = [1, 2, 3, 4]        # the members at the start (default: every robot)
        silent_after_s = 3.0          # no fix for this long: the robot is lost (none: off)
        stuck_window_s = 5.0          # commanded vs estimated motion over this window
        stuck_min_commanded_m = 1.0   # judged only once commanded this far in the window
        stuck_ratio = 0.25            # stuck: moved under this fraction of the commanded path
        events = [ { t = 60.0, robot = 5, action = "join" } ]
    """

    members: list[Annotated[int, Field(ge=1)]] | None = None
    silent_after_s: PosFloat | None = 3.0
    stuck_window_s: PosFloat | None = 5.0
    stuck_min_commanded_m: PosFloat = 1.0
    stuck_ratio: Annotated[float, Field(gt=0, lt=1)] = 0.25
    events: list[MembershipEventConfig] = Field(default_factory=list)


class FaultConfig(_Strict):
    """A fault the simulated plant injects: from ``t`` on, robot ``robot`` (1-based)
    ``"stop"`` s dead (its commands are ignored: it brakes to rest within its acceleration
    limits and stays there) or goes ``"silent"`` (none of its sensors reports any more).
    With ``[dynamics]`` a stopped robot's commands are zero: under the velocity-level law its
    own velocity loop brakes it to rest in the water or air, under a force law it coasts and
    drifts with the current."""

    t: NonNegFloat
    robot: Annotated[int, Field(ge=1)]
    kind: Literal["stop", "silent"]
# ---------------------------------------------------------------------------- formations
class FormationConfig(_Strict):
    """A formation of many robots by its layout, for ``[initial]``, ``[desired]`` and each
    of ``desired.steps`` (``formation = { type = "grid", spacing = 3.0 }``).

    The robots' positions are laid out in the formation's own frame (x forward, y left, m):

    * ``grid``: robot k (0-based) at ``(col * spacing, -row * spacing)``, ``row = k //
      columns``, ``col = k % columns`` (``columns`` default: ``ceil(sqrt(n))``);
    * ``ring``: robot k at angle ``360 k / n`` deg on a circle of ``radius`` (robot 1 ahead);
    * ``poses``: ``positions``, one ``[x, y]`` per robot.

    That frame turned to ``heading`` (deg, the file's convention; default 0) gives, through
    the cluster's forward kinematics, the cluster's orientation (``thc``) and every shape
    variable; the position (``xc``, ``yc``) and relative orientations stay with ``values``
    (or ``initial.cluster``), which may not name what the formation sets.
    """

    type: Literal["grid", "ring", "poses"]
    spacing: PosFloat | None = None
    """Distance between neighbours of a ``grid``, m."""
    columns: Annotated[int, Field(ge=1)] | None = None
    """Robots per row of a ``grid``."""
    radius: PosFloat | None = None
    """Radius of a ``ring``, m."""
    positions: list[tuple[Finite, Finite]] | None = None
    """Per robot ``[x, y]`` of ``poses``, m, in the formation's frame."""
    heading: Finite = 0.0
    """Heading of the formation's frame, deg."""

    @model_validator(mode="after")
    def _layout(self) -> FormationConfig:
        need = {"grid": "spacing", "ring": "radius", "poses": "positions"}[self.type]
        if getattr(self, need) is None:
            raise ValueError(f"{need}: a {self.type!r} formation needs it")
        for other in ("spacing", "columns", "radius", "positions"):
            if other != need and getattr(self, other) is not None and not (
                    self.type == "grid" and other == "columns"):
                raise ValueError(f"{other}: not a setting of a {self.type!r} formation")
        return self


def formation_positions(spec: FormationConfig, n: int) -> Any:
    """The ``n`` robots' positions (n, 2) in the formation's frame, m (see
    :class:`FormationConfig`)."""
    import numpy as np

    k = np.arange(n)
    if spec.type == "grid":
        cols = spec.columns or math.ceil(math.sqrt(n))
        return np.stack([(k % cols) * spec.spacing, -(k // cols) * spec.spacing], axis=1)
    if spec.type == "ring":
        a = 2.0 * math.pi * k / n
        return spec.radius * np.stack([np.cos(a), np.sin(a)], axis=1)
    return np.asarray(spec.positions, dtype=float).reshape(-1, 2)


def formation_problems(where: str, spec: FormationConfig | None, cl: Any, named: Any,
                       named_where: str) -> tuple[list[str], set[str]]:
    """Problems of a formation given at ``where`` for cluster ``cl`` (``named``: the
    variables the same section names at ``named_where``), and the variables it sets."""
    if spec is None:
        return [], set()
    problems = []
    sets = {v.name for v in cl.cluster_variables if v.kind in ("orientation", "shape")}
    if spec.type == "poses" and len(spec.positions or ()) != cl.n:
        problems.append(f"{where}.positions: expected {cl.n} positions, one per robot, got "
                        f"{len(spec.positions or ())}")
    elif len({tuple(p) for p in formation_positions(spec, cl.n).tolist()}) < cl.n:
        problems.append(f"{where}.positions: two robots at the same position")
    for k in sorted(sets & set(named)):
        problems.append(f"{named_where}.{k}: set by {where}; leave it out (turn the "
                        "formation with its heading)")
    return problems, sets


GAIN_KINDS = ("position", "orientation", "relative", "shape")


def expand_kind_gains(cl: Any, gains: dict[str, float]) -> dict[str, float]:
    """Gains by variable from a gain table that may also name a kind of variable
    (``shape = 0.4``: every shape variable not named on its own), for clusters with many
    variables (``planar`` with 100 robots has 197 shape variables)."""
    out = {k: v for k, v in gains.items() if k not in GAIN_KINDS}
    for var in cl.cluster_variables:
        if var.kind in gains and var.name not in out:
            out[var.name] = gains[var.kind]
    return out
