"""Injected plant faults, for every simulated plant: a robot that stops dead or goes silent.

``faults`` is a sequence of ``(t, robot, kind)`` (robot 0-based, ``kind`` ``"stop"`` or
``"silent"``), as ``[[faults]]`` of a scenario gives them (1-based there).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["check_faults", "stop_stopped", "without_silent"]


def check_faults(faults: Sequence[tuple[float, int, str]], n: int
                 ) -> tuple[list[tuple[float, int]], dict[int, float]]:
    """The plant's faults as (time, robot) stops and a robot -> time map of silences."""
    stops, silences = [], {}
    for i, item in enumerate(faults):
        try:
            t, robot, kind = item
        except (TypeError, ValueError) as exc:
            raise ValueError(f"faults.{i}: expected (t, robot, kind), got {item!r}") from exc
        if isinstance(robot, bool) or not isinstance(robot, int | np.integer) or not (
                0 <= robot < n):
            raise ValueError(f"faults.{i}.robot: expected a robot index in 0..{n - 1}, got "
                             f"{robot!r}")
        if not math.isfinite(float(t)):
            raise ValueError(f"faults.{i}.t: expected a finite time, got {t!r}")
        if kind == "stop":
            stops.append((float(t), int(robot)))
        elif kind == "silent":
            silences[int(robot)] = min(float(t), silences.get(int(robot), math.inf))
        else:
            raise ValueError(f"faults.{i}.kind: expected 'stop' or 'silent', got {kind!r}")
    return stops, silences


def without_silent(measurements: list[Any], silences: dict[int, float]) -> list[Any]:
    """The measurements less those of silent robots taken at or after their fault time."""
    from clusterspace.models.sensors import MeasurementBatch

    out = []
    for mm in measurements:
        if isinstance(mm, MeasurementBatch):
            keep = np.array([not (mm.t >= silences.get(int(r), math.inf) - 1e-9)
                             for r in mm.robot], dtype=bool)
            if keep.all():
                out.append(mm)
            elif keep.any():
                out.append(MeasurementBatch(mm.kind, mm.t, mm.robot[keep], mm.values[keep]))
        elif not mm.t >= silences.get(int(mm.robot), math.inf) - 1e-9:
            out.append(mm)
    return out


def stop_stopped(commands: np.ndarray, stops: list[tuple[float, int]], t: float) -> None:
    """Zero, in place, the command rows of the robots stopped at or before ``t``."""
    for t_fault, robot in stops:
        if t >= t_fault - 1e-9:
            commands[robot] = 0.0
