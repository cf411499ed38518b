"""Scenario files: the schema that validates them (:mod:`~clusterspace.scenario.schema`, with
the obstacle, avoidance and template sections in :mod:`~clusterspace.scenario.sections`) and the
builders that turn one into running parts around a plant (:mod:`~clusterspace.scenario.build`).

The bundled scenarios (``paper-fig6``, ``paper-fig7``, their ``-tuned`` versions, ``line-up``,
``narrow-passage``, and the 3-D ``blimps-2``, ``drones-3``, ``spacecraft-3``) ship in
``clusterspace/scenario/scenarios``; the 3-D sections are in
:mod:`~clusterspace.scenario.sections3d`.

>>> from clusterspace.scenario import load_scenario
>>> sc = load_scenario("paper-fig7")
>>> sc.cluster, sc.servo_rate_hz
('triangle3', 10.0)

Names load on first use (pydantic loads only when a scenario is read).
"""

from __future__ import annotations

from clusterspace.base import lazy_exports

_EXPORTS = {
    "Scenario": "clusterspace.scenario.schema",
    "ScenarioError": "clusterspace.scenario.schema",
    "load_scenario": "clusterspace.scenario.schema",
    "parse_scenario": "clusterspace.scenario.schema",
    "bundled_scenarios": "clusterspace.scenario.schema",
    "with_cluster": "clusterspace.scenario.schema",
    "as_scenario": "clusterspace.scenario.build",
    "build_session": "clusterspace.scenario.build",
    "make_cluster": "clusterspace.scenario.build",
}

__all__ = sorted(_EXPORTS)


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
