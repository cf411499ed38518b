"""Scalar fields in the world and the sensors that sample them.

A field is anything with a value at every planar position: the concentration of a plume, a
water temperature, a depth. The cluster samples it with one sensor per robot
(:class:`FieldSensor`) and a field-seeking motion (:mod:`clusterspace.control.navigation`)
drives the cluster up its gradient, along a contour or along a ridge, as the kayak
experiments of Kitts and co-workers did (paper Sec. X; Adamek, Kitts & Mas, TMECH 2015).

Every field has :meth:`value` (``(k, 2)`` positions to ``(k,)`` values); the analytic ones
also give the exact :meth:`gradient` and their landmarks (a plume's peak, a ridge's line),
which the tests and the run metrics use. Positions are ENU metres.

- :class:`GaussianPlume`: ``background + peak exp(-d^T S^-1 d / 2)``, an elliptic Gaussian
  (sigmas along and across ``angle``); several add up in :class:`FieldSum`.
- :class:`Ridge`: a Gaussian ridge along a line, optionally sloping along it.
- :class:`Saddle`: ``a u^2 - b v^2`` in a rotated frame.
- :class:`GridField`: values on a regular grid (e.g. a survey), bilinear between nodes,
  NaN outside (no reading there); from a CSV with columns ``x, y, value``.

Examples
--------
>>> import numpy as np
>>> plume = GaussianPlume(center=(10.0, 5.0), peak=2.0, sigma=(4.0, 4.0))
>>> plume.value(np.array([[10.0, 5.0], [14.0, 5.0]])).round(4).tolist()
[2.0, 1.2131]
>>> plume.gradient(np.array([[14.0, 5.0]])).round(4).tolist()  # downhill away from it
[[-0.3033, -0.0]]
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clusterspace.models.sensors import FieldSample, _Sampled

__all__ = [
    "FieldSensor",
    "FieldSum",
    "GaussianPlume",
    "GridField",
    "Ridge",
    "Saddle",
    "ScalarField",
]


@runtime_checkable
class ScalarField(Protocol):
    """A scalar field over the plane: ``value((k, 2) positions) -> (k,)``."""

    def value(self, P: ArrayLike) -> NDArray[np.float64]: ...


def _points(P: ArrayLike) -> NDArray[np.float64]:
    A = np.asarray(P, dtype=float)
    if A.ndim == 1 and A.shape == (2,):
        A = A[None, :]
    if A.ndim != 2 or A.shape[1] < 2:
        raise ValueError(f"P: expected positions of shape (k, 2), got {np.shape(P)}")
    return A[:, :2]


def _rotation(angle: float) -> NDArray[np.float64]:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


def _finite(value: float, name: str, *, positive: bool = False) -> float:
    v = float(value)
    if not math.isfinite(v) or (positive and not v > 0):
        raise ValueError(f"{name}: expected a {'positive ' if positive else ''}finite number, "
                         f"got {value!r}")
    return v


def _pair(value: ArrayLike, name: str, *, positive: bool = False) -> tuple[float, float]:
    a = np.asarray(value, dtype=float).reshape(-1)
    if a.shape != (2,):
        raise ValueError(f"{name}: expected two numbers, got {value!r}")
    return (_finite(a[0], name, positive=positive), _finite(a[1], name, positive=positive))


@dataclass(frozen=True)
class GaussianPlume:
    """An elliptic Gaussian plume.

    Parameters
    ----------
    center : (float, float)
        Position of the peak, m.
    peak : float
        Height of the peak above ``background`` (negative: a trough).
    sigma : (float, float)
        Standard deviations along and across ``angle``, m.
    angle : float
        Direction of the first sigma, rad CCW from east.
    background : float
        Value far from the plume.
    """

    center: tuple[float, float]
    peak: float = 1.0
    sigma: tuple[float, float] = (5.0, 5.0)
    angle: float = 0.0
    background: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _pair(self.center, "center"))
        object.__setattr__(self, "sigma", _pair(self.sigma, "sigma", positive=True))
        _finite(self.peak, "peak")
        _finite(self.angle, "angle")
        _finite(self.background, "background")

    def _inverse_covariance(self) -> NDArray[np.float64]:
        R = _rotation(self.angle)
        return R @ np.diag([self.sigma[0] ** -2, self.sigma[1] ** -2]) @ R.T

    def _bump(self, P: NDArray) -> tuple[NDArray, NDArray]:
        d = P - np.asarray(self.center)
        Si = self._inverse_covariance()
        return self.peak * np.exp(-0.5 * np.einsum("ki,ij,kj->k", d, Si, d)), d @ Si

    def value(self, P: ArrayLike) -> NDArray[np.float64]:
        """Field values at ``P`` ``(k, 2)``."""
        return self.background + self._bump(_points(P))[0]

    def gradient(self, P: ArrayLike) -> NDArray[np.float64]:
        """Exact gradient ``(k, 2)`` at ``P``."""
        b, Sd = self._bump(_points(P))
        return -b[:, None] * Sd

    def peak_position(self) -> NDArray[np.float64]:
        """Where the field is largest (the centre; for ``peak < 0`` the trough's centre)."""
        return np.asarray(self.center)


@dataclass(frozen=True)
class FieldSum:
    """The sum of several fields (e.g. plumes from several sources).

    Parameters
    ----------
    parts : sequence of ScalarField
        The fields added (at least one).
    """

    parts: Sequence[ScalarField]

    def __post_init__(self) -> None:
        if not self.parts:
            raise ValueError("parts: expected at least one field")
        object.__setattr__(self, "parts", tuple(self.parts))

    def value(self, P: ArrayLike) -> NDArray[np.float64]:
        """Field values at ``P`` ``(k, 2)``."""
        A = _points(P)
        return np.sum([f.value(A) for f in self.parts], axis=0)

    def gradient(self, P: ArrayLike) -> NDArray[np.float64]:
        """Gradient ``(k, 2)``: the sum of the parts' (each must have one)."""
        A = _points(P)
        return np.sum([f.gradient(A) for f in self.parts], axis=0)  # type: ignore[attr-defined]

    def peak_position(self) -> NDArray[np.float64]:
        """The highest of the parts' peaks (plumes' centres), judged by the summed field."""
        peaks = np.array([f.peak_position() for f in self.parts  # type: ignore[attr-defined]
                          if hasattr(f, "peak_position")])
        if not len(peaks):
            raise ValueError("peak_position: no part of this field has a peak")
        return peaks[int(np.argmax(self.value(peaks)))]


@dataclass(frozen=True)
class Ridge:
    """A Gaussian ridge along the line through ``point`` in direction ``angle``.

    ``value = background + height exp(-n^2 / (2 width^2)) + slope s``, with ``s`` the distance
    along the line from ``point`` and ``n`` across it (left positive).
    """

    point: tuple[float, float] = (0.0, 0.0)
    angle: float = 0.0
    width: float = 5.0
    height: float = 1.0
    slope: float = 0.0
    background: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "point", _pair(self.point, "point"))
        _finite(self.width, "width", positive=True)
        for name in ("angle", "height", "slope", "background"):
            _finite(getattr(self, name), name)

    def coordinates(self, P: ArrayLike) -> tuple[NDArray, NDArray]:
        """Along (``s``) and across (``n``, left positive) coordinates of ``P``, m."""
        d = _points(P) - np.asarray(self.point)
        c, s = math.cos(self.angle), math.sin(self.angle)
        return d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c

    def value(self, P: ArrayLike) -> NDArray[np.float64]:
        """Field values at ``P`` ``(k, 2)``."""
        s, n = self.coordinates(P)
        return self.background + self.height * np.exp(-0.5 * (n / self.width) ** 2) \
            + self.slope * s

    def gradient(self, P: ArrayLike) -> NDArray[np.float64]:
        """Exact gradient ``(k, 2)`` at ``P``."""
        _s, n = self.coordinates(P)
        dn = -self.height * n / self.width**2 * np.exp(-0.5 * (n / self.width) ** 2)
        c, si = math.cos(self.angle), math.sin(self.angle)
        return np.column_stack([self.slope * c - dn * si, self.slope * si + dn * c])


@dataclass(frozen=True)
class Saddle:
    """``value = background + a u^2 - b v^2``, ``(u, v)`` the position relative to ``center``
    in a frame turned by ``angle``."""

    center: tuple[float, float] = (0.0, 0.0)
    a: float = 0.01
    b: float = 0.01
    angle: float = 0.0
    background: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _pair(self.center, "center"))
        for name in ("a", "b", "angle", "background"):
            _finite(getattr(self, name), name)

    def _uv(self, P: ArrayLike) -> tuple[NDArray, NDArray]:
        d = _points(P) - np.asarray(self.center)
        c, s = math.cos(self.angle), math.sin(self.angle)
        return d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c

    def value(self, P: ArrayLike) -> NDArray[np.float64]:
        """Field values at ``P`` ``(k, 2)``."""
        u, v = self._uv(P)
        return self.background + self.a * u * u - self.b * v * v

    def gradient(self, P: ArrayLike) -> NDArray[np.float64]:
        """Exact gradient ``(k, 2)`` at ``P``."""
        u, v = self._uv(P)
        gu, gv = 2.0 * self.a * u, -2.0 * self.b * v
        c, s = math.cos(self.angle), math.sin(self.angle)
        return np.column_stack([gu * c - gv * s, gu * s + gv * c])


@dataclass(frozen=True)
class GridField:
    """Values on a regular grid, bilinear between nodes, NaN outside the grid.

    Parameters
    ----------
    x, y : array_like
        Increasing node coordinates, m (at least 2 each).
    values : array_like, shape (len(y), len(x))
        ``values[j, i]`` is the field at ``(x[i], y[j])``; finite.
    """

    x: NDArray[np.float64]
    y: NDArray[np.float64]
    values: NDArray[np.float64] = field(repr=False)

    def __post_init__(self) -> None:
        from scipy.interpolate import RegularGridInterpolator

        x = np.asarray(self.x, dtype=float)
        y = np.asarray(self.y, dtype=float)
        v = np.asarray(self.values, dtype=float)
        for name, a in (("x", x), ("y", y)):
            if a.ndim != 1 or len(a) < 2 or not np.all(np.diff(a) > 0):
                raise ValueError(f"{name}: expected at least 2 increasing node coordinates")
        if v.shape != (len(y), len(x)):
            raise ValueError(f"values: expected shape ({len(y)}, {len(x)}) (y, x), "
                             f"got {v.shape}")
        if not np.isfinite(v).all():
            raise ValueError("values: expected finite numbers at every node")
        object.__setattr__(self, "x", x)
        object.__setattr__(self, "y", y)
        object.__setattr__(self, "values", v)
        object.__setattr__(self, "_interp", RegularGridInterpolator(
            (y, x), v, method="linear", bounds_error=False, fill_value=np.nan))

    @classmethod
    def from_csv(cls, path: str | Path) -> GridField:
        """A grid from a CSV with a header ``x,y,value`` and one row per node (any order)."""
        path = Path(path)
        with path.open(newline="") as f:
            reader = csv.DictReader(f)
            if reader.fieldnames is None or not {"x", "y", "value"} <= set(reader.fieldnames):
                raise ValueError(f"{path}: expected a header with columns x, y, value")
            rows = []
            for k, row in enumerate(reader, start=2):
                try:
                    rows.append((float(row["x"]), float(row["y"]), float(row["value"])))
                except (TypeError, ValueError) as exc:
                    raise ValueError(f"{path}, line {k}: expected numbers in x, y, value") \
                        from exc
        if not rows:
            raise ValueError(f"{path}: no nodes")
        a = np.array(rows)
        xs, ys = np.unique(a[:, 0]), np.unique(a[:, 1])
        if len(a) != len(xs) * len(ys):
            raise ValueError(f"{path}: expected one row per node of a regular grid "
                             f"({len(xs)} x {len(ys)} = {len(xs) * len(ys)}), got {len(a)}")
        grid = np.full((len(ys), len(xs)), np.nan)
        grid[np.searchsorted(ys, a[:, 1]), np.searchsorted(xs, a[:, 0])] = a[:, 2]
        if np.isnan(grid).any():
            raise ValueError(f"{path}: a node of the grid appears twice or not at all")
        return cls(xs, ys, grid)

    def value(self, P: ArrayLike) -> NDArray[np.float64]:
        """Field values at ``P`` ``(k, 2)``; NaN outside the grid."""
        A = _points(P)
        return self._interp(A[:, ::-1])  # type: ignore[attr-defined]


class FieldSensor(_Sampled):
    """One scalar-field sensor per robot (a fluorometer, a thermometer, a sonar depth).

    Each robot samples the field at its true position, adds white Gaussian noise and
    delivers a :class:`~clusterspace.models.sensors.FieldSample`, on the same schedule
    as the other sensors (rate, per-robot phase, latency, dropouts). A robot outside a
    grid field gets no reading (NaN samples are not delivered).

    Parameters
    ----------
    field : ScalarField
    rate_hz : float
        Sample rate, Hz.
    sigma : float
        Standard deviation of the white noise, in the field's units (>= 0).
    latency_s, dropout, stagger
        As for :class:`~clusterspace.models.sensors.GPS`.
    backend : {"auto", "numba", "numpy"}
        The scheduling arithmetic, as for :class:`~clusterspace.models.sensors.GPS`.

    Examples
    --------
    >>> import numpy as np
    >>> s = FieldSensor(GaussianPlume(center=(0.0, 0.0), sigma=(2.0, 2.0)), sigma=0.0,
    ...                 stagger=False)
    >>> [b.values.ravel().round(3).tolist()
    ...  for b in s.poll_batch(0.0, np.array([[0.0, 0, 0], [2, 0, 0]]), None,
    ...                        np.random.default_rng(0))]
    [[1.0, 0.607]]
    """

    kind = FieldSample

    def __init__(self, field: ScalarField, *, rate_hz: float = 1.0, sigma: float = 0.0,
                 latency_s: float = 0.0, dropout: float = 0.0, stagger: bool = True,
                 backend: str = "auto") -> None:
        if not callable(getattr(field, "value", None)):
            raise ValueError(f"field: expected a scalar field (with value(P)), got {field!r}")
        super().__init__(rate_hz, latency_s, dropout, stagger, (), backend)
        self.field = field
        self.sigma = _finite(sigma, "sigma")
        if self.sigma < 0:
            raise ValueError(f"sigma: expected >= 0, got {sigma!r}")

    def _values(self, t: float, idx: NDArray[np.intp], P: NDArray[np.float64], velocity,
                rng: np.random.Generator) -> NDArray[np.float64]:
        v = self.field.value(P[idx, :2])
        if self.sigma > 0:
            v = v + self.sigma * rng.standard_normal(len(idx))
        return v.reshape(-1, 1)

    def poll_batch(self, t, pose, velocity, rng):
        out = []
        for b in super().poll_batch(t, pose, velocity, rng):
            ok = np.isfinite(b.values[:, 0])
            if ok.all():
                out.append(b)
            elif ok.any():
                out.append(type(b)(b.kind, b.t, b.robot[ok], b.values[ok]))
        return out
