"""User-defined clusters: sympy in, fast generated numeric code out.

A user writes the forward kinematics (and, if known, the inverse) as sympy expressions.
:func:`define_cluster` checks the definition against the paper's DOF rules (Sec. II),
derives ``J = dC/dR`` and (with an inverse) ``J^-1 = dC/dR`` symbolically, generates Python
source with common subexpressions eliminated, in two forms (plain ``math`` on floats for one
configuration, ``numpy`` for batches), and compiles it. No sympy runs at evaluation time.
Without a closed-form inverse, INVKIN is solved by Newton's method and ``J^-1`` by inverting J.

Definitions of 3-D robots (``m = 4`` or ``6``) write frames and attitudes with
:func:`rotation_zyx` and :func:`euler_zyx` (docs/kinematics-3d.md has runnable examples).

The built-in clusters are defined with this same function (:mod:`.builtins`); their generated
source is stored in ``_generated/`` so that importing clusterspace does not import sympy, and
a test checks that the stored source is what this module generates.

Examples
--------
A two-robot cluster, written as a user would (this is the built-in ``line2``):

>>> import sympy as sp
>>> import clusterspace as cs
>>> x1, y1, t1, x2, y2, t2 = sp.symbols("x1 y1 theta1 x2 y2 theta2")
>>> thc = sp.atan2(y1 - y2, x1 - x2)
>>> cl = cs.define_cluster(
...     "my_line2",
...     robot_vars=[x1, y1, t1, x2, y2, t2],
...     cluster_vars=[
...         ("xc", "position", (x1 + x2) / 2),
...         ("yc", "position", (y1 + y2) / 2),
...         ("thc", "orientation", thc),
...         ("phi1", "relative", t1 - thc),
...         ("phi2", "relative", t2 - thc),
...         ("d", "shape", sp.sqrt((x1 - x2) ** 2 + (y1 - y2) ** 2) / 2),
...     ],
... )
>>> [round(float(v), 3) for v in cl.forward([1, 0, 0, -1, 0, 0])]
[0.0, 0.0, 0.0, 0.0, 0.0, 1.0]
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clusterspace.base import wrap_angle
from clusterspace.kinematics.cluster import Cluster, Variable, default_compass_rule
from clusterspace.kinematics.dof import KINDS, dof

__all__ = [
    "ClusterVariable",
    "ConvergenceError",
    "GeneratedCluster",
    "define_cluster",
    "euler_zyx",
    "generate_source",
    "rotation_zyx",
]

KERNELS = ("forward", "inverse", "jacobian", "inverse_jacobian", "cluster_velocity",
           "robot_velocity")


class ConvergenceError(ValueError):
    """Newton's method for INVKIN did not converge; ``indices`` are the failing batch entries."""

    def __init__(self, message: str, indices: Sequence[tuple[int, ...]] = ()):
        super().__init__(message)
        self.indices = list(indices)


@dataclass(frozen=True)
class ClusterVariable:
    """A cluster variable of a user definition.

    Parameters
    ----------
    name : str
        Name; the inverse kinematics refer to it through a sympy symbol of the same name.
    kind : str
        ``position``, ``orientation``, ``relative`` or ``shape``.
    expr : sympy expression
        The variable as a function of the robot variables (forward kinematics).
    unit : str, optional
        ``"m"`` or ``"rad"``; by default ``rad`` for orientation and relative variables and
        ``m`` otherwise. Give ``"rad"`` for shape angles so they are wrapped.
    compass : str, optional
        Compass mapping (``heading``, ``negate``, ``same``); by default implied by kind and unit.
    doc : str
        Geometric meaning.
    """

    name: str
    kind: str
    expr: Any
    unit: str | None = None
    compass: str | None = None
    doc: str = ""


def _as_cluster_variable(item: Any, i: int) -> ClusterVariable:
    if isinstance(item, ClusterVariable):
        return item
    if isinstance(item, tuple | list) and 3 <= len(item) <= 6:
        name, kind, expr, *rest = item
        return ClusterVariable(str(name), kind, expr, *rest)
    raise ValueError(
        f"cluster_vars[{i}]: expected ClusterVariable or "
        f"(name, kind, expr[, unit[, compass[, doc]]]), got {item!r}"
    )


# ---------------------------------------------------------------------------- 3-D helpers
def rotation_zyx(yaw: Any, pitch: Any, roll: Any) -> Any:
    """The rotation ``R = Rz(yaw) Ry(pitch) Rx(roll)`` as a sympy 3 x 3 matrix.

    The project's 3-D convention (docs/kinematics-3d.md): intrinsic Z-Y'-X'' angles of a
    frame in world ENU, body axes REP-103 (x forward, y left, z up; positive pitch is
    nose-down). The columns of ``R`` are the frame's x, y and z axes in world coordinates.

    Parameters
    ----------
    yaw, pitch, roll : sympy expressions
        The angles, in radians.

    Returns
    -------
    sympy.Matrix, shape (3, 3)

    Examples
    --------
    >>> import sympy as sp
    >>> rotation_zyx(sp.pi / 2, 0, 0) * sp.Matrix([1, 0, 0])
    Matrix([
    [0],
    [1],
    [0]])
    """
    import sympy as sp

    cy, sy = sp.cos(yaw), sp.sin(yaw)
    cp, sp_ = sp.cos(pitch), sp.sin(pitch)
    cr, sr = sp.cos(roll), sp.sin(roll)
    Rz = sp.Matrix([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    Ry = sp.Matrix([[cp, 0, sp_], [0, 1, 0], [-sp_, 0, cp]])
    Rx = sp.Matrix([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return Rz * Ry * Rx


def euler_zyx(M: Any) -> tuple[Any, Any, Any]:
    """The angles ``(yaw, pitch, roll)`` of a rotation matrix ``M = Rz(yaw) Ry(pitch) Rx(roll)``.

    ``yaw = atan2(M[1,0], M[0,0])``, ``pitch = asin(-M[2,0])`` (in [-pi/2, pi/2]),
    ``roll = atan2(M[2,1], M[2,2])``. Singular at pitch = +-90 deg (``M[0,0] = M[1,0] = 0``:
    yaw and roll are then not separable). ``asin`` keeps the generated derivatives short;
    it needs ``M`` orthonormal, which a product of rotations is.

    Parameters
    ----------
    M : sympy.Matrix, shape (3, 3)
        A rotation matrix (for example ``R_c^T R_i``, robot i seen from the cluster frame).

    Returns
    -------
    tuple of sympy expressions

    Examples
    --------
    >>> import sympy as sp
    >>> y, p, r = sp.symbols("y p r", real=True)
    >>> [float(a.subs({y: 0.3, p: -0.2, r: 1.1})) for a in euler_zyx(rotation_zyx(y, p, r))]
    [0.3, -0.2, 1.1]
    """
    import sympy as sp

    return sp.atan2(M[1, 0], M[0, 0]), sp.asin(-M[2, 0]), sp.atan2(M[2, 1], M[2, 2])


# ---------------------------------------------------------------------------- code generation
@dataclass(frozen=True)
class _Spec:
    name: str
    n: int
    m: int
    p: int
    r: int
    robot: tuple[Variable, ...]
    cluster: tuple[Variable, ...]
    source: str
    has_inverse: bool


def _printers():
    from sympy.printing.numpy import NumPyPrinter
    from sympy.printing.pycode import PythonCodePrinter

    # The scalar form calls math functions by bare name (``from math import *`` in the
    # generated module): a global lookup is cheaper than an attribute lookup per call.
    return PythonCodePrinter({"fully_qualified_modules": False}), NumPyPrinter(
        {"fully_qualified_modules": True}
    )


def _emit(
    fname: str,
    args: Sequence[tuple[str, Sequence[Any]]],
    exprs: Sequence[Any],
    size: int,
    matrix: bool,
    optimizations: str | None = "basic",
) -> list[str]:
    """Python source for one kernel, scalar (``fname1``) and batched (``fnamen``) forms, and
    the scalar form writing into ``out`` (``fname1_into``; a matrix kernel's entries row by
    row into a flat ``out`` of ``size * size``)."""
    import sympy as sp

    flat = [sp.sympify(e) for e in exprs]
    repl, reduced = sp.cse(flat, symbols=sp.numbered_symbols("_t"), optimizations=optimizations)
    py, npy = _printers()
    lines: list[str] = []
    arg_names = [a for a, _ in args]
    # scalar form: plain floats, math module
    lines.append(f"def {fname}1({', '.join(arg_names)}):")
    for a, syms in args:
        lines.append(f"    {', '.join(str(s) for s in syms)}, = {a}")
    for s, e in repl:
        lines.append(f"    {s} = {py.doprint(e)}")
    lines.append("    return [")
    for e in reduced:
        # Float literals for constant entries: numpy converts a list of floats faster than a
        # list mixing ints and floats.
        lines.append(f"        {float(e)!r}," if e.is_Number else f"        {py.doprint(e)},")
    lines.append("    ]")
    lines.append("")
    # the scalar form into a given array (a matrix's entries row by row into a flat one):
    # what compiled callers use (numba allocates a list per call of the form above, which
    # costs more than a small kernel's arithmetic)
    lines.append(f"def {fname}1_into({', '.join(arg_names)}, out):")
    for a, syms in args:
        lines.append(f"    {', '.join(str(s) for s in syms)}, = {a}")
    for s, e in repl:
        lines.append(f"    {s} = {py.doprint(e)}")
    for k, e in enumerate(reduced):
        lines.append(f"    out[{k}] = {float(e)!r}" if e.is_Number
                     else f"    out[{k}] = {py.doprint(e)}")
    lines.append("")
    # batched form: arrays with leading dimensions, numpy
    lines.append(f"def {fname}n({', '.join(arg_names)}):")
    for a, syms in args:
        for j, s in enumerate(syms):
            lines.append(f"    {s} = {a}[..., {j}]")
    for s, e in repl:
        lines.append(f"    {s} = {npy.doprint(e)}")
    shape = f"({arg_names[0]}.shape[:-1] + ({size}, {size}))" if matrix else (
        f"({arg_names[0]}.shape[:-1] + ({size},))"
    )
    lines.append(f"    out = numpy.zeros({shape})")
    for k, e in enumerate(reduced):
        if e == 0:
            continue
        idx = f"{k // size}, {k % size}" if matrix else f"{k}"
        lines.append(f"    out[..., {idx}] = {npy.doprint(e)}")
    lines.append("    return out")
    lines.append("")
    return lines


def generate_source(
    name: str,
    robot_syms: Sequence[Any],
    cluster_syms: Sequence[Any],
    forward: Sequence[Any],
    inverse: Sequence[Any] | None,
    cse_optimizations: str | None = "basic",
) -> str:
    """Generate the numeric module source for a cluster definition.

    Parameters
    ----------
    name : str
        Cluster name (for the header only).
    robot_syms, cluster_syms : sequence of sympy.Symbol
        The variables, in vector order.
    forward : sequence of sympy expressions
        ``C_i`` as functions of ``robot_syms``.
    inverse : sequence of sympy expressions or None
        ``R_i`` as functions of ``cluster_syms``, if a closed form is known.
    cse_optimizations : {"basic", None}
        ``optimizations`` of sympy's common-subexpression elimination: ``"basic"`` (the
        default) also splits sums and products for sharing; ``None`` skips that pass, which
        is many times faster on large definitions (6-DOF robots: 1.5 s instead of 45 s for
        ``triangle3_6dof``'s J) at the price of slightly longer source.

    Returns
    -------
    str
        Python source defining ``<kernel>1`` and ``<kernel>n`` functions for every kernel that
        has a closed form, and ``<kernel>1_into(..., out)`` for each (a matrix's entries row by
        row into a flat ``out``).
    """
    import sympy as sp

    N = len(robot_syms)
    # Safe identifiers: user names such as "phi_1" or "x" must not clash with generated ones.
    rs = sp.symbols(f"r0:{N}")
    cs_ = sp.symbols(f"c0:{N}")
    drs = sp.symbols(f"dr0:{N}")
    dcs = sp.symbols(f"dc0:{N}")
    to_r = dict(zip(robot_syms, rs, strict=True))
    to_c = dict(zip(cluster_syms, cs_, strict=True))
    fwd = [sp.sympify(e).xreplace(to_r) for e in forward]
    J = sp.Matrix(fwd).jacobian(sp.Matrix(rs))
    jvp = list(J * sp.Matrix(drs))
    lines = [
        f"# Generated by clusterspace.kinematics.symbolic for cluster {name!r}. Do not edit.",
        "# Regenerate with: python -m clusterspace.kinematics.builtins --write",
        "from math import *  # noqa: F403 (the scalar kernels call math functions by name)",
        "",
        "import numpy",
        "",
        f"SIZE = {N}",
        "",
    ]
    opt = cse_optimizations
    lines += _emit("forward", [("R", rs)], fwd, N, False, opt)
    lines += _emit("jacobian", [("R", rs)], list(J), N, True, opt)
    lines += _emit("cluster_velocity", [("R", rs), ("dR", drs)], jvp, N, False, opt)
    if inverse is not None:
        inv = [sp.sympify(e).xreplace(to_c) for e in inverse]
        Ji = sp.Matrix(inv).jacobian(sp.Matrix(cs_))
        ijvp = list(Ji * sp.Matrix(dcs))
        lines += _emit("inverse", [("C", cs_)], inv, N, False, opt)
        lines += _emit("inverse_jacobian", [("C", cs_)], list(Ji), N, True, opt)
        lines += _emit("robot_velocity", [("C", cs_), ("dC", dcs)], ijvp, N, False, opt)
    return "\n".join(lines).rstrip() + "\n"


def compile_source(source: str, name: str) -> dict[str, Any]:
    """Compile generated source into a namespace of kernel functions."""
    digest = hashlib.sha1(source.encode()).hexdigest()[:10]
    namespace: dict[str, Any] = {}
    exec(compile(source, f"<clusterspace generated {name} {digest}>", "exec"), namespace)
    return namespace


# ---------------------------------------------------------------------------- the cluster type
class GeneratedCluster(Cluster):
    """A cluster whose kernels are generated from a symbolic definition.

    Built by :func:`define_cluster` (or loaded from stored generated source for the built-ins).
    Where the definition has no closed-form inverse, ``inverse`` uses Newton's method from
    ``guess`` (or the definition's ``default_guess``), and ``inverse_jacobian`` and
    ``robot_velocity`` invert ``J`` at that configuration.
    """

    def __init__(
        self,
        name: str,
        robot_vars: tuple[Variable, ...],
        cluster_vars: tuple[Variable, ...],
        kernels: Mapping[str, Callable],
        *,
        n: int,
        m: int,
        p: int,
        r: int,
        doc: str = "",
        singularities: tuple[str, ...] = (),
        default_guess: Callable[[NDArray], NDArray] | None = None,
        convention: str = "enu",
        newton_tol: float = 1e-12,
        newton_max_iter: int = 60,
    ) -> None:
        super().__init__(
            name, robot_vars, cluster_vars, n=n, m=m, p=p, r=r, doc=doc,
            singularities=singularities, convention=convention,
        )
        for k in ("forward", "jacobian", "cluster_velocity"):
            setattr(self, f"_{k}1", kernels[f"{k}1"])
            setattr(self, f"_{k}n", kernels[f"{k}n"])
        self.has_closed_form_inverse = "inverse1" in kernels
        if self.has_closed_form_inverse:
            # Instance attributes shadow the Newton fallbacks defined on the class.
            inverse_n = kernels["inversen"]
            self._inversen = lambda C, guess=None: inverse_n(C)  # type: ignore[method-assign]
            for k in ("inverse_jacobian", "robot_velocity"):
                setattr(self, f"_{k}n", kernels[f"{k}n"])
            for k in ("inverse", "inverse_jacobian", "robot_velocity"):
                setattr(self, f"_{k}1", kernels[f"{k}1"])
        self.default_guess = default_guess
        self.newton_tol = newton_tol
        self.newton_max_iter = newton_max_iter

    # Numeric fallbacks, used only when the definition has no closed-form inverse.
    def _inversen(self, C: NDArray[np.float64], guess: NDArray | None = None) -> NDArray:
        return self._newton(C, guess)

    def _inverse_jacobiann(self, C: NDArray[np.float64]) -> NDArray[np.float64]:
        R = self._newton(C, None)
        return np.linalg.inv(self._jacobiann(R))

    def _robot_velocityn(self, C: NDArray, dC: NDArray) -> NDArray[np.float64]:
        R = self._newton(C, None)
        return np.linalg.solve(self._jacobiann(R), dC[..., None])[..., 0]

    def _default_guess(self, C: NDArray[np.float64]) -> NDArray[np.float64]:
        if self.default_guess is not None:
            return np.asarray(self.default_guess(C), dtype=float)
        # Robots on a unit circle about the cluster position (the first p cluster variables),
        # all rotations zero: a generic, non-degenerate start.
        R = np.zeros(C.shape)
        ang = 2 * np.pi * (np.arange(self.n) + 0.25) / self.n
        for i in range(self.n):
            base = i * self.m
            R[..., base : base + self.p] = C[..., : self.p]
            R[..., base] += np.cos(ang[i])
            if self.p > 1:
                R[..., base + 1] += np.sin(ang[i])
        return R

    def _newton(self, C: NDArray[np.float64], guess: NDArray | None) -> NDArray[np.float64]:
        """Solve KIN(R) = C by damped Newton iterations, batched."""
        R = self._default_guess(C) if guess is None else np.array(
            np.broadcast_to(guess, C.shape), dtype=float
        )
        angles = self.angle_mask
        scale = 1.0 + np.abs(C)
        for _ in range(self.newton_max_iter):
            F = self._forwardn(R)
            res = F - C
            res[..., angles] = wrap_angle(res[..., angles])
            err = np.max(np.abs(res) / scale, axis=-1)
            if np.all(err < self.newton_tol):
                return R
            J = self._jacobiann(R)
            try:
                step = np.linalg.solve(J, res[..., None])[..., 0]
            except np.linalg.LinAlgError:  # a singular iterate: least squares step instead
                step = np.einsum("...ij,...j->...i", np.linalg.pinv(J), res)
            # Limit the step: far from the solution the linearisation can overshoot wildly.
            norm = np.linalg.norm(step, axis=-1, keepdims=True)
            limit = 1.0 + np.linalg.norm(R, axis=-1, keepdims=True)
            step = np.where(norm > limit, step * (limit / np.maximum(norm, 1e-300)), step)
            R = R - step
        F = self._forwardn(R)
        res = F - C
        res[..., angles] = wrap_angle(res[..., angles])
        err = np.max(np.abs(res) / scale, axis=-1)
        failed = ~(err < self.newton_tol)
        if np.any(failed):
            idx = [tuple(int(i) for i in b) for b in np.argwhere(failed)] if failed.ndim else []
            raise ConvergenceError(
                f"{self.name}: INVKIN (Newton) did not converge after {self.newton_max_iter} "
                f"iterations (worst relative residual {float(np.nanmax(err)):.3g}, tolerance "
                f"{self.newton_tol:g}) at batch indices {idx[:5]}; pass a better guess=",
                idx,
            )
        return R


def build_cluster(
    spec: _Spec,
    kernels: Mapping[str, Callable],
    *,
    doc: str,
    singularities: Sequence[str],
    default_guess: Callable | None = None,
    convention: str = "enu",
) -> GeneratedCluster:
    """Assemble a :class:`GeneratedCluster` from compiled kernels."""
    cl = GeneratedCluster(
        spec.name, spec.robot, spec.cluster, kernels, n=spec.n, m=spec.m, p=spec.p, r=spec.r,
        doc=doc, singularities=tuple(singularities), default_guess=default_guess,
        convention=convention,
    )
    cl.source = spec.source  # the generated numeric code, for reading (and the tests)
    return cl


def robot_variables(robot_syms: Sequence[Any], m: int, p: int) -> tuple[Variable, ...]:
    """Robot variables: each robot's block is its p translations, then its rotations."""
    out = []
    for i, s in enumerate(robot_syms):
        translation = (i % m) < p
        kind = "translation" if translation else "rotation"
        unit = "m" if translation else "rad"
        out.append(Variable(str(s), kind, unit, default_compass_rule(kind, unit)))
    return tuple(out)


def analyse_definition(
    name: str,
    robot_vars: Sequence[Any],
    cluster_vars: Sequence[Any],
    inverse: Mapping[Any, Any] | Sequence[Any] | None,
    m: int,
    p: int,
    r: int,
    cse_optimizations: str | None = "basic",
) -> tuple[_Spec, list[Any], list[Any], list[Any] | None]:
    """Validate a definition and generate its source (no compilation)."""
    import sympy as sp

    robot_syms = [sp.Symbol(s) if isinstance(s, str) else s for s in robot_vars]
    if len(set(robot_syms)) != len(robot_syms):
        raise ValueError(f"{name}: robot_vars: expected distinct symbols, got {robot_syms}")
    N = len(robot_syms)
    if m < 1 or N % m:
        raise ValueError(
            f"{name}: robot_vars: expected a multiple of m = {m} variables, got {N}"
        )
    n = N // m
    counts = dof(n, m, p, r)  # raises for impossible (n, m, p, r)
    cvars = [_as_cluster_variable(c, i) for i, c in enumerate(cluster_vars)]
    if len(cvars) != N:
        raise ValueError(
            f"{name}: cluster_vars: expected n*m = {N} cluster variables, got {len(cvars)}"
        )
    names = [c.name for c in cvars]
    if len(set(names)) != N:
        raise ValueError(f"{name}: cluster_vars: expected distinct names, got {names}")
    seen = {k: 0 for k in KINDS}
    order = []
    for i, c in enumerate(cvars):
        if c.kind not in KINDS:
            raise ValueError(
                f"{name}: cluster_vars[{i}] ({c.name}): kind expected one of {KINDS}, got "
                f"{c.kind!r}"
            )
        seen[c.kind] += 1
        order.append(KINDS.index(c.kind))
    want = counts.counts()
    if seen != want:
        raise ValueError(
            f"{name}: cluster_vars: wrong DOF count for n={n}, m={m}, p={p}, r={r}: expected "
            f"{want} (paper Eq. 4-5), got {seen}"
        )
    if order != sorted(order):
        raise ValueError(
            f"{name}: cluster_vars: expected the kinds in the order {KINDS}, got "
            f"{[c.kind for c in cvars]}"
        )
    rset = set(robot_syms)
    fwd = []
    for i, c in enumerate(cvars):
        e = sp.sympify(c.expr)
        free = e.free_symbols
        if not free:
            raise ValueError(
                f"{name}: cluster_vars[{i}] ({c.name}): expression depends on no robot "
                "variable; expected a function of the robot variables"
            )
        extra = free - rset
        if extra:
            raise ValueError(
                f"{name}: cluster_vars[{i}] ({c.name}): expression uses {sorted(map(str, extra))}"
                f", which are not robot variables {[str(s) for s in robot_syms]}"
            )
        fwd.append(e)
    cluster_syms = [sp.Symbol(c.name) for c in cvars]
    inv = None
    if inverse is not None:
        if isinstance(inverse, Mapping):
            keyed = {(sp.Symbol(k) if isinstance(k, str) else k): v for k, v in inverse.items()}
            missing = [str(s) for s in robot_syms if s not in keyed]
            if missing or len(keyed) != N:
                raise ValueError(
                    f"{name}: inverse: expected an expression for every robot variable; "
                    f"missing {missing}"
                )
            inv = [sp.sympify(keyed[s]) for s in robot_syms]
        else:
            inv = [sp.sympify(e) for e in inverse]
            if len(inv) != N:
                raise ValueError(f"{name}: inverse: expected {N} expressions, got {len(inv)}")
        by_name = {str(s): s for s in cluster_syms}
        for j, e in enumerate(inv):
            # Accept any symbol with a cluster variable's name (assumptions may differ).
            e = e.xreplace({s: by_name[str(s)] for s in e.free_symbols if str(s) in by_name})
            extra = {str(s) for s in e.free_symbols} - set(by_name)
            if extra:
                raise ValueError(
                    f"{name}: inverse[{robot_syms[j]}]: uses {sorted(extra)}, which are not "
                    f"cluster variables {names}"
                )
            inv[j] = e
    cluster = []
    for c in cvars:
        unit = c.unit or ("rad" if c.kind in ("orientation", "relative") else "m")
        if unit not in ("m", "rad"):
            raise ValueError(f"{name}: {c.name}: unit expected 'm' or 'rad', got {unit!r}")
        cluster.append(
            Variable(c.name, c.kind, unit, c.compass or default_compass_rule(c.kind, unit), c.doc)
        )
    if cse_optimizations not in ("basic", None):
        raise ValueError(
            f"{name}: cse_optimizations: expected 'basic' or None, got {cse_optimizations!r}"
        )
    source = generate_source(name, robot_syms, cluster_syms, fwd, inv, cse_optimizations)
    spec = _Spec(name, n, m, p, r, robot_variables(robot_syms, m, p), tuple(cluster), source,
                 inv is not None)
    return spec, robot_syms, fwd, inv


def _check_rank(cl: GeneratedCluster, seed: int = 12345) -> None:
    """Catch redundant variables: J must have full rank at a random configuration."""
    rng = np.random.default_rng(seed)
    for _ in range(3):
        R = rng.uniform(-5, 5, cl.size)
        try:
            J = cl.jacobian(R)
        except ValueError:
            continue
        rank = np.linalg.matrix_rank(J)
        if rank == cl.size:
            return
    raise ValueError(
        f"{cl.name}: cluster_vars are not independent: J = dC/dR has rank {rank} < {cl.size} at "
        "random configurations; expected n*m independent cluster variables"
    )


def define_cluster(
    name: str,
    robot_vars: Sequence[Any],
    cluster_vars: Sequence[Any],
    inverse: Mapping[Any, Any] | Sequence[Any] | None = None,
    *,
    m: int = 3,
    p: int = 2,
    r: int = 1,
    doc: str = "",
    singularities: Sequence[str] = (),
    default_guess: Callable[[ArrayLike], ArrayLike] | None = None,
    convention: str = "enu",
    check_rank: bool = True,
    cse_optimizations: str | None = "basic",
) -> GeneratedCluster:
    """Define a cluster from sympy expressions and compile fast numeric kernels for it.

    Parameters
    ----------
    name : str
        Name of the cluster.
    robot_vars : sequence of sympy.Symbol or str
        Robot variables in robot-vector order: per-robot blocks of ``p`` translations then
        ``r`` rotations, for example ``(x1, y1, theta1, x2, y2, theta2)``.
    cluster_vars : sequence of ClusterVariable or tuple
        Each ``(name, kind, expr[, unit[, compass[, doc]]])`` with ``expr`` a sympy expression of
        the robot variables (forward kinematics). Kinds must come in the order position,
        orientation, relative, shape, with the counts of the paper's Eq. 4-5.
    inverse : mapping or sequence of sympy expressions, optional
        Closed-form inverse kinematics: each robot variable as an expression of symbols named
        like the cluster variables. Without it INVKIN is solved numerically.
    m, p, r : int
        DOFs per robot, translational and rotational: planar robots 3, 2, 1; 3-D robots
        with yaw only (blimps, AUVs, multirotors) 4, 3, 1; 6-DOF robots 6, 3, 3. Write 3-D
        frames and attitudes with :func:`rotation_zyx` and :func:`euler_zyx`
        (docs/kinematics-3d.md).
    doc : str
        Geometric meaning of the cluster and its frame.
    singularities : sequence of str
        Known singular configurations, in words.
    default_guess : callable, optional
        ``C -> R`` starting point for Newton's method when there is no closed-form inverse.
    convention : {"enu", "compass"}
        Angle convention of inputs and outputs.
    check_rank : bool, default True
        Check that J has full rank at random configurations (catches redundant variables).
    cse_optimizations : {"basic", None}, default "basic"
        sympy's common-subexpression pass: ``None`` is many times faster for large
        definitions (3-D clusters of 6-DOF robots) and gives equal numbers.

    Returns
    -------
    GeneratedCluster

    Raises
    ------
    ValueError
        For a definition that breaks the DOF rules, a variable that depends on nothing or on
        unknown symbols, kinds out of order, or a rank-deficient Jacobian.
    """
    spec, *_ = analyse_definition(name, robot_vars, cluster_vars, inverse, m, p, r,
                                  cse_optimizations)
    kernels = compile_source(spec.source, name)
    cl = build_cluster(spec, kernels, doc=doc, singularities=singularities,
                       default_guess=default_guess, convention=convention)
    if check_rank:
        _check_rank(cl)
    return cl

