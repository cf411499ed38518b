"""The cluster type: a fixed kinematic *model* of robot space and cluster space.

A :class:`Cluster` holds no state. It names the robot variables ``R`` and the cluster variables
``C`` and evaluates the paper's transforms between them (Sec. III, Eq. 6-11):

=========================  ==========================================  ===================
method                     meaning                                      shape
=========================  ==========================================  ===================
``forward(R)``             KIN: cluster pose from robot poses           (..., N) -> (..., N)
``inverse(C)``             INVKIN: robot poses from cluster pose        (..., N) -> (..., N)
``jacobian(R)``            J = dC/dR                                    (..., N, N)
``inverse_jacobian(C)``    J^-1 = dR/dC                                 (..., N, N)
``cluster_velocity(R,dR)`` J(R) dR                                      (..., N)
``robot_velocity(C, dC)``  J^-1(C) dC                                   (..., N)
``condition(C)``           2-norm condition number of J^-1(C)           (...)
=========================  ==========================================  ===================

with ``N = n m``. Every method accepts leading batch dimensions; a 1-D input takes a fast
scalar path.

Behaviour at singular configurations: nothing returns NaN or inf. ``condition`` returns
``inf`` there (it is the monitor). Where a result is undefined (its formula divides by zero,
for example J with two robots on top of each other) a method raises
:class:`~clusterspace.base.SingularConfigurationError` (a ``ValueError``) naming the failing
batch entries; where it is defined but singular (J^-1 losing rank when two robots coincide, or
KIN's angles there, by the ``atan2(0, 0) = 0`` convention) it returns that finite value. Near
(not at) a singularity the values are finite and exact but large, and ``condition`` says how
large.

Conventions: ENU / REP-103 by default. ``convention="compass"`` makes every input and output use
the paper's compass convention instead (headings clockwise from north; relative orientations and
signed shape angles change sign); positions are unchanged.
"""

from __future__ import annotations

import math
import os
import types
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clusterspace.base import (
    SingularConfigurationError,
    as_vector_batch,
    code_digest,
    kernel_digest,
    wrap_angle_array,
    wrap_angle_float,
)
from clusterspace.base import is_float64 as _f64
from clusterspace.kinematics.dof import DOF, KINDS, dof

__all__ = ["CONVENTIONS", "Cluster", "RelabelledCluster", "Variable", "jit_kernel"]

CONVENTIONS = ("enu", "compass")
_PI = math.pi
_SINGULAR_COND = 1.0 / np.finfo(float).eps


def jit_kernel(
    fn: Callable[..., Any],
    *,
    replace: Mapping[str, Any] | None = None,
    variant: str = "",
    error_model: str = "python",
    cache: bool = True,
) -> Any | None:
    """``fn`` compiled by numba (``cache=True``), or None without numba or with
    ``CLUSTERSPACE_JIT=0``.

    Parameters
    ----------
    fn : function
        A function in the subset of Python and numpy that numba compiles.
    replace : mapping of str to object, optional
        Globals of ``fn`` to replace in the compiled copy (compiled twins of the functions it
        calls, or the generated kernels of one cluster).
    variant : str
        Appended to the compiled copy's qualified name: numba's on-disk cache is keyed by it
        (and by ``fn``'s source file), so each distinct ``replace`` needs its own ``variant``
        (for example a :func:`code_digest` of the replaced kernels).
    error_model : {"python", "numpy"}
        numba's division semantics: ``"numpy"`` gives inf or NaN where Python raises.
    cache : bool, default True
        Keep the compiled code in numba's on-disk cache. Give False when ``replace`` holds
        functions without a source file (kernels generated at run time by
        :func:`~clusterspace.kinematics.symbolic.define_cluster`): numba links those under
        names that are not unique across processes, so a cached copy could call another
        cluster's kernel.

    Returns
    -------
    numba dispatcher or None
        Compiled on first call (or loaded from numba's cache).
    """
    if os.environ.get("CLUSTERSPACE_JIT", "1") == "0":
        return None
    try:
        import numba
    except ImportError:
        return None
    # the compiled copy is named by its code and its helpers' (numba's cache sees only fn's file)
    g = {**fn.__globals__, **(replace or {})}
    clone = types.FunctionType(fn.__code__, g, fn.__name__, fn.__defaults__)
    tag = "_".join(x for x in (variant, kernel_digest(fn, g)) if x)
    clone.__qualname__ = f"{fn.__qualname__}_{tag}"
    clone.__module__ = fn.__module__
    fn = clone
    if not cache:
        return numba.njit(error_model=error_model)(fn)
    try:
        return numba.njit(cache=True, error_model=error_model)(fn)
    except RuntimeError:  # no cache locator (source not in a file) or no writable directory
        return numba.njit(error_model=error_model)(fn)


def matrix_of_map(
    vmap: Callable[[NDArray[np.float64], NDArray[np.float64]], NDArray[np.float64]],
    X: NDArray[np.float64],
    size: int,
) -> NDArray[np.float64]:
    """The dense matrix of a linear velocity map ``vmap(X, dX)`` at each configuration of the
    batch ``X`` (..., size): J from the cluster-velocity map, J^-1 from the robot-velocity
    map, for clusters that are defined by their maps (O(n) each) rather than by matrices.
    Shape (..., size, size)."""
    eye = np.eye(size)
    Xb = np.broadcast_to(X[..., None, :], X.shape[:-1] + (size, size))
    # row k of the map's result is the matrix times e_k, i.e. its column k
    return np.swapaxes(vmap(Xb, np.broadcast_to(eye, Xb.shape)), -1, -2)


def _forward_into(R: NDArray[np.float64], out: NDArray[np.float64],
                  angles: NDArray[np.int64]) -> bool:
    """KIN of one configuration into ``out`` through the cluster's generated scalar kernel
    ``forward1`` (a global replaced per cluster in the compiled copy), angles wrapped onto
    (-pi, pi] as :meth:`Cluster.forward` does. Returns whether every value is finite."""
    vals = forward1(R)  # noqa: F821 (replaced by the cluster's kernel in the compiled copy)
    ok = True
    for i in range(out.size):
        v = vals[i]
        ok = ok and math.isfinite(v)
        out[i] = v
    for i in angles:
        out[i] = wrap_angle_float(out[i])
    return ok


@dataclass(frozen=True)
class Variable:
    """A named robot or cluster variable.

    Attributes
    ----------
    name : str
        Name, for example ``"xc"`` or ``"theta2"``.
    kind : str
        For cluster variables one of ``position``, ``orientation``, ``relative``, ``shape``;
        for robot variables ``translation`` or ``rotation``.
    unit : str
        ``"m"`` or ``"rad"``. Angles (``"rad"``) are wrapped to (-pi, pi] on output.
    compass : str
        How the variable maps to the paper's compass convention: ``"heading"``
        (``pi/2 - value``), ``"negate"`` (``-value``) or ``"same"``.
    doc : str
        Geometric meaning, for documentation and ``clusterspace info``.
    """

    name: str
    kind: str
    unit: str
    compass: str = "same"
    doc: str = ""

    @property
    def is_angle(self) -> bool:
        """True for angles (unit ``rad``)."""
        return self.unit == "rad"


def default_compass_rule(kind: str, unit: str) -> str:
    """The compass mapping implied by a variable's kind and unit."""
    if unit != "rad":
        return "same"
    if kind in ("orientation", "rotation"):
        return "heading"
    return "negate"


@dataclass(frozen=True)
class _Convention:
    # x_other = offset + slope * x_enu, and the same map back (slope is +-1).
    r_slope: NDArray[np.float64]
    r_offset: NDArray[np.float64]
    c_slope: NDArray[np.float64]
    c_offset: NDArray[np.float64]


def _wrap_list(values: list[float], idx: tuple[int, ...]) -> list[float]:
    for i in idx:
        values[i] = wrap_angle_float(values[i])
    return values


def _wrap_array(arr: NDArray[np.float64], idx: tuple[int, ...]) -> NDArray[np.float64]:
    if idx:
        arr[..., idx] = wrap_angle_array(arr[..., idx])
    return arr


def _check_finite(
    arr: NDArray[np.float64], what: str, cluster: str, matrix: bool = False
) -> NDArray[np.float64]:
    ok = np.isfinite(arr)
    if not ok.all():
        core = 2 if matrix else 1
        if arr.ndim > core:
            bad = np.argwhere(~ok.all(axis=tuple(range(arr.ndim - core, arr.ndim))))
            idx = [tuple(int(i) for i in b) for b in bad]
        else:
            idx = [()]
        where = f" at batch indices {idx[:5]}" if idx and idx[0] != () else ""
        raise SingularConfigurationError(
            f"{cluster}: {what} is undefined at a singular configuration{where}; "
            "use condition(C) to monitor and keep away from it",
            idx,
        )
    return arr


class Cluster:
    """Base class of every cluster definition: validation, conventions, batching.

    Subclasses implement the private numeric kernels ``_forward1``/``_forwardn`` (and the like)
    on validated ENU input; see :class:`~clusterspace.kinematics.symbolic.GeneratedCluster` and
    :class:`~clusterspace.kinematics.planar.PlanarCluster`.

    Parameters
    ----------
    name : str
        Cluster name.
    robot_vars : sequence of Variable
        Robot variables, per-robot blocks ``(x1, y1, theta1, x2, ...)``.
    cluster_vars : sequence of Variable
        Cluster variables in cluster-vector order.
    n, m, p, r : int
        Robots, DOFs per robot, translational and rotational DOFs per robot.
    doc : str
        Description of the cluster, its variables' geometry and frame.
    singularities : sequence of str
        Known singular configurations, in words.
    convention : {"enu", "compass"}
        Angle convention of every input and output.
    """

    #: True for a cluster described by more variables than its DOF (``cluster_size > size``)
    redundant: bool = False

    def __init__(
        self,
        name: str,
        robot_vars: tuple[Variable, ...],
        cluster_vars: tuple[Variable, ...],
        *,
        n: int,
        m: int,
        p: int,
        r: int,
        doc: str = "",
        singularities: tuple[str, ...] = (),
        convention: str = "enu",
    ) -> None:
        self.name = name
        self.n, self.m, self.p, self.r = n, m, p, r
        self.dof: DOF = dof(n, m, p, r)
        self.size = n * m
        self.robot_variables = tuple(robot_vars)
        self.cluster_variables = tuple(cluster_vars)
        #: length of the cluster vector: ``size`` (n m) for a minimal set of cluster
        #: variables, more for a redundant one (kinematics.redundant)
        self.cluster_size = len(self.cluster_variables)
        wrong_c = (self.cluster_size < self.size if self.redundant
                   else self.cluster_size != self.size)
        if len(self.robot_variables) != self.size or wrong_c:
            raise ValueError(
                f"{name}: expected {self.size} robot and "
                f"{'at least ' if self.redundant else ''}{self.size} cluster variables, got "
                f"{len(self.robot_variables)} and {self.cluster_size}"
            )
        self.doc = doc
        self.singularities = tuple(singularities)
        if convention not in CONVENTIONS:
            raise ValueError(f"convention: expected one of {CONVENTIONS}, got {convention!r}")
        if convention != "enu" and p == 3:
            raise ValueError(f"{name}: convention: 3-D clusters use 'enu' (world ENU, body "
                             f"REP-103) only, got {convention!r}")
        self.convention = convention
        self._r_angles = tuple(i for i, v in enumerate(self.robot_variables) if v.is_angle)
        self._c_angles = tuple(i for i, v in enumerate(self.cluster_variables) if v.is_angle)
        self._conv = None if convention == "enu" else self._make_convention()

    # ------------------------------------------------------------------ metadata
    @property
    def robot_vars(self) -> tuple[str, ...]:
        """Names of the robot variables, in robot-vector order."""
        return tuple(v.name for v in self.robot_variables)

    @property
    def cluster_vars(self) -> tuple[str, ...]:
        """Names of the cluster variables, in cluster-vector order (docs/design.md §2)."""
        return self._names()[0]

    def _names(self) -> tuple[tuple[str, ...], dict[str, int]]:
        # names and their positions, built once per tuple of variables: index() is called
        # per variable by builders, metrics and plots (O(n^2) for 1000 robots otherwise)
        cached = self.__dict__.get("_names_cache")
        if cached is None or cached[0] is not self.cluster_variables:
            names = tuple(v.name for v in self.cluster_variables)
            cached = (self.cluster_variables, names, {k: i for i, k in enumerate(names)})
            self.__dict__["_names_cache"] = cached
        return cached[1], cached[2]

    @property
    def kinds(self) -> tuple[str, ...]:
        """Kind of each cluster variable: position, orientation, relative or shape."""
        return tuple(v.kind for v in self.cluster_variables)

    @property
    def units(self) -> tuple[str, ...]:
        """Unit of each cluster variable (``"m"`` or ``"rad"``)."""
        return tuple(v.unit for v in self.cluster_variables)

    @property
    def angle_mask(self) -> NDArray[np.bool_]:
        """Boolean mask of the cluster variables that are angles (wrapped in errors)."""
        cached = self.__dict__.get("_angle_mask_cache")
        if cached is None or cached[0] is not self.cluster_variables:
            cached = (self.cluster_variables,
                      np.array([v.is_angle for v in self.cluster_variables]))
            self.__dict__["_angle_mask_cache"] = cached
        return cached[1].copy()

    @property
    def robot_angle_mask(self) -> NDArray[np.bool_]:
        """Boolean mask of the robot variables that are angles."""
        return np.array([v.is_angle for v in self.robot_variables])

    def index(self, name: str) -> int:
        """Position of a cluster variable in the cluster vector.

        Raises
        ------
        ValueError
            If ``name`` is not a cluster variable.
        """
        names, position = self._names()
        i = position.get(name) if isinstance(name, str) else None
        if i is None:
            raise ValueError(
                f"{self.name}: unknown cluster variable {name!r}; expected one of "
                f"{list(names)}"
            )
        return i

    def vector(
        self, values: Mapping[str, float], base: ArrayLike | None = None, what: str = "values"
    ) -> NDArray[np.float64]:
        """A cluster vector from ``{name: value}``, over ``base`` (zeros by default).

        Parameters
        ----------
        values : mapping of str to float
            Values of some cluster variables, by name.
        base : array_like, shape (N,), optional
            Values of the variables not named (copied, not modified).
        what : str
            Name of the input, for error messages.

        Raises
        ------
        ValueError
            Unknown variable names, or values that are not finite numbers.

        Examples
        --------
        >>> import clusterspace as cs
        >>> cs.cluster("line2").vector({"d": 5.0}).tolist()
        [0.0, 0.0, 0.0, 0.0, 0.0, 5.0]
        """
        k = self.cluster_size
        out = np.zeros(k) if base is None else np.array(base, dtype=float)
        if out.shape != (k,):
            raise ValueError(f"{what}: base expected shape ({k},), got {out.shape}")
        for name, v in values.items():
            j = self.index(name)  # raises ValueError naming the variable
            try:
                fv = float(v)
            except (TypeError, ValueError):
                raise ValueError(f"{what}[{name!r}]: expected a number, got {v!r}") from None
            if not math.isfinite(fv):
                raise ValueError(f"{what}[{name!r}]: expected a finite number, got {fv}")
            out[j] = fv
        return out

    def with_convention(self, convention: str) -> Cluster:
        """The same cluster with every input and output in another angle convention."""
        clone = object.__new__(type(self))
        clone.__dict__.update(self.__dict__)
        if convention not in CONVENTIONS:
            raise ValueError(f"convention: expected one of {CONVENTIONS}, got {convention!r}")
        if convention != "enu" and self.p == 3:
            raise ValueError(f"{self.name}: convention: 3-D clusters use 'enu' (world ENU, body "
                             f"REP-103) only, got {convention!r}")
        clone.convention = convention
        clone._conv = None if convention == "enu" else clone._make_convention()
        return clone

    def __repr__(self) -> str:
        return f"<Cluster {self.name!r}: n={self.n}, m={self.m}, convention={self.convention}>"

    # ------------------------------------------------------------------ conventions
    def _make_convention(self) -> _Convention:
        def rule_arrays(variables: tuple[Variable, ...]) -> tuple[np.ndarray, np.ndarray]:
            slope = np.ones(len(variables))
            offset = np.zeros(len(variables))
            for i, v in enumerate(variables):
                if v.compass == "heading":
                    slope[i], offset[i] = -1.0, _PI / 2
                elif v.compass == "negate":
                    slope[i] = -1.0
            return slope, offset

        rs, ro = rule_arrays(self.robot_variables)
        cs_, co = rule_arrays(self.cluster_variables)
        return _Convention(rs, ro, cs_, co)

    def _r_in(self, R: NDArray[np.float64]) -> NDArray[np.float64]:
        if self._conv is None:
            return R
        return self._conv.r_offset + self._conv.r_slope * R

    def _c_in(self, C: NDArray[np.float64]) -> NDArray[np.float64]:
        if self._conv is None:
            return C
        return self._conv.c_offset + self._conv.c_slope * C

    # The maps are involutions, so "out" is the same affine map, then wrapped.
    def _r_out(self, R: NDArray[np.float64]) -> NDArray[np.float64]:
        if self._conv is None:
            return R
        return _wrap_array(self._conv.r_offset + self._conv.r_slope * R, self._r_angles)

    def _c_out(self, C: NDArray[np.float64]) -> NDArray[np.float64]:
        if self._conv is None:
            return C
        return _wrap_array(self._conv.c_offset + self._conv.c_slope * C, self._c_angles)

    # ------------------------------------------------------------------ kernels (subclass)
    # Each kernel comes in two forms: ``_<name>1`` on plain lists of floats (one configuration,
    # the fast scalar path, returning a flat list) and ``_<name>n`` on float arrays with leading
    # batch dimensions. Subclasses without a scalar form leave ``_<name>1`` as None.
    _forward1 = _inverse1 = _jacobian1 = _inverse_jacobian1 = None
    _cluster_velocity1 = _robot_velocity1 = None

    def _forwardn(self, R: NDArray[np.float64]) -> NDArray[np.float64]:
        raise NotImplementedError

    def _inversen(self, C: NDArray[np.float64], guess: NDArray | None = None) -> NDArray:
        raise NotImplementedError

    def _jacobiann(self, R: NDArray[np.float64]) -> NDArray[np.float64]:
        raise NotImplementedError

    def _inverse_jacobiann(self, C: NDArray[np.float64]) -> NDArray[np.float64]:
        raise NotImplementedError

    def _cluster_velocityn(self, R: NDArray, dR: NDArray) -> NDArray[np.float64]:
        return np.einsum("...ij,...j->...i", self._jacobiann(R), dR)

    def _robot_velocityn(self, C: NDArray, dC: NDArray) -> NDArray[np.float64]:
        return np.einsum("...ij,...j->...i", self._inverse_jacobiann(C), dC)

    # ------------------------------------------------------------------ evaluation
    def _arg(self, value: ArrayLike, name: str) -> NDArray[np.float64]:
        return as_vector_batch(value, self.size, name)

    def _fast_list(self, value: ArrayLike) -> list | None:
        """Plain floats of one valid ENU configuration given as a 1-D float array, else None.

        The common case in a control loop, checked with as little work as possible; anything
        else (lists, batches, bad values, compass convention) takes the general path, which
        validates fully and names what is wrong.
        """
        if (
            type(value) is np.ndarray
            and value.ndim == 1
            and value.shape[0] == self.size
            and _f64(value)
            and self._conv is None
        ):
            lst = value.tolist()
            total = sum(lst)
            if total - total == 0.0:  # finite: NaN or inf anywhere makes this NaN
                return lst
        return None

    def _scalar(self, k1, lists: tuple, what: str, wrap: tuple[int, ...], matrix: bool):
        """The fast path for one configuration: a generated kernel on plain floats."""
        try:
            out = k1(*lists)
        except (ZeroDivisionError, ValueError, OverflowError):
            out = None
        total = sum(out) if out is not None else math.nan
        if total - total != 0.0 and (out is None or not all(map(math.isfinite, out))):
            raise SingularConfigurationError(
                f"{self.name}: {what} is undefined at a singular configuration; "
                "use condition(C) to monitor and keep away from it"
            )
        if wrap:
            _wrap_list(out, wrap)
        arr = np.array(out, dtype=float)
        return arr.reshape(self.size, self.size) if matrix else arr

    def _eval(self, kernel: str, what: str, args: tuple, wrap: tuple[int, ...], matrix: bool):
        """Run a kernel on validated ENU arrays; scalar path for one configuration."""
        k1 = getattr(self, f"_{kernel}1")
        if k1 is not None and all(a.ndim == 1 for a in args):
            return self._scalar(k1, tuple(a.tolist() for a in args), what, wrap, matrix)
        with np.errstate(all="ignore"):
            arr = getattr(self, f"_{kernel}n")(*args)
        _check_finite(arr, what, self.name, matrix)
        return _wrap_array(arr, wrap)

    # ------------------------------------------------------------------ public API
    def forward(self, R: ArrayLike) -> NDArray[np.float64]:
        """Forward position kinematics, KIN (paper Eq. 6).

        Parameters
        ----------
        R : array_like, shape (..., N)
            Robot poses, per-robot blocks.

        Returns
        -------
        ndarray, shape (..., N)
            Cluster pose; angles wrapped to (-pi, pi].

        Raises
        ------
        ValueError
            Wrong shape, NaN or inf in ``R``, or (as SingularConfigurationError) a pose at
            which a cluster variable is undefined.
        """
        k1 = self._forward1
        if k1 is not None and type(R) is np.ndarray and _f64(R) and R.shape == (self.size,):
            compiled = self._compiled_forward
            if compiled is None:
                compiled = self._compile_forward()
            if compiled and self._conv is None:
                out = np.empty(self.size)
                if compiled(R, out, self._c_angle_index):
                    return out
                # NaN or inf: the paths below name the problem
        if k1 is not None and (lst := self._fast_list(R)) is not None:
            # the scalar path, inlined (hot in every control tick)
            try:
                out = k1(lst)
            except (ZeroDivisionError, ValueError, OverflowError):
                out = [math.nan]
            total = sum(out)
            if total - total == 0.0 or all(map(math.isfinite, out)):
                for i in self._c_angles:
                    out[i] = wrap_angle_float(out[i])
                return np.array(out, dtype=float)
            return self._scalar(k1, (lst,), "KIN", self._c_angles, False)  # raises
        R = self._r_in(self._arg(R, "R"))
        return self._c_out(self._eval("forward", "KIN", (R,), self._c_angles, False))

    # the scalar forward kernel compiled by numba: None until first use, False if unavailable
    _compiled_forward: Any = None

    def _compile_forward(self) -> Any:
        """Compile (or load from numba's cache) :func:`_forward_into` on this cluster's
        generated ``forward1``; ``False`` (and the Python scalar path) without numba."""
        k1 = self._forward1
        # kernels generated at run time (user definitions) have no source file to cache by
        cache = os.path.isfile(k1.__code__.co_filename)
        compiled = jit_kernel(_forward_into, error_model="numpy", variant=code_digest(k1),
                              replace={"forward1": jit_kernel(k1, error_model="numpy"),
                                       "wrap_angle_float": jit_kernel(wrap_angle_float)},
                              cache=cache)
        self._compiled_forward = compiled if compiled is not None else False
        self._c_angle_index = np.array(self._c_angles, dtype=np.int64)
        return self._compiled_forward

    def inverse(self, C: ArrayLike, guess: ArrayLike | None = None) -> NDArray[np.float64]:
        """Inverse position kinematics, INVKIN (paper Eq. 7).

        Parameters
        ----------
        C : array_like, shape (..., N)
            Cluster pose.
        guess : array_like, shape (..., N), optional
            Starting robot poses for clusters without a closed-form inverse (Newton's
            method); ignored where a closed form exists.

        Returns
        -------
        ndarray, shape (..., N)
            Robot poses; angles wrapped to (-pi, pi].

        Raises
        ------
        ValueError
            Wrong shape or non-finite ``C``; ``ConvergenceError`` when Newton's method fails.
        """
        C = self._c_in(self._arg(C, "C"))
        if guess is not None:
            g = self._r_in(self._arg(guess, "guess"))
            with np.errstate(all="ignore"):
                out = self._inversen(C, g)
            _check_finite(out, "INVKIN", self.name)
            return self._r_out(_wrap_array(out, self._r_angles))
        return self._r_out(self._eval("inverse", "INVKIN", (C,), self._r_angles, False))

    def jacobian(self, R: ArrayLike) -> NDArray[np.float64]:
        """Jacobian ``J = dC/dR`` at robot poses ``R`` (paper Eq. 10).

        Parameters
        ----------
        R : array_like, shape (..., N)
            Robot poses.

        Returns
        -------
        ndarray, shape (..., N, N)
        """
        R = self._r_in(self._arg(R, "R"))
        J = self._eval("jacobian", "J", (R,), (), True)
        if self._conv is not None:
            J = self._conv.c_slope[:, None] * J * self._conv.r_slope
        return J

    def inverse_jacobian(self, C: ArrayLike) -> NDArray[np.float64]:
        """Inverse Jacobian ``J^-1 = dR/dC`` at cluster pose ``C`` (paper Eq. 11).

        Parameters
        ----------
        C : array_like, shape (..., N)
            Cluster pose.

        Returns
        -------
        ndarray, shape (..., N, N)
        """
        k1 = self._inverse_jacobian1
        if k1 is not None and (lst := self._fast_list(C)) is not None:
            # the scalar path, inlined: this is the hot call of every control tick
            try:
                out = k1(lst)
            except (ZeroDivisionError, ValueError, OverflowError):
                out = [math.nan]
            total = sum(out)
            if total - total == 0.0 or all(map(math.isfinite, out)):
                return np.array(out, dtype=float).reshape(self.size, self.size)
            return self._scalar(k1, (lst,), "J^-1", (), True)  # raises, naming the problem
        C = self._c_in(self._arg(C, "C"))
        Ji = self._eval("inverse_jacobian", "J^-1", (C,), (), True)
        if self._conv is not None:
            Ji = self._conv.r_slope[:, None] * Ji * self._conv.c_slope
        return Ji

    def cluster_velocity(self, R: ArrayLike, dR: ArrayLike) -> NDArray[np.float64]:
        """Cluster velocity ``J(R) dR``, without forming J where the cluster has structure.

        Parameters
        ----------
        R : array_like, shape (..., N)
            Robot poses.
        dR : array_like, shape (..., N)
            Robot velocities; broadcasts against ``R`` over leading dimensions.

        Returns
        -------
        ndarray, shape (..., N)
        """
        R = self._r_in(self._arg(R, "R"))
        dR = self._arg(dR, "dR")
        if self._conv is not None:
            dR = self._conv.r_slope * dR
        if R.shape != dR.shape:
            R, dR = np.broadcast_arrays(R, dR)
        out = self._eval("cluster_velocity", "J dR", (R, dR), (), False)
        return out if self._conv is None else self._conv.c_slope * out

    def robot_velocity(self, C: ArrayLike, dC: ArrayLike) -> NDArray[np.float64]:
        """Robot velocity ``J^-1(C) dC``, without forming J^-1 where the cluster has structure.

        Parameters
        ----------
        C : array_like, shape (..., N)
            Cluster pose.
        dC : array_like, shape (..., N)
            Cluster velocity; broadcasts against ``C`` over leading dimensions.

        Returns
        -------
        ndarray, shape (..., N)
        """
        if (
            self._robot_velocity1 is not None
            and (lc := self._fast_list(C)) is not None
            and (ld := self._fast_list(dC)) is not None
        ):
            return self._scalar(self._robot_velocity1, (lc, ld), "J^-1 dC", (), False)
        C = self._c_in(self._arg(C, "C"))
        dC = self._arg(dC, "dC")
        if self._conv is not None:
            dC = self._conv.c_slope * dC
        if C.shape != dC.shape:
            C, dC = np.broadcast_arrays(C, dC)
        out = self._eval("robot_velocity", "J^-1 dC", (C, dC), (), False)
        return out if self._conv is None else self._conv.r_slope * out

    def condition(self, C: ArrayLike) -> NDArray[np.float64] | float:
        """2-norm condition number of ``J^-1(C)``, the singularity monitor.

        Returns ``inf`` at singular configurations, where J^-1 is undefined or has lost rank
        (condition beyond 1/eps, about 4.5e15); it never raises for them. Large values mean
        commands and sensor noise are amplified (paper Sec. VIII-B). Conventions do not change
        it (they only flip signs).

        Returns
        -------
        float or ndarray, shape (...)
        """
        C = self._c_in(self._arg(C, "C"))
        with np.errstate(all="ignore"):
            try:
                cond = np.asarray(self._conditionn(C), dtype=float)
            except SingularConfigurationError:
                return np.inf if C.ndim == 1 else np.full(C.shape[:-1], np.inf)
        # Beyond 1/eps the matrix is singular to working precision: report inf, not noise.
        cond = np.where(np.isfinite(cond) & (cond < _SINGULAR_COND), cond, np.inf)
        return float(cond) if cond.ndim == 0 else cond

    def _conditionn(self, C: NDArray[np.float64]) -> NDArray[np.float64]:
        """Condition number of J^-1 at ENU input ``C``, shape (...): the dense reference.

        Subclasses with structure (``planar``) override it with an exact O(n) method; the
        tests compare every override against this one. Non-finite where J^-1 is undefined.
        """
        Ji = np.asarray(self._inverse_jacobiann(C), dtype=float)
        finite = np.isfinite(Ji).all(axis=(-2, -1))
        safe = np.where(finite[..., None, None], Ji, np.eye(self.size))
        cond = np.linalg.cond(safe)
        return np.where(finite, cond, np.inf)

    def describe(self) -> str:
        """A multi-line, human-readable description (variables, kinds, DOF, singularities)."""
        lines = [
            f"cluster {self.name}: {self.n} robots with {self.m} DOF each ({self.p} translational,"
            f" {self.r} rotational)"
        ]
        if self.doc:
            lines += ["", *self.doc.strip().splitlines()]
        lines += ["", "robot variables: " + ", ".join(self.robot_vars), "", "cluster variables:"]
        width = max(len(v.name) for v in self.cluster_variables)
        for v in self.cluster_variables:
            lines.append(f"  {v.name:<{width}}  {v.kind:<11}  [{v.unit:>3}]  {v.doc}")
        d = self.dof
        lines += [
            "",
            "DOF (paper Eq. 4-5): "
            + ", ".join(f"{k} {getattr(d, k)}" for k in KINDS)
            + f"; total {d.total} = n*m = {self.n}*{self.m}",
            "",
            "singular configurations:",
        ]
        lines += [f"  - {s}" for s in self.singularities] or ["  (none known)"]
        return "\n".join(lines)


class RelabelledCluster(Cluster):
    """A cluster definition applied to the robots in another order.

    With ``perm = (2, 1, 3)`` the base cluster's robot 1 is the real robot 2 and so on:
    ``forward(R) = base.forward(P R)``, ``inverse(C) = P^T base.inverse(C)``,
    ``J(R) = J_base(P R) P``, ``J^-1(C) = P^T J^-1_base(C)``. Robot vectors in and out stay in
    the real robots' order, so a controller built on it commands the real robots directly.

    Parameters
    ----------
    base : Cluster
    perm : sequence of int
        1-based: ``perm[k]`` is the real robot playing the base cluster's robot ``k + 1``.
    """

    def __init__(self, base: Cluster, perm: Sequence[int]) -> None:
        perm = tuple(int(i) for i in perm)
        if sorted(perm) != list(range(1, base.n + 1)):
            raise ValueError(f"perm: expected a permutation of 1..{base.n}, got {perm}")
        self.base = base
        self.perm = perm
        name = f"{base.name}[{''.join(str(i) for i in perm)}]"
        rv = base.robot_variables
        super().__init__(name, rv, base.cluster_variables, n=base.n, m=base.m, p=base.p,
                         r=base.r, doc=base.doc + f"\nRobots relabelled: {perm}.",
                         singularities=base.singularities, convention=base.convention)
        m = base.m
        # idx[k]: real-robot index of base-robot-order entry k
        self._idx = np.array([(perm[k // m] - 1) * m + k % m for k in range(base.size)])
        self._inv = np.argsort(self._idx)

    def _to_base(self, R: NDArray) -> NDArray:
        return np.asarray(R, dtype=float)[..., self._idx]

    def _from_base(self, R: NDArray) -> NDArray:
        return np.asarray(R)[..., self._inv]

    def forward(self, R: ArrayLike) -> NDArray:
        return self.base.forward(self._to_base(R))

    def inverse(self, C: ArrayLike, guess: ArrayLike | None = None) -> NDArray:
        g = None if guess is None else self._to_base(guess)
        return self._from_base(self.base.inverse(C, g))

    def jacobian(self, R: ArrayLike) -> NDArray:
        return self.base.jacobian(self._to_base(R))[..., :, self._idx]

    def inverse_jacobian(self, C: ArrayLike) -> NDArray:
        return self.base.inverse_jacobian(C)[..., self._inv, :]

    def cluster_velocity(self, R: ArrayLike, dR: ArrayLike) -> NDArray:
        return self.base.cluster_velocity(self._to_base(R), self._to_base(dR))

    def robot_velocity(self, C: ArrayLike, dC: ArrayLike) -> NDArray:
        return self._from_base(self.base.robot_velocity(C, dC))

    def condition(self, C: ArrayLike):
        # a permutation does not change singular values
        return self.base.condition(C)
