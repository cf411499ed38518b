"""Robot dynamics with force and torque inputs: planar rovers and surface vessels, and 4-DOF
ROVs and blimps.

Every planar model here is one rigid body moving in the plane, written in Fossen's 3-DOF form
(*Handbook of Marine Craft Hydrodynamics and Motion Control*, Wiley 2011/2021, Ch. 6-10)::

    M_RB nu_dot + C_RB(nu) nu + M_A nu_r_dot + C_A(nu_r) nu_r + D(nu_r) nu_r = tau + tau_wind

with pose ``eta = (x, y, psi)`` in the world frame (ENU: x east, y north, psi counter-clockwise
from +x) and body velocity ``nu = (u, v, r)`` (x forward, y left, r counter-clockwise; FLU is
right-handed like Fossen's FRD, so his body-frame formulas hold unchanged). ``nu_r = nu - nu_c``
is the velocity relative to an irrotational, constant ocean current ``nu_c`` (world velocity
``V_c`` seen in the body frame). The centre of gravity is at the body origin.

The *one* formula is :func:`body_acceleration` (``nu_dot`` from the pose, velocity and body
forces). Cluster space control needs the same dynamics in robot-space coordinates
``R = (x, y, psi)`` (Mas & Kitts, IEEE Access 2014), ``M_r(R) R_ddot + V_r(R, R_dot) + G_r = F_r``,
which :func:`world_terms` derives from the body form with ``R_dot = T(psi) nu``::

    M_r = T M T^T,   V_r = T (b_calm(nu) - M S(r) nu),   G_r = T (b(psi, nu) - b_calm(nu)),
    F_r = T tau,

where ``T`` rotates body to world, ``S(r) nu = (-r v, r u, 0)`` (so ``T^T T_dot nu = S nu``),
``b`` is everything the body equation adds to ``M nu_dot`` besides ``tau`` and ``b_calm`` the
same in still water and still air. ``V_r`` thus holds the Coriolis/centripetal and damping
terms of the robot itself and ``G_r`` the disturbances (current and wind; it depends on the
velocity as well as the pose, because drag acts on the relative velocity).

Models:

- :func:`rover`: a differential-drive rover (wheel forces, wheel force limits set by motor
  and friction, viscous rolling losses). Traction is a *lateral tyre force*, linear in the
  side-slip velocity for small slip and saturating at the friction limit ``mu m g`` (a smooth
  ``tanh``), not a holonomic constraint: a no-slip constraint force would make ``R`` dependent
  coordinates and the cluster-space model singular in ``M_r``; a stiff tyre keeps the body
  a 3-DOF rigid body, skids when pushed past the friction limit, and is what the cluster-space
  map needs. No added mass, no current, no wind.
- :func:`vessel` (and :func:`otter_usv`, the Maritime Robotics Otter, Fossen's example ASV):
  rigid-body and added mass, Coriolis of both, linear plus quadratic damping, thrust and yaw
  moment limits (two propellers or generalized-force limits), current and wind (Fossen's
  low-speed wind coefficients).
- :class:`FourDOFBody` (:func:`bluerov2_heavy`, the BlueROV2 Heavy ROV, fully actuated;
  :func:`indoor_blimp`, no sideways thrust): surge, sway, heave and yaw, pose
  ``(x, y, z, psi)``, roll and pitch held level; the same equations plus heave, whose net
  weight ``W - B`` is a constant vertical force in ``G_r``. Every formula below takes either
  kind of body (``model.dof`` is 3 or 4).

All functions take leading batch dimensions (one row per robot, or more); a model holds fixed
parameters only (MuJoCo-like model/data split: the state is passed in and returned).

Examples
--------
>>> import numpy as np
>>> boat = otter_usv()
>>> X = np.zeros((2, 6))                       # two boats at rest at the origin
>>> u = np.array([[100.0, 100.0], [60.0, 60.0]])  # propeller thrusts (N)
>>> X1 = step(boat, X, u, 0.1)
>>> bool(X1[0, 3] > X1[1, 3] > 0)              # more thrust, more surge speed
True
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clusterspace.kinematics.cluster import Cluster
from clusterspace.kinematics.cluster_dynamics import (
    InverseJacobianRate,
    cluster_space_terms,
    inverse_jacobian_rate,
)

__all__ = [
    "Actuation",
    "Body",
    "ClusterDynamics",
    "Environment",
    "FourDOFBody",
    "G",
    "PlanarBody",
    "actuator_commands",
    "amigobot",
    "bluerov2_heavy",
    "body_acceleration",
    "body_bias",
    "body_rotation",
    "coriolis_matrix",
    "damping",
    "derivative",
    "differential_actuation",
    "four_dof_actuation",
    "generalized_actuation",
    "indoor_blimp",
    "kinetic_energy",
    "otter_usv",
    "rotation",
    "rover",
    "step",
    "vessel",
    "wind_force",
    "world_coriolis_matrix",
    "world_forces",
    "world_terms",
]

G = 9.81  # m/s^2
RHO_AIR = 1.225  # kg/m^3


def _finite_positive(value: float, name: str, *, allow_zero: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a number, got {value!r}") from None
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        want = "a finite number >= 0" if allow_zero else "a finite number > 0"
        raise ValueError(f"{name}: expected {want}, got {value!r}")
    return v


def _vector(value: ArrayLike, size: int, name: str, *, nonnegative: bool = False
            ) -> NDArray[np.float64]:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (size,):
        raise ValueError(f"{name}: expected {size} numbers, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name}: expected finite values, got {arr.tolist()}")
    if nonnegative and (arr < 0).any():
        raise ValueError(f"{name}: expected values >= 0, got {arr.tolist()}")
    arr.setflags(write=False)
    return arr


# ---------------------------------------------------------------------------- parameters
@dataclass(frozen=True)
class Actuation:
    """How actuator commands become body forces: ``tau = B clip(u, lower, upper)``.

    Attributes
    ----------
    B : ndarray, shape (3, k) or (4, k)
        Body-frame generalized force ``(X, Y, N)`` (planar) or ``(X, Y, Z, N)`` (4-DOF) of a
        unit command of each actuator.
    lower, upper : ndarray, shape (k,)
        Actuator limits (N for thrusters and wheels); ``lower < 0 < upper``.
    names : tuple of str
        Actuator names.
    """

    B: NDArray[np.float64]
    lower: NDArray[np.float64]
    upper: NDArray[np.float64]
    names: tuple[str, ...]

    def __post_init__(self) -> None:
        B = np.asarray(self.B, dtype=float)
        if B.ndim != 2 or B.shape[0] not in (3, 4) or not np.isfinite(B).all():
            raise ValueError(f"actuation.B: expected a finite (3, k) or (4, k) matrix, got "
                             f"{B.shape}")
        k = B.shape[1]
        lo = _vector(self.lower, k, "actuation.lower")
        hi = _vector(self.upper, k, "actuation.upper")
        if not ((lo < 0) & (hi > 0)).all():
            raise ValueError(f"actuation limits: expected lower < 0 < upper, got lower "
                             f"{lo.tolist()}, upper {hi.tolist()}")
        if len(self.names) != k:
            raise ValueError(f"actuation.names: expected {k} names, got {self.names}")
        B.setflags(write=False)
        object.__setattr__(self, "B", B)
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", hi)
        object.__setattr__(self, "names", tuple(self.names))

    @property
    def size(self) -> int:
        """Number of actuators ``k``."""
        return self.B.shape[1]

    def saturate(self, u: ArrayLike) -> NDArray[np.float64]:
        """Actuator commands clipped to the limits, shape (..., k)."""
        return np.clip(np.asarray(u, dtype=float), self.lower, self.upper)

    def forces(self, u: ArrayLike) -> NDArray[np.float64]:
        """Body forces ``tau = B clip(u)``, shape (..., 3) or (..., 4)."""
        return self.saturate(u) @ self.B.T

    def allocate(self, tau: ArrayLike) -> NDArray[np.float64]:
        """Least-squares actuator commands for desired body forces (unclipped), (..., k).

        Force components the actuators cannot make (sway for two propellers or a blimp) are
        dropped.
        """
        return np.asarray(tau, dtype=float) @ np.linalg.pinv(self.B).T


def differential_actuation(lever: float, lower: float, upper: float,
                           names: tuple[str, str] = ("left", "right")) -> Actuation:
    """Two parallel longitudinal actuators (wheels or propellers) at ``y = +-lever``.

    ``tau = (F_l + F_r, 0, lever (F_r - F_l))``: the right one (at ``y = -lever``) turns the
    body counter-clockwise when it pushes forward.

    Parameters
    ----------
    lever : float
        Lateral distance of each actuator from the centre line (m).
    lower, upper : float
        Force limits of each actuator (N), ``lower < 0 < upper``.
    names : tuple of str
        Names of the two actuators.
    """
    b = _finite_positive(lever, "lever")
    lo, hi = float(lower), float(upper)
    return Actuation(np.array([[1.0, 1.0], [0.0, 0.0], [-b, b]]), np.array([lo, lo]),
                     np.array([hi, hi]), names)


def generalized_actuation(x_max: float, y_max: float, n_max: float) -> Actuation:
    """Fully actuated body: commands are ``(X, Y, N)`` themselves, limited to ``+-max``
    (a vessel with azimuth or tunnel thrusters, an omnidirectional rover).

    Parameters
    ----------
    x_max, y_max, n_max : float
        Largest surge force (N), sway force (N) and yaw moment (N m), each > 0.
    """
    lim = np.array([_finite_positive(x_max, "x_max"), _finite_positive(y_max, "y_max"),
                    _finite_positive(n_max, "n_max")])
    return Actuation(np.eye(3), -lim, lim, ("X", "Y", "N"))


def four_dof_actuation(x_max: float, y_max: float, z_max: float, n_max: float
                       ) -> Actuation:
    """A 4-DOF body's generalized-force limits: commands ``(X, Y, Z, N)``, each limited to
    ``+-max`` (an ROV's vectored thrusters); ``y_max = 0`` leaves the sway actuator out,
    commands ``(X, Z, N)`` (a blimp: no sideways thrust).

    Parameters
    ----------
    x_max, y_max, z_max, n_max : float
        Largest surge, sway and heave force (N) and yaw moment (N m); ``y_max`` may be 0.
    """
    lim = [_finite_positive(x_max, "x_max"), _finite_positive(y_max, "y_max", allow_zero=True),
           _finite_positive(z_max, "z_max"), _finite_positive(n_max, "n_max")]
    keep = [i for i in range(4) if lim[i] > 0]
    B = np.eye(4)[:, keep]
    hi = np.array([lim[i] for i in keep])
    return Actuation(B, -hi, hi, tuple("XYZN"[i] for i in keep))


@dataclass(frozen=True)
class Environment:
    """Disturbances: an irrotational constant ocean current and a constant wind.

    Attributes
    ----------
    current : (2,) array
        Current velocity (m/s), world frame (east, north).
    wind : (2,) array
        Wind velocity (m/s, where the air goes), world frame (east, north).
    """

    current: NDArray[np.float64] = field(default_factory=lambda: np.zeros(2))
    wind: NDArray[np.float64] = field(default_factory=lambda: np.zeros(2))

    def __post_init__(self) -> None:
        object.__setattr__(self, "current", _vector(self.current, 2, "environment.current"))
        object.__setattr__(self, "wind", _vector(self.wind, 2, "environment.wind"))

    @property
    def calm(self) -> bool:
        """True without current and wind."""
        return not (self.current.any() or self.wind.any())


@dataclass(frozen=True)
class PlanarBody:
    """A planar rigid body: the fixed parameters of a rover or vessel model.

    Build with :func:`rover`, :func:`vessel`, :func:`amigobot` or :func:`otter_usv`;
    :meth:`with_` changes parameters (model mismatch, other environment).

    Attributes
    ----------
    name : str
        What the body is.
    mass : float
        Rigid-body mass ``m`` (kg).
    inertia : float
        Yaw moment of inertia ``I_z`` about the centre of gravity (kg m^2).
    added_mass : (3,) array
        ``(-X_udot, -Y_vdot, -N_rdot)``, all >= 0 (kg, kg, kg m^2); zero for a rover.
    linear_damping : (3,) array
        ``(-X_u, -Y_v, -N_r)`` >= 0; for a rover ``Y_v`` is the tyres' cornering stiffness.
    quadratic_damping : (3,) array
        ``(-X_|u|u, -Y_|v|v, -N_|r|r)`` >= 0 (zero for a rover).
    lateral_force_max : float
        Rover only: the friction limit of the lateral tyre force (N); ``inf`` for none.
    actuation : Actuation
        Actuators and their limits.
    environment : Environment
        Current and wind.
    wind_area : (3,) array
        ``(A_F, A_L, L_oa)``: frontal and lateral projected areas above water (m^2) and
        length overall (m), for the wind load; zeros for no wind load.
    wind_coefficients : (3,) array
        ``(c_x, c_y, c_n)`` of Fossen's low-speed wind model (2021, Ch. 10).
    """

    name: str
    mass: float
    inertia: float
    added_mass: NDArray[np.float64]
    linear_damping: NDArray[np.float64]
    quadratic_damping: NDArray[np.float64]
    actuation: Actuation
    environment: Environment = field(default_factory=Environment)
    lateral_force_max: float = math.inf
    wind_area: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    wind_coefficients: NDArray[np.float64] = field(
        default_factory=lambda: np.array([0.7, 0.8, 0.1]))

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "mass", _finite_positive(self.mass, "mass"))
        s(self, "inertia", _finite_positive(self.inertia, "inertia"))
        s(self, "added_mass", _vector(self.added_mass, 3, "added_mass", nonnegative=True))
        s(self, "linear_damping",
          _vector(self.linear_damping, 3, "linear_damping", nonnegative=True))
        s(self, "quadratic_damping",
          _vector(self.quadratic_damping, 3, "quadratic_damping", nonnegative=True))
        s(self, "wind_area", _vector(self.wind_area, 3, "wind_area", nonnegative=True))
        s(self, "wind_coefficients",
          _vector(self.wind_coefficients, 3, "wind_coefficients", nonnegative=True))
        lat = float(self.lateral_force_max)
        if not lat > 0:  # inf allowed; NaN, 0 and negative rejected
            raise ValueError(f"lateral_force_max: expected a number > 0 (or inf), got "
                             f"{self.lateral_force_max!r}")
        s(self, "lateral_force_max", lat)
        if not isinstance(self.actuation, Actuation):
            raise ValueError(f"actuation: expected an Actuation, got {self.actuation!r}")
        if not isinstance(self.environment, Environment):
            raise ValueError(f"environment: expected an Environment, got {self.environment!r}")
        M = np.diag([self.mass, self.mass, self.inertia]) + np.diag(self.added_mass)
        M.setflags(write=False)
        s(self, "_M", M)
        s(self, "_Minv", np.linalg.inv(M))

    #: Degrees of freedom of the pose ``(x, y, psi)``.
    dof = 3

    @property
    def M(self) -> NDArray[np.float64]:
        """Body-frame mass matrix ``M_RB + M_A`` (3, 3), constant and diagonal."""
        return self._M  # type: ignore[attr-defined]

    def with_(self, **changes: object) -> PlanarBody:
        """A copy with some parameters changed (for example a mass error or a current).

        ``current=`` and ``wind=`` set the environment's fields; ``mass_scale=`` and
        ``drag_scale=`` scale the mass (rigid and added, and inertia) and the damping.
        Friction and actuator limits are kept as they are (a rover's ``lateral_force_max``
        does not follow a changed mass).
        """
        return _with_changes(self, changes)


@dataclass(frozen=True)
class FourDOFBody:
    """A 4-DOF rigid body (surge, sway, heave, yaw): a blimp, an AUV/ROV, a multirotor-like
    fully actuated vehicle, whose roll and pitch are held level by its own restoring moment
    (centre of gravity below the centre of buoyancy) or attitude loop.

    Pose ``(x, y, z, psi)`` (world ENU), body velocity ``nu = (u, v, w, r)`` (REP-103: x
    forward, y left, z up). With roll and pitch zero Fossen's 6-DOF equations reduce to the
    3-DOF ones plus a heave equation, ``(m - Z_wdot) w_dot + D_w(w) w + (W - B) = Z``, whose
    net weight ``W - B`` is a constant vertical force (:func:`body_bias`); heave does not
    couple into the horizontal motion (the Coriolis terms with ``w`` need roll or pitch
    rates). Build with :func:`bluerov2_heavy` or :func:`indoor_blimp`.

    Attributes
    ----------
    name : str
        What the body is.
    mass : float
        Rigid-body mass ``m`` (kg).
    inertia : float
        Yaw moment of inertia ``I_z`` (kg m^2).
    added_mass : (4,) array
        ``(-X_udot, -Y_vdot, -Z_wdot, -N_rdot)``, all >= 0.
    linear_damping : (4,) array
        ``(-X_u, -Y_v, -Z_w, -N_r)`` >= 0.
    quadratic_damping : (4,) array
        ``(-X_|u|u, -Y_|v|v, -Z_|w|w, -N_|r|r)`` >= 0.
    net_weight : float
        Weight minus buoyancy ``W - B`` (N): positive sinks, negative rises, 0 neutral.
    actuation : Actuation
        Actuators and their limits (``B`` with 4 rows): :func:`four_dof_actuation`.
    environment : Environment
        The surrounding fluid's horizontal ``current`` (water for an AUV, the air mass for a
        blimp: a blimp's wind is its current); ``wind`` must be zero (no separate wind load).
    """

    name: str
    mass: float
    inertia: float
    added_mass: NDArray[np.float64]
    linear_damping: NDArray[np.float64]
    quadratic_damping: NDArray[np.float64]
    net_weight: float
    actuation: Actuation
    environment: Environment = field(default_factory=Environment)

    #: Degrees of freedom of the pose ``(x, y, z, psi)``.
    dof = 4
    #: No tyres (the generic damping formula's friction limit).
    lateral_force_max = math.inf

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "mass", _finite_positive(self.mass, "mass"))
        s(self, "inertia", _finite_positive(self.inertia, "inertia"))
        for k in ("added_mass", "linear_damping", "quadratic_damping"):
            s(self, k, _vector(getattr(self, k), 4, k, nonnegative=True))
        w = float(self.net_weight)
        if not math.isfinite(w):
            raise ValueError(f"net_weight: expected a finite number (N), got "
                             f"{self.net_weight!r}")
        s(self, "net_weight", w)
        if not isinstance(self.actuation, Actuation) or self.actuation.B.shape[0] != 4:
            raise ValueError(f"actuation: expected an Actuation with 4 body axes (X, Y, Z, N), "
                             f"got {self.actuation!r}")
        if not isinstance(self.environment, Environment):
            raise ValueError(f"environment: expected an Environment, got {self.environment!r}")
        if self.environment.wind.any():
            raise ValueError("environment.wind: a 4-DOF body has no separate wind load; give "
                             "the air's motion as the current (a blimp moves in it)")
        M = np.diag([self.mass, self.mass, self.mass, self.inertia]) + np.diag(self.added_mass)
        M.setflags(write=False)
        s(self, "_M", M)
        s(self, "_Minv", np.linalg.inv(M))

    @property
    def M(self) -> NDArray[np.float64]:
        """Body-frame mass matrix ``M_RB + M_A`` (4, 4), constant and diagonal."""
        return self._M  # type: ignore[attr-defined]

    def with_(self, **changes: object) -> FourDOFBody:
        """A copy with some parameters changed: as :meth:`PlanarBody.with_` (``current=``,
        ``mass_scale=`` and ``drag_scale=``; ``wind=`` must stay zero). ``mass_scale`` scales
        the inertia only: the net weight (a trim, set by ballast) is kept."""
        return _with_changes(self, changes)


#: A planar body or a 4-DOF one: what every formula below takes.
Body = PlanarBody | FourDOFBody


def _with_changes(body: Body, changes: dict) -> Body:
    """``body.with_(**changes)``: the environment's fields and the mass and drag scales
    resolved into the dataclass fields they change."""
    env = body.environment
    if "current" in changes or "wind" in changes:
        env = Environment(changes.pop("current", env.current), changes.pop("wind", env.wind))
        changes["environment"] = env
    k = float(changes.pop("mass_scale", 1.0))
    if k != 1.0:
        changes.setdefault("mass", body.mass * k)
        changes.setdefault("inertia", body.inertia * k)
        changes.setdefault("added_mass", body.added_mass * k)
    k = float(changes.pop("drag_scale", 1.0))
    if k != 1.0:
        changes.setdefault("linear_damping", body.linear_damping * k)
        changes.setdefault("quadratic_damping", body.quadratic_damping * k)
    return replace(body, **changes)


# ---------------------------------------------------------------------------- the formulas
def rotation(psi: ArrayLike) -> NDArray[np.float64]:
    """``T(psi)``, body to world for ``(x, y, psi)``: shape (..., 3, 3)."""
    psi = np.asarray(psi, dtype=float)
    c, s = np.cos(psi), np.sin(psi)
    T = np.zeros(psi.shape + (3, 3))
    T[..., 0, 0], T[..., 0, 1], T[..., 1, 0], T[..., 1, 1] = c, -s, s, c
    T[..., 2, 2] = 1.0
    return T


def body_rotation(model: Body, psi: ArrayLike) -> NDArray[np.float64]:
    """``T(psi)``, body to world for the model's pose: :func:`rotation` for a planar body,
    ``diag(R_z(psi), 1, 1)`` for ``(x, y, z, psi)``, shape (..., dof, dof).

    Parameters
    ----------
    model : PlanarBody or FourDOFBody
        The robot's parameters (only its ``dof`` is used).
    psi : array, (...)
        Headings (rad, ENU).
    """
    if model.dof == 3:
        return rotation(psi)
    psi = np.asarray(psi, dtype=float)
    c, s = np.cos(psi), np.sin(psi)
    T = np.zeros(psi.shape + (4, 4))
    T[..., 0, 0], T[..., 0, 1], T[..., 1, 0], T[..., 1, 1] = c, -s, s, c
    T[..., 2, 2] = T[..., 3, 3] = 1.0
    return T


def _to_body(psi: NDArray, vec2: NDArray) -> tuple[NDArray, NDArray]:
    """A world-frame horizontal vector in body axes."""
    c, s = np.cos(psi), np.sin(psi)
    return c * vec2[0] + s * vec2[1], -s * vec2[0] + c * vec2[1]


def damping(model: Body, nu_r: ArrayLike) -> NDArray[np.float64]:
    """``D(nu_r) nu_r``: linear plus quadratic damping (and a rover's tyre force),
    (..., dof).

    Dissipative: ``nu_r . D(nu_r) nu_r >= 0``.

    Parameters
    ----------
    model : PlanarBody or FourDOFBody
        The robot's parameters.
    nu_r : array, (..., dof)
        Velocity relative to the water (the ground for a rover).
    """
    nu_r = np.asarray(nu_r, dtype=float)
    out = model.linear_damping * nu_r + model.quadratic_damping * np.abs(nu_r) * nu_r
    if math.isfinite(model.lateral_force_max):
        # the tyres: cornering stiffness * slip, saturating smoothly at the friction limit
        fmax = model.lateral_force_max
        out[..., 1] = fmax * np.tanh(model.linear_damping[1] * nu_r[..., 1] / fmax)
    return out


def coriolis_matrix(model: Body, nu: ArrayLike, nu_r: ArrayLike | None = None
                    ) -> NDArray[np.float64]:
    """``C_RB(nu) + C_A(nu_r)`` (Fossen 2011, Ch. 6, in 3 DOF; in 4 DOF the same with a
    heave row and column of zeros, roll and pitch rates being zero), skew-symmetric,
    shape (..., dof, dof).

    Parameters
    ----------
    model : PlanarBody or FourDOFBody
        The robot's parameters.
    nu : array, (..., dof)
        Body velocity.
    nu_r : array, (..., dof), optional
        Velocity relative to the water (default ``nu``).
    """
    nu = np.asarray(nu, dtype=float)
    nu_r = nu if nu_r is None else np.asarray(nu_r, dtype=float)
    m = model.mass
    au, av = model.added_mass[0], model.added_mass[1]
    k = model.dof
    C = np.zeros(nu.shape[:-1] + (k, k))
    C[..., 0, k - 1] = -m * nu[..., 1] - av * nu_r[..., 1]
    C[..., 1, k - 1] = m * nu[..., 0] + au * nu_r[..., 0]
    C[..., k - 1, 0] = -C[..., 0, k - 1]
    C[..., k - 1, 1] = -C[..., 1, k - 1]
    return C


def _coriolis_vector(model: Body, nu: NDArray, nu_r: NDArray) -> NDArray[np.float64]:
    """``C_RB(nu) nu + C_A(nu_r) nu_r`` (the current is irrotational: ``r_r = r``)."""
    m = model.mass
    au, av = model.added_mass[0], model.added_mass[1]
    u, v, r = nu[..., 0], nu[..., 1], nu[..., -1]
    ur, vr = nu_r[..., 0], nu_r[..., 1]
    out = np.zeros(nu.shape)
    out[..., 0] = -m * v * r - av * vr * r
    out[..., 1] = m * u * r + au * ur * r
    out[..., -1] = (av - au) * ur * vr
    return out


def wind_force(model: PlanarBody, psi: ArrayLike, nu: ArrayLike) -> NDArray[np.float64]:
    """Wind load in the body frame, (..., 3): Fossen's low-speed model (2011, Ch. 8)
    in FLU axes, with ``gamma`` the direction the relative wind comes from (counter-clockwise
    from the bow): ``X = -q c_x A_F cos gamma``, ``Y = -q c_y A_L sin gamma``,
    ``N = -q c_n A_L L sin 2 gamma`` (the bow falls off the wind), ``q = rho_a V_rw^2 / 2``.

    Parameters
    ----------
    model : PlanarBody
        The robot's parameters.
    psi : array, (...)
        Headings (rad, ENU).
    nu : array, (..., 3)
        Body velocities (the wind acts on the velocity relative to the air).
    """
    psi = np.asarray(psi, dtype=float)
    nu = np.asarray(nu, dtype=float)
    out = np.zeros(nu.shape)
    if not model.wind_area.any() or not model.environment.wind.any():
        return out
    uw, vw = _to_body(psi, model.environment.wind)
    urw, vrw = nu[..., 0] - uw, nu[..., 1] - vw
    q = 0.5 * RHO_AIR * (urw**2 + vrw**2)
    gamma = np.arctan2(vrw, urw)
    AF, AL, L = model.wind_area
    cx, cy, cn = model.wind_coefficients
    out[..., 0] = -q * cx * AF * np.cos(gamma)
    out[..., 1] = -q * cy * AL * np.sin(gamma)
    out[..., 2] = -q * cn * AL * L * np.sin(2 * gamma)
    return out


def body_bias(model: Body, psi: ArrayLike, nu: ArrayLike, *, calm: bool = False
              ) -> NDArray[np.float64]:
    """``b`` with ``M nu_dot + b = tau``, (..., dof): Coriolis of the rigid body and of the
    added mass, damping on the relative velocity, minus the current's and the wind's loads;
    for a 4-DOF body plus the net weight ``(0, 0, W - B, 0)`` (heave is vertical in the body
    frame too: no roll, no pitch).

    Parameters
    ----------
    model : PlanarBody or FourDOFBody
        The robot's parameters.
    psi : array, (...)
        Headings (rad, ENU).
    nu : array, (..., dof)
        Body velocities.
    calm : bool
        The body's own terms only (``b_calm``): still water and air, and no net weight.
    """
    psi = np.asarray(psi, dtype=float)
    nu = np.asarray(nu, dtype=float)
    env = model.environment
    if calm or env.calm:
        b = _coriolis_vector(model, nu, nu) + damping(model, nu)
    else:
        uc, vc = _to_body(psi, env.current)
        nu_r = nu.copy()
        nu_r[..., 0] -= uc
        nu_r[..., 1] -= vc
        # M_RB nu_dot + M_A nu_r_dot = M nu_dot - M_A nu_c_dot, nu_c_dot = (r v_c, -r u_c, 0)
        nu_c_dot = np.zeros(nu.shape)
        nu_c_dot[..., 0] = nu[..., -1] * vc
        nu_c_dot[..., 1] = -nu[..., -1] * uc
        b = (_coriolis_vector(model, nu, nu_r) + damping(model, nu_r)
             - model.added_mass * nu_c_dot)
        if isinstance(model, PlanarBody):
            b = b - wind_force(model, psi, nu)
    if not calm and isinstance(model, FourDOFBody) and model.net_weight != 0.0:
        b = b.copy()
        b[..., 2] += model.net_weight
    return b


def body_acceleration(model: Body, psi: ArrayLike, nu: ArrayLike, tau: ArrayLike
                      ) -> NDArray[np.float64]:
    """``nu_dot = M^-1 (tau - b(psi, nu))``, (..., dof): the equations of motion.

    Parameters
    ----------
    model : PlanarBody or FourDOFBody
        The robot's parameters.
    psi : array, (...)
        Headings (rad, ENU).
    nu : array, (..., dof)
        Body velocities.
    tau : array, (..., dof)
        Body forces ``(X, Y, N)`` or ``(X, Y, Z, N)`` of the actuators.
    """
    b = body_bias(model, psi, nu)
    return (np.asarray(tau, dtype=float) - b) @ model._Minv.T  # type: ignore[attr-defined]


def derivative(model: Body, X: ArrayLike, u: ArrayLike) -> NDArray[np.float64]:
    """Time derivative of the state ``X = (x, y, psi, u, v, r)`` (..., 6), or
    ``(x, y, z, psi, u, v, w, r)`` (..., 8) for a 4-DOF body, under actuator commands ``u``
    (..., k), which are saturated to the actuator limits.

    Parameters
    ----------
    model : PlanarBody or FourDOFBody
        The robot's parameters.
    X : array, (..., 2 dof)
        Poses and body velocities.
    u : array, (..., k)
        Actuator commands.
    """
    X = np.asarray(X, dtype=float)
    k = model.dof
    psi, nu = X[..., k - 1], X[..., k:2 * k]
    tau = model.actuation.forces(u)
    out = np.empty(X.shape)
    out[..., 0:k] = (body_rotation(model, psi) @ nu[..., None])[..., 0]
    out[..., k:2 * k] = body_acceleration(model, psi, nu, tau)
    return out


def step(model: Body, X: ArrayLike, u: ArrayLike, dt: float, substeps: int = 1
         ) -> NDArray[np.float64]:
    """The state after ``dt`` with ``u`` held: classical Runge-Kutta (RK4), ``substeps``
    equal steps. (Stiff tyres want ``dt / substeps`` below ``m / Y_v``.)

    Parameters
    ----------
    model : PlanarBody or FourDOFBody
        The robot's parameters.
    X : array, (..., 2 dof)
        Poses and body velocities at the start.
    u : array, (..., k)
        Actuator commands, held over ``dt``.
    dt : float
        Time step (s).
    substeps : int
        Runge-Kutta steps in ``dt``.
    """
    X = np.asarray(X, dtype=float)
    h = _finite_positive(dt, "dt") / int(substeps)
    for _ in range(int(substeps)):
        k1 = derivative(model, X, u)
        k2 = derivative(model, X + 0.5 * h * k1, u)
        k3 = derivative(model, X + 0.5 * h * k2, u)
        k4 = derivative(model, X + h * k3, u)
        X = X + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    return X


def kinetic_energy(model: Body, nu: ArrayLike) -> NDArray[np.float64]:
    """``nu^T M nu / 2`` (rigid body plus added mass), (...).

    Parameters
    ----------
    model : PlanarBody or FourDOFBody
        The robot's parameters.
    nu : array, (..., dof)
        Body velocities.
    """
    nu = np.asarray(nu, dtype=float)
    return 0.5 * np.einsum("...i,ij,...j->...", nu, model.M, nu)


# ---------------------------------------------------------------------------- robot space
def world_terms(model: Body, R: ArrayLike, dR: ArrayLike
                ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """``M_r(R)``, ``V_r(R, dR)``, ``G_r(R, dR)`` of ``M_r R_ddot + V_r + G_r = F_r`` in the
    world frame, for poses ``R`` and velocities ``dR`` of shape (..., dof).

    Parameters
    ----------
    model : PlanarBody or FourDOFBody
        The robot's parameters.
    R, dR : array, (..., dof)
        Poses ``(x, y, psi)`` or ``(x, y, z, psi)`` and their rates.

    Returns
    -------
    M_r : ndarray, (..., dof, dof)
        ``T M T^T``, symmetric positive definite.
    V_r : ndarray, (..., dof)
        Coriolis/centripetal and damping in still water and air, ``T (b_calm - M S(r) nu)``.
    G_r : ndarray, (..., dof)
        Disturbances and gravity, ``T (b - b_calm)``: the current and wind loads, and a 4-DOF
        body's net weight ``(0, 0, W - B, 0)``; zero in a calm environment at neutral
        buoyancy.

    The generalized force is ``F_r = T(psi) tau`` (world-frame force and the yaw moment).
    """
    R = np.asarray(R, dtype=float)
    dR = np.asarray(dR, dtype=float)
    T = body_rotation(model, R[..., -1])
    nu = (dR[..., None, :] @ T)[..., 0, :]  # T^T dR
    M = model.M
    Mr = T @ M @ np.swapaxes(T, -1, -2)
    r = nu[..., -1]
    Snu = np.zeros(nu.shape)
    Snu[..., 0], Snu[..., 1] = -r * nu[..., 1], r * nu[..., 0]
    b_calm = body_bias(model, R[..., -1], nu, calm=True)
    Vr = (T @ (b_calm - Snu @ M.T)[..., None])[..., 0]
    if model.environment.calm and not getattr(model, "net_weight", 0.0):
        Gr = np.zeros(R.shape)
    else:
        Gr = (T @ (body_bias(model, R[..., -1], nu) - b_calm)[..., None])[..., 0]
    return Mr, Vr, Gr


def world_coriolis_matrix(model: Body, R: ArrayLike, dR: ArrayLike
                          ) -> NDArray[np.float64]:
    """The Coriolis/centripetal part of ``V_r`` as a matrix, ``C_r dR``:
    ``C_r = T (C(nu) - M S(r)) T^T`` (Fossen 2011, Ch. 7), (..., dof, dof).

    ``dM_r/dt - 2 C_r`` is skew-symmetric.

    Parameters
    ----------
    model : PlanarBody or FourDOFBody
        The robot's parameters.
    R, dR : array, (..., dof)
        Poses and their rates.
    """
    R = np.asarray(R, dtype=float)
    dR = np.asarray(dR, dtype=float)
    T = body_rotation(model, R[..., -1])
    nu = (dR[..., None, :] @ T)[..., 0, :]
    k = model.dof
    S = np.zeros(nu.shape[:-1] + (k, k))
    S[..., 0, 1], S[..., 1, 0] = -nu[..., -1], nu[..., -1]
    return T @ (coriolis_matrix(model, nu) - model.M @ S) @ np.swapaxes(T, -1, -2)


def world_forces(model: Body, R: ArrayLike, u: ArrayLike) -> NDArray[np.float64]:
    """``F_r = T(psi) tau``: the world-frame generalized force of actuator commands,
    (..., dof).

    Parameters
    ----------
    model : PlanarBody or FourDOFBody
        The robot's parameters.
    R : array, (..., dof)
        Poses.
    u : array, (..., k)
        Actuator commands (saturated).
    """
    R = np.asarray(R, dtype=float)
    return (body_rotation(model, R[..., -1]) @ model.actuation.forces(u)[..., None])[..., 0]


def actuator_commands(model: Body, R: ArrayLike, F_r: ArrayLike) -> NDArray[np.float64]:
    """Least-squares actuator commands (unclipped) for world-frame forces ``F_r``.

    Parameters
    ----------
    model : PlanarBody or FourDOFBody
        The robot's parameters.
    R : array, (..., dof)
        Poses.
    F_r : array, (..., dof)
        World-frame forces and yaw moments.
    """
    R = np.asarray(R, dtype=float)
    T = body_rotation(model, R[..., -1])
    tau = (np.asarray(F_r, dtype=float)[..., None, :] @ T)[..., 0, :]
    return model.actuation.allocate(tau)


# ---------------------------------------------------------------------------- the models
def rover(*, mass: float, inertia: float, track: float, wheel_force_max: float,
          friction: float = 0.6, cornering_stiffness: float = 200.0,
          surge_damping: float = 0.0, yaw_damping: float = 0.0,
          environment: Environment | None = None, name: str = "rover") -> PlanarBody:
    """A differential-drive rover with force inputs (left and right wheel traction forces).

    Parameters
    ----------
    mass, inertia : float
        Mass (kg) and yaw moment of inertia about the centre of the axle (kg m^2); the centre
        of gravity is taken on the axle's midpoint.
    track : float
        Distance between the wheels (m).
    wheel_force_max : float
        Largest traction force a motor gives one wheel (N); the limit is also capped at the
        friction ``friction m g / 2`` (each wheel carries half the weight).
    friction : float
        Tyre-ground friction coefficient ``mu``; the lateral tyre force saturates at
        ``mu m g``.
    cornering_stiffness : float
        Lateral force per side-slip speed for small slip (N s/m), both wheels (and casters)
        together.
    surge_damping, yaw_damping : float
        Viscous rolling losses (N s/m, N m s).
    environment : Environment, optional
        Must be calm (rovers have no current or wind load here).
    name : str
        What the rover is.
    """
    m = _finite_positive(mass, "mass")
    mu = _finite_positive(friction, "friction")
    fmax = min(_finite_positive(wheel_force_max, "wheel_force_max"), mu * m * G / 2)
    env = environment or Environment()
    if not env.calm:
        raise ValueError("environment: a rover has no current or wind load; expected calm")
    return PlanarBody(
        name=name, mass=m, inertia=inertia, added_mass=np.zeros(3),
        linear_damping=np.array([
            _finite_positive(surge_damping, "surge_damping", allow_zero=True),
            _finite_positive(cornering_stiffness, "cornering_stiffness"),
            _finite_positive(yaw_damping, "yaw_damping", allow_zero=True)]),
        quadratic_damping=np.zeros(3),
        actuation=differential_actuation(_finite_positive(track, "track") / 2, -fmax, fmax),
        environment=env, lateral_force_max=mu * m * G,
    )


def amigobot(**changes: object) -> PlanarBody:
    """The paper's robot, an ActivMedia AmigoBot, as a force-driven rover (docs/dynamics.md
    gives the sources and the estimates): 3.6 kg, 0.33 m x 0.28 m, 0.28 m track, 1 m/s top
    speed at full wheel force."""
    m = 3.6
    args: dict[str, object] = dict(
        mass=m, inertia=m * (0.33**2 + 0.28**2) / 12, track=0.28, wheel_force_max=2.0,
        friction=0.6, cornering_stiffness=200.0, surge_damping=4.0, yaw_damping=0.1,
        name="AmigoBot",
    )
    args.update(changes)
    return rover(**args)  # type: ignore[arg-type]


def vessel(*, mass: float, inertia: float, added_mass: ArrayLike, linear_damping: ArrayLike,
           quadratic_damping: ArrayLike, actuation: Actuation,
           environment: Environment | None = None, wind_area: ArrayLike = (0.0, 0.0, 0.0),
           wind_coefficients: ArrayLike = (0.7, 0.8, 0.1), name: str = "vessel"
           ) -> PlanarBody:
    """A surface vessel in Fossen's 3-DOF form.

    Parameters
    ----------
    mass, inertia, added_mass, linear_damping, quadratic_damping, actuation, environment
        As the attributes of :class:`PlanarBody`.
    wind_area, wind_coefficients
        Wind load geometry and coefficients (:class:`PlanarBody`).
    name : str
        What the vessel is.
    """
    return PlanarBody(name=name, mass=mass, inertia=inertia, added_mass=np.asarray(added_mass),
                      linear_damping=np.asarray(linear_damping),
                      quadratic_damping=np.asarray(quadratic_damping), actuation=actuation,
                      environment=environment or Environment(),
                      wind_area=np.asarray(wind_area), wind_coefficients=np.asarray(
                          wind_coefficients))


def otter_usv(*, payload: float = 25.0, fully_actuated: bool = False,
              environment: Environment | None = None) -> PlanarBody:
    """The Maritime Robotics Otter USV (2.0 m x 1.08 m), Fossen's small-ASV example, in 3 DOF.

    Parameters follow Fossen's MSS / Python Vehicle Simulator ``otter.py`` (docs/dynamics.md):
    hull 55 kg plus ``payload``, yaw radius of gyration 0.25 L, added mass ``X_udot = -0.1 m``,
    ``Y_vdot = -1.5 m``, ``N_rdot = -1.7 I_z``, linear damping from a 6-knot top speed and 1 s
    sway and yaw time constants, yaw quadratic damping ``10 |N_r|``; two propellers at
    ``y = +-0.395 m``, 119.7 N ahead and 66.7 N astern each. The sway quadratic drag is our
    cross-flow estimate.

    Parameters
    ----------
    payload : float
        Payload mass (kg), at the centre of gravity.
    fully_actuated : bool
        Replace the two propellers by generalized-force limits ``|X| <= 239 N``,
        ``|Y| <= 120 N``, ``|N| <= 74 N m`` (an Otter with azimuthing thrusters; hypothetical,
        for fully actuated cluster control).
    environment : Environment, optional
        Current and wind.
    """
    m_hull = 55.0
    m = m_hull + _finite_positive(payload, "payload", allow_zero=True)
    L = 2.0
    Iz = m_hull * (0.25 * L) ** 2
    added = np.array([0.1 * m_hull, 1.5 * m_hull, 1.7 * Iz])
    u_max = 6 * 0.5144
    t_prop = 0.5 * 24.4 * G  # one propeller ahead (N)
    t_back = 0.5 * 13.6 * G  # one propeller astern (N)
    Xu = 2 * t_prop / u_max
    Yv = (m + added[1]) / 1.0
    Nr = (Iz + added[2]) / 1.0
    act = (generalized_actuation(2 * t_prop, t_prop, 0.395 * (t_prop + t_back))
           if fully_actuated else differential_actuation(0.395, -t_back, t_prop))
    return vessel(
        mass=m, inertia=Iz, added_mass=added, linear_damping=[Xu, Yv, Nr],
        quadratic_damping=[0.0, 0.5 * 1025 * 1.0 * 0.2 * L, 10 * Nr], actuation=act,
        environment=environment, wind_area=(0.4, 0.7, L), name="Otter USV",
    )


RHO_FRESH_WATER = 1000.0  # kg/m^3


def bluerov2_heavy(*, environment: Environment | None = None) -> FourDOFBody:
    """The Blue Robotics BlueROV2 in its Heavy configuration (8 thrusters: 4 vectored
    horizontal, 4 vertical) as a fully actuated 4-DOF body, in fresh water.

    Mass 13.5 kg, displaced volume 0.0134 m^3 (net weight ``13.5 g - 1000 * 0.0134 g``
    = 0.98 N: slightly heavy), yaw inertia 0.37 kg m^2, added mass ``(6.36, 7.12, 18.68)``
    kg and 0.222 kg m^2, linear damping ``(13.7, 0, 33.0, 0)``, quadratic damping
    ``(141, 217, 190, 1.5)``: the parameter table of von Benzon et al., "An Open-Source
    Benchmark Simulator: Control of a BlueROV2 Underwater Robot", J. Mar. Sci. Eng. 10 (2022)
    1898 (docs/dynamics.md). Force limits are our estimate from Blue Robotics' T200 thruster
    figures (about 40 N reverse at 16 V, the weaker direction, so the same either way):
    surge and sway ``4 * 40 cos 45 deg`` = 113 N, heave ``4 * 40`` = 160 N, yaw moment
    ``113 N * 0.2 m`` = 22.6 N m (a 0.2 m lever: an assumption).

    Parameters
    ----------
    environment : Environment, optional
        The water's horizontal current (no wind).
    """
    m, V = 13.5, 0.0134
    t_rev = 40.0
    surge = 4 * t_rev * math.cos(math.radians(45.0))
    return FourDOFBody(
        name="BlueROV2 Heavy", mass=m, inertia=0.37,
        added_mass=np.array([6.36, 7.12, 18.68, 0.222]),
        linear_damping=np.array([13.7, 0.0, 33.0, 0.0]),
        quadratic_damping=np.array([141.0, 217.0, 190.0, 1.5]),
        net_weight=(m - RHO_FRESH_WATER * V) * G,
        actuation=four_dof_actuation(surge, surge, 4 * t_rev, 0.2 * surge),
        environment=environment or Environment(),
    )


def indoor_blimp(*, length: float = 2.0, diameter: float = 1.0, heaviness: float = 0.02,
                 environment: Environment | None = None) -> FourDOFBody:
    """A small helium blimp (a prolate-spheroid envelope with a gondola) as a 4-DOF body with
    no sideways thrust: two forward propellers (surge and yaw) and a vertical one.

    Every number is our estimate, from the envelope's size (docs/dynamics.md): the body
    mass is the displaced air's ``rho_air V`` plus ``heaviness`` (ballast: the net weight is
    ``heaviness g``); yaw inertia ``m (a^2 + b^2) / 5`` of a spheroid with semi-axes
    ``a = length / 2``, ``b = diameter / 2``; added mass from Lamb's coefficients of a
    spheroid of fineness 2 (``k1 = 0.21`` along the axis, ``k2 = 0.70`` across,
    ``k' = 0.24`` in yaw) times the displaced air's mass and inertia; quadratic drag
    ``rho_air C_D A / 2`` with ``C_D`` 0.1 along the axis (frontal area, gondola included)
    and 0.5 across (side area); linear damping 0.3 N s/m in surge, sway and heave,
    0.05 N m s in yaw; thrust 0.5 N forward/back and up/down, 0.1 N m yaw.

    Parameters
    ----------
    length, diameter : float
        Envelope size, m.
    heaviness : float
        Mass beyond neutral buoyancy, kg (>= 0).
    environment : Environment, optional
        The air mass's horizontal motion as the current (no wind).
    """
    a = _finite_positive(length, "length") / 2
    b = _finite_positive(diameter, "diameter") / 2
    V = 4.0 / 3.0 * math.pi * a * b * b
    m_air = RHO_AIR * V
    m = m_air + _finite_positive(heaviness, "heaviness", allow_zero=True)
    I_air = m_air * (a * a + b * b) / 5
    frontal, side = math.pi * b * b, math.pi * a * b
    return FourDOFBody(
        name="indoor blimp", mass=m, inertia=m * (a * a + b * b) / 5,
        added_mass=np.array([0.21 * m_air, 0.70 * m_air, 0.70 * m_air, 0.24 * I_air]),
        linear_damping=np.array([0.3, 0.3, 0.3, 0.05]),
        quadratic_damping=np.array([0.5 * RHO_AIR * 0.1 * frontal, 0.5 * RHO_AIR * 0.5 * side,
                                    0.5 * RHO_AIR * 0.5 * side, 0.05]),
        net_weight=(m - m_air) * G,
        actuation=four_dof_actuation(0.5, 0.0, 0.5, 0.1),
        environment=environment or Environment(),
    )


#: A callable giving a model's actuator commands at time t (for simulations).
InputSignal = Callable[[float], NDArray[np.float64]]


# ---------------------------------------------------------------------------- cluster space
def _block_diagonal(blocks: NDArray[np.float64]) -> NDArray[np.float64]:
    """(..., n, m, m) -> (..., m n, m n)."""
    n, m = blocks.shape[-3], blocks.shape[-1]
    out = np.zeros(blocks.shape[:-3] + (m * n, m * n))
    for i in range(n):
        out[..., m * i:m * i + m, m * i:m * i + m] = blocks[..., i, :, :]
    return out


class ClusterDynamics:
    """The cluster-space dynamic model of a cluster of identical robots (Mas & Kitts 2014).

    ``M_c(C) C_ddot + V_c(C, C_dot) + G_c(C, C_dot) = F_c`` with ``F_r = J^T F_c``: see
    :mod:`clusterspace.kinematics.cluster_dynamics`.

    Parameters
    ----------
    cluster : Cluster
        A planar cluster (``m = 3``: robots ``(x, y, psi)``) for a :class:`PlanarBody`, or a
        4-DOF one (``m = 4``: ``(x, y, z, psi)``, ``line2_4dof``, ``triangle3_4dof``) for a
        :class:`FourDOFBody`; ENU.
    model : PlanarBody or FourDOFBody
        Every robot's dynamics.
    rate : InverseJacobianRate, optional
        ``d/dt J^-1``; by default :func:`~clusterspace.kinematics.cluster_dynamics.
        inverse_jacobian_rate` of ``cluster`` (give one for user clusters).

    Examples
    --------
    >>> import numpy as np
    >>> from clusterspace.kinematics import cluster
    >>> dyn = ClusterDynamics(cluster("line2"), otter_usv(fully_actuated=True))
    >>> C, dC = np.array([0, 0, 0, 0, 0, 5.0]), np.zeros(6)
    >>> M_c, V_c, G_c = dyn.terms(C, dC)
    >>> bool(np.all(np.linalg.eigvalsh(M_c) > 0))
    True
    """

    def __init__(self, cluster: Cluster, model: Body,
                 rate: InverseJacobianRate | None = None) -> None:
        if not isinstance(model, (PlanarBody, FourDOFBody)):
            raise ValueError(f"model: expected a PlanarBody or a FourDOFBody, got {model!r}")
        k = model.dof
        if not isinstance(cluster, Cluster) or cluster.m != k or cluster.p != k - 1:
            kind = "planar" if k == 3 else "4-DOF"
            raise ValueError(f"cluster: expected a {kind} Cluster (m = {k}, p = {k - 1}) for "
                             f"{model.name}, got {cluster!r}")
        self.cluster = cluster
        self.model = model
        self.rate = rate if rate is not None else inverse_jacobian_rate(cluster)

    @property
    def n(self) -> int:
        """Number of robots."""
        return self.cluster.n

    def robot_terms(self, R: ArrayLike, dR: ArrayLike
                    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """``M_r`` (..., N, N) block diagonal, ``V_r`` and ``G_r`` (..., N) of all robots."""
        R = np.asarray(R, dtype=float)
        dR = np.asarray(dR, dtype=float)
        shape = R.shape[:-1] + (self.n, self.model.dof)
        Mr, Vr, Gr = world_terms(self.model, R.reshape(shape), dR.reshape(shape))
        return _block_diagonal(Mr), Vr.reshape(R.shape), Gr.reshape(R.shape)

    def terms(self, C: ArrayLike, dC: ArrayLike
              ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """``M_c`` (..., N, N), ``V_c`` and ``G_c`` (..., N) at cluster state ``(C, C_dot)``."""
        C = np.asarray(C, dtype=float)
        dC = np.asarray(dC, dtype=float)
        R = self.cluster.inverse(C)
        Jinv = self.cluster.inverse_jacobian(C)
        dR = (Jinv @ dC[..., None])[..., 0]
        Mr, Vr, Gr = self.robot_terms(R, dR)
        return cluster_space_terms(Jinv, self.rate.bias(C, dC), Mr, Vr, Gr)

    def acceleration(self, C: ArrayLike, dC: ArrayLike, F_c: ArrayLike) -> NDArray[np.float64]:
        """``C_ddot = M_c^-1 (F_c - V_c - G_c)``, (..., N)."""
        M_c, V_c, G_c = self.terms(C, dC)
        rhs = np.asarray(F_c, dtype=float) - V_c - G_c
        return np.linalg.solve(M_c, rhs[..., None])[..., 0]

    def robot_forces(self, C: ArrayLike, F_c: ArrayLike) -> NDArray[np.float64]:
        """``F_r = J^T F_c`` (world-frame forces and yaw moments of every robot), (..., N)."""
        J = self.cluster.jacobian(self.cluster.inverse(np.asarray(C, dtype=float)))
        return (np.swapaxes(J, -1, -2) @ np.asarray(F_c, dtype=float)[..., None])[..., 0]

    def cluster_forces(self, C: ArrayLike, F_r: ArrayLike) -> NDArray[np.float64]:
        """``F_c = J^-T F_r``, (..., N)."""
        Jinv = self.cluster.inverse_jacobian(np.asarray(C, dtype=float))
        return (np.swapaxes(Jinv, -1, -2) @ np.asarray(F_r, dtype=float)[..., None])[..., 0]

    def world_forces(self, R: ArrayLike, u: ArrayLike) -> NDArray[np.float64]:
        """Robot forces ``F_r`` (..., N) of actuator commands ``u`` (..., n, k) at poses ``R``
        (..., N)."""
        R = np.asarray(R, dtype=float)
        F = world_forces(self.model, R.reshape(R.shape[:-1] + (self.n, self.model.dof)), u)
        return F.reshape(R.shape)

    def actuator_commands(self, R: ArrayLike, F_r: ArrayLike) -> NDArray[np.float64]:
        """Least-squares actuator commands (n, k) for robot forces ``F_r`` (N,)."""
        k = self.model.dof
        R = np.asarray(R, dtype=float).reshape(-1, self.n, k)
        F = np.asarray(F_r, dtype=float).reshape(-1, self.n, k)
        out = actuator_commands(self.model, R, F)
        return out.reshape(np.shape(F_r)[:-1] + (self.n, self.model.actuation.size))
