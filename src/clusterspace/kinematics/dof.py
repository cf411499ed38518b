"""Degree-of-freedom accounting for cluster space variables (paper Sec. II-B, Eq. 4-5, Table I).

A cluster of ``n`` robots, each with ``m = p + r`` DOFs (``p`` translational, ``r``
rotational), is described by ``n m`` cluster space variables of four kinds:

* ``p`` cluster *position* variables (the cluster frame's origin),
* ``o`` cluster *orientation* variables: ``o = 3`` when ``n >= p = 3``, else ``o = p - 1``,
* ``n r`` *relative* orientation variables (each robot with respect to the cluster frame),
* ``s = p (n - 1) - o`` *shape* variables.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["DOF", "KINDS", "TABLE_I", "TableIRow", "dof"]

#: The four kinds of cluster variable, in the order they appear in a cluster vector.
KINDS = ("position", "orientation", "relative", "shape")

# Rotational DOFs a rigid body can have in p translational dimensions.
_MAX_ROTATIONS = {1: 0, 2: 1, 3: 3}


@dataclass(frozen=True)
class DOF:
    """The DOF budget of a cluster (all counts are numbers of variables).

    Attributes
    ----------
    n, m, p, r : int
        Robots, DOFs per robot, translational and rotational DOFs per robot.
    position, orientation, relative, shape : int
        Numbers of cluster variables of each kind.
    """

    n: int
    m: int
    p: int
    r: int
    position: int
    orientation: int
    relative: int
    shape: int

    @property
    def total(self) -> int:
        """Total number of cluster variables, always ``n * m``."""
        return self.position + self.orientation + self.relative + self.shape

    def counts(self) -> dict[str, int]:
        """Counts by kind, keyed as in :data:`KINDS`."""
        return {
            "position": self.position,
            "orientation": self.orientation,
            "relative": self.relative,
            "shape": self.shape,
        }


def dof(n: int, m: int = 3, p: int = 2, r: int = 1) -> DOF:
    """Count cluster variables of each kind for ``n`` robots with ``m = p + r`` DOFs each.

    Parameters
    ----------
    n : int
        Number of robots, at least 1 (and enough that the shape count is not negative).
    m : int, default 3
        DOFs of each robot.
    p : int, default 2
        Translational DOFs of each robot, 1 to 3.
    r : int, default 1
        Rotational DOFs of each robot (0 for p = 1, at most 1 for p = 2, at most 3 for p = 3).

    Returns
    -------
    DOF
        The counts; ``DOF.total == n * m``.

    Raises
    ------
    ValueError
        For impossible input, naming the argument and what was expected.

    Examples
    --------
    >>> from clusterspace.kinematics.dof import dof
    >>> d = dof(3)          # three planar rovers
    >>> (d.position, d.orientation, d.relative, d.shape)
    (2, 1, 3, 3)
    >>> dof(4, m=6, p=3, r=3).shape
    6
    """
    for name, value in (("n", n), ("m", m), ("p", p), ("r", r)):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{name}: expected an integer, got {value!r}")
    if n < 1:
        raise ValueError(f"n: expected at least 1 robot, got {n}")
    if p not in _MAX_ROTATIONS:
        raise ValueError(f"p: expected 1, 2 or 3 translational DOFs, got {p}")
    if r < 0 or r > _MAX_ROTATIONS[p]:
        raise ValueError(
            f"r: expected 0 to {_MAX_ROTATIONS[p]} rotational DOFs for p = {p}, got {r}"
        )
    if m != p + r:
        raise ValueError(f"m: expected m = p + r = {p + r}, got {m}")
    o = 3 if (p == 3 and n >= p) else p - 1
    s = p * (n - 1) - o
    if s < 0:
        raise ValueError(
            f"n: {n} robot(s) with p = {p} cannot carry {o} cluster orientation variables "
            f"(shape count p(n-1) - o = {s} < 0); expected n >= {1 + -(-o // p)}"
        )
    return DOF(n=n, m=m, p=p, r=r, position=p, orientation=o, relative=n * r, shape=s)


@dataclass(frozen=True)
class TableIRow:
    """One row of the paper's Table I, with the variables it names."""

    cluster_type: str
    n: int
    m: int
    p: int
    r: int
    position: tuple[str, ...]
    orientation: tuple[str, ...]
    relative: tuple[str, ...]
    shape: tuple[str, ...]


def _rel(n: int, names: tuple[str, ...]) -> tuple[str, ...]:
    return tuple(f"{a}{i}" for i in range(1, n + 1) for a in names)


#: The paper's Table I: example variable selections for prototypical multirobot systems.
TABLE_I: tuple[TableIRow, ...] = (
    TableIRow("2 planar surface rovers/vessels", 2, 3, 2, 1,
              ("xc", "yc"), ("thc",), _rel(2, ("phi",)), ("d",)),
    TableIRow("2 aero/hydro-statically stable robots", 2, 4, 3, 1,
              ("xc", "yc", "zc"), ("thc", "psic"), _rel(2, ("phi",)), ("d",)),
    TableIRow("2 aircraft or spacecraft", 2, 6, 3, 3,
              ("xc", "yc", "zc"), ("thc", "psic"), _rel(2, ("th", "phi", "psi")), ("d",)),
    TableIRow("3 planar surface rovers/vessels", 3, 3, 2, 1,
              ("xc", "yc"), ("thc",), _rel(3, ("phi",)), ("d", "beta", "xi")),
    TableIRow("3 aero/hydro-statically stable robots", 3, 4, 3, 1,
              ("xc", "yc", "zc"), ("thc", "phic", "psic"), _rel(3, ("phi",)),
              ("d", "beta", "xi")),
    TableIRow("3 aircraft or spacecraft", 3, 6, 3, 3,
              ("xc", "yc", "zc"), ("thc", "phic", "psic"), _rel(3, ("th", "phi", "psi")),
              ("d", "beta", "xi")),
    TableIRow("4 planar surface rovers/vessels", 4, 3, 2, 1,
              ("xc", "yc"), ("thc",), _rel(4, ("phi",)), ("o", "p", "q", "r", "beta")),
)
