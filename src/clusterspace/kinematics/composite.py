"""Clusters of clusters: a planar cluster composed from sub-clusters (:func:`compose`).

A composite cluster is a tree. Its leaves are single robots or any planar cluster definition
(``line2``, ``triangle3``, ``planar(n)``, a user's ``define_cluster`` result...); each inner
node groups two or more *parts* (leaves or inner nodes). Every part has a frame: a robot's
own pose, a cluster's frame ``(xc, yc, thc)`` (the first three entries of its cluster
vector). An inner node treats its parts' frames as the "robots" of a ``planar(K)`` cluster
(:class:`~clusterspace.kinematics.planar.PlanarCluster`, K parts):

* ``xc, yc``: the centroid of the parts' origins (position);
* ``thc``: the direction from that centroid to part 1's origin (orientation);
* ``psi_k = thc_k - thc``: part k's orientation relative to the whole (for a single robot
  its heading relative to the whole: kind *relative*; for a sub-cluster, kind *shape*);
* ``d, u_i, v_i``: part 1's distance from the centroid and the origins of parts 2 .. K-1 in
  the whole's frame (shape); part K's origin follows from the centroid;

then come each part's own variables after its frame (its relative robot orientations and its
shape), named ``<part>_<variable>`` (parts are ``s1, s2, ...`` unless named), recursively.
Turning the whole (``thc``) turns every part with it, a rigid rotation: the parts'
orientations are relative, not absolute.

KIN, INVKIN, J dR and J^-1 dC are the chain rule over the tree through the parts' own maps, so
their cost is O(total robots) and nothing is derived symbolically: building a tree is
bookkeeping (microseconds per node). The dense J and J^-1 are formed from those maps on
request. Two paths compute them, as for ``planar``: the batched numpy composition (the
reference, readable, for any planar part) and, for one ENU configuration of a tree whose
leaves are robots, built-in planar clusters or ``planar(n)``, one loop over the tree's nodes
compiled by numba that calls those parts' compiled kernels (:func:`composite_forward_into` and
its siblings); ``tests/test_composite.py`` compares them.

Singular configurations: those of every part, and at every inner node ``d = 0`` (part 1's
origin at the centroid of the parts' origins: ``thc`` undefined). Put a hub that sits at the
centre of its spokes anywhere but first.
"""

from __future__ import annotations

import functools
import importlib
from collections.abc import Sequence
from types import SimpleNamespace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clusterspace.base import wrap_angle_float
from clusterspace.kinematics.builtins import cluster, register_cluster
from clusterspace.kinematics.cluster import Cluster, Variable, jit_kernel, matrix_of_map
from clusterspace.kinematics.planar import (
    OneConfiguration,
    PlanarCluster,
    fixed_kernel,
    planar_forward_into,
    planar_inverse_into,
    planar_robot_velocity_into,
    planar_variables,
)

__all__ = [
    "ROBOT",
    "CompositeCluster",
    "check_keep",
    "compose",
    "composite_fixed_kernels",
    "composite_forward_into",
    "composite_forward_robot_velocity_into",
    "composite_inverse_into",
    "composite_inverse_jacobian_into",
    "composite_robot_velocity_into",
    "subcluster",
]

# numpy's float64; arrays from numba kernels loaded from numba's cache carry an equal dtype
# that is not this object, hence the equality after the identity test
_F64 = np.dtype(np.float64)


class _Robot:
    """A single planar robot as a part: its frame is its pose ``(x, y, th)``."""

    n = 1
    size = 3
    name = "robot"

    def __repr__(self) -> str:
        return "ROBOT"


ROBOT = _Robot()
"""The single-robot leaf of a composite (also spelled ``1`` or ``"robot"`` in a tree)."""

# node kinds of the compiled program; the generated built-ins are called by name
KIND_ROBOT = 0
KIND_PLANAR = 1
_GENERATED_KINDS = {"line2": 2, "triangle3": 3, "line3": 4, "triangle3_skew": 5, "cross4": 6}


# planar's variables (frozen) by number of robots, made once a process: a tree's nodes ask for
# the same few again and again, and making them is most of a first build's time
_planar_variables = functools.lru_cache(maxsize=64)(planar_variables)


def _part(spec: Any, where: str) -> Any:
    """A part from a tree item: a Cluster, ROBOT, or a nested sequence (an inner node)."""
    if spec is ROBOT or isinstance(spec, Cluster):
        part = spec
    elif type(spec) is tuple or type(spec) is list:
        part = compose(*spec, where=where)
    elif isinstance(spec, bool):
        raise ValueError(f"{where}: expected a part (1, 2, 3, a cluster name, a Cluster or a "
                         f"list of parts), got {spec!r}")
    elif isinstance(spec, int | np.integer):
        n = int(spec)
        if n < 1:
            raise ValueError(f"{where}: expected a number of robots >= 1, got {n}")
        part = ROBOT if n == 1 else cluster("line2") if n == 2 else (
            cluster("triangle3") if n == 3 else PlanarCluster(n))
    elif isinstance(spec, str):
        if spec == "robot":
            part = ROBOT
        else:
            try:
                part = cluster(spec)
            except ValueError as exc:
                raise ValueError(f"{where}: {exc}") from None
    elif isinstance(spec, Sequence):
        part = compose(*spec, where=where)
    else:
        raise ValueError(f"{where}: expected a part (1, 2, 3, a cluster name, a Cluster or a "
                         f"list of parts), got {spec!r}")
    if part is not ROBOT:
        if (part.m, part.p, part.r) != (3, 2, 1):
            raise ValueError(f"{where}: {part.name!r} is not a planar cluster (m = 3, p = 2, "
                             f"r = 1); got m = {part.m}, p = {part.p}, r = {part.r}")
        if part.kinds[:3] != ("position", "position", "orientation"):
            raise ValueError(f"{where}: {part.name!r} does not start with its frame (xc, yc: "
                             f"position, thc: orientation); its kinds are {part.kinds[:3]}")
        if part.convention != "enu":
            raise ValueError(f"{where}: parts use the ENU convention; give the composite's "
                             "convention to compose(..., convention=...) instead")
    return part


def compose(*parts: Any, names: Sequence[str] | None = None, convention: str = "enu",
            where: str = "parts") -> CompositeCluster:
    """A planar cluster of clusters from its parts (see the module docstring).

    Parameters
    ----------
    *parts
        Two or more parts. Each is ``1`` or ``"robot"`` (a single robot), ``2`` (``line2``),
        ``3`` (``triangle3``), ``n >= 4`` (``planar(n)``), a built-in cluster name, any planar
        :class:`~clusterspace.kinematics.cluster.Cluster` (including another composite), or a
        list or tuple of parts (a nested composite), to any depth.
    names : sequence of str, optional
        Names of the parts, prefixing their variables (default ``s1, s2, ...``).
    convention : {"enu", "compass"}
        Angle convention of the composite's inputs and outputs.
    where : str
        Name of the input, for error messages.

    Returns
    -------
    CompositeCluster

    Raises
    ------
    ValueError
        Fewer than two parts, a part that is not a planar cluster, or repeated names, naming
        the place in the tree.

    Examples
    --------
    >>> import clusterspace as cs
    >>> cl = cs.compose((2, 2), (2, 2), (2, 2))
    >>> cl.n, cl.size, cl.cluster_vars[:6]
    (12, 36, ('xc', 'yc', 'thc', 'psi1', 'psi2', 'psi3'))
    >>> cs.compose("triangle3", "triangle3").cluster_vars[6:12]
    ('s1_phi1', 's1_phi2', 's1_phi3', 's1_p', 's1_q', 's1_beta')
    """
    if len(parts) < 2:
        raise ValueError(f"{where}: a composite needs at least 2 parts, got {len(parts)}")
    built = tuple(_part(p, f"{where}[{k}]") for k, p in enumerate(parts))
    if names is None:
        names = tuple(f"s{k + 1}" for k in range(len(built)))
    names = tuple(str(x) for x in names)
    if len(names) != len(built):
        raise ValueError(f"names: expected {len(built)} names, got {len(names)}")
    if len(set(names)) != len(names):
        raise ValueError(f"names: expected distinct names, got {list(names)}")
    bad = [x for x in names if not x.isidentifier()]
    if bad:
        raise ValueError(f"names: expected identifiers (letters, digits, _), got {bad}")
    return CompositeCluster(built, names, convention=convention)


def _in_part(name: str, text: str) -> str:
    """``text`` (a variable's doc, a singularity) said of part ``name``."""
    if text.startswith("part ") and ": " in text:
        return f"part {name}.{text[5:]}"
    return f"part {name}: {text}" if text else f"part {name}"


def _tree_text(part: Any) -> str:
    if part is ROBOT:
        return "robot"
    if isinstance(part, CompositeCluster):
        return "(" + ", ".join(_tree_text(p) for p in part.parts) + ")"
    return part.name if part.name != "planar" else f"planar({part.n})"


def check_keep(n: int, keep: Sequence[int], what: str = "keep") -> tuple[int, ...]:
    """``keep`` as a sorted tuple of distinct robot indices in ``0 .. n-1``, at least two.

    Raises ``ValueError`` naming ``what`` otherwise.
    """
    try:
        given = list(keep)
        idx = [int(k) for k in given]
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what}: expected robot indices (integers), got {keep!r}") from exc
    if any(isinstance(k, bool) or int(k) != k for k in given):
        raise ValueError(f"{what}: expected robot indices (integers), got {keep!r}")
    bad = [k for k in idx if not 0 <= k < n]
    if bad:
        raise ValueError(f"{what}: robot indices {bad} out of range 0..{n - 1}")
    if len(set(idx)) != len(idx):
        raise ValueError(f"{what}: a robot index appears twice in {idx}")
    if len(idx) < 2:
        raise ValueError(f"{what}: a cluster needs at least 2 robots, got {len(idx)}")
    return tuple(sorted(idx))


def subcluster(whole: Any, keep: Sequence[int]) -> Any:
    """The cluster over the robots ``keep`` (0-based indices of ``whole``'s robots).

    The kept robots are numbered in the order of ``keep`` (sorted): robot ``keep[0]`` is the
    new robot 1. Rules, first match:

    1. all robots kept: ``whole`` itself;
    2. the cluster has a ``subcluster(keep)`` method (a composite cluster dropping a leaf,
       any user cluster): its answer;
    3. ``planar(n)``: ``planar(len(keep))``;
    4. any other planar cluster of 3-DOF robots (the built-ins ``line2``, ``line3``,
       ``triangle3``, ``triangle3_skew``, ``cross4``, relabelled ones): ``line2`` for 2 robots,
       ``triangle3`` for 3, ``planar(k)`` beyond.

    The angle convention is kept. Anything else is a ``ValueError`` naming the cluster.
    """
    keep = check_keep(whole.n, keep)
    if keep == tuple(range(whole.n)):
        return whole
    own = getattr(whole, "subcluster", None)
    if callable(own):
        return own(keep)
    k = len(keep)
    conv = whole.convention
    if isinstance(whole, PlanarCluster):
        return PlanarCluster(k, convention=conv)
    if whole.m == 3 and whole.p == 2:
        if k == 2:
            return cluster("line2").with_convention(conv)
        if k == 3:
            return cluster("triangle3").with_convention(conv)
        return PlanarCluster(k, convention=conv)
    raise ValueError(
        f"cluster: no rule for a subset of {whole.name!r} (robots of {whole.m} DOF in "
        f"{whole.p}-D); give the cluster a subcluster(keep) method or pass subcluster=")


def _kept(part: Any, keep: set[int], first: int, where: str) -> tuple[Any, int]:
    """``part`` (robots ``first ..`` of the tree) with only the robots in ``keep``: the part,
    ROBOT, or None when none is kept; and the robot count of ``part``."""
    n = part.n
    local = [i - first for i in range(first, first + n) if i in keep]
    if len(local) == n:
        return part, n
    if not local:
        return None, n
    if len(local) == 1:
        return ROBOT, n
    if isinstance(part, CompositeCluster):
        parts, names, r = [], [], first
        for nm, p in zip(part.part_names, part.parts, strict=True):
            sub, k = _kept(p, keep, r, where)
            r += k
            if sub is not None:
                parts.append(sub)
                names.append(nm)
        if len(parts) == 1:
            return parts[0], n
        return CompositeCluster(tuple(parts), tuple(names)), n
    return subcluster(part, local), n


class CompositeCluster(Cluster):
    """A planar cluster composed from parts (built by :func:`compose`; see the module
    docstring for the variables).

    Parameters
    ----------
    parts : tuple
        The parts: :data:`ROBOT` or planar ENU clusters (composites included).
    names : tuple of str
        The parts' names, prefixing their variables.
    convention : {"enu", "compass"}
        Angle convention of inputs and outputs.

    Attributes
    ----------
    parts, part_names : tuple
    top : PlanarCluster
        The ``planar(K)`` map from the parts' frames to this node's own variables.
    tree : str
        The tree, for example ``"((line2, line2), (line2, line2))"``.
    """

    def __init__(self, parts: tuple[Any, ...], names: tuple[str, ...],
                 convention: str = "enu") -> None:
        self.parts = tuple(parts)
        self.part_names = tuple(names)
        K = len(self.parts)
        n = sum(p.n for p in self.parts)
        self.tree = _tree_text(self)
        robot, _ = _planar_variables(n)
        _, top_vars = _planar_variables(K)
        cluster_vars: list[Variable] = [
            Variable("xc", "position", "m", doc="centroid of the parts' origins, east"),
            Variable("yc", "position", "m", doc="centroid of the parts' origins, north"),
            Variable("thc", "orientation", "rad", "heading",
                     "direction from that centroid to part 1's origin"),
        ]
        for k, (nm, p) in enumerate(zip(self.part_names, self.parts, strict=True), 1):
            kind = "relative" if p is ROBOT else "shape"
            what = "heading" if p is ROBOT else "frame orientation"
            cluster_vars.append(Variable(f"psi{k}", kind, "rad", "negate",
                                         f"{what} of part {nm} minus thc"))
        cluster_vars.append(Variable("d", "shape", "m",
                                     doc="distance from the centroid to part 1's origin"))
        for v in top_vars[3 + K + 1:]:
            i = v.name[1:]
            axis = "x" if v.name[0] == "u" else "y"
            cluster_vars.append(Variable(v.name, "shape", "m",
                                         doc=f"origin of part {self.part_names[int(i) - 1]} "
                                             f"along the frame's {axis} axis"))
        singular = ["d = 0: part 1's origin at the centroid of the parts' origins "
                    "(thc undefined)"]
        for nm, p in zip(self.part_names, self.parts, strict=True):
            if p is ROBOT:
                continue
            for v in p.cluster_variables[3:]:
                cluster_vars.append(Variable(f"{nm}_{v.name}", v.kind, v.unit, v.compass,
                                             _in_part(nm, v.doc)))
            singular += [_in_part(nm, s) for s in p.singularities]
        seen: set[str] = set()
        dup = sorted({v.name for v in cluster_vars if v.name in seen or seen.add(v.name)})
        if dup:
            raise ValueError(f"names: parts' variables collide ({dup}); name the parts apart")
        doc = (f"Composite cluster {self.tree}: {n} robots in {K} parts "
               f"({', '.join(self.part_names)}).\n"
               "Frame: centroid of the parts' origins, x axis towards part 1's origin; psi_k "
               "is part k's\norientation relative to it; d, u_i, v_i place the parts' origins"
               " (planar(K) over the parts'\nframes); then each part's own variables, "
               "prefixed by its name.")
        super().__init__("composite", robot, tuple(cluster_vars), n=n, m=3, p=2, r=1,
                         doc=doc, singularities=tuple(singular), convention=convention)
        # slices of R and C per part (C: the part's variables after its frame)
        self._r_slices = []
        self._c_slices = []
        r0, c0 = 0, 3 * K
        for p in self.parts:
            self._r_slices.append(slice(r0, r0 + 3 * p.n))
            self._c_slices.append(slice(c0, c0 + 3 * p.n - 3))
            r0 += 3 * p.n
            c0 += 3 * p.n - 3
        # the compiled program (the tree as a table of nodes) and kernels: on first use
        self._kernels: Any = None
        self._model: Any = None
        self._work: Any = None

    def __repr__(self) -> str:
        return (f"<CompositeCluster {self.tree}: n={self.n}, size={self.size}, "
                f"convention={self.convention}>")

    @property
    def backend(self) -> str:
        """``"numba"`` if one ENU configuration takes the compiled tree kernels, else
        ``"numpy"`` (no numba, ``CLUSTERSPACE_JIT=0``, or a leaf without a compiled kernel)."""
        return "numba" if self._ready() else "numpy"

    def _load_kernels(self) -> Any:
        kernels = composite_kernels()
        self._kernels = kernels if kernels is not None else False
        return self._kernels

    def dof_accounting(self) -> dict[str, tuple[int, int]]:
        """Per kind of variable: (count here, count of the paper's Eq. 4-5 for n robots).

        Examples
        --------
        >>> import clusterspace as cs
        >>> cs.compose(3, 3, 3, 3).dof_accounting()["shape"]
        (21, 21)
        """
        from clusterspace.kinematics.dof import KINDS

        return {k: (sum(1 for v in self.cluster_variables if v.kind == k), getattr(self.dof, k))
                for k in KINDS}

    def subcluster(self, keep: Sequence[int]) -> Cluster:
        """The cluster over the robots ``keep`` (0-based, at least two): this tree with the
        other robots taken out of their leaves, what a running cluster becomes when robots
        leave it (:func:`subcluster`, which the membership machinery uses, calls this).

        Leaf by leaf (robots keep their depth-first order):

        * a leaf that keeps every robot stays as it is; one that keeps none is removed;
        * a cluster leaf that keeps two or more robots becomes its own subset (``planar(n)``
          gives ``planar(k)``, a planar built-in ``line2`` for 2 robots, ``triangle3`` for 3,
          ``planar(k)`` beyond: :func:`subcluster`'s rules);
        * a leaf that keeps one robot becomes a single-robot part: its frame is that robot's
          pose, so its ``psi`` (kind *relative* from then on) is the robot's heading minus
          the parent's ``thc`` and its position enters the parent's ``d, u, v``; the leaf's
          own variables (``<part>_p``, ``<part>_beta``...) are gone;
        * an inner node left with one part is replaced by that part; the root left with one
          part is that part (a plain cluster, or a composite one level down).

        Parts keep their names, so a leaf's own variables keep theirs (``s3_beta`` stays
        ``s3_beta``). A node that loses a whole part numbers its remaining parts' ``psi_k``,
        ``u_i, v_i`` anew (they are positional): after taking out part 2 of four, ``psi2``
        is part ``s3``'s.

        Parameters
        ----------
        keep : sequence of int
            Robot indices to keep.

        Returns
        -------
        Cluster
            In this composite's convention.

        Raises
        ------
        ValueError
            Indices out of range, repeated, or fewer than two.

        Examples
        --------
        >>> import clusterspace as cs
        >>> body = cs.compose(3, 3, 3, 3)
        >>> body.subcluster([0, 1, 2, 3, 5, 6, 7, 8, 9, 10, 11]).tree
        '(triangle3, line2, triangle3, triangle3)'
        >>> body.without(4).without(3).tree
        '(triangle3, robot, triangle3, triangle3)'
        """
        keep = check_keep(self.n, keep)
        if keep == tuple(range(self.n)):
            return self
        part = _kept(self, set(keep), 0, "keep")[0]
        if part is ROBOT:  # unreachable: check_keep keeps two robots at least
            raise ValueError("keep: a cluster needs at least 2 robots")
        return part.with_convention(self.convention) if self.convention != "enu" else part

    def without(self, robot: int) -> Cluster:
        """This cluster without robot ``robot`` (0-based): :meth:`subcluster` of the others.

        Examples
        --------
        >>> import clusterspace as cs
        >>> cs.compose((2, 2), (2, 2)).without(0).tree
        '((robot, line2), (line2, line2))'
        """
        if isinstance(robot, bool) or not isinstance(robot, int | np.integer) or not (
                0 <= robot < self.n):
            raise ValueError(f"robot: expected a robot index in 0..{self.n - 1}, got {robot!r}")
        return self.subcluster([i for i in range(self.n) if i != robot])

    def describe(self) -> str:
        """:meth:`Cluster.describe` plus the DOF accounting of the composite by kind."""
        rows = [f"  {k:<11} {a} here, {b} by Eq. 4-5" + ("" if a == b else "  DIFFERS")
                for k, (a, b) in self.dof_accounting().items()]
        return super().describe() + "\n\nDOF accounting of the tree:\n" + "\n".join(rows)

    # ------------------------------------------------------------ compiled path, one config
    # One ENU configuration as a 1-D float64 array takes the compiled tree kernels (loaded on
    # first use: building a composite stays bookkeeping); when a kernel reports a problem
    # (wrong size, NaN or inf, a singular configuration) or for any other input the general
    # path of :class:`Cluster` runs, which validates fully and raises naming what is wrong.
    _k_forward: Any = None
    _k_inverse: Any = None
    _k_robot_velocity: Any = None
    _k_inverse_jacobian: Any = None

    @functools.cached_property
    def top(self) -> PlanarCluster:
        """The ``planar(K)`` map from the parts' frames to this node's own variables (numpy
        reference path)."""
        return PlanarCluster(len(self.parts), backend="numpy")

    def _ready(self) -> bool:
        """Load the compiled kernels if this tree can take them; whether it can."""
        if self._kernels is None:
            model = _program(self)
            if model is None:
                self._kernels = False
                return False
            self._model = model
            self._work = np.empty(composite_work_size(model, self.size))
            kernels = self._load_kernels()
            if kernels:
                self._k_forward = kernels.forward_into
                self._k_inverse = kernels.inverse_into
                self._k_robot_velocity = kernels.robot_velocity_into
                self._k_inverse_jacobian = kernels.inverse_jacobian_into
        return bool(self._kernels) and self._conv is None

    def one_configuration(self) -> OneConfiguration:
        """This composite's one-configuration maps as one compiled call each over buffers
        allocated once (:class:`~clusterspace.kinematics.planar.OneConfiguration`): the
        control tick's path. The tree is the flat model array built once; the object holds
        its own work array, so two of them can be used side by side.

        Examples
        --------
        >>> import numpy as np, clusterspace as cs
        >>> cl = cs.compose((2, 2), (2, 2), (2, 2))
        >>> kin = cl.one_configuration()
        >>> R = np.random.default_rng(0).normal(0, 10, cl.size)
        >>> bool(np.allclose(kin.forward(R), cl._forwardn(R[None])[0]))
        True
        """
        fixed = composite_fixed_kernels() if self._ready() else None
        if fixed is None:
            return OneConfiguration(self, None, None, None)
        work = np.empty(composite_work_size(self._model, self.size))
        return OneConfiguration(self, fixed.forward_into, fixed.inverse_into,
                                fixed.robot_velocity_into, (self._model, work),
                                forward_robot_velocity=fixed.forward_robot_velocity_into)

    def forward(self, R: ArrayLike) -> NDArray[np.float64]:
        """KIN: :meth:`Cluster.forward`, compiled for one configuration (:attr:`backend`)."""
        k = self._k_forward
        if (k is not None and type(R) is np.ndarray and R.ndim == 1
                and (R.dtype is _F64 or R.dtype == _F64) and self._conv is None):
            out = np.empty(self.size)
            if k(R, out, self._model, self._work):
                return out
        elif k is None and self._kernels is None and self._ready():
            return self.forward(R)
        return super().forward(R)

    def inverse(self, C: ArrayLike, guess: ArrayLike | None = None) -> NDArray[np.float64]:
        """INVKIN: :meth:`Cluster.inverse`, compiled for one configuration; closed form
        (``guess`` is ignored)."""
        k = self._k_inverse
        if (k is not None and type(C) is np.ndarray and C.ndim == 1
                and (C.dtype is _F64 or C.dtype == _F64) and self._conv is None):
            out = np.empty(self.size)
            if k(C, out, self._model, self._work):
                return out
        elif k is None and self._kernels is None and self._ready():
            return self.inverse(C)
        return super().inverse(C)

    def robot_velocity(self, C: ArrayLike, dC: ArrayLike) -> NDArray[np.float64]:
        """``J^-1 dC`` in O(n): :meth:`Cluster.robot_velocity`, compiled for one
        configuration."""
        k = self._k_robot_velocity
        if (k is not None and type(C) is np.ndarray and type(dC) is np.ndarray
                and C.ndim == 1 and dC.ndim == 1 and (C.dtype is _F64 or C.dtype == _F64)
                and (dC.dtype is _F64 or dC.dtype == _F64) and self._conv is None):
            out = np.empty(self.size)
            if k(C, dC, out, self._model, self._work):
                return out
        elif k is None and self._kernels is None and self._ready():
            return self.robot_velocity(C, dC)
        return super().robot_velocity(C, dC)

    def inverse_jacobian(self, C: ArrayLike) -> NDArray[np.float64]:
        """Dense ``J^-1(C)``: :meth:`Cluster.inverse_jacobian`, compiled for one
        configuration (column by column from ``J^-1 e_k``)."""
        k = self._k_inverse_jacobian
        if (k is not None and type(C) is np.ndarray and C.ndim == 1
                and (C.dtype is _F64 or C.dtype == _F64) and self._conv is None):
            out = np.empty((self.size, self.size))
            if C.shape[0] == self.size and k(C, out, self._model, self._work):
                return out
        elif k is None and self._kernels is None and self._ready():
            return self.inverse_jacobian(C)
        return super().inverse_jacobian(C)

    def _conditionn(self, C: NDArray[np.float64]) -> NDArray[np.float64]:
        if C.ndim == 1 and self._ready():
            try:
                Ji = self.inverse_jacobian(np.ascontiguousarray(C))
            except ValueError:
                return np.asarray(np.inf)
            return np.asarray(np.linalg.cond(Ji))
        return super()._conditionn(C)

    # ------------------------------------------------------------ the numpy reference
    # The chain rule over the tree through each part's public (batched numpy) maps. One
    # configuration is given a batch dimension, so every part takes its numpy path.
    def _split(self, X: NDArray) -> list[tuple[Any, NDArray, NDArray]]:
        """(part, part's frame block of X's top, the part's own variables) per part."""
        out = []
        for k, (p, cs_) in enumerate(zip(self.parts, self._c_slices, strict=True)):
            out.append((p, X[..., 3 * k: 3 * k + 3], X[..., cs_]))
        return out

    def _forwardn(self, R: NDArray[np.float64]) -> NDArray[np.float64]:
        one = R.ndim == 1
        R = np.atleast_2d(R)
        frames, own = [], []
        for p, rs in zip(self.parts, self._r_slices, strict=True):
            Ck = R[..., rs] if p is ROBOT else p.forward(R[..., rs])
            frames.append(Ck[..., :3])
            own.append(Ck[..., 3:])
        top = self.top.forward(np.concatenate(frames, axis=-1))
        C = np.concatenate([top, *own], axis=-1)
        return C[0] if one else C

    def _inversen(self, C: NDArray[np.float64], guess: NDArray | None = None) -> NDArray:
        one = C.ndim == 1
        C = np.atleast_2d(C)
        K = len(self.parts)
        frames = self.top.inverse(C[..., : 3 * K])
        R = []
        for k, p in enumerate(self.parts):
            fk = frames[..., 3 * k: 3 * k + 3]
            R.append(fk if p is ROBOT else
                     p.inverse(np.concatenate([fk, C[..., self._c_slices[k]]], axis=-1)))
        out = np.concatenate(R, axis=-1)
        return out[0] if one else out

    def _robot_velocityn(self, C: NDArray, dC: NDArray) -> NDArray[np.float64]:
        one = C.ndim == 1
        C, dC = np.atleast_2d(C), np.atleast_2d(dC)
        K = len(self.parts)
        top, dtop = C[..., : 3 * K], dC[..., : 3 * K]
        frames = self.top.inverse(top)
        dframes = self.top.robot_velocity(top, dtop)
        dR = []
        for k, p in enumerate(self.parts):
            f, df = frames[..., 3 * k: 3 * k + 3], dframes[..., 3 * k: 3 * k + 3]
            if p is ROBOT:
                dR.append(df)
            else:
                cs_ = self._c_slices[k]
                dR.append(p.robot_velocity(np.concatenate([f, C[..., cs_]], axis=-1),
                                           np.concatenate([df, dC[..., cs_]], axis=-1)))
        out = np.concatenate(dR, axis=-1)
        return out[0] if one else out

    def _cluster_velocityn(self, R: NDArray, dR: NDArray) -> NDArray[np.float64]:
        one = R.ndim == 1
        R, dR = np.atleast_2d(R), np.atleast_2d(dR)
        frames, dframes, down = [], [], []
        for p, rs in zip(self.parts, self._r_slices, strict=True):
            if p is ROBOT:
                frames.append(R[..., rs])
                dframes.append(dR[..., rs])
                continue
            Ck = p.forward(R[..., rs])
            dCk = p.cluster_velocity(R[..., rs], dR[..., rs])
            frames.append(Ck[..., :3])
            dframes.append(dCk[..., :3])
            down.append(dCk[..., 3:])
        dtop = self.top.cluster_velocity(np.concatenate(frames, axis=-1),
                                         np.concatenate(dframes, axis=-1))
        out = np.concatenate([dtop, *down], axis=-1)
        return out[0] if one else out

    def _jacobiann(self, R: NDArray[np.float64]) -> NDArray[np.float64]:
        return matrix_of_map(self._cluster_velocityn, R, self.size)

    def _inverse_jacobiann(self, C: NDArray[np.float64]) -> NDArray[np.float64]:
        return matrix_of_map(self._robot_velocityn, C, self.size)


# ---------------------------------------------------------------------- compiled program
# The tree as a table, one row per node in pre-order (a node before its parts):
# (kind, size, x_in, pose, c_off). A node maps the block X[x_in : x_in + size] of a work
# vector X (the robots' poses R, then per inner node its parts' frames, contiguous) to its
# own cluster vector of the same size: the first three entries (its frame) go to X[pose:]
# (its slot in its parent's block; pose = -1 for the root, whose frame is C[0:3]) and the
# rest to C[c_off : c_off + size - 3]. KIN runs the rows backwards (parts before the whole);
# INVKIN and J^-1 dC forwards. The table is stored flat in the model (see _HEAD below).
def _program(cl: CompositeCluster) -> NDArray[np.int64] | None:
    rows: list[list[int]] = []
    free = [3 * cl.n]

    def leaf_kind(p: Any) -> int | None:
        if type(p) is PlanarCluster:
            return KIND_PLANAR
        kind = _GENERATED_KINDS.get(p.name)
        if kind is None:
            return None
        mod = importlib.import_module(f"clusterspace.kinematics._generated.{p.name}")
        if getattr(p, "_forward1", None) is not mod.forward1:
            return None
        # line2 is planar(2), variable for variable (centroid, thc towards robot 1, d half the
        # separation): its leaves take planar's array kernels, which skip the generated
        # kernels' list results (the tests hold the two to rounding)
        return KIND_PLANAR if p.name == "line2" else kind

    def visit(node: Any, pose: int, c_off: int, r_off: int) -> tuple[int, int] | None:
        if isinstance(node, CompositeCluster):
            K = len(node.parts)
            block = free[0]
            free[0] += 3 * K
            rows.append([KIND_PLANAR, 3 * K, block, pose, c_off])
            c, r = c_off + 3 * K - 3, r_off
            for k, part in enumerate(node.parts):
                res = visit(part, block + 3 * k, c, r)
                if res is None:
                    return None
                c, r = res
            return c, r
        if node is ROBOT:
            rows.append([KIND_ROBOT, 3, r_off, pose, c_off])
            return c_off, r_off + 3
        kind = leaf_kind(node)
        if kind is None:
            return None
        rows.append([kind, node.size, r_off, pose, c_off])
        return c_off + node.size - 3, r_off + node.size

    if visit(cl, -1, 3, 0) is None:
        return None
    head = [len(rows), free[0], len(cl._c_angles), len(cl._r_angles)]
    flat = [x for row in rows for x in row]
    return np.array(head + flat + list(cl._c_angles) + list(cl._r_angles), dtype=np.int64)


# The tree as one flat int64 array, the composite's *model* (fixed once built), read by the
# kernels below; their scratch space is one float64 *work* array (the data, preallocated by
# the caller), so one configuration costs one compiled call and no allocation:
#
# model = [nrows, xsize, n_c_angles, n_r_angles, rows (5 per node), c angles, r angles]
# work  = [X (xsize), dX (xsize), tc (size), td (size)]
_HEAD = 4
_ROW = 5


def composite_work_size(model: NDArray[np.int64], size: int) -> int:
    """Length of the work array the kernels need for a composite of ``size`` variables."""
    return 2 * int(model[1]) + 2 * size


def composite_forward_into(R: NDArray[np.float64], out: NDArray[np.float64],
                           model: NDArray[np.int64], work: NDArray[np.float64]) -> bool:
    """KIN of one configuration of a composite through its ``model`` (see ``_program``),
    cluster angles wrapped, with ``work`` as scratch. Returns whether every value is finite
    (False, too, for a wrong size)."""
    size = out.shape[0]
    nrows = model[0]
    xsize = model[1]
    if R.shape[0] != size or work.shape[0] < 2 * xsize + 2 * size:
        return False
    X = work[:xsize]
    tmp = work[2 * xsize: 2 * xsize + size]
    for i in range(size):
        X[i] = R[i]
    for j in range(nrows - 1, -1, -1):
        r = _HEAD + _ROW * j
        kind = model[r]
        m = model[r + 1]
        xin = model[r + 2]
        pose = model[r + 3]
        c_off = model[r + 4]
        # each node through its own compiled kernel, called here and not through a helper:
        # every call that passes arrays costs reference counting, more than a small node's
        # arithmetic (the copies below are written out for the same reason)
        x = X[xin: xin + m]
        if kind == 1:  # planar nodes: inner nodes, planar(n) and line2 leaves
            planar_forward_into(x, tmp[:m])
        elif kind == 0:
            tmp[0] = x[0]
            tmp[1] = x[1]
            tmp[2] = x[2]
        elif kind == 3:
            triangle3_forward1_into(x, tmp)  # noqa: F821 (generated kernels, replaced)
        elif kind == 4:
            line3_forward1_into(x, tmp)  # noqa: F821
        elif kind == 5:
            triangle3_skew_forward1_into(x, tmp)  # noqa: F821
        elif kind == 6:
            cross4_forward1_into(x, tmp)  # noqa: F821
        else:
            line2_forward1_into(x, tmp)  # noqa: F821
        if pose < 0:
            out[0] = tmp[0]
            out[1] = tmp[1]
            out[2] = tmp[2]
        else:
            X[pose] = tmp[0]
            X[pose + 1] = tmp[1]
            X[pose + 2] = tmp[2]
        for i in range(3, m):
            out[c_off + i - 3] = tmp[i]
    total = 0.0
    for i in range(size):
        total += out[i]
    a0 = _HEAD + _ROW * nrows
    for k in range(a0, a0 + model[2]):
        i = model[k]
        out[i] = wrap_angle_float(out[i])
    return total - total == 0.0


def composite_inverse_into(C: NDArray[np.float64], out: NDArray[np.float64],
                           model: NDArray[np.int64], work: NDArray[np.float64]) -> bool:
    """INVKIN of one configuration of a composite, robot angles wrapped, with ``work`` as
    scratch. Returns whether every value is finite."""
    size = out.shape[0]
    nrows = model[0]
    xsize = model[1]
    if C.shape[0] != size or work.shape[0] < 2 * xsize + 2 * size:
        return False
    X = work[:xsize]
    tmp = work[2 * xsize: 2 * xsize + size]
    for j in range(nrows):
        r = _HEAD + _ROW * j
        kind = model[r]
        m = model[r + 1]
        xin = model[r + 2]
        # the node's cluster vector: its frame (C[0:3] at the root, else its slot of X),
        # then its own variables from C (written out: see composite_forward_into)
        pose = model[r + 3]
        c_off = model[r + 4] - 3
        if pose < 0:
            for i in range(3):
                tmp[i] = C[i]
        else:
            for i in range(3):
                tmp[i] = X[pose + i]
        for i in range(3, m):
            tmp[i] = C[c_off + i]
        c = tmp[:m]
        x = X[xin: xin + m]
        if kind == 1:
            planar_inverse_into(c, x)
        elif kind == 0:
            x[0] = c[0]
            x[1] = c[1]
            x[2] = c[2]
        elif kind == 3:
            triangle3_inverse1_into(c, x)  # noqa: F821
        elif kind == 4:
            line3_inverse1_into(c, x)  # noqa: F821
        elif kind == 5:
            triangle3_skew_inverse1_into(c, x)  # noqa: F821
        elif kind == 6:
            cross4_inverse1_into(c, x)  # noqa: F821
        else:
            line2_inverse1_into(c, x)  # noqa: F821
    total = 0.0
    for i in range(size):
        out[i] = X[i]
        total += X[i]
    a0 = _HEAD + _ROW * nrows + model[2]
    for k in range(a0, a0 + model[3]):
        i = model[k]
        out[i] = wrap_angle_float(out[i])
    return total - total == 0.0


def composite_robot_velocity_into(C: NDArray[np.float64], dC: NDArray[np.float64],
                                  out: NDArray[np.float64], model: NDArray[np.int64],
                                  work: NDArray[np.float64]) -> bool:
    """``J^-1(C) dC`` of one configuration of a composite: each inner node's INVKIN places
    its parts' frames, its J^-1 their rates, down to the robots (``work`` as scratch).
    Returns whether it is defined (False at a singular configuration or for NaN or inf)."""
    size = out.shape[0]
    nrows = model[0]
    xsize = model[1]
    if C.shape[0] != size or dC.shape[0] != size or work.shape[0] < 2 * xsize + 2 * size:
        return False
    X = work[:xsize]
    dX = work[xsize: 2 * xsize]
    tc = work[2 * xsize: 2 * xsize + size]
    td = work[2 * xsize + size: 2 * xsize + 2 * size]
    for j in range(nrows):
        r = _HEAD + _ROW * j
        kind = model[r]
        m = model[r + 1]
        xin = model[r + 2]
        # the node's cluster vector and rates: its frame and its frame's rates (C[0:3] and
        # dC[0:3] at the root, else its slots of X and dX), then its own from C and dC
        pose = model[r + 3]
        c_off = model[r + 4] - 3
        if pose < 0:
            for i in range(3):
                tc[i] = C[i]
                td[i] = dC[i]
        else:
            for i in range(3):
                tc[i] = X[pose + i]
                td[i] = dX[pose + i]
        for i in range(3, m):
            tc[i] = C[c_off + i]
            td[i] = dC[c_off + i]
        c = tc[:m]
        dc = td[:m]
        dx = dX[xin: xin + m]
        if kind == 1:
            if xin >= size:  # an inner node: its parts' frames, for the parts
                planar_inverse_into(c, X[xin: xin + m])
            planar_robot_velocity_into(c, dc, dx)
        elif kind == 0:
            dx[0] = dc[0]
            dx[1] = dc[1]
            dx[2] = dc[2]
        elif kind == 3:
            triangle3_robot_velocity1_into(c, dc, dx)  # noqa: F821
        elif kind == 4:
            line3_robot_velocity1_into(c, dc, dx)  # noqa: F821
        elif kind == 5:
            triangle3_skew_robot_velocity1_into(c, dc, dx)  # noqa: F821
        elif kind == 6:
            cross4_robot_velocity1_into(c, dc, dx)  # noqa: F821
        else:
            line2_robot_velocity1_into(c, dc, dx)  # noqa: F821
    total = 0.0
    for i in range(size):
        out[i] = dX[i]
        total += dX[i] + C[i]
    return total - total == 0.0


def composite_forward_robot_velocity_into(R: NDArray[np.float64], dC: NDArray[np.float64],
                                          C: NDArray[np.float64], dR: NDArray[np.float64],
                                          model: NDArray[np.int64],
                                          work: NDArray[np.float64]) -> bool:
    """KIN of ``R`` into ``C``, then ``J^-1(C) dC`` into ``dR``: a tick's two maps in one
    compiled call (the same kernels, so the values of the two calls bit for bit). ``model``
    and ``work`` are as for :func:`composite_forward_into` (the cluster's compiled program and
    a work array of ``composite_work_size`` floats). Returns whether both are defined."""
    if not composite_forward_into(R, C, model, work):
        return False
    return composite_robot_velocity_into(C, dC, dR, model, work)


def composite_inverse_jacobian_into(C: NDArray[np.float64], out: NDArray[np.float64],
                                    model: NDArray[np.int64],
                                    work: NDArray[np.float64]) -> bool:
    """The dense J^-1 of one configuration into ``out`` (size x size), column k from
    ``J^-1 e_k``. Returns whether it is defined."""
    size = C.shape[0]
    e = np.zeros(size)
    col = np.empty(size)
    for k in range(size):
        e[k] = 1.0
        if not composite_robot_velocity_into(C, e, col, model, work):
            return False
        e[k] = 0.0
        for i in range(size):
            out[i, k] = col[i]
    return True


_COMPOSITE_KERNELS: list[Any] = []


def composite_kernels() -> SimpleNamespace | None:
    """The composite's compiled kernels (``forward_into``, ``inverse_into``,
    ``robot_velocity_into``, ``inverse_jacobian_into``, ``forward_robot_velocity_into``),
    compiled by numba on a machine's first use and loaded from numba's cache afterwards, or
    None without numba or with ``CLUSTERSPACE_JIT=0``. They call the built-ins' generated
    scalar kernels and the planar kernels, compiled."""
    if _COMPOSITE_KERNELS:
        return _COMPOSITE_KERNELS[0]
    wrap = jit_kernel(wrap_angle_float, error_model="numpy")
    if wrap is None:
        _COMPOSITE_KERNELS.append(None)
        return None
    from clusterspace.kinematics.planar import planar_kernels

    pk = planar_kernels()
    gen: dict[str, Any] = {}
    for name in _GENERATED_KINDS:
        mod = importlib.import_module(f"clusterspace.kinematics._generated.{name}")
        for k in ("forward1_into", "inverse1_into", "robot_velocity1_into"):
            gen[f"{name}_{k}"] = jit_kernel(getattr(mod, k), error_model="numpy")
    import numba

    # inlined into the tree loops (numba IR inlining): a call per node, with its array
    # arguments, costs more than a small node's arithmetic. The planar kernels are the same
    # functions as planar_kernels()' (the same source, compiled into the loop).
    def inline(dispatcher: Any) -> Any:
        return numba.njit(inline="always", **{k: v for k, v in dispatcher.targetoptions.items()
                                              if k in ("error_model", "boundscheck")}
                          )(dispatcher.py_func)

    p_fwd, p_inv, p_rv = (inline(pk.forward_into), inline(pk.inverse_into),
                          inline(pk.robot_velocity_into))
    rv_into = jit_kernel(composite_robot_velocity_into, error_model="numpy",
                         replace={**gen, "planar_inverse_into": p_inv,
                                  "planar_robot_velocity_into": p_rv})
    fwd_into = jit_kernel(composite_forward_into, error_model="numpy",
                          replace={**gen, "planar_forward_into": p_fwd,
                                   "wrap_angle_float": wrap})
    _COMPOSITE_KERNELS.append(SimpleNamespace(
        forward_into=fwd_into,
        inverse_into=jit_kernel(composite_inverse_into, error_model="numpy",
                                replace={**gen, "planar_inverse_into": p_inv,
                                         "wrap_angle_float": wrap}),
        robot_velocity_into=rv_into,
        inverse_jacobian_into=jit_kernel(composite_inverse_jacobian_into, error_model="numpy",
                                         replace={"composite_robot_velocity_into": rv_into}),
        forward_robot_velocity_into=jit_kernel(
            composite_forward_robot_velocity_into, error_model="numpy",
            replace={"composite_forward_into": fwd_into,
                     "composite_robot_velocity_into": rv_into}),
    ))
    return _COMPOSITE_KERNELS[0]


def _registered_composite(convention: str = "enu", **params: Any) -> CompositeCluster:
    """``cluster("composite", parts=[...])``: :func:`compose` of the tree ``parts``."""
    if set(params) != {"parts"} or isinstance(params["parts"], str | int):
        raise ValueError("composite: expected the parameter parts, a list of parts (1, 2, 3, "
                         "cluster names, nested lists), for example [[2, 2], [2, 2]]; got "
                         f"{sorted(params)}")
    return compose(*params["parts"], convention=convention)


register_cluster("composite", _registered_composite,
                 "a cluster of clusters: a tree of robots and planar clusters (parameter parts;"
                 " docs/composite.md)")


_COMPOSITE_FIXED: list[Any] = []


def composite_fixed_kernels() -> SimpleNamespace | None:
    """:func:`composite_kernels`' ``forward_into``, ``inverse_into`` and
    ``robot_velocity_into`` pinned to 1-D contiguous arrays (float64, the model int64) by
    :func:`~clusterspace.kinematics.planar.fixed_kernel`, for
    :class:`~clusterspace.kinematics.planar.OneConfiguration`; None without numba."""
    if not _COMPOSITE_FIXED:
        ck = composite_kernels()
        if ck is None:
            _COMPOSITE_FIXED.append(None)
        else:
            import numba

            a, i = numba.float64[::1], numba.int64[::1]
            _COMPOSITE_FIXED.append(SimpleNamespace(
                forward_into=fixed_kernel(ck.forward_into, a, a, i, a),
                inverse_into=fixed_kernel(ck.inverse_into, a, a, i, a),
                robot_velocity_into=fixed_kernel(ck.robot_velocity_into, a, a, a, i, a),
                forward_robot_velocity_into=fixed_kernel(ck.forward_robot_velocity_into,
                                                         a, a, a, a, i, a),
            ))
    return _COMPOSITE_FIXED[0]
