"""Desired cluster motion: any callable ``motion(t) -> (C_des, dC_des)``.

Every generator here returns two float arrays of shape ``(N,)`` in cluster-vector order
(``cluster.cluster_vars``), ENU, SI units, angles in radians wrapped to (-pi, pi]:

- :class:`Regulation`: constant setpoints with step changes at given times (paper Fig. 6);
  ``dC_des = 0``.
- :class:`CircleTrajectory`: the cluster centre on a circle, the cluster rotating at a constant
  rate, the shape fixed (paper Fig. 7).
- :class:`WaypointTrajectory`: straight segments (linear in time) through timed waypoints;
  angles take the short way round.
- :class:`TimeTable`: a waypoint table read from CSV, linear or step (``"previous"``)
  interpolation.
- 3-D clusters: :class:`HelixTrajectory` (the centre on a helix, the heading turning, the
  attitude tilted and back by :class:`AttitudeBump` s) and :class:`TumbleTrajectory` (a slow
  tumble about all three axes at a fixed place).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clusterspace.base import Motion, wrap_angle_array, wrap_angle_float
from clusterspace.kinematics.cluster import Cluster

__all__ = [
    "AttitudeBump",
    "CircleTrajectory",
    "HelixTrajectory",
    "Motion",
    "Regulation",
    "TimeTable",
    "TumbleTrajectory",
    "WaypointTrajectory",
]


def _wrap(arr: NDArray[np.float64], mask: NDArray[np.bool_]) -> NDArray[np.float64]:
    """``arr`` with the entries under ``mask`` wrapped to (-pi, pi] (base.wrap_angle)."""
    arr[mask] = wrap_angle_array(arr[mask])
    return arr


def _vector(cluster: Cluster, values: ArrayLike | Mapping[str, float], base: NDArray | None,
            what: str) -> NDArray[np.float64]:
    """A full cluster vector from an array or a {name: value} mapping over ``base``."""
    if isinstance(values, Mapping):
        return cluster.vector(values, base, what)
    arr = np.array(values, dtype=float)
    if arr.shape != (cluster.size,):
        raise ValueError(f"{what}: expected shape ({cluster.size},) or a mapping, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{what}: expected finite values")
    return arr


class Regulation:
    """Constant setpoints with step changes at given times (paper Fig. 6).

    Parameters
    ----------
    cluster : Cluster
    setpoint : array_like (N,) or mapping of str to float
        Initial setpoint (names not given are 0).
    steps : sequence of (float, mapping)
        ``(t, {name: value})``: from time ``t`` on, the named variables take the new values.

    Examples
    --------
    >>> import numpy as np, clusterspace as cs
    >>> cl = cs.cluster("line2")
    >>> reg = Regulation(cl, {"d": 2.0, "thc": np.pi / 2}, steps=[(10.0, {"d": 5.0, "thc": 0})])
    >>> C, dC = reg(12.0)
    >>> float(C[cl.index("d")]), float(C[cl.index("thc")]), float(abs(dC).max())
    (5.0, 0.0, 0.0)
    >>> reg.step_times
    (10.0,)
    """

    def __init__(
        self,
        cluster: Cluster,
        setpoint: ArrayLike | Mapping[str, float],
        steps: Sequence[tuple[float, Mapping[str, float]]] = (),
    ) -> None:
        self.cluster = cluster
        mask = cluster.angle_mask
        current = _wrap(_vector(cluster, setpoint, None, "setpoint"), mask)
        self._times: list[float] = []
        self._values: list[NDArray[np.float64]] = [current]
        last = -math.inf
        for k, step in enumerate(sorted(steps, key=lambda s: float(s[0]))):
            t, change = step
            t = float(t)
            if not math.isfinite(t):
                raise ValueError(f"steps[{k}].t: expected a finite time, got {t}")
            if t <= last:
                raise ValueError(f"steps[{k}].t: two steps at the same time {t}")
            last = t
            current = _wrap(_vector(cluster, change, current, f"steps[{k}]"), mask)
            self._times.append(t)
            self._values.append(current)
        self._zero = np.zeros(cluster.size)

    @property
    def step_times(self) -> tuple[float, ...]:
        """Times of the step changes."""
        return tuple(self._times)

    def changed(self, k: int) -> tuple[str, ...]:
        """Names of the variables whose setpoint changes at step ``k``."""
        diff = self._values[k + 1] != self._values[k]
        return tuple(nm for nm, d in zip(self.cluster.cluster_vars, diff, strict=True) if d)

    def __call__(self, t: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        k = 0
        for tk in self._times:
            if t >= tk:
                k += 1
            else:
                break
        return self._values[k].copy(), self._zero.copy()


class CircleTrajectory:
    """Cluster centre on a circle, cluster rotating at a constant rate, fixed shape (Fig. 7).

    ``xc = cx + r cos(a0 + w t)``, ``yc = cy + r sin(a0 + w t)`` with ``w = direction * speed
    / r``; ``thc = thc0 + rotation_rate * t``; every other variable is held at ``fixed``.

    Parameters
    ----------
    cluster : Cluster
        Any cluster whose first position variables are ``xc, yc`` and which has one
        orientation variable (``thc``).
    center : (float, float)
        Circle centre, m.
    diameter : float
        Circle diameter, m (paper: 10 m).
    speed : float
        Speed of the cluster centre along the circle, m/s (the paper does not give it).
    rotation_rate : float
        Cluster rotation rate, rad/s (paper: 1.5 deg/s).
    thc0 : float
        Cluster heading at t = 0, rad.
    phase0 : float
        Angle of the centre on the circle at t = 0, rad (0: east of the circle centre).
    direction : {1, -1}
        1 counter-clockwise, -1 clockwise.
    fixed : mapping of str to float
        Values of the other variables (shape, relative orientations); default 0.

    Examples
    --------
    >>> import numpy as np, clusterspace as cs
    >>> cl = cs.cluster("triangle3")
    >>> circ = CircleTrajectory(cl, diameter=10, speed=0.2, rotation_rate=np.radians(1.5),
    ...                         fixed={"p": 10, "q": 10, "beta": np.pi / 2})
    >>> C, dC = circ(0.0)
    >>> C[:2].tolist(), dC[:3].round(4).tolist()
    ([5.0, 0.0], [-0.0, 0.2, 0.0262])
    """

    def __init__(
        self,
        cluster: Cluster,
        *,
        center: tuple[float, float] = (0.0, 0.0),
        diameter: float = 10.0,
        speed: float = 0.2,
        rotation_rate: float = math.radians(1.5),
        thc0: float = 0.0,
        phase0: float = 0.0,
        direction: int = 1,
        fixed: Mapping[str, float] | None = None,
    ) -> None:
        if not (diameter > 0 and math.isfinite(diameter)):
            raise ValueError(f"diameter: expected a positive number, got {diameter!r}")
        if not (speed >= 0 and math.isfinite(speed)):
            raise ValueError(f"speed: expected a non-negative number, got {speed!r}")
        if direction not in (1, -1):
            raise ValueError(f"direction: expected 1 or -1, got {direction!r}")
        kinds = cluster.kinds
        pos = [j for j, k in enumerate(kinds) if k == "position"]
        ori = [j for j, k in enumerate(kinds) if k == "orientation"]
        if len(pos) < 2 or len(ori) != 1:
            raise ValueError(
                f"{cluster.name}: a circle needs two position variables and one orientation"
            )
        self.cluster = cluster
        self._ix, self._iy = pos[0], pos[1]
        self._ith = ori[0]
        self.center = (float(center[0]), float(center[1]))
        self.radius = diameter / 2.0
        self.speed = float(speed)
        self.rotation_rate = float(rotation_rate)
        self.thc0 = float(thc0)
        self.phase0 = float(phase0)
        self.omega = direction * self.speed / self.radius
        self._base = _wrap(_vector(cluster, fixed or {}, None, "fixed"), cluster.angle_mask)

    def __call__(self, t: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        a = self.phase0 + self.omega * t
        C = self._base.copy()
        dC = np.zeros(self.cluster.size)
        c, s = math.cos(a), math.sin(a)
        C[self._ix] = self.center[0] + self.radius * c
        C[self._iy] = self.center[1] + self.radius * s
        th = self.thc0 + self.rotation_rate * t
        C[self._ith] = wrap_angle_float(th)
        dC[self._ix] = -self.radius * self.omega * s
        dC[self._iy] = self.radius * self.omega * c
        dC[self._ith] = self.rotation_rate
        return C, dC


class WaypointTrajectory:
    """Straight segments through timed waypoints: linear interpolation in time.

    Before the first time the first waypoint is held, after the last the last (with zero
    velocity). Angle variables take the short way round between consecutive waypoints.
    With ``interpolation="previous"`` each waypoint is held until the next (steps, zero
    velocity).

    Parameters
    ----------
    cluster : Cluster
    times : sequence of float
        Strictly increasing waypoint times, s.
    values : array_like (K, N) or sequence of mappings
        Waypoints; with mappings, a name not given keeps its value from the previous waypoint
        (0 at the first).
    interpolation : {"linear", "previous"}

    Examples
    --------
    >>> import clusterspace as cs
    >>> cl = cs.cluster("line2")
    >>> w = WaypointTrajectory(cl, [0, 10], [{"xc": 0, "d": 2}, {"xc": 5, "d": 2}])
    >>> C, dC = w(4.0)
    >>> float(C[0]), float(dC[0])
    (2.0, 0.5)
    """

    def __init__(
        self,
        cluster: Cluster,
        times: Sequence[float],
        values: ArrayLike | Sequence[Mapping[str, float]],
        interpolation: str = "linear",
    ) -> None:
        if interpolation not in ("linear", "previous"):
            raise ValueError(
                f"interpolation: expected 'linear' or 'previous', got {interpolation!r}"
            )
        self.cluster = cluster
        self.interpolation = interpolation
        t = np.asarray(times, dtype=float)
        if t.ndim != 1 or t.size == 0:
            raise ValueError("times: expected a non-empty 1-D sequence")
        if not np.isfinite(t).all():
            raise ValueError("times: expected finite values")
        bad = np.flatnonzero(np.diff(t) <= 0)
        if bad.size:
            raise ValueError(
                f"times: expected strictly increasing, got {t[bad[0]]} then {t[bad[0] + 1]}"
            )
        mask = cluster.angle_mask
        if isinstance(values, np.ndarray) or (len(values) and not isinstance(values[0], Mapping)):
            V = np.array(values, dtype=float)
            if V.shape != (t.size, cluster.size):
                raise ValueError(
                    f"values: expected shape ({t.size}, {cluster.size}), got {V.shape}"
                )
            if not np.isfinite(V).all():
                raise ValueError("values: expected finite values")
        else:
            if len(values) != t.size:
                raise ValueError(f"values: expected {t.size} waypoints, got {len(values)}")
            rows, prev = [], None
            for k, row in enumerate(values):
                prev = _vector(cluster, row, prev, f"values[{k}]")
                rows.append(prev)
            V = np.array(rows)
        V = _wrap(V.copy(), np.broadcast_to(mask, V.shape)) if mask.any() else V
        # unwrap angles along the path so that each segment takes the short way round
        if mask.any():
            V[:, mask] = np.unwrap(V[:, mask], axis=0)
        self.times = t
        self.values = V
        self._slopes = (
            np.diff(V, axis=0) / np.diff(t)[:, None] if t.size > 1 else np.zeros((0, cluster.size))
        )
        self._mask = mask

    def __call__(self, t: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        ts = self.times
        N = self.cluster.size
        if t <= ts[0] or ts.size == 1:
            C, dC = self.values[0].copy(), np.zeros(N)
        elif t >= ts[-1]:
            C, dC = self.values[-1].copy(), np.zeros(N)
        else:
            k = int(np.searchsorted(ts, t, side="right")) - 1
            if self.interpolation == "previous":
                C, dC = self.values[k].copy(), np.zeros(N)
            else:
                dC = self._slopes[k].copy()
                C = self.values[k] + dC * (t - ts[k])
        return _wrap(C, self._mask), dC

    @classmethod
    def through(
        cls,
        cluster: Cluster,
        points: ArrayLike,
        speed: float,
        *,
        start_time: float = 0.0,
        fixed: Mapping[str, float] | None = None,
    ) -> WaypointTrajectory:
        """Straight segments through ``(xc, yc)`` points at a constant centre speed.

        Examples
        --------
        >>> import clusterspace as cs
        >>> cl = cs.cluster("line2")
        >>> w = WaypointTrajectory.through(cl, [(0, 0), (3, 4)], speed=1.0, fixed={"d": 2})
        >>> w.times.tolist()
        [0.0, 5.0]
        """
        P = np.asarray(points, dtype=float)
        if P.ndim != 2 or P.shape[1] != 2 or P.shape[0] < 2:
            raise ValueError(f"points: expected shape (K >= 2, 2), got {P.shape}")
        if not (speed > 0):
            raise ValueError(f"speed: expected > 0, got {speed!r}")
        seg = np.hypot(*np.diff(P, axis=0).T)
        if (seg <= 0).any():
            raise ValueError(f"points: consecutive points {int(np.argmax(seg <= 0))} coincide")
        times = start_time + np.concatenate([[0.0], np.cumsum(seg / speed)])
        base = _vector(cluster, fixed or {}, None, "fixed")
        kinds = cluster.kinds
        pos = [j for j, k in enumerate(kinds) if k == "position"][:2]
        V = np.tile(base, (P.shape[0], 1))
        V[:, pos[0]], V[:, pos[1]] = P[:, 0], P[:, 1]
        return cls(cluster, times, V)


class TimeTable(WaypointTrajectory):
    """A desired-motion table read from CSV (see :meth:`from_csv`).

    Attributes
    ----------
    columns : tuple of str
        The cluster variables the file gives (others are held at ``defaults``).
    source : str
        The file it came from.
    """

    columns: tuple[str, ...] = ()
    source: str = ""

    @classmethod
    def from_csv(
        cls,
        cluster: Cluster,
        path: str | Path,
        *,
        interpolation: str = "linear",
        defaults: Mapping[str, float] | None = None,
        convention: str = "enu",
    ) -> TimeTable:
        """Read a table with a ``t`` column and one column per given cluster variable.

        Header: ``t`` (seconds, strictly increasing) and cluster variable names from
        ``cluster.cluster_vars``; an angle column may be given in degrees by the suffix
        ``_deg`` (``thc_deg``). Blank lines and lines starting with ``#`` are skipped.
        With ``convention="compass"`` the file's angles are the paper's (headings clockwise
        from north, relative and shape angles of opposite sign) and are converted to ENU;
        ``defaults`` are always ENU.

        Raises
        ------
        ValueError
            Naming the file, line and column: missing ``t``, unknown or duplicate column,
            a cell that is not a finite number, times not strictly increasing, fewer cells
            than columns.

        Examples
        --------
        >>> import tempfile, os, clusterspace as cs
        >>> cl = cs.cluster("line2")
        >>> path = os.path.join(tempfile.mkdtemp(), "table.csv")
        >>> _ = open(path, "w").write("t,xc,d\\n0,0,2\\n10,5,4\\n")
        >>> tt = TimeTable.from_csv(cl, path, defaults={"yc": 1.0})
        >>> C, dC = tt(5.0)
        >>> C[[0, 1, 5]].tolist(), tt.columns
        ([2.5, 1.0, 3.0], ('xc', 'd'))
        """
        if convention not in ("enu", "compass"):
            raise ValueError(f"convention: expected 'enu' or 'compass', got {convention!r}")
        path = Path(path)
        where = str(path)
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise ValueError(f"{where}: cannot read the time table ({exc.strerror})") from exc
        lines = [
            (i + 1, row)
            for i, row in enumerate(csv.reader(text.splitlines()))
            if row and any(c.strip() for c in row) and not row[0].lstrip().startswith("#")
        ]
        if not lines:
            raise ValueError(f"{where}: empty time table; expected a header line with 't'")
        header_line, header = lines[0]
        names = [h.strip() for h in header]
        cols: list[tuple[int, float]] = []  # (cluster index, factor) per non-t column
        seen: set[str] = set()
        t_col = None
        for k, nm in enumerate(names):
            if nm in seen:
                raise ValueError(f"{where}: line {header_line}: duplicate column {nm!r}")
            seen.add(nm)
            if nm == "t":
                t_col = k
                continue
            base, factor = nm, 1.0
            if nm.endswith("_deg") and nm[:-4] in cluster.cluster_vars:
                base, factor = nm[:-4], math.pi / 180.0
                if cluster.units[cluster.index(base)] != "rad":
                    raise ValueError(
                        f"{where}: line {header_line}: column {nm!r}: {base} is not an angle"
                    )
            if base not in cluster.cluster_vars:
                raise ValueError(
                    f"{where}: line {header_line}: unknown column {nm!r}; expected 't' and "
                    f"names from {list(cluster.cluster_vars)}"
                )
            if base in {cluster.cluster_vars[c[0]] for c in cols}:
                raise ValueError(f"{where}: line {header_line}: column {nm!r} repeats {base!r}")
            j = cluster.index(base)
            offset, slope = 0.0, factor
            if convention == "compass" and cluster.units[j] == "rad":
                rule = cluster.cluster_variables[j].compass
                if rule == "heading":  # yaw = pi/2 - compass
                    offset, slope = math.pi / 2, -factor
                elif rule == "negate":
                    slope = -factor
            cols.append((j, slope, offset))
        if t_col is None:
            raise ValueError(f"{where}: line {header_line}: missing column 't' (time, s)")
        base_vec = _vector(cluster, defaults or {}, None, "defaults")
        times, rows = [], []
        for lineno, row in lines[1:]:
            if len(row) != len(names):
                raise ValueError(
                    f"{where}: line {lineno}: expected {len(names)} cells, got {len(row)}"
                )
            vals = []
            for k, cell in enumerate(row):
                try:
                    v = float(cell)
                except ValueError:
                    raise ValueError(
                        f"{where}: line {lineno}, column {names[k]!r}: expected a number, "
                        f"got {cell.strip()!r}"
                    ) from None
                if not math.isfinite(v):
                    raise ValueError(
                        f"{where}: line {lineno}, column {names[k]!r}: expected a finite number"
                    )
                vals.append(v)
            t = vals[t_col]
            if times and t <= times[-1]:
                raise ValueError(
                    f"{where}: line {lineno}, column 't': times must increase strictly "
                    f"({t} after {times[-1]})"
                )
            vec = base_vec.copy()
            ci = 0
            for k, v in enumerate(vals):
                if k == t_col:
                    continue
                j, slope, offset = cols[ci]
                vec[j] = offset + slope * v
                ci += 1
            times.append(t)
            rows.append(vec)
        if not rows:
            raise ValueError(f"{where}: no data lines after the header (line {header_line})")
        table = cls(cluster, times, np.array(rows), interpolation=interpolation)
        table.columns = tuple(cluster.cluster_vars[c[0]] for c in cols)
        table.source = where
        return table


# ------------------------------------------------------------------------ 3-D motions
def _orientation_indices(cluster: Cluster, what: str, need: int) -> list[int]:
    """Indices of the cluster's orientation variables (yaw, pitch[, roll] of a 3-D cluster)."""
    ori = [j for j, k in enumerate(cluster.kinds) if k == "orientation"]
    pos = [j for j, k in enumerate(cluster.kinds) if k == "position"]
    if len(pos) != 3 or len(ori) < need:
        raise ValueError(f"{cluster.name}: {what} needs a 3-D cluster (three position "
                         f"variables and at least {need} orientation variables)")
    return ori


class AttitudeBump:
    """A smooth excursion of one cluster variable and back: rise, hold, return.

    Over ``rise`` s from ``start`` the variable moves from 0 to ``amplitude`` along a half
    cosine, holds it for ``hold`` s, and returns to 0 along a half cosine in ``rise`` s. Both
    the offset and its rate are continuous, and the rate is zero at each end of a ramp (no
    step in the commanded velocity). Added to a motion's value of that variable (the plane
    of a triangle tilting in pitch or roll and back).

    Parameters
    ----------
    variable : str
        Cluster variable (``"pitchc"``, ``"rollc"``, ...).
    amplitude : float
        Peak offset (rad for angles).
    start, rise, hold : float
        Start time, ramp time (> 0) and hold time (>= 0), s.

    Examples
    --------
    >>> b = AttitudeBump("pitchc", 0.5, start=10.0, rise=5.0, hold=2.0)
    >>> [round(b(t)[0], 3) for t in (0.0, 12.5, 15.0, 16.0, 19.5, 30.0)]
    [0.0, 0.25, 0.5, 0.5, 0.25, 0.0]
    """

    def __init__(self, variable: str, amplitude: float, *, start: float, rise: float,
                 hold: float = 0.0) -> None:
        for name, v in (("amplitude", amplitude), ("start", start)):
            if not math.isfinite(v):
                raise ValueError(f"{name}: expected a finite number, got {v!r}")
        if not (rise > 0 and math.isfinite(rise)):
            raise ValueError(f"rise: expected a positive time, got {rise!r}")
        if not (hold >= 0 and math.isfinite(hold)):
            raise ValueError(f"hold: expected a non-negative time, got {hold!r}")
        self.variable = variable
        self.amplitude = float(amplitude)
        self.start, self.rise, self.hold = float(start), float(rise), float(hold)

    @property
    def end(self) -> float:
        """When the variable is back at 0, s."""
        return self.start + 2 * self.rise + self.hold

    def __call__(self, t: float) -> tuple[float, float]:
        """The offset and its rate at ``t``."""
        a, T = self.amplitude, self.rise
        s = t - self.start
        if s <= 0 or t >= self.end:
            return 0.0, 0.0
        if s < T:  # rising
            x = math.pi * s / T
            return a * (1 - math.cos(x)) / 2, a * math.pi * math.sin(x) / (2 * T)
        if s <= T + self.hold:
            return a, 0.0
        x = math.pi * (s - T - self.hold) / T  # returning
        return a * (1 + math.cos(x)) / 2, -a * math.pi * math.sin(x) / (2 * T)


def _add_bumps(cluster: Cluster, bumps: Sequence[AttitudeBump], C: NDArray, dC: NDArray,
               t: float) -> None:
    for b in bumps:
        j = cluster.index(b.variable)
        v, dv = b(t)
        C[j] += v
        dC[j] += dv


class HelixTrajectory:
    """A 3-D cluster's centre on a helix, its heading turning, its attitude bumped.

    ``xc = cx + r cos(a0 + w t)``, ``yc = cy + r sin(a0 + w t)``, ``w = direction speed /
    r``, ``zc = z0 + climb_rate t``; the cluster heading (its first orientation variable,
    ``yawc``) is ``yaw0 + rotation_rate t``; every other variable holds its value in
    ``fixed``, plus the offsets of ``bumps`` (:class:`AttitudeBump`: the cluster's plane
    tilting in pitch or roll and back).

    Parameters
    ----------
    cluster : Cluster
        A 3-D cluster (``line2_4dof``, ``triangle3_4dof``, ...).
    center : (float, float)
        Axis of the helix, m.
    diameter : float
        Diameter of the helix, m.
    speed : float
        Horizontal speed of the centre along the circle, m/s.
    climb_rate : float
        Vertical speed of the centre, m/s (negative: descending).
    z0 : float
        Altitude of the centre at t = 0, m.
    yaw0, rotation_rate : float
        Cluster heading at t = 0 (rad) and its rate (rad/s).
    phase0 : float
        Angle of the centre on the circle at t = 0, rad (0: east of the axis).
    direction : {1, -1}
        1 counter-clockwise seen from above, -1 clockwise.
    fixed : mapping of str to float
        Values of the other variables (attitude, relative orientations, shape); default 0.
    bumps : sequence of AttitudeBump
        Excursions added to named variables.

    Examples
    --------
    >>> import numpy as np, clusterspace as cs
    >>> cl = cs.cluster("triangle3_4dof")
    >>> h = HelixTrajectory(cl, diameter=10, speed=0.5, climb_rate=0.1, z0=10.0,
    ...                     fixed={"p": 6, "q": 6, "beta": np.pi / 3})
    >>> C, dC = h(0.0)
    >>> C[:3].tolist(), dC[:3].round(3).tolist()
    ([5.0, 0.0, 10.0], [-0.0, 0.5, 0.1])
    """

    def __init__(
        self,
        cluster: Cluster,
        *,
        center: tuple[float, float] = (0.0, 0.0),
        diameter: float = 10.0,
        speed: float = 0.5,
        climb_rate: float = 0.0,
        z0: float = 0.0,
        yaw0: float = 0.0,
        rotation_rate: float = 0.0,
        phase0: float = 0.0,
        direction: int = 1,
        fixed: Mapping[str, float] | None = None,
        bumps: Sequence[AttitudeBump] = (),
    ) -> None:
        if not (diameter > 0 and math.isfinite(diameter)):
            raise ValueError(f"diameter: expected a positive number, got {diameter!r}")
        if not (speed >= 0 and math.isfinite(speed)):
            raise ValueError(f"speed: expected a non-negative number, got {speed!r}")
        if direction not in (1, -1):
            raise ValueError(f"direction: expected 1 or -1, got {direction!r}")
        for name, v in (("climb_rate", climb_rate), ("z0", z0), ("yaw0", yaw0),
                        ("rotation_rate", rotation_rate), ("phase0", phase0)):
            if not math.isfinite(v):
                raise ValueError(f"{name}: expected a finite number, got {v!r}")
        ori = _orientation_indices(cluster, "a helix", 1)
        for b in bumps:
            cluster.index(b.variable)  # a KeyError/ValueError naming an unknown variable
        self.cluster = cluster
        self._iyaw = ori[0]
        self.center = (float(center[0]), float(center[1]))
        self.radius = diameter / 2.0
        self.omega = direction * float(speed) / self.radius
        self.climb_rate, self.z0 = float(climb_rate), float(z0)
        self.yaw0, self.rotation_rate = float(yaw0), float(rotation_rate)
        self.phase0 = float(phase0)
        self.bumps = tuple(bumps)
        self._base = _wrap(_vector(cluster, fixed or {}, None, "fixed"), cluster.angle_mask)

    def __call__(self, t: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        a = self.phase0 + self.omega * t
        C = self._base.copy()
        dC = np.zeros(self.cluster.size)
        c, s = math.cos(a), math.sin(a)
        C[0] = self.center[0] + self.radius * c
        C[1] = self.center[1] + self.radius * s
        C[2] = self.z0 + self.climb_rate * t
        dC[0] = -self.radius * self.omega * s
        dC[1] = self.radius * self.omega * c
        dC[2] = self.climb_rate
        C[self._iyaw] = self.yaw0 + self.rotation_rate * t
        dC[self._iyaw] = self.rotation_rate
        _add_bumps(self.cluster, self.bumps, C, dC, t)
        return _wrap(C, self.cluster.angle_mask), dC


class TumbleTrajectory:
    """A 3-D cluster tumbling slowly about all three axes at a fixed place.

    ``yawc = yaw0 + yaw_rate t`` and ``rollc = roll0 + roll_rate t`` turn all the way round;
    ``pitchc = pitch0 + pitch_amplitude sin(2 pi t / pitch_period)`` swings, so the cluster
    frame turns about all three axes while its pitch stays clear of +-90 deg (where the
    yaw-pitch-roll angles of the cluster lose a degree of freedom: docs/kinematics-3d.md).
    The centre holds ``center``; every other variable (relative orientations, shape) holds
    its value in ``fixed``: robots holding fixed attitudes in the cluster frame tumble with
    it.

    Parameters
    ----------
    cluster : Cluster
        A 3-D cluster with yaw, pitch and roll (``triangle3_4dof``, ``triangle3_6dof``); a
        line (no roll) takes ``roll_rate = 0``.
    center : (float, float, float)
        Where the centre holds, m.
    yaw0, pitch0, roll0 : float
        Cluster attitude at t = 0, rad.
    yaw_rate, roll_rate : float
        Rates of the cluster heading and roll, rad/s.
    pitch_amplitude : float
        Amplitude of the pitch swing, rad (``|pitch0| + amplitude`` below pi/2).
    pitch_period : float
        Period of the pitch swing, s.
    fixed : mapping of str to float
        Values of the other variables; default 0.

    Examples
    --------
    >>> import numpy as np, clusterspace as cs
    >>> cl = cs.cluster("triangle3_6dof")
    >>> m = TumbleTrajectory(cl, center=(0, 0, 20), yaw_rate=0.02, roll_rate=0.03,
    ...                      pitch_amplitude=0.5, pitch_period=120.0,
    ...                      fixed={"p": 8, "q": 8, "beta": np.pi / 3})
    >>> C, dC = m(0.0)
    >>> C[:6].round(3).tolist(), dC[3:6].round(4).tolist()
    ([0.0, 0.0, 20.0, 0.0, 0.0, 0.0], [0.02, 0.0262, 0.03])
    """

    def __init__(
        self,
        cluster: Cluster,
        *,
        center: tuple[float, float, float] = (0.0, 0.0, 0.0),
        yaw0: float = 0.0,
        pitch0: float = 0.0,
        roll0: float = 0.0,
        yaw_rate: float = 0.0,
        roll_rate: float = 0.0,
        pitch_amplitude: float = 0.0,
        pitch_period: float = 60.0,
        fixed: Mapping[str, float] | None = None,
    ) -> None:
        for name, v in (("yaw0", yaw0), ("pitch0", pitch0), ("roll0", roll0),
                        ("yaw_rate", yaw_rate), ("roll_rate", roll_rate),
                        ("pitch_amplitude", pitch_amplitude), *(
                            (f"center[{i}]", c) for i, c in enumerate(center))):
            if not math.isfinite(v):
                raise ValueError(f"{name}: expected a finite number, got {v!r}")
        if len(center) != 3:
            raise ValueError(f"center: expected (x, y, z), got {center!r}")
        if not (pitch_period > 0 and math.isfinite(pitch_period)):
            raise ValueError(f"pitch_period: expected a positive time, got {pitch_period!r}")
        if abs(pitch0) + abs(pitch_amplitude) >= math.pi / 2:
            raise ValueError("pitch_amplitude: |pitch0| + |pitch_amplitude| must stay below "
                             "90 deg (the cluster attitude's gimbal lock)")
        ori = _orientation_indices(cluster, "a tumble", 2)
        if len(ori) < 3 and (roll_rate or roll0):
            raise ValueError(f"roll_rate: {cluster.name} has no roll (a line's roll is "
                             "undefined); give 0")
        self.cluster = cluster
        self._ori = ori
        self.center = tuple(float(c) for c in center)
        self.yaw0, self.pitch0, self.roll0 = float(yaw0), float(pitch0), float(roll0)
        self.yaw_rate, self.roll_rate = float(yaw_rate), float(roll_rate)
        self.pitch_amplitude = float(pitch_amplitude)
        self.pitch_period = float(pitch_period)
        self._base = _wrap(_vector(cluster, fixed or {}, None, "fixed"), cluster.angle_mask)

    def __call__(self, t: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        C = self._base.copy()
        dC = np.zeros(self.cluster.size)
        C[:3] = self.center
        w = 2 * math.pi / self.pitch_period
        iy, ip = self._ori[0], self._ori[1]
        C[iy] = self.yaw0 + self.yaw_rate * t
        dC[iy] = self.yaw_rate
        C[ip] = self.pitch0 + self.pitch_amplitude * math.sin(w * t)
        dC[ip] = self.pitch_amplitude * w * math.cos(w * t)
        if len(self._ori) > 2:
            ir = self._ori[2]
            C[ir] = self.roll0 + self.roll_rate * t
            dC[ir] = self.roll_rate
        return _wrap(C, self.cluster.angle_mask), dC
