"""The sim layer: the servo loop, scenarios, the simulated plant, metrics and outputs.

>>> from clusterspace.sim import load_scenario, Session
>>> session = Session.from_scenario(load_scenario("paper-fig7"))
>>> rec = session.step()          # one servo tick
>>> rec.t, rec.held
(0.0, False)

Names load on first use (``import clusterspace.sim`` stays light; pydantic, matplotlib and
foxglove-sdk load only when needed).
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "Plant": "clusterspace.sim.plant",
    "SimulatedPlant": "clusterspace.sim.plant",
    "Session": "clusterspace.sim.session",
    "NO_FRESH_INPUT": "clusterspace.sim.session",
    "TickRecord": "clusterspace.sim.record",
    "Recording": "clusterspace.sim.record",
    "Scenario": "clusterspace.sim.scenario",
    "ScenarioError": "clusterspace.sim.scenario",
    "load_scenario": "clusterspace.sim.scenario",
    "parse_scenario": "clusterspace.sim.scenario",
    "bundled_scenarios": "clusterspace.sim.scenario",
    "build_session": "clusterspace.sim.build",
    "build_plant": "clusterspace.sim.build",
    "compute_metrics": "clusterspace.sim.metrics",
    "run": "clusterspace.sim.runner",
    "simulate": "clusterspace.sim.runner",
    "demo": "clusterspace.sim.runner",
    "PAPER_FIG7_MSE": "clusterspace.sim.runner",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    mod = _EXPORTS.get(name)
    if mod is None:
        raise AttributeError(f"module 'clusterspace.sim' has no attribute {name!r}")
    value = getattr(importlib.import_module(mod), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__
