"""Scenario sections for adaptive navigation (paper Sec. X): a scalar ``field`` in the world,
a ``sensors.field`` that samples it on every robot, and ``desired.type = "field"``, the
cluster that climbs it, follows its contours or rides its ridges
(:class:`~clusterspace.control.navigation.FieldNavigator`).

All optional; a scenario without them runs exactly as before. Positions in m (ENU); angles
here are directions in the world, degrees counter-clockwise from east, whatever the file's
``heading_convention``.

.. code-block:: toml

    [field]                          # "plumes" | "ridge" | "saddle" | "grid"
    type = "plumes"
    background = 0.0
    plumes = [ { center = [60, 40], peak = 1.0, sigma = [15, 8], angle = 30 } ]

    [sensors.field]                  # one sampler per robot
    rate_hz = 2.0
    sigma = 0.005                    # white noise, in the field's units

    [desired]
    type = "field"
    mode = "extremum"                # "extremum" | "contour" | "ridge"
    speed = 0.5                      # m/s, largest speed of the desired centroid
    gain = 50.0                      # see FieldNavigator
    window_s = 6.0                   # samples older than this are forgotten
    values = { p = 8, q = 8, beta = 60 }   # the shape (and heading) held; default: initial

A ``ridge`` field: ``point``, ``angle``, ``width``, ``height``, ``slope`` (per m along it).
A ``saddle``: ``center``, ``a``, ``b``, ``angle``. A ``grid``: ``csv`` (columns ``x, y,
value``, one row per node; a relative path from the scenario file's folder).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from clusterspace.scenario.sections import Finite, NonNegFloat, Pair2, PosFloat

__all__ = [
    "FieldConfig",
    "FieldSeekConfig",
    "FieldSensorConfig",
    "field_landmarks",
    "make_field",
    "make_field_sensor",
    "make_navigator",
]

Pair = Pair2


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class PlumeConfig(_Strict):
    center: Pair
    """Position of the peak, m."""
    peak: Finite = 1.0
    """Height above the background (negative: a trough)."""
    sigma: Annotated[list[PosFloat], Field(min_length=2, max_length=2)] = Field(
        default_factory=lambda: [5.0, 5.0])
    """Standard deviations along and across ``angle``, m."""
    angle: Finite = 0.0
    """Direction of the first sigma, deg CCW from east."""


class PlumesFieldConfig(_Strict):
    type: Literal["plumes"]
    plumes: list[PlumeConfig] = Field(min_length=1)
    background: Finite = 0.0


class RidgeFieldConfig(_Strict):
    type: Literal["ridge"]
    point: Pair = Field(default_factory=lambda: [0.0, 0.0])
    angle: Finite = 0.0
    """Direction of the crest line, deg CCW from east."""
    width: PosFloat = 5.0
    height: Finite = 1.0
    slope: Finite = 0.0
    """Rise per m along the crest."""
    background: Finite = 0.0


class SaddleFieldConfig(_Strict):
    type: Literal["saddle"]
    center: Pair = Field(default_factory=lambda: [0.0, 0.0])
    a: Finite = 0.01
    b: Finite = 0.01
    angle: Finite = 0.0
    background: Finite = 0.0


class GridFieldConfig(_Strict):
    type: Literal["grid"]
    csv: str
    """CSV with columns ``x, y, value``, one row per node of a regular grid."""


FieldConfig = Annotated[
    PlumesFieldConfig | RidgeFieldConfig | SaddleFieldConfig | GridFieldConfig,
    Field(discriminator="type"),
]


class FieldSensorConfig(_Strict):
    rate_hz: PosFloat = 1.0
    sigma: NonNegFloat = 0.0
    """White noise, in the field's units."""
    latency_s: NonNegFloat = 0.0
    dropout: Annotated[float, Field(ge=0, lt=1)] = 0.0
    synchronized: bool = False


class FieldSeekConfig(_Strict):
    type: Literal["field"]
    mode: Literal["extremum", "contour", "ridge"] = "extremum"
    speed: PosFloat = 0.5
    """Largest speed of the desired centroid, m/s."""
    gain: PosFloat = 1.0
    level: Finite | None = None
    """The contour's value (``contour``)."""
    direction: Literal[1, -1] = 1
    window_s: PosFloat = 5.0
    lead: PosFloat = 2.0
    """Largest distance of the desired centroid ahead of the estimated one, m."""
    initial_heading: Finite = 0.0
    """``ridge``: the direction it is first followed in, deg CCW from east."""
    values: dict[str, Finite] = Field(default_factory=dict)
    """Held heading, shape and relative orientations by variable (angles in degrees);
    unnamed variables keep their initial value."""

    @model_validator(mode="after")
    def _level_for_contours(self) -> FieldSeekConfig:
        if self.mode == "contour" and self.level is None:
            raise ValueError("level: the contour mode needs the contour's value")
        return self


def check_navigation(sc: Any) -> list[str]:
    """Cross-section problems of a scenario (messages naming the field)."""
    problems = []
    if getattr(sc.desired, "type", None) == "field":
        if sc.field is None:
            problems.append("desired: type 'field' needs a [field] section")
        if sc.sensors.field is None:
            problems.append("desired: type 'field' needs a [sensors.field] section")
    if sc.sensors.field is not None and sc.field is None:
        problems.append("sensors.field: there is no [field] to sample")
    return problems


def _resolve(sc: Any, path: str) -> Path:
    p = Path(path)
    if not p.is_absolute() and getattr(sc, "source", None):
        p = Path(sc.source).parent / p
    return p


def make_field(sc: Any) -> Any:
    """The scenario's field (:mod:`clusterspace.models.fields`), or None."""
    from clusterspace.models import fields as F

    f = sc.field
    if f is None:
        return None
    if isinstance(f, PlumesFieldConfig):
        parts = [F.GaussianPlume(tuple(p.center), p.peak, tuple(p.sigma), math.radians(p.angle),
                                 f.background if i == 0 else 0.0)
                 for i, p in enumerate(f.plumes)]
        return parts[0] if len(parts) == 1 else F.FieldSum(parts)
    if isinstance(f, RidgeFieldConfig):
        return F.Ridge(tuple(f.point), math.radians(f.angle), f.width, f.height, f.slope,
                       f.background)
    if isinstance(f, SaddleFieldConfig):
        return F.Saddle(tuple(f.center), f.a, f.b, math.radians(f.angle), f.background)
    path = _resolve(sc, f.csv)
    try:
        return F.GridField.from_csv(path)
    except (OSError, ValueError) as exc:
        raise ValueError(f"field.csv: {exc}") from exc


def make_field_sensor(sc: Any) -> Any:
    """The scenario's field sampler (:class:`~clusterspace.models.fields.FieldSensor`), or
    None."""
    from clusterspace.models.fields import FieldSensor

    s = sc.sensors.field
    if s is None:
        return None
    return FieldSensor(make_field(sc), rate_hz=s.rate_hz, sigma=s.sigma, latency_s=s.latency_s,
                       dropout=s.dropout, stagger=not s.synchronized)


def make_navigator(sc: Any, cl: Any, C0: np.ndarray, values: dict[str, float]) -> Any:
    """The field-seeking desired motion of ``desired.type = "field"``; ``values``: the held
    variables in the cluster's units (rad)."""
    from clusterspace.control.navigation import FieldNavigator

    d = sc.desired
    C = np.array(C0, dtype=float)
    for k, v in values.items():
        C[cl.index(k)] = v
    return FieldNavigator(
        cl, C, mode=d.mode, speed=d.speed, gain=d.gain, level=d.level, direction=d.direction,
        window_s=d.window_s, lead=d.lead, initial_heading=math.radians(d.initial_heading))


def field_landmarks(sc: Any) -> dict[str, Any]:
    """What a run in a field is scored against: the peak (plumes) and the contour level."""
    out: dict[str, Any] = {}
    field = make_field(sc)
    if field is not None and hasattr(field, "peak_position"):
        out["peak"] = np.asarray(field.peak_position(), dtype=float)
    if getattr(sc.desired, "type", None) == "field" and sc.desired.mode == "contour":
        out["level"] = float(sc.desired.level)
    out["field"] = field
    return out
